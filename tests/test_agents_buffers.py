"""Replay buffers and the n-step window of the NBuffer (spec §3 item 4)."""

from __future__ import annotations

import numpy as np
import pytest

from dbql_cli.agents.buffers import NStepWindow, ReplayBuffer


def test_replay_buffer_is_circular_and_samples_stored_items():
    buf = ReplayBuffer(4, {"state": np.int64, "reward": np.float32})
    for i in range(6):
        buf.add(state=i, reward=i / 2)
    assert len(buf) == 4 and buf.pos == 2
    assert sorted(buf.data["state"].tolist()) == [2, 3, 4, 5]
    batch = buf.sample(100, np.random.default_rng(0))
    assert set(batch["state"].tolist()) <= {2, 3, 4, 5}
    np.testing.assert_allclose(batch["reward"], batch["state"] / 2)


def test_replay_buffer_state_roundtrip():
    buf = ReplayBuffer(10, {"state": np.int64})
    for i in range(7):
        buf.add(state=i)
    other = ReplayBuffer(10, {"state": np.int64})
    other.load_state_dict(buf.state_dict())
    assert (other.pos, other.size) == (7, 7)
    rng1, rng2 = np.random.default_rng(1), np.random.default_rng(1)
    np.testing.assert_array_equal(buf.sample(20, rng1)["state"], other.sample(20, rng2)["state"])


def run_episode(window: NStepWindow, rewards: list[float], terminated: bool) -> list[tuple]:
    """States 0, 1, …; transition t goes from t to t + 1 with rewards[t]."""
    out = []
    for t, r in enumerate(rewards):
        last = t == len(rewards) - 1
        out += window.push(t, r, t + 1, terminated and last)
    if not terminated:
        out += window.end_episode(len(rewards))
    return out


@pytest.mark.parametrize("terminated", [True, False])
def test_every_start_state_gets_its_window(terminated):
    g = 0.5
    rewards = [1.0, 2.0, 4.0, 8.0, 16.0]
    windows = run_episode(NStepWindow(3, g), rewards, terminated)
    assert [w[0] for w in windows] == [0, 1, 2, 3, 4]
    for s, ret, last, discount in windows:
        k = min(3, len(rewards) - s)
        assert ret == pytest.approx(sum(g**j * rewards[s + j] for j in range(k)))
        assert last == s + k
        # a window that reaches the terminal state does not bootstrap; a time-limit cut does
        ends_at_terminal = terminated and s + k == len(rewards)
        assert discount == pytest.approx(0.0 if ends_at_terminal else g**k)


def test_windows_never_cross_episodes():
    window = NStepWindow(4, 0.9)
    first = run_episode(window, [1.0, 1.0], terminated=True)
    second = run_episode(window, [5.0, 5.0, 5.0], terminated=False)
    assert [w[0] for w in first] == [0, 1] and [w[0] for w in second] == [0, 1, 2]
    assert second[0][1] == pytest.approx(5 + 4.5 + 4.05)  # only the second episode's rewards


def test_short_episode_shorter_than_n():
    windows = run_episode(NStepWindow(5, 1.0), [3.0], terminated=True)
    assert windows == [(0, 3.0, 1, 0.0)]
