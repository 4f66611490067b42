"""Policies that pick unavailable actions (dqn with ``agent.mask=false``), evaluated as
momba.gym steps them: an unavailable action leaves the state unchanged.

A deterministic policy that picks an unavailable action in state s therefore stays in s
for ever: s is a self-loop that never reaches the goal (nor a terminal state) within any
horizon. :func:`with_self_loops` makes that explicit in the model — each such state gets
one extra pair, the chosen action with the single outcome s, probability 1 — so that the
exact evaluation and SMC (which reject unavailable actions) evaluate it unchanged, and agree.

The return dsmc reports is the model's reach-avoid reward (entry rewards: goal/bad), the
same scale for every agent; the invalid-action penalty of training
(``env.invalid_action_reward``) is not part of it (docs/baselines.md).
"""

from __future__ import annotations

import numpy as np

from ..envs.model import ARRAY_FIELDS, CompiledModel, concat_ranges


def invalid_choices(model: CompiledModel, actions: np.ndarray) -> np.ndarray:
    """Non-terminal states whose policy action is unavailable (or out of range)."""
    actions = np.asarray(actions, dtype=np.int64)
    live = np.flatnonzero(~model.terminal & (actions >= 0))
    a = actions[live]
    ok = a < model.num_actions
    ok[ok] = model.action_mask[live[ok], a[ok]]
    return live[~ok]


def with_self_loops(model: CompiledModel, actions: np.ndarray) -> CompiledModel:
    """``model`` itself if the policy only picks available actions; else a copy in which
    every state of :func:`invalid_choices` has its chosen action as a self-loop."""
    actions = np.asarray(actions, dtype=np.int64)
    states = invalid_choices(model, actions)
    if states.size == 0:
        return model
    if (actions[states] >= model.num_actions).any():
        raise ValueError(f"policy picks actions outside 0..{model.num_actions - 1}")
    old_state = model.pair_state.astype(np.int64)
    pair_state = np.concatenate([old_state, states])
    pair_action = np.concatenate([model.pair_action, actions[states].astype(model.pair_action.dtype)])
    order = np.lexsort((pair_action, pair_state))  # pairs grouped by state, by action
    counts = np.diff(model.pair_ptr)
    pair_counts = np.concatenate([counts, np.ones(states.size, dtype=counts.dtype)])[order]
    # Outcomes of the reordered pairs: old pairs keep theirs, new ones are s → s.
    out_next = np.concatenate([model.out_next, states.astype(model.out_next.dtype)])
    out_prob = np.concatenate([model.out_prob, np.ones(states.size)])
    out_start = np.concatenate([model.pair_ptr[:-1], model.num_outcomes + np.arange(states.size)])[order]
    gather = concat_ranges(out_start, pair_counts)
    arrays = model.arrays()
    arrays.update(
        state_ptr=np.concatenate(
            [[0], np.cumsum(np.bincount(pair_state, minlength=model.num_states))]
        ).astype(model.state_ptr.dtype),
        pair_action=pair_action[order],
        pair_ptr=np.concatenate([[0], np.cumsum(pair_counts)]).astype(model.pair_ptr.dtype),
        out_next=out_next[gather],
        out_prob=out_prob[gather],
    )
    assert set(arrays) == set(ARRAY_FIELDS)
    return CompiledModel(
        **arrays,
        num_actions=model.num_actions,
        feature_names=list(model.feature_names),
        action_names=list(model.action_names),
        meta={**model.meta, "self_loops": int(states.size)},
    )


__all__ = ["invalid_choices", "with_self_loops"]
