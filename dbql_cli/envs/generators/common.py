"""What the generators share: option checks and the JANI they write (expressions, noisy
moves, one reach-avoid MDP skeleton)."""

from __future__ import annotations

import functools
from collections.abc import Mapping
from typing import Any

from ...errors import DbqlError


def merged_options(generator: str, given: Mapping[str, Any], defaults: Mapping[str, Any]) -> dict[str, Any]:
    """``defaults`` updated by the ``given`` options that are set; an unknown name is an error."""
    unknown = sorted(set(given) - set(defaults))
    if unknown:
        raise DbqlError(f"unknown {generator} option(s) {', '.join(unknown)}; allowed: {', '.join(defaults)}")
    return {**defaults, **{k: v for k, v in given.items() if v is not None}}


def noise_option(generator: str, value: Any, *, below_one: bool = False) -> float:
    """The ``noise`` option: a probability in [0, 1] (``below_one``: in [0, 1))."""
    try:
        p = float(value)
    except (TypeError, ValueError):
        raise DbqlError(f"{generator} noise must be a number, got {value!r}") from None
    if not (0.0 <= p < 1.0 if below_one else 0.0 <= p <= 1.0):
        raise DbqlError(
            f"{generator} noise must be a probability in [0, 1{')' if below_one else ']'}, got {p}"
        )
    return p


def op(name: str, left: Any, right: Any) -> dict[str, Any]:
    return {"op": name, "left": left, "right": right}


def add(a: Any, b: Any) -> dict[str, Any]:
    return op("+", a, b)


def all_of(*parts: Any) -> Any:
    return functools.reduce(lambda a, b: op("∧", a, b), parts)


def any_of(*parts: Any) -> Any:
    """The disjunction of ``parts`` (``false`` for none)."""
    return functools.reduce(lambda a, b: op("∨", a, b), parts) if parts else False


def not_(e: Any) -> dict[str, Any]:
    return {"op": "¬", "exp": e}


def ite(c: Any, t: Any, e: Any) -> dict[str, Any]:
    return {"op": "ite", "if": c, "then": t, "else": e}


def bounded(low: int, high: int) -> dict[str, Any]:
    return {"kind": "bounded", "base": "int", "lower-bound": low, "upper-bound": high}


def variable(name: str, typ: Any, initial: Any) -> dict[str, Any]:
    return {"name": name, "type": typ, "initial-value": initial}


def assignments(values: Mapping[str, Any]) -> list[dict[str, Any]]:
    """``ref := value`` for each item, in order."""
    return [{"ref": ref, "value": value} for ref, value in values.items()]


def noisy(location: str, noise: float, assignments: list[Any]) -> list[dict[str, Any]]:
    """Destinations of a move that fails (assigns nothing) with probability ``noise``; a
    certain outcome is one destination (no zero-probability ones)."""
    if noise == 0.0:
        return [{"location": location, "assignments": assignments}]
    if noise == 1.0:
        return [{"location": location, "assignments": []}]
    return [
        {"location": location, "probability": {"exp": 1.0 - noise}, "assignments": assignments},
        {"location": location, "probability": {"exp": noise}, "assignments": []},
    ]


def edge(location: str, destinations: list[Any], *, action: str | None = None, guard: Any = None) -> dict:
    """A JANI edge (``guard`` None: always enabled)."""
    out: dict[str, Any] = {"location": location}
    if action is not None:
        out["action"] = action
    if guard is not None:
        out["guard"] = {"exp": guard}
    return out | {"destinations": destinations}


def automaton(name: str, locations: list[str], edges: list[Any], variables: list[Any] | None = None) -> dict:
    """A JANI automaton (with local ``variables``, if any) that starts in its first location."""
    head = {"name": name} | ({"variables": variables} if variables else {})
    return head | {
        "locations": [{"name": n} for n in locations],
        "initial-locations": locations[:1],
        "edges": edges,
    }


def one_automaton(location: str, actions: list[str], edges: list[Any]) -> dict[str, Any]:
    """``automata`` and ``system`` of a model whose only automaton, ``agent``, has one location."""
    syncs = [{"synchronise": [a], "result": a} for a in actions]
    return {
        "automata": [automaton("agent", [location], edges)],
        "system": {"elements": [{"automaton": "agent"}], "syncs": syncs},
    }


def reach_avoid_mdp(
    name: str,
    description: str,
    *,
    actions: list[str],
    variables: list[Any],
    safe: Any,
    goal: Any,
    automata: list[Any],
    system: dict[str, Any],
    features: list[str] | None = None,
    constants: list[Any] | None = None,
) -> dict[str, Any]:
    """A JANI MDP (a JSON-able dict) whose one property, ``goal``, is Pmax[safe U goal]
    from the initial states."""
    reach = {"op": "Pmax", "exp": {"op": "U", "left": safe, "right": goal}}
    goal_property = {"op": "filter", "fun": "max", "values": reach, "states": {"op": "initial"}}
    return {
        "jani-version": 1,
        "name": name,
        "type": "mdp",
        **({"features": features} if features else {}),
        "metadata": {"description": description},
        "actions": [{"name": a} for a in actions],
        **({"constants": constants} if constants else {}),
        "variables": variables,
        "properties": [{"name": "goal", "expression": goal_property}],
        "automata": automata,
        "system": system,
    }
