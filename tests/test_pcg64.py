"""dbql_cli/pcg64.py draws what NumPy's Generator draws, on the generator's own state:
long mixed sequences of random(), integers(0, n) and filled batches, interleaved with
draws of the Python object, give the same numbers and leave the same state."""

from __future__ import annotations

import numpy as np
import pytest
from numba import njit

from dbql_cli import pcg64
from dbql_cli.agents.buffers import ReplayBuffer


@njit
def _mixed(meta, words, bounds, doubles, ints):
    for i in range(bounds.size):
        doubles[i] = pcg64.random(words)
        ints[i] = pcg64.integers(meta, words, bounds[i])


def _bounds(seed: int, size: int) -> np.ndarray:
    bounds = np.random.default_rng(1000 + seed).integers(1, 5000, size)
    bounds[::13], bounds[::17], bounds[::19], bounds[::23] = 1, 2**32, 2**31 + 7, 3
    return bounds


@pytest.mark.parametrize("seed", range(8))
def test_mixed_draws_equal_numpy(seed):
    ours, theirs = np.random.default_rng(seed), np.random.default_rng(seed)
    ours.integers(0, 5), theirs.integers(0, 5)  # a buffered upper half to start from
    s = pcg64.stream(ours)
    assert s is not None
    bounds = _bounds(seed, 3000)
    doubles, ints = np.zeros(bounds.size), np.zeros(bounds.size, dtype=np.int64)
    _mixed(s.meta, s.words, bounds, doubles, ints)
    expected_d, expected_i = [], []
    for b in bounds:
        expected_d.append(theirs.random())
        expected_i.append(theirs.integers(b))
    assert np.array_equal(doubles, expected_d) and np.array_equal(ints, expected_i)
    # then the Python object goes on from the kernel's state, and a kernel from Python's
    assert ours.integers(0, 7) == theirs.integers(0, 7)
    batch = np.empty(25, dtype=np.int64)
    pcg64.integers_fill(s.meta, s.words, 777, batch)
    assert np.array_equal(batch, theirs.integers(0, 777, size=25))
    assert ours.bit_generator.state == theirs.bit_generator.state
    assert ours.random() == theirs.random()


def test_other_bit_generators_get_no_stream():
    assert pcg64.stream(np.random.Generator(np.random.MT19937(0))) is None
    assert pcg64.stream(np.random.Generator(np.random.PCG64DXSM(0))) is None
    assert pcg64.stream(np.random.default_rng(0)) is not None


def test_a_restored_state_is_seen_by_the_stream():
    """Resume sets ``bit_generator.state``: the views alias the memory it writes."""
    rng = np.random.default_rng(3)
    s = pcg64.stream(rng)
    saved = rng.bit_generator.state
    first = pcg64.random(s.words)
    rng.bit_generator.state = saved
    assert pcg64.random(s.words) == first


@pytest.mark.parametrize("generator", [np.random.default_rng(5), np.random.Generator(np.random.MT19937(5))])
def test_replay_buffer_indices_are_numpys_draws(generator):
    buffer = ReplayBuffer(100, {"state": np.int64})
    for s in range(37):
        buffer.add_one(s)
    twin = np.random.Generator(type(generator.bit_generator)())
    twin.bit_generator.state = generator.bit_generator.state
    for _ in range(5):
        assert np.array_equal(buffer.sample_one(25, generator), twin.integers(0, 37, size=25))
    assert generator.random() == twin.random()  # the same state after the draws
