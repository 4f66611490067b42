"""The project's JANI generators: racetrack (vs MoGym's racetrack_barto_sml.jani), gridworld."""

from __future__ import annotations

import json
import os
from math import comb
from pathlib import Path

import numpy as np
import pytest
from session_cache import compiled_with_index

from dbql_cli.envs import jani, optimal, registry
from dbql_cli.envs.compile import compile_model
from dbql_cli.envs.generators import GENERATORS, gridworld, racetrack
from dbql_cli.envs.model import CompiledModel
from dbql_cli.envs.semantics import ActionMode, MombaSemantics, Semantics
from dbql_cli.errors import DbqlError

RACETRACK_FEATURES = [
    "car_dx", "car_dy", "car_x", "car_y",
    "dist_east", "dist_north", "dist_north_east", "dist_north_west",
    "dist_south", "dist_south_east", "dist_south_west", "dist_west",
    "goal_dist", "goal_dist_x", "goal_dist_y",
]  # fmt: skip
MOGYM_FILE = "racetrack_barto_sml.jani"


def model_dirs() -> list[Path]:
    env = os.environ.get("DBQL_MODEL_PATH")
    if env:
        return [Path(p) for p in env.split(os.pathsep) if p]
    return [Path(__file__).resolve().parents[1].parent / "shared" / "models"]


def find_model(name: str) -> Path | None:
    for directory in model_dirs():
        if (directory / name).is_file():
            return directory / name
    return None


def compile_text(
    text: str, directory: Path, *, prop: str, automaton: str, actions: ActionMode = ActionMode.EDGE
) -> CompiledModel:
    path = directory / "model.jani"
    path.write_text(text, encoding="utf-8")
    return compile_file(path, prop=prop, automaton=automaton, actions=actions)


def compile_file(
    path: Path, *, prop: str, automaton: str, actions: ActionMode = ActionMode.EDGE
) -> CompiledModel:
    sem = MombaSemantics(
        jani.load_network(path),
        property_name=prop,
        automaton=automaton,
        semantics=Semantics(actions=actions),
    )
    return compile_model(sem)


def optimal_values(m: CompiledModel, horizon: int = 100) -> np.ndarray:
    """Max probability to reach a goal state within ``horizon`` decisions, per state."""
    return optimal.optimal_values(m, "goal", horizon)


def optimal_value(m: CompiledModel, horizon: int = 100) -> float:
    return float(m.init_probs @ optimal_values(m, horizon)[m.init_states])


def signatures(m: CompiledModel) -> list[tuple]:
    """A state's feature vector, plus whether it is initial.

    In both racetrack models the only states with equal features are an initial state
    and the same position reached later with velocity 0 (they differ in the hidden
    ``start_x``/``start_y``/``counter`` locals), and initial states are never successors.
    """
    initial = np.zeros(m.num_states, dtype=bool)
    initial[m.init_states] = True
    return [tuple(f) + (bool(i),) for f, i in zip(m.features.tolist(), initial.tolist())]


# -- fixtures -------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def workdir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("generators")


@pytest.fixture(scope="module")
def mogym() -> CompiledModel:
    path = find_model(MOGYM_FILE)
    if path is None:
        pytest.skip(f"{MOGYM_FILE} not found on DBQL_MODEL_PATH ({os.pathsep.join(map(str, model_dirs()))})")
    return registry.load_model("racetrack_mogym")  # via the compile cache shared by the tests


@pytest.fixture(scope="module")
def barto_any_road(workdir: Path) -> CompiledModel:
    d = workdir / "any_road"
    d.mkdir()
    return compile_text(GENERATORS["racetrack"]({"start": "any_road"}), d, prop="goal", automaton="car")


@pytest.fixture(scope="module")
def barto_default() -> CompiledModel:
    """The generator's default model: env racetrack is exactly its text (checked), so the
    model compiled once for the session's tests serves here too."""
    cfg = registry.env_config("racetrack")
    assert registry.model_text(cfg)[0] == GENERATORS["racetrack"]({})
    assert (cfg.property, cfg.automaton, cfg.actions) == ("goal", "car", ActionMode.EDGE.value)
    return compiled_with_index("racetrack")[0]


