"""Racetrack JANI models generated from ASCII tracks (spec §2, "Racetrack semantics").

The game of MoGym's ``racetrack_barto_sml.jani`` (position ``car_x``, ``car_y``, y downwards;
velocity ``car_dx``, ``car_dy``; nine accelerations in ACCELERATIONS order, failing with
probability ``noise``; a move of n = max(|dx|, |dy|) ticks to ``start + floor(k·d/n + 0.5)``,
each checked for a crash or a goal), with that file's 15 observation variables, names and
bounds; crash and goal states keep the features of the move's start, as there. It compiles
faster (barto-small: ~3-4 s instead of ~19 s): per-cell features and cell kinds are
precomputed ``ite`` lookups (plain JANI, which Storm parses) and one uncontrolled step is one
tick with its check; the locals ``start_x``, ``start_y`` and ``counter`` keep the file's
state count. Options (``track``, ``noise``, ``max_speed``, ``start``) and the track format:
docs/models.md; ``#`` lines of a track are comments.
"""

from __future__ import annotations

import dataclasses
import json
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from ...errors import DbqlError
from . import common as jani

TRACK_DIR = Path(__file__).resolve().parents[3] / "models" / "tracks"
DEFAULT_TRACK = "barto-small"

DEFAULTS: dict[str, Any] = {"track": None, "noise": 0.1, "max_speed": 50, "start": "start_cells"}
START_MODES = ("start_cells", "any_road")

# Directions of the distance features: name → (dx, dy); north is row - 1.
DIRECTIONS: dict[str, tuple[int, int]] = {
    "north": (0, -1),
    "north_east": (1, -1),
    "east": (1, 0),
    "south_east": (1, 1),
    "south": (0, 1),
    "south_west": (-1, 1),
    "west": (-1, 0),
    "north_west": (-1, -1),
}
ACCELERATIONS = [(ax, ay) for ax in (-1, 0, 1) for ay in (-1, 0, 1)]


@dataclasses.dataclass(frozen=True)
class Track:
    """A parsed ASCII track; ``rows[y][x]`` is one of ``x . s g``."""

    rows: tuple[str, ...]
    name: str = "track"

    @property
    def height(self) -> int:
        return len(self.rows)

    @property
    def width(self) -> int:
        return len(self.rows[0])

    def cells(self, chars: str) -> list[tuple[int, int]]:
        """(x, y) of the cells with one of ``chars``, in row-major order."""
        return [(x, y) for y, row in enumerate(self.rows) for x, c in enumerate(row) if c in chars]

    def blocked(self, x: int, y: int) -> bool:
        return not (0 <= x < self.width and 0 <= y < self.height) or self.rows[y][x] == "x"


_HEADER = re.compile(r"dim:\s*(\d+)\s+(\d+)\s*")


def parse_track(text: str, source: str = "track") -> Track:
    """Parse the ASCII track format; malformed input raises a one-line :class:`DbqlError`."""
    lines = [
        (no, line.rstrip())
        for no, line in enumerate(text.splitlines(), start=1)
        if line.strip() and not line.lstrip().startswith("#")
    ]
    if not lines:
        raise DbqlError(f"{source}: empty track (expected a header 'dim: <rows> <cols>')")
    no, header = lines[0]
    match = _HEADER.fullmatch(header.strip())
    if match is None:
        raise DbqlError(f"{source}:{no}: bad header {header.strip()!r}; expected 'dim: <rows> <cols>'")
    height, width = int(match[1]), int(match[2])
    if height < 1 or width < 1:
        raise DbqlError(f"{source}:{no}: the track must have at least one row and one column")
    body = lines[1:]
    if len(body) != height:
        raise DbqlError(f"{source}: the header says {height} rows, the track has {len(body)}")
    for no, row in body:
        if len(row) != width:
            raise DbqlError(f"{source}:{no}: row has {len(row)} cells, the header says {width} columns")
        bad = sorted(set(row) - set("x.sg"))
        if bad:
            raise DbqlError(
                f"{source}:{no}: unknown cell character {bad[0]!r} (allowed: x wall, . road, s start, g goal)"
            )
    track = Track(rows=tuple(row for _, row in body), name=source)
    if not track.cells("s"):
        raise DbqlError(f"{source}: the track has no start cell 's'")
    if not track.cells("g"):
        raise DbqlError(f"{source}: the track has no goal cell 'g'")
    return track


