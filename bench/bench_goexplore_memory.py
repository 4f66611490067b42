"""Go-Explore archive memory (issue 8): what a 100,000-episode run on elevators holds.

The archive is bounded by construction (``capacity`` trie nodes, lowest-priority leaf
evicted when full; dbql_cli/exploration/archive.py), so its memory after 100,000
episodes is its memory at capacity. Two measurements:

1. *Growth*: ``dbql run env=elevators agent=dbql exploration=goexplore_icm`` for
   ``EPISODES`` episodes; archive entries and bytes (``memory_bytes`` of ``Archive.stats``) per episode,
   hence the episode by which the archive is full (extrapolated linearly — an upper bound
   on the time to fill, since repeated trajectories add no entries).
2. *At capacity*: an archive of the default capacity (10^5) filled with 1.5·10^5 steps of
   random walks over elevators' state and action ranges (so it has evicted ~5·10^4
   entries), measured with ``memory_bytes`` of ``Archive.stats`` and cross-checked with
   ``tracemalloc`` (Python allocations made while filling it).

    python -m bench.bench_goexplore_memory [--quick]
"""

from __future__ import annotations

import sys
import tempfile
import tracemalloc
from pathlib import Path

import numpy as np

EPISODES = {False: 200, True: 30}
FILL = {False: 150_000, True: 150_000}
TARGET_EPISODES = 100_000


def growth(episodes: int) -> dict:
    from dbql_cli.jobs import train_in_process

    with tempfile.TemporaryDirectory() as tmp:
        s = train_in_process(
            [
                "env=elevators",
                "agent=dbql",
                "exploration=goexplore_icm",
                "seed=1",
                f"train.episodes={episodes}",
                "train.checkpoint_every_episodes=null",
            ],
            Path(tmp) / "run",
        )
    return s["archive"] | {"episodes": s["episodes"], "steps": s["global_step"]}


def at_capacity(steps: int, num_states: int, num_actions: int) -> dict:
    from dbql_cli.exploration.goexplore import Archive

    rng = np.random.default_rng(0)
    actions = rng.integers(num_actions, size=steps).tolist()
    states = rng.integers(num_states, size=steps).tolist()
    intrinsic = rng.random(steps).tolist()
    restart = (rng.random(steps) < 0.01).tolist()  # episodes of ~100 steps
    tracemalloc.start()
    archive = Archive(100_000)
    node = -1
    for i in range(steps):
        if restart[i]:
            node = -1
        node = archive.add(node, 0, actions[i], states[i], 0.0, intrinsic[i])
    traced, _ = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return archive.stats() | {"traced_bytes": traced}


def run(quick: bool = False) -> str:
    from dbql_cli.envs import registry

    model = registry.load_model("elevators")
    g = growth(EPISODES[quick])
    c = at_capacity(FILL[quick], model.num_states, model.num_actions)
    per_episode = g["size"] / g["episodes"]
    full_by = int(np.ceil(c["capacity"] / per_episode)) if per_episode else None
    mb = 1 / 2**20
    return "\n".join(
        [
            "## Go-Explore archive memory on elevators (issue 8)",
            "",
            f"*Measured growth*: `dbql run env=elevators agent=dbql exploration=goexplore_icm seed=1 "
            f"train.episodes={g['episodes']}` ({g['steps']} steps): {g['size']} archive entries "
            f"({per_episode:.1f} per episode; mean trajectory length {g['mean_length']:.1f} steps, "
            f"max {g['max_length']}), {g['memory_bytes'] * mb:.1f} MB. At that rate the archive is full "
            f"(capacity {c['capacity']:,}) by episode ~{full_by:,} (*extrapolated*, linear: an upper bound on "
            "the rate, since re-walked trajectories add no entries).",
            "",
            f"*Measured at capacity*: an archive of capacity {c['capacity']:,} after {FILL[quick]:,} added "
            f"steps over elevators' {model.num_states} states × {model.num_actions} actions "
            f"({c['evictions']:,} evictions): `memory_bytes` of `Archive.stats()` = {c['memory_bytes'] * mb:.1f} MB "
            f"(tracemalloc: {c['traced_bytes'] * mb:.1f} MB).",
            "",
            f"**Archive memory after {TARGET_EPISODES:,} episodes on elevators: "
            f"{c['memory_bytes'] * mb:.1f} MB** (extrapolated: the archive is full long before, "
            "and from then on its size and memory are constant by construction — capacity nodes, "
            f"evictions free exactly the slot the next entry takes). A {c['capacity']:,}-node archive "
            f"without prefix sharing would store up to {g['max_length']} steps (the longest trajectory "
            "measured above) per entry instead of one node.",
        ]
    )


if __name__ == "__main__":
    print(run(quick="--quick" in sys.argv))