def tiny(tmp_path: Path, **options: object) -> CompiledModel:
    text = GENERATORS["racetrack"]({"track": "tiny", **options})
    return compile_text(text, tmp_path, prop="goal", automaton="car")


# -- track parsing --------------------------------------------------------------------------

GOOD = "dim: 3 4\nxxxx\ns..g\nxxxx\n"


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("", "empty track"),
        ("# only a comment\n", "empty track"),
        ("dim 3 4\nxxxx\ns..g\nxxxx\n", "bad header"),
        ("dim: 3\nxxxx\ns..g\nxxxx\n", "bad header"),
        ("dim: three 4\nxxxx\ns..g\nxxxx\n", "bad header"),
        ("dim: 4 4\nxxxx\ns..g\nxxxx\n", "4 rows, the track has 3"),
        ("dim: 2 4\nxxxx\ns..g\nxxxx\n", "2 rows, the track has 3"),
        ("dim: 3 4\nxxxx\ns...g\nxxxx\n", "row has 5 cells"),
        ("dim: 3 4\nxxxx\ns..\nxxxx\n", "row has 3 cells"),
        ("dim: 3 4\nxxxx\ns.#g\nxxxx\n", "unknown cell character '#'"),
        ("dim: 3 4\nxxxx\ns.Gg\nxxxx\n", "unknown cell character 'G'"),
        ("dim: 3 4\nxxxx\n...g\nxxxx\n", "no start cell"),
        ("dim: 3 4\nxxxx\ns...\nxxxx\n", "no goal cell"),
        ("dim: 0 4\n", "at least one row"),
    ],
)
def test_malformed_tracks_raise_one_line_errors(text: str, needle: str) -> None:
    with pytest.raises(DbqlError) as info:
        racetrack.parse_track(text, source="bad.track")
    message = str(info.value)
    assert needle in message
    assert "bad.track" in message and "\n" not in message


def test_track_comments_and_blank_lines_are_skipped() -> None:
    track = racetrack.parse_track("# a comment\n\n" + GOOD.replace("\ns", "\n# inside\ns") + "\n\n")
    assert track.rows == ("xxxx", "s..g", "xxxx")
    assert (track.height, track.width) == (3, 4)
    assert track.cells("s") == [(0, 1)] and track.cells("g") == [(3, 1)]


def test_malformed_track_file_through_the_generator(tmp_path: Path) -> None:
    path = tmp_path / "broken.track"
    path.write_text("dim: 3 4\nxxxx\ns..g\n", encoding="utf-8")
    with pytest.raises(DbqlError, match="3 rows, the track has 2"):
        GENERATORS["racetrack"]({"track": str(path)})
    with pytest.raises(DbqlError, match="cannot read track file"):
        GENERATORS["racetrack"]({"track": str(tmp_path / "missing.track")})


def test_bundled_barto_small_is_the_shared_layout() -> None:
    track = racetrack.load_track(None)
    assert (track.height, track.width) == (12, 35)
    assert len(track.cells("s")) == 4 and len(track.cells("g")) == 3
    assert len(track.cells(".")) == 229
    assert racetrack.load_track("barto-small") == track
    shared = find_model("barto-small.track")
    if shared is not None:
        assert racetrack.parse_track(shared.read_text(encoding="utf-8")).rows == track.rows


def test_bundled_tracks_parse() -> None:
    for path in sorted(racetrack.TRACK_DIR.glob("*.track")):
        track = racetrack.load_track(path)
        assert track.cells("s") and track.cells("g")


@pytest.mark.parametrize(
    ("options", "needle"),
    [
        ({"speed": 3}, "unknown racetrack option"),
        ({"noise": 1.5}, "noise must be a probability"),
        ({"noise": "lots"}, "noise must be a number"),
        ({"max_speed": 0}, "max_speed must be a positive integer"),
        ({"max_speed": 2.5}, "max_speed must be a positive integer"),
        ({"start": "anywhere"}, "start must be one of"),
    ],
)
def test_bad_racetrack_options(options: dict, needle: str) -> None:
    with pytest.raises(DbqlError, match=needle):
        GENERATORS["racetrack"](options)


