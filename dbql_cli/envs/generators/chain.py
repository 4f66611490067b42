"""A combination lock: a hard-exploration model for Go-Explore (issue 8).

Positions 0 … L; the agent starts at 0 and the goal is L. In every position exactly one of
the ``actions`` labels (its *key*, fixed pseudo-randomly per position) advances to the next
position (with probability 1 − ``noise``; otherwise the agent stays); every other label
drops the agent into ``dead``, which ends the episode (the next one starts at 0 again).
Rewards are sparse: only the goal pays (env ``goal_reward``; the env config sets
``bad_reward: 0`` so that failing is not a signal either). An undirected random walk
reaches position d with probability ~``actions ** -d``.

The observation does not reveal progress: position p is the one-hot vector of Boolean
variables ``at_0 … at_L`` (``at_p`` true; all false once dead), so no feature grows along
the chain and a value network cannot "solve" it by generalisation. (With a plain ``pos``
feature a randomly initialised V that happens to increase with ``pos`` would make the DBQL
greedy policy — which acts through the transition function — walk straight to the goal.)
Why failing ends the episode instead of resetting to 0 within it: with a reset, V(start)
is every state's fallback value, so any V whose maximum lies deep in the chain makes the
DBQL greedy policy walk there and ε-greedy crawl on from it; with a dead end worth 0, the
greedy step is a coin flip wherever V ≈ 0, i.e. wherever the agent has learned nothing.

Stochastic on purpose (default ``noise`` 0.05): a replayed trajectory derails when a move
fails, which is what Stochastic Go-Explore has to cope with. The best policy reaches the
goal within T decisions with probability P[Binomial(T, 1 − noise) ≥ L] ≈ 1.

Options: ``noise`` (probability that the key fails to advance, default 0.05). Length and
number of actions are module constants (``LENGTH``, ``ACTIONS``) so that the env config
stays a plain ``conf/env/chain.yaml``; :func:`build_model` takes them as arguments.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from typing import Any

import numpy as np

from ...errors import DbqlError

LENGTH = 10
ACTIONS = 4
KEY_SEED = 20261215
DEFAULTS: dict[str, Any] = {"noise": 0.05}


def keys(length: int = LENGTH, actions: int = ACTIONS) -> np.ndarray:
    """The advancing action of each position 0 … L−1 (fixed, pseudo-random)."""
    return np.random.default_rng(KEY_SEED).integers(actions, size=length)


def _options(options: Mapping[str, Any]) -> dict[str, Any]:
    unknown = sorted(set(options) - set(DEFAULTS))
    if unknown:
        raise DbqlError(f"unknown chain option(s) {', '.join(unknown)}; allowed: {', '.join(DEFAULTS)}")
    opts = {**DEFAULTS, **{k: v for k, v in options.items() if v is not None}}
    try:
        noise = float(opts["noise"])
    except (TypeError, ValueError):
        raise DbqlError(f"chain noise must be a number, got {opts['noise']!r}") from None
    if not 0.0 <= noise < 1.0:
        raise DbqlError(f"chain noise must be a probability in [0, 1), got {noise}")
    return {"noise": noise}


def build_model(length: int = LENGTH, actions: int = ACTIONS, *, noise: float = 0.05) -> dict[str, Any]:
    """The chain's JANI model as a JSON-able dict (Booleans ``at_<pos>`` and ``dead``)."""
    if length < 1 or actions < 2:
        raise DbqlError(f"chain needs length >= 1 and actions >= 2, got {length}, {actions}")
    key = keys(length, actions)
    labels = [f"a{j}" for j in range(actions)]
    at = [f"at_{pos}" for pos in range(length + 1)]
    edges = []
    for pos in range(length):
        advance = [{"ref": at[pos], "value": False}, {"ref": at[pos + 1], "value": True}]
        fail = [{"ref": at[pos], "value": False}, {"ref": "dead", "value": True}]
        for j, label in enumerate(labels):
            if j == key[pos]:
                destinations = (
                    [{"location": "chain", "assignments": advance}]
                    if noise == 0.0
                    else [
                        {"location": "chain", "probability": {"exp": 1.0 - noise}, "assignments": advance},
                        {"location": "chain", "probability": {"exp": noise}, "assignments": []},
                    ]
                )
            else:
                destinations = [{"location": "chain", "assignments": fail}]
            edges.append(
                {
                    "location": "chain",
                    "action": label,
                    "guard": {"exp": at[pos]},
                    "destinations": destinations,
                }
            )
    reach = {"op": "U", "left": {"op": "¬", "exp": "dead"}, "right": at[length]}
    variables = [{"name": name, "type": "bool", "initial-value": pos == 0} for pos, name in enumerate(at)]
    return {
        "jani-version": 1,
        "name": f"chain {length}x{actions}",
        "type": "mdp",
        "metadata": {
            "description": f"combination lock, L={length}, {actions} actions, noise={noise}; generated by dbql"
        },
        "actions": [{"name": label} for label in labels],
        "variables": [*variables, {"name": "dead", "type": "bool", "initial-value": False}],
        "properties": [
            {
                "name": "goal",
                "expression": {
                    "op": "filter",
                    "fun": "max",
                    "values": {"op": "Pmax", "exp": reach},
                    "states": {"op": "initial"},
                },
            }
        ],
        "automata": [
            {
                "name": "agent",
                "locations": [{"name": "chain"}],
                "initial-locations": ["chain"],
                "edges": edges,
            }
        ],
        "system": {
            "elements": [{"automaton": "agent"}],
            "syncs": [{"synchronise": [label], "result": label} for label in labels],
        },
    }


def generate(options: Mapping[str, Any] | None = None) -> str:
    """JANI text of the chain (option: noise)."""
    opts = _options(dict(options or {}))
    return json.dumps(build_model(noise=opts["noise"]), ensure_ascii=False, separators=(",", ":"))