def resolve_track_path(track: Any) -> Path:
    """A track option as a file: a path, or the name of a bundled track."""
    if track is None:
        return TRACK_DIR / f"{DEFAULT_TRACK}.track"
    path = Path(str(track)).expanduser()
    if not path.exists() and path.parent == Path("."):
        bundled = TRACK_DIR / (path.name if path.suffix else f"{path.name}.track")
        if bundled.exists():
            return bundled
    return path


def load_track(track: Any = None) -> Track:
    path = resolve_track_path(track)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        reason = getattr(exc, "strerror", None) or str(exc)
        raise DbqlError(f"cannot read track file {path}: {reason}") from None
    # Named by the file's stem: the JANI text does not depend on where the track lives.
    return dataclasses.replace(parse_track(text, source=str(path)), name=path.stem)


def wall_distance(track: Track, x: int, y: int, direction: tuple[int, int]) -> int:
    """Smallest k ≥ 0 such that the cell k steps away is a wall or off the map."""
    k = 0
    while not track.blocked(x + k * direction[0], y + k * direction[1]):
        k += 1
    return k


def goal_vector(track: Track, x: int, y: int) -> tuple[int, int, int]:
    """(Manhattan distance, gx - x, gy - y) of the nearest goal cell (the first in row-major order)."""
    return min(
        ((abs(gx - x) + abs(gy - y), gx - x, gy - y) for gx, gy in track.cells("g")), key=lambda d: d[0]
    )


def cell_features(track: Track, x: int, y: int) -> dict[str, int]:
    """The non-kinematic observation variables of a car at (x, y)."""
    feats = {f"dist_{name}": wall_distance(track, x, y, vec) for name, vec in DIRECTIONS.items()}
    feats["goal_dist"], feats["goal_dist_x"], feats["goal_dist_y"] = goal_vector(track, x, y)
    return feats


Grid = list[list[Any]]  # grid[y][x]: a value, or None where it does not matter


class _Expr:
    """Lookups of per-cell values as balanced ``ite`` trees on y, then x, with one constant
    leaf per range of equal values ("don't care" cells ignored): plain JANI (no array
    constants), which momba evaluates in a few comparisons and Storm parses."""

    def __init__(self, track: Track) -> None:
        self.track = track

    def off_map(self, x: Any, y: Any) -> Any:
        return jani.any_of(
            jani.op("<", x, 0), jani.op("≥", x, "WIDTH"), jani.op("<", y, 0), jani.op("≥", y, "HEIGHT")
        )

    def lookup(self, grid: Grid, x: Any, y: Any, default: Any = 0) -> Any:
        """The value of ``grid`` at (x, y), for (x, y) on the map."""

        def tree(y0: int, y1: int, x0: int, x1: int) -> Any:
            found = {v for row in grid[y0:y1] for v in row[x0:x1] if v is not None}
            if len(found) <= 1:
                return found.pop() if found else default
            if y1 - y0 > 1:  # rows first, then the columns of one row
                mid = (y0 + y1) // 2
                return jani.ite(jani.op("<", y, mid), tree(y0, mid, x0, x1), tree(mid, y1, x0, x1))
            mid = (x0 + x1) // 2
            return jani.ite(jani.op("<", x, mid), tree(y0, y1, x0, mid), tree(y0, y1, mid, x1))

        return tree(0, self.track.height, 0, self.track.width)

    def cells_in(self, chars: str, x: Any, y: Any, *, off_map: bool) -> Any:
        """Whether (x, y) is a cell with one of ``chars`` (``off_map`` off the map)."""
        grid = [[c in chars for c in row] for row in self.track.rows]
        return jani.ite(self.off_map(x, y), off_map, self.lookup(grid, x, y))

    def stops(self, x: Any, y: Any) -> Any:
        """Entering (x, y) ends the episode: off the map, a wall or a goal cell."""
        return self.cells_in("xg", x, y, off_map=True)


