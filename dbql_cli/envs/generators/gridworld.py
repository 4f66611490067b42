"""The 6x6 gridworld of the thesis (Section 2.6, Figure 2.4) as a JANI model.

The thesis uses it to explain the action-space explosion: 36 cells × 4 moves = 144
edges, so MoGym's edge-index action mode gives 144 actions, while the action labels
``up``, ``down``, ``left``, ``right`` give 4. The model has exactly one edge per (cell,
direction) in the controlled automaton ``agent``, in row-major cell order and, per cell,
in the order up, down, left, right (edge ``4 * (y * 6 + x) + d``).

Semantics (from the thesis's text): the agent moves to an adjacent cell; with probability
``noise`` (default 0.1) the move fails and the agent stays in its cell. A move into a wall
or off the grid is not available (the thesis: in the bottom-left corner, surrounded by
walls, the agent "cannot take action west and south"), so the edge of such a move has the
guard ``false``, like every edge of a wall cell. The goal cell ends the episode; so does a
hole (``h``, bad), which the default layout does not have.

The figure itself is an image that is not in the text of the thesis, so the wall layout
is our choice, documented here (``y`` grows downwards, ``up`` is ``y - 1``)::

    . . . x . g
    . x . x . .
    . x . . . x
    . x x x . .
    . . . x x .
    s x . . . .

The start ``s`` is the bottom-left corner (only ``up`` is available there), the goal
``g`` the top-right corner; the shortest path has 14 moves, so the best probability to
reach the goal within T decisions is P[Binomial(T, 1 - noise) ≥ 14].

Options: ``noise`` (probability that a move fails, default 0.1) and ``layout`` (rows of
``x`` wall, ``.`` free, ``s`` start (exactly one), ``g`` goal, ``h`` hole; a list of
strings or one string with one row per line; spaces are ignored).
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from typing import Any

from ...errors import DbqlError

DEFAULT_LAYOUT = (
    "...x.g",
    ".x.x..",
    ".x...x",
    ".xxx..",
    "...xx.",
    "sx....",
)
DIRECTIONS: dict[str, tuple[int, int]] = {
    "up": (0, -1),
    "down": (0, 1),
    "left": (-1, 0),
    "right": (1, 0),
}
DEFAULTS: dict[str, Any] = {"noise": 0.1, "layout": None}


def parse_layout(layout: Any) -> tuple[str, ...]:
    """Rows of the grid; malformed layouts raise a one-line :class:`DbqlError`."""
    if layout is None:
        return DEFAULT_LAYOUT
    lines = layout.splitlines() if isinstance(layout, str) else list(layout)
    rows = tuple(str(r).replace(" ", "") for r in lines)
    rows = tuple(r for r in rows if r)
    if not rows:
        raise DbqlError("gridworld layout is empty")
    if any(len(r) != len(rows[0]) for r in rows):
        raise DbqlError("gridworld layout rows must all have the same length")
    chars = set("".join(rows))
    if chars - set("x.sgh"):
        bad = sorted(chars - set("x.sgh"))[0]
        raise DbqlError(
            f"gridworld layout: unknown cell character {bad!r} "
            "(allowed: x wall, . free, s start, g goal, h hole)"
        )
    if "".join(rows).count("s") != 1:
        raise DbqlError("gridworld layout must have exactly one start cell 's'")
    if "g" not in chars:
        raise DbqlError("gridworld layout has no goal cell 'g'")
    return rows


def _options(options: Mapping[str, Any]) -> dict[str, Any]:
    unknown = sorted(set(options) - set(DEFAULTS))
    if unknown:
        raise DbqlError(f"unknown gridworld option(s) {', '.join(unknown)}; allowed: {', '.join(DEFAULTS)}")
    opts = {**DEFAULTS, **{k: v for k, v in options.items() if v is not None}}
    try:
        noise = float(opts["noise"])
    except (TypeError, ValueError):
        raise DbqlError(f"gridworld noise must be a number, got {opts['noise']!r}") from None
    if not 0.0 <= noise <= 1.0:
        raise DbqlError(f"gridworld noise must be a probability in [0, 1], got {noise}")
    return {"noise": noise, "layout": parse_layout(opts["layout"])}


def _op(op: str, left: Any, right: Any) -> dict[str, Any]:
    return {"op": op, "left": left, "right": right}


def _any(parts: list[Any]) -> Any:
    if not parts:
        return False
    out = parts[0]
    for p in parts[1:]:
        out = _op("∨", out, p)
    return out


def _at(x: int, y: int) -> dict[str, Any]:
    return _op("∧", _op("=", "x", x), _op("=", "y", y))


def build_model(rows: tuple[str, ...] = DEFAULT_LAYOUT, *, noise: float = 0.1) -> dict[str, Any]:
    """The gridworld JANI model as a JSON-able dict."""
    H, W = len(rows), len(rows[0])

    def cell(x: int, y: int) -> str:
        return rows[y][x] if 0 <= x < W and 0 <= y < H else "x"

    cells = [(x, y) for y in range(H) for x in range(W)]
    ((sx, sy),) = [(x, y) for x, y in cells if cell(x, y) == "s"]
    edges = []
    for x, y in cells:
        for name, (dx, dy) in DIRECTIONS.items():
            tx, ty = x + dx, y + dy
            # Walls, goals and holes have no moves; neither has a move into a wall.
            available = cell(x, y) in ".s" and cell(tx, ty) != "x"
            moved = [{"ref": "x", "value": tx}, {"ref": "y", "value": ty}]
            if noise == 0.0:
                destinations = [{"location": "grid", "assignments": moved}]
            elif noise == 1.0:
                destinations = [{"location": "grid", "assignments": []}]
            else:
                destinations = [
                    {"location": "grid", "probability": {"exp": 1.0 - noise}, "assignments": moved},
                    {"location": "grid", "probability": {"exp": noise}, "assignments": []},
                ]
            edges.append(
                {
                    "location": "grid",
                    "action": name,
                    "guard": {"exp": _at(x, y) if available else False},
                    "destinations": destinations,
                }
            )
    goal = _any([_at(x, y) for x, y in cells if cell(x, y) == "g"])
    hole = _any([_at(x, y) for x, y in cells if cell(x, y) == "h"])
    return {
        "jani-version": 1,
        "name": f"gridworld {H}x{W}",
        "type": "mdp",
        "metadata": {"description": f"gridworld of the thesis, Fig. 2.4 (noise={noise}); generated by dbql"},
        "actions": [{"name": name} for name in DIRECTIONS],
        "variables": [
            {
                "name": "x",
                "type": {"kind": "bounded", "base": "int", "lower-bound": 0, "upper-bound": W - 1},
                "initial-value": sx,
            },
            {
                "name": "y",
                "type": {"kind": "bounded", "base": "int", "lower-bound": 0, "upper-bound": H - 1},
                "initial-value": sy,
            },
        ],
        "properties": [
            {
                "name": "goal",
                "expression": {
                    "op": "filter",
                    "fun": "max",
                    "values": {
                        "op": "Pmax",
                        "exp": {"op": "U", "left": {"op": "¬", "exp": hole}, "right": goal},
                    },
                    "states": {"op": "initial"},
                },
            }
        ],
        "automata": [
            {
                "name": "agent",
                "locations": [{"name": "grid"}],
                "initial-locations": ["grid"],
                "edges": edges,
            }
        ],
        "system": {
            "elements": [{"automaton": "agent"}],
            "syncs": [{"synchronise": [name], "result": name} for name in DIRECTIONS],
        },
    }


def generate(options: Mapping[str, Any] | None = None) -> str:
    """JANI text of the gridworld (options: noise, layout)."""
    opts = _options(dict(options or {}))
    model = build_model(opts["layout"], noise=opts["noise"])
    return json.dumps(model, ensure_ascii=False, separators=(",", ":"))
