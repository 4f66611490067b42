"""CompiledModel.successors (the CSR gather of every learning step) and concat_ranges against
plain per-state Python references."""

from __future__ import annotations

import numpy as np
import pytest

from dbql_cli.envs.model import concat_ranges
from dbql_cli.envs.registry import load_model


def test_concat_ranges_equals_a_loop_of_aranges():
    rng = np.random.default_rng(0)
    starts = rng.integers(0, 1000, 50)
    counts = rng.integers(0, 4, 50)  # zeros in between and at the ends
    counts[0] = counts[-1] = 0
    expected = np.concatenate([np.arange(s, s + c) for s, c in zip(starts, counts)])
    got = concat_ranges(starts, counts)
    assert got.dtype == np.int64
    np.testing.assert_array_equal(got, expected)
    assert concat_ranges(starts[:3], np.zeros(3, dtype=np.int64)).size == 0


@pytest.mark.parametrize("name", ["cdrive2", "gridworld"])
def test_successors_equal_per_state_transitions(name):
    model = load_model(name)
    rng = np.random.default_rng(1)
    terminal = np.flatnonzero(model.terminal)
    states = rng.integers(0, model.num_states, 40)
    # Repeats and terminal states (no pairs) inside the batch.
    states = np.concatenate([states, states[:5], terminal[:3], states[:2]])
    succ = model.successors(states)
    rows = []
    for b, s in enumerate(states):
        for a, outcomes in model.transitions(int(s)).items():
            rows += [(b, a, nxt, prob, reward, term) for nxt, prob, reward, term in outcomes]
    got = list(
        zip(
            succ.pair_state[succ.out_pair].tolist(),
            succ.pair_action[succ.out_pair].tolist(),
            succ.out_next.tolist(),
            succ.out_prob.tolist(),
            succ.out_reward.tolist(),
            succ.out_terminal.tolist(),
        )
    )
    assert got == rows
    # out_pair is sorted and covers every pair; pairs are grouped by batch position.
    assert np.all(np.diff(succ.out_pair) >= 0)
    assert np.all(np.diff(succ.pair_state) >= 0)
    counts = model.state_ptr[states + 1] - model.state_ptr[states]
    np.testing.assert_array_equal(np.bincount(succ.pair_state, minlength=states.size), counts)
