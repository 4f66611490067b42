"""Policies that pick unavailable actions (dqn with ``agent.mask=false``), evaluated as momba.gym
steps them: the state stays, for ever under a deterministic policy, made explicit as a self-loop
pair so that exact evaluation and SMC agree. The return is the model's reach-avoid reward, not
training's ``env.invalid_action_reward`` (docs/baselines.md)."""

from __future__ import annotations

import dataclasses

import numpy as np

from ..envs.model import CompiledModel, concat_ranges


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
    pair_state = np.concatenate([model.pair_state.astype(np.int64), states])
    pair_action = np.concatenate([model.pair_action, actions[states].astype(model.pair_action.dtype)])
    order = np.lexsort((pair_action, pair_state))  # pairs grouped by state, by action
    counts = np.diff(model.pair_ptr)
    pair_counts = np.concatenate([counts, np.ones(states.size, dtype=counts.dtype)])[order]
    # Outcomes of the reordered pairs: old pairs keep theirs, new ones are s → s.
    out_next = np.concatenate([model.out_next, states.astype(model.out_next.dtype)])
    out_prob = np.concatenate([model.out_prob, np.ones(states.size)])
    out_start = np.concatenate([model.pair_ptr[:-1], model.num_outcomes + np.arange(states.size)])[order]
    gather = concat_ranges(out_start, pair_counts)
    state_counts = np.bincount(pair_state, minlength=model.num_states)
    return dataclasses.replace(
        model,
        state_ptr=np.concatenate([[0], np.cumsum(state_counts)]).astype(model.state_ptr.dtype),
        pair_action=pair_action[order],
        pair_ptr=np.concatenate([[0], np.cumsum(pair_counts)]).astype(model.pair_ptr.dtype),
        out_next=out_next[gather],
        out_prob=out_prob[gather],
        meta={**model.meta, "self_loops": int(states.size)},
    )
