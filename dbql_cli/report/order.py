"""The report's fixed orders (legends and tables, timer sections, DSMC methods, figure
kinds): a leaf module that imports nothing heavy, so that every module (the cli too) shares them."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

AGENT_ORDER = ("dqn", "dbql_s", "dbql", "dbql_dp", "dbql_m")
EXPLORATION_ORDER = ("egreedy", "noisynet", "icm", "rnd", "goexplore_icm", "goexplore_rnd")
#: The exploration grid of the thesis, in its order: DQN+ε-greedy and DBQL × every technique.
THESIS_GRID = (("dqn", "egreedy"), *(("dbql", e) for e in EXPLORATION_ORDER))
#: Sections of timers.json that the timers table and figure show, in this order.
TIMER_SECTIONS = ("episode", "acting", "learning_step", "target", "backprop", "soft_update", "matrix_build")
#: Preference order of DSMC methods for the policy's numbers.
METHOD_ORDER = ("exact", "smc")
#: The figure kinds of ``--figures``, in report order.
KINDS = ("training", "dsmc", "nstep", "seedstats", "timers", "diagnostics")
#: episodes.csv's learning diagnostics that the diagnostics figure plots, with their labels
#: (agents/base.py DIAGNOSTICS writes them; a test keeps the two equal)
DIAGNOSTIC_PANELS = {
    "loss": "loss",
    "td_error": "mean |TD error|",
    "value": "mean predicted V / max Q",
    "target_extrinsic": "mean target: extrinsic part",
    "target_intrinsic": "mean target: intrinsic part",
    "grad_norm": "gradient norm",
    "buffer_fill": "replay buffer entries",
}


def _order(seq: Sequence[str], value: str) -> tuple[int, str]:
    return (seq.index(value) if value in seq else len(seq), value)


def config_sort_key(c: Any) -> tuple:
    """Legend order: the thesis grid, then the other agents and explorations, then n."""
    pair = (c["agent"], c["exploration"])
    thesis = THESIS_GRID.index(pair) if pair in THESIS_GRID else len(THESIS_GRID)
    return (
        thesis,
        _order(AGENT_ORDER, c["agent"]),
        _order(EXPLORATION_ORDER, c["exploration"]),
        int(c["n"]),
        str(c["variant"]),
    )


def ordered_configs(cfg: Any) -> list[Any]:
    """The rows of ``cfg`` (a configs frame) in legend order."""
    return sorted((c for _, c in cfg.iterrows()), key=config_sort_key)