def test_precomputed_features() -> None:
    track = racetrack.parse_track(GOOD)
    # The car's own cell counts: distance 1 = the next cell is blocked.
    feats = racetrack.cell_features(track, 0, 1)
    assert feats["dist_east"] == 4 and feats["dist_west"] == 1
    assert feats["dist_north"] == feats["dist_south"] == 1
    assert (feats["goal_dist"], feats["goal_dist_x"], feats["goal_dist_y"]) == (3, 3, 0)


# -- generated racetrack models -------------------------------------------------------------


def test_generation_gives_valid_json() -> None:
    for options in ({}, {"start": "any_road"}, {"track": "tiny", "noise": 0.3}):
        text = GENERATORS["racetrack"](options)
        assert isinstance(text, str)
        model = json.loads(text)
        car = next(a for a in model["automata"] if a["name"] == "car")
        assert len(car["edges"]) == 9
        assert [p["name"] for p in model["properties"]] == ["goal"]


def test_generation_is_deterministic_and_independent_of_the_track_location(tmp_path: Path) -> None:
    copy = tmp_path / "barto-small.track"
    copy.write_text((racetrack.TRACK_DIR / "barto-small.track").read_text(encoding="utf-8"), encoding="utf-8")
    bundled = GENERATORS["racetrack"]({})
    assert GENERATORS["racetrack"]({}) == bundled
    assert GENERATORS["racetrack"]({"track": str(copy)}) == bundled
    assert GENERATORS["gridworld"]({}) == GENERATORS["gridworld"]({"noise": 0.1})


def test_tiny_racetrack(tmp_path: Path) -> None:
    m = tiny(tmp_path)
    assert m.num_actions == 9
    assert m.feature_names == RACETRACK_FEATURES
    assert m.num_states < 2000 and m.meta["compile_seconds"] < 5
    # Two start cells, drawn uniformly, velocity 0.
    assert sorted(m.init_probs.tolist()) == [0.5, 0.5]
    start = m.features[m.init_states]
    assert sorted(map(tuple, start[:, :4].tolist())) == [(0, 0, 0, 2), (0, 0, 0, 3)]
    # Every non-terminal state has all nine accelerations.
    counts = np.diff(m.state_ptr)
    assert np.all(counts[~m.terminal] == 9) and np.all(counts[m.terminal] == 0)
    assert set(np.round(m.out_prob, 12).tolist()) <= {0.1, 0.9, 1.0}
    assert 0.99 < optimal_value(m) <= 1.0
    # The features of every non-terminal state are those of its cell.
    track = racetrack.load_track("tiny")
    idx = {n: i for i, n in enumerate(m.feature_names)}
    for row in m.features[~m.terminal].astype(int):
        x, y = row[idx["car_x"]], row[idx["car_y"]]
        for name, value in racetrack.cell_features(track, x, y).items():
            assert row[idx[name]] == value
    # Terminal states: a crash (wall / off the map, bad) or a goal cell.
    for row, goal in zip(m.features[m.terminal].astype(int), m.goal[m.terminal]):
        x, y = row[idx["car_x"]], row[idx["car_y"]]
        assert goal == (not track.blocked(x, y) and track.rows[y][x] == "g")


def test_racetrack_options_noise_and_max_speed(tmp_path: Path) -> None:
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    (tmp_path / "c").mkdir()
    deterministic = tiny(tmp_path / "a", noise=0.0)
    assert np.all(deterministic.out_prob == 1.0)
    assert optimal_value(deterministic) == 1.0
    icy = tiny(tmp_path / "b", noise=0.7)
    assert set(np.round(icy.out_prob, 12).tolist()) <= {0.3, 0.7, 1.0}
    assert optimal_value(icy) < optimal_value(tiny(tmp_path / "c"))
    (tmp_path / "d").mkdir()
    slow = tiny(tmp_path / "d", max_speed=1)
    assert np.abs(slow.features[:, :2]).max() == 1
    assert slow.feature_low[0] == -1 and slow.feature_high[0] == 1


