"""dbql_cli/pcg64.py draws what NumPy's Generator draws, on the generator's own state:
long mixed sequences of random(), integers(0, n) and filled batches, interleaved with
draws of the Python object, give the same numbers and leave the same state; a stream is
only made after its layout and draws are checked, and any mismatch falls back (None) with
one warning; numpy's declared range covers the installed one."""

from __future__ import annotations

import ctypes
import logging
import tomllib
from importlib import metadata
from pathlib import Path

import numpy as np
import pytest
from numba import njit
from packaging.requirements import Requirement
from packaging.specifiers import SpecifierSet
from packaging.version import Version

from dbql_cli import pcg64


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


def test_other_bit_generators_get_no_stream(warnings_logged):
    assert pcg64.stream(np.random.Generator(np.random.MT19937(0))) is None
    assert pcg64.stream(np.random.Generator(np.random.PCG64DXSM(0))) is None
    assert pcg64.stream(np.random.default_rng(0)) is not None
    assert warnings_logged == []  # not a mismatch: those generators simply draw in NumPy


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
    from dbql_cli.agents.buffers import ReplayBuffer  # here: the other tests need only pcg64

    buffer = ReplayBuffer(100, {"state": np.int64})
    for s in range(37):
        buffer.add_one(s)
    twin = np.random.Generator(type(generator.bit_generator)())
    twin.bit_generator.state = generator.bit_generator.state
    for _ in range(5):
        assert np.array_equal(buffer.sample_one(25, generator), twin.integers(0, 37, size=25))
    assert generator.random() == twin.random()  # the same state after the draws


# --- the checks made when a stream is created (issue 19, item 4) ---


@pytest.fixture
def warnings_logged(monkeypatch):
    """The records of logger dbql.pcg64, with its once-per-process flag reset."""
    monkeypatch.setattr(pcg64, "_warned", False)
    records: list[logging.LogRecord] = []
    handler = logging.Handler(logging.WARNING)
    handler.emit = records.append
    logger = logging.getLogger("dbql.pcg64")
    logger.addHandler(handler)
    yield records
    logger.removeHandler(handler)


def _buffered(seed: int) -> np.random.Generator:
    """A generator with a buffered upper half (has_uint32 = 1, uinteger != 0)."""
    rng = np.random.default_rng(seed)
    rng.integers(0, 5)
    assert rng.bit_generator.state["has_uint32"] == 1
    return rng


@pytest.mark.parametrize("generator", [np.random.default_rng(11), _buffered(12)])
def test_creating_a_stream_leaves_the_generator_alone(generator, warnings_logged):
    twin = np.random.Generator(np.random.PCG64())
    twin.bit_generator.state = before = generator.bit_generator.state
    assert pcg64.stream(generator) is not None and generator.bit_generator.state == before
    assert np.array_equal(generator.integers(0, 9, size=7), twin.integers(0, 9, size=7))
    assert warnings_logged == []


def _swapped_fields(real_views):
    """The views the kernels would get if NumPy stored uinteger before has_uint32: a
    uint32 view of the struct backwards from its 6th word, so meta[2] is the word at byte
    12 (uinteger) and meta[3] the one at byte 8 (has_uint32). The kernels never touch
    meta[0] and meta[1]."""

    def views(bits):
        meta, words = real_views(bits)
        wide = np.ctypeslib.as_array((ctypes.c_uint32 * 6).from_address(meta.ctypes.data))
        return wide[5:1:-1], words

    return views


def _expected_offsets(**offsets):
    return lambda monkeypatch: [monkeypatch.setattr(pcg64, name, value) for name, value in offsets.items()]


BREAKAGES = {
    # the draw comparison sees the kernels write NumPy's buffered half into the wrong field
    "has_uint32/uinteger reordered": (
        lambda monkeypatch: monkeypatch.setattr(pcg64, "_views", _swapped_fields(pcg64._views)),
        "disagree on the buffered 32-bit half",
    ),
    # the layout check reads the fields where the kernels do not: the probe's distinct
    # values show it even on a generator whose has_uint32 and uinteger are both 0
    "expected field offsets swapped": (
        _expected_offsets(_HAS_UINT32=3, _UINTEGER=2),
        "has_uint32/uinteger fields are not where",
    ),
    # the pointer would be read from has_uint32/uinteger (an address outside the object):
    # it must be refused, not followed (following it would crash this test)
    "pointer read from the wrong words": (_expected_offsets(_POINTER=2), "pointer does not point into"),
    # a struct larger than the object that holds it
    "state struct outside the object": (_expected_offsets(_META_BYTES=4096), "struct is not inside"),
}


@pytest.mark.parametrize("breakage", BREAKAGES, ids=list(BREAKAGES))
def test_a_layout_mismatch_falls_back_with_one_warning(breakage, monkeypatch, warnings_logged):
    patch, reason = BREAKAGES[breakage]
    patch(monkeypatch)
    generators = [np.random.default_rng(21), _buffered(22), np.random.default_rng(23)]
    saved = [g.bit_generator.state for g in generators]
    assert [pcg64.stream(g) for g in generators] == [None, None, None]
    assert [g.bit_generator.state for g in generators] == saved
    assert len(warnings_logged) == 1, [r.getMessage() for r in warnings_logged]
    message = warnings_logged[0].getMessage()
    assert f"NumPy {np.__version__}'s PCG64" in message and reason in message, message


def test_a_kernel_that_draws_differently_falls_back(monkeypatch, warnings_logged):
    """One draw in a few hundred off (here: the last double of the first batch) is enough."""
    draws = pcg64._draws

    def off_by_one(meta, words, bounds, mixed, fill_bounds, doubles, *rest):
        draws(meta, words, bounds, mixed, fill_bounds, doubles, *rest)
        doubles[-1] = np.nextafter(doubles[-1], 1.0)

    monkeypatch.setattr(pcg64, "_draws", off_by_one)
    assert pcg64.stream(np.random.default_rng(0)) is None
    assert len(warnings_logged) == 1 and "draws differ" in warnings_logged[0].getMessage()


def test_the_check_draws_every_kind_a_few_hundred_times():
    assert pcg64._COUNT >= 200 and pcg64._MIXED.size >= 200
    # no draw (1), the raw 32-bit half (2**32), Lemire's rejection (2**31 + 7: about half)
    assert {1, 2**32, 2**31 + 7} <= set(pcg64._BOUNDS.tolist()) & set(pcg64._MIXED.tolist())


def _numpy_requirement(requirements: list[str]) -> SpecifierSet:
    (spec,) = [
        Requirement(r) for r in requirements if Requirement(r).name == "numpy" and not Requirement(r).marker
    ]
    return spec.specifier


def test_numpy_is_bounded_and_installed_within_the_bounds():
    """pyproject.toml caps numpy where numba's own support ends; the installed one fits."""
    pyproject = tomllib.loads((Path(__file__).parents[1] / "pyproject.toml").read_text())
    ours = _numpy_requirement(pyproject["project"]["dependencies"])
    uppers = [Version(s.version) for s in ours if s.operator in ("<", "<=")]
    assert uppers, f"numpy has no upper bound: {ours}"
    assert Version(np.__version__) in ours
    numbas = [Version(s.version) for s in _numpy_requirement(metadata.requires("numba")) if s.operator == "<"]
    assert min(uppers) <= min(numbas), (
        f"numpy {ours} allows versions numba {metadata.version('numba')} does not"
    )