def _options(options: Mapping[str, Any]) -> dict[str, Any]:
    opts = jani.merged_options("racetrack", options, DEFAULTS)
    noise = jani.noise_option("racetrack", opts["noise"])
    max_speed = opts["max_speed"]
    if isinstance(max_speed, bool) or not isinstance(max_speed, int) or max_speed < 1:
        raise DbqlError(f"racetrack max_speed must be a positive integer, got {max_speed!r}")
    if opts["start"] not in START_MODES:
        raise DbqlError(f"racetrack start must be one of {', '.join(START_MODES)}, got {opts['start']!r}")
    return {**opts, "noise": noise}


def build_model(
    track: Track, *, noise: float = 0.1, max_speed: int = 50, start: str = "start_cells"
) -> dict[str, Any]:
    """The racetrack JANI model of ``track`` as a JSON-able dict."""
    W, H = track.width, track.height
    ex = _Expr(track)
    # Bounds as in the MoGym file (barto-small: velocity ±36, dist 0..38, goal_dist 0..49).
    vmax = min(max_speed, max(W, H) + 1)  # a move of k cells fits on the map: |v| ≤ max(W, H)
    dist_max = max(W, H) + 3
    starts = track.cells("s") if start == "start_cells" else track.cells(".s")
    features = {(x, y): cell_features(track, x, y) for x, y in track.cells(".s")}
    feature_names = [f"dist_{n}" for n in DIRECTIONS] + ["goal_dist", "goal_dist_x", "goal_dist_y"]

    def grid(name: str) -> Grid:
        return [[features[(x, y)][name] if (x, y) in features else None for x in range(W)] for y in range(H)]

    # Initially on a free cell, so that the state before the start draw is not "bad".
    (x0, y0), v_type = starts[0], jani.bounded(-vmax, vmax)
    variables = [
        jani.variable("car_dx", v_type, 0),
        jani.variable("car_dy", v_type, 0),
        jani.variable("car_x", jani.bounded(-1, W), x0),
        jani.variable("car_y", jani.bounded(-1, H), y0),
    ]
    bounds = {"goal_dist": (0, W + H + 2), "goal_dist_x": (-W - 1, W + 1), "goal_dist_y": (-H - 1, H + 1)}
    variables += [
        jani.variable(name, jani.bounded(*bounds.get(name, (0, dist_max))), 0) for name in feature_names
    ]

    def clamp(v: str, a: int) -> Any:
        return jani.op("max", jani.op("min", jani.add(v, a), max_speed), -max_speed)

    def accelerate(ax: int, ay: int) -> dict[str, Any]:
        applied = jani.assignments({"car_dx": clamp("car_dx", ax), "car_dy": clamp("car_dy", ay)})
        # (0, 0) changes nothing whether it fails or not: one outcome
        destinations = jani.noisy("drive", 0.0 if (ax, ay) == (0, 0) else noise, applied)
        return jani.edge("drive", destinations, action="accelerate")

    car = jani.automaton("car", ["drive"], [accelerate(ax, ay) for ax, ay in ACCELERATIONS])

    # One tick of the move: tick k = counter + 1 of n = max(|dx|, |dy|).
    n = jani.op("max", {"op": "abs", "exp": "car_dx"}, {"op": "abs", "exp": "car_dy"})
    tick = jani.add("counter", 1)
    # momba evaluates every operand of a guard (no short-circuit): divide by max(n, 1),
    # which equals n whenever a tick happens, so that a stopped car gives no 0/0.
    safe_n = jani.op("max", n, 1)

    def along(origin: str, v: str) -> Any:
        return jani.add(
            origin, {"op": "floor", "exp": jani.add(jani.op("*", tick, jani.op("/", v, safe_n)), 0.5)}
        )

    nx, ny = along("start_x", "car_dx"), along("start_y", "car_dy")
    fx, fy = jani.add("start_x", "car_dx"), jani.add("start_y", "car_dy")  # the last tick: start + velocity
    move = jani.assignments({"counter": tick, "car_x": nx, "car_y": ny})
    arrive = jani.assignments({"counter": tick, "car_x": fx, "car_y": fy})
    arrive += jani.assignments({name: ex.lookup(grid(name), fx, fy) for name in feature_names})

    def place(x: int, y: int) -> dict[str, Any]:
        return {
            "location": "wait_for_car",
            "probability": {"exp": jani.op("/", 1, len(starts))},
            "assignments": jani.assignments({"car_x": x, "car_y": y, **features[(x, y)]}),
        }

    def tick_edge(guard: Any, target: str, assigned: list[Any]) -> dict[str, Any]:
        return jani.edge("move", [{"location": target, "assignments": assigned}], guard=guard)

    started = jani.assignments({"counter": 0, "start_x": "car_x", "start_y": "car_y"})
    # The move's start and ticks done: terminal states distinct per (start, velocity), as in the MoGym file.
    ticks = {"start_x": jani.bounded(-1, W), "start_y": jani.bounded(-1, H), "counter": jani.bounded(0, vmax)}
    edges = [
        # The start cell: uniform, as the first (uncontrolled) step.
        {"location": "initial", "destinations": [place(x, y) for x, y in starts]},
        jani.edge("wait_for_car", [{"location": "move", "assignments": started}], action="accelerate"),
        # Velocity 0: the car stays, nothing to recompute.
        tick_edge(jani.op("=", n, 0), "wait_for_car", []),
        # A tick into a wall, off the map or onto a goal: the episode ends there.
        tick_edge(jani.all_of(jani.op("<", "counter", n), ex.stops(nx, ny)), "stopped", move),
        # An intermediate tick on free road.
        tick_edge(jani.all_of(jani.op("<", tick, n), jani.not_(ex.stops(nx, ny))), "move", move),
        # The last tick on free road: a new decision state with fresh features.
        tick_edge(jani.all_of(jani.op("=", tick, n), jani.not_(ex.stops(fx, fy))), "wait_for_car", arrive),
    ]
    locations = ["initial", "wait_for_car", "move", "stopped"]
    environment = jani.automaton(
        "environment", locations, edges, [jani.variable(k, t, 0) for k, t in ticks.items()]
    )

    return jani.reach_avoid_mdp(
        f"racetrack {track.name}",
        f"Racetrack on {track.name} ({H}x{W}), noise={noise}, max_speed={max_speed}, start={start}; generated by dbql",
        features=["derived-operators"],
        actions=["accelerate"],
        constants=[
            {"name": "WIDTH", "type": "int", "value": W},
            {"name": "HEIGHT", "type": "int", "value": H},
        ],
        variables=variables,
        safe=jani.not_(ex.cells_in("x", "car_x", "car_y", off_map=True)),
        goal=ex.cells_in("g", "car_x", "car_y", off_map=False),
        automata=[car, environment],
        system={
            "elements": [{"automaton": "car"}, {"automaton": "environment"}],
            "syncs": [{"synchronise": ["accelerate", "accelerate"], "result": "accelerate"}],
        },
    )


def generate(options: Mapping[str, Any] | None = None) -> str:
    """JANI text of a racetrack model (options: track, noise, max_speed, start)."""
    opts = _options(dict(options or {}))
    track = load_track(opts["track"])
    model = build_model(track, noise=opts["noise"], max_speed=opts["max_speed"], start=opts["start"])
    return json.dumps(model, ensure_ascii=False, separators=(",", ":"))