def test_racetrack_by_label_has_one_action(tmp_path: Path) -> None:
    text = GENERATORS["racetrack"]({"track": "corridor"})
    (tmp_path / "label").mkdir()
    (tmp_path / "edge").mkdir()
    by_label = compile_text(text, tmp_path / "label", prop="goal", automaton="car", actions=ActionMode.LABEL)
    by_edge = compile_text(text, tmp_path / "edge", prop="goal", automaton="car")
    assert by_label.action_names == ["accelerate"] and by_edge.num_actions == 9
    assert by_label.num_states == by_edge.num_states
    # One label: the nine accelerations are resolved uniformly, a bad driver.
    assert optimal_value(by_label) < 0.01
    # A straight lane of 7 cells: accelerate east, never faster than the wall allows.
    assert optimal_value(by_edge) > 0.99


@pytest.mark.parametrize(
    ("generator", "options", "automaton"),
    [("racetrack", {"track": "tiny"}, "car"), ("gridworld", {"noise": 0.9}, "agent")],
)
def test_storm_parses_the_generated_models(
    tmp_path: Path, generator: str, options: dict, automaton: str
) -> None:
    """Plain JANI: Storm agrees on the unbounded optimum (its states include intermediate ones)."""
    stormpy = pytest.importorskip("stormpy")
    text = GENERATORS[generator](options)
    m = compile_text(text, tmp_path, prop="goal", automaton=automaton)
    program, properties = stormpy.parse_jani_model(str(tmp_path / "model.jani"))
    storm_model = stormpy.build_model(program, properties)
    result = stormpy.model_checking(storm_model, properties[0])
    storm_value = result.get_value(storm_model.initial_states[0])
    assert optimal_value(m, horizon=2000) == pytest.approx(storm_value, abs=1e-6)


# -- against MoGym's racetrack_barto_sml.jani -------------------------------------------------


def test_any_road_reproduces_the_mogym_file(mogym: CompiledModel, barto_any_road: CompiledModel) -> None:
    gen, ref = barto_any_road, mogym
    assert ref.num_states == 17209 and ref.init_states.shape[0] == 233
    assert gen.info() == ref.info()
    assert gen.feature_names == ref.feature_names == RACETRACK_FEATURES
    assert np.array_equal(gen.feature_low, ref.feature_low)
    assert np.array_equal(gen.feature_high, ref.feature_high)
    assert abs(optimal_value(gen) - optimal_value(ref)) < 1e-6
    # Same states (by features) and the same transition function, state by state.
    s_gen, s_ref = signatures(gen), signatures(ref)
    assert len(set(s_gen)) == gen.num_states and len(set(s_ref)) == ref.num_states
    assert set(s_gen) == set(s_ref)
    index = {s: i for i, s in enumerate(s_gen)}
    for i in range(ref.num_states):
        j = index[s_ref[i]]
        assert (gen.terminal[j], gen.goal[j]) == (ref.terminal[i], ref.goal[i])
        t_ref, t_gen = ref.transitions(i), gen.transitions(j)
        assert t_gen.keys() == t_ref.keys()
        for action, outcomes in t_ref.items():
            expected = {s_ref[n]: p for n, p, _, _ in outcomes}
            got = {s_gen[n]: p for n, p, _, _ in t_gen[action]}
            assert got.keys() == expected.keys()
            assert max(abs(got[k] - expected[k]) for k in got) < 1e-12


def test_default_starts_on_start_cells(mogym: CompiledModel, barto_default: CompiledModel) -> None:
    """The spec's start (uniform over the 4 's' cells) — the MoGym file starts anywhere."""
    gen, ref = barto_default, mogym
    assert gen.num_actions == 9 and gen.feature_names == RACETRACK_FEATURES
    assert gen.init_states.shape[0] == 4 and np.allclose(gen.init_probs, 0.25)
    start = gen.features[gen.init_states][:, :4]
    assert sorted(map(tuple, start.tolist())) == [(0, 0, 0, y) for y in (5, 6, 7, 8)]
    # Almost every MoGym state is reachable from the start cells too; nothing else is.
    assert gen.num_states == 16980 and ref.num_states == 17209
    assert set(signatures(gen)) <= set(signatures(ref))
    # Its value is the MoGym model's value averaged over the start cells.
    values = optimal_values(ref)
    ref_start = [s for s in ref.init_states if ref.features[s, 2] == 0]
    assert len(ref_start) == 4
    expected = float(np.mean(values[ref_start]))
    assert abs(optimal_value(gen) - expected) < 1e-6
    assert 0.999 < optimal_value(gen) < 1.0


# -- gridworld ------------------------------------------------------------------------------


def gridworld_model(
    tmp_path: Path, actions: ActionMode = ActionMode.EDGE, **options: object
) -> CompiledModel:
    text = GENERATORS["gridworld"](dict(options))
    return compile_text(text, tmp_path, prop="goal", automaton="agent", actions=actions)


def test_gridworld_action_modes(tmp_path: Path) -> None:
    (tmp_path / "edge").mkdir()
    (tmp_path / "label").mkdir()
    by_edge = gridworld_model(tmp_path / "edge")
    by_label = gridworld_model(tmp_path / "label", ActionMode.LABEL)
    assert by_edge.num_actions == 144
    assert by_label.num_actions == 4 and by_label.action_names == ["up", "down", "left", "right"]
    for m in (by_edge, by_label):
        assert m.feature_names == ["x", "y"]
        assert m.num_states == 25 and int(m.goal.sum()) == 1 and int(m.terminal.sum()) == 1
        assert m.init_states.shape[0] == 1
        assert m.features[m.init_states[0]].tolist() == [0, 5]
    # In the bottom-left start cell only "up" is possible (edge 4 * (5 * 6 + 0) + 0).
    start = int(by_label.init_states[0])
    assert by_label.action_mask[start].tolist() == [True, False, False, False]
    assert np.flatnonzero(by_edge.action_mask[int(by_edge.init_states[0])]).tolist() == [120]
    # Each move succeeds with 0.9 and stays with 0.1.
    assert sorted(by_edge.transitions(int(by_edge.init_states[0]))[120], key=lambda o: o[1])[0][
        1
    ] == pytest.approx(0.1)


def binomial_tail(n: int, p: float, k: int) -> float:
    return sum(comb(n, i) * p**i * (1 - p) ** (n - i) for i in range(k, n + 1))


@pytest.mark.parametrize("noise", [0.1, 0.5, 0.9])
def test_gridworld_optimal_value(tmp_path: Path, noise: float) -> None:
    m = gridworld_model(tmp_path, noise=noise)
    # 14 successful moves on the shortest path; a failed move stays in place.
    assert optimal_value(m) == pytest.approx(binomial_tail(100, 1 - noise, 14), abs=1e-9)


def test_gridworld_holes_are_bad(tmp_path: Path) -> None:
    m = gridworld_model(tmp_path, layout=["s.g", ".h."], noise=0.0)
    assert m.num_states == 5 and int(m.goal.sum()) == 1 and int(m.terminal.sum()) == 2
    assert optimal_value(m) == 1.0


@pytest.mark.parametrize(
    ("options", "needle"),
    [
        ({"track": "tiny"}, "unknown gridworld option"),
        ({"noise": -0.1}, "noise must be a probability"),
        ({"layout": ["s.g", ".."]}, "same length"),
        ({"layout": ["..g"]}, "exactly one start"),
        ({"layout": ["s.."]}, "no goal"),
        ({"layout": ["s?g"]}, "unknown cell character"),
    ],
)
def test_bad_gridworld_options(options: dict, needle: str) -> None:
    with pytest.raises(DbqlError, match=needle):
        GENERATORS["gridworld"](options)


def test_gridworld_jani_has_one_edge_per_cell_and_direction() -> None:
    model = json.loads(gridworld.generate({}))
    (agent,) = model["automata"]
    assert agent["name"] == "agent" and len(agent["edges"]) == 144
    assert [e["action"] for e in agent["edges"][:4]] == ["up", "down", "left", "right"]
