"""NumPy's PCG64 generator inside numba kernels, on the Python generator's own state: a
:class:`Stream`'s arrays alias a ``PCG64``'s C state and are advanced as NumPy's C code does,
trusted only after the checks of docs/internals.md ("PCG64 in kernels"), else None.
"""

from __future__ import annotations

import ctypes
import logging
import sys
from typing import NamedTuple

import numpy as np
from numba import njit

_MASK64 = (1 << 64) - 1
_MULT_HI, _MULT_LO = np.uint64(0x2360ED051FC65DA4), np.uint64(0x4385DF649FCCF645)
_LOW32 = np.uint64(0xFFFFFFFF)
_U32 = np.uint64(32)

# pcg64_state as uint32 words (pcg64.h): pointer (low, high), has_uint32, uinteger. The
# kernels index meta[2] and meta[3] literally (numba freezes globals into its disk cache).
_POINTER, _HAS_UINT32, _UINTEGER = 0, 2, 3
_META_BYTES, _WORDS_BYTES = 16, 32

# the check's bounds: 1 (no draw), 2**32 (the raw 32-bit half), 2**31 + 7 (rejection half the time)
_COUNT = 256
_BOUNDS = np.array([1, 2, 3, 10, 1000, 65_537, 2**31 + 7, 2**32 - 1, 2**32], dtype=np.int64)
_MIXED = np.resize(np.array([5, 1, 2**32, 7, 2**31 + 7, 3, 100_003, 2], dtype=np.int64), _COUNT)
_FILL_BOUNDS = np.array([777, 2**31 + 7], dtype=np.int64)
# a state whose every field differs from the others (has_uint32 = 1, inc odd)
_PROBE = {
    "state": {"state": 0x0123456789ABCDEF_FEDCBA9876543210, "inc": 0x13579BDF02468ACE_ECA86420FDB97531},
    "has_uint32": 1,
    "uinteger": 0x9E3779B9,
}

_log = logging.getLogger("dbql.pcg64")
_warned = False


class Stream(NamedTuple):
    """Views of a PCG64 generator's state (keep ``generator`` alive while they are used)."""

    meta: np.ndarray
    words: np.ndarray
    generator: np.random.Generator


class _Doubt(Exception):
    """The generator's C state is not laid out (or does not draw) as the kernels assume."""


def stream(generator: np.random.Generator) -> Stream | None:
    """The state views of ``generator``; None if it is no PCG64 or fails the checks (module text)."""
    bits = generator.bit_generator
    if type(bits) is not np.random.PCG64:
        return None
    try:
        meta, words = _views(bits)
        _check_draws(bits.state)
    except Exception as error:  # any surprise means: do not trust the layout
        _fall_back(error)
        return None
    return Stream(meta, words, generator)


def _fall_back(error: Exception) -> None:
    global _warned
    if not _warned:
        _warned = True
        _log.warning(
            "NumPy %s's PCG64 does not match dbql's kernels (%s): drawing through NumPy instead "
            "(the same numbers, slower)",
            np.__version__,
            error if isinstance(error, _Doubt) else f"{type(error).__name__}: {error}",
        )


def _inside(address: int, size: int, base: int, end: int) -> bool:
    return base <= address and address + size <= end and address % 8 == 0


def _views(bits: np.random.PCG64) -> tuple[np.ndarray, np.ndarray]:
    """``meta`` and ``words`` of ``bits``, each address checked before it is read."""
    if sys.byteorder != "little" or ctypes.sizeof(ctypes.c_void_p) != 8:
        raise _Doubt(f"a {sys.byteorder}-endian {8 * ctypes.sizeof(ctypes.c_void_p)}-bit platform")
    base = id(bits)
    end = base + type(bits).__basicsize__
    interface = bits.ctypes
    address = interface.state_address
    if interface.state.value != address or not _inside(address, _META_BYTES, base, end):
        raise _Doubt("its state struct is not inside the bit generator object")
    meta = np.ctypeslib.as_array((ctypes.c_uint32 * 4).from_address(address))
    pointer = int(meta[_POINTER]) | (int(meta[_POINTER + 1]) << 32)
    if not _inside(pointer, _WORDS_BYTES, base, end) or (
        pointer < address + _META_BYTES and address < pointer + _WORDS_BYTES
    ):
        raise _Doubt("its pcg_state pointer does not point into the bit generator object")
    words = np.ctypeslib.as_array((ctypes.c_uint64 * 4).from_address(pointer))
    state = bits.state
    s, inc = state["state"]["state"], state["state"]["inc"]
    if [int(w) for w in words] != [s & _MASK64, s >> 64, inc & _MASK64, inc >> 64]:
        raise _Doubt("its 128-bit state and increment are not where the kernels read them")
    if (int(meta[_HAS_UINT32]), int(meta[_UINTEGER])) != (state["has_uint32"], state["uinteger"]):
        raise _Doubt("its has_uint32/uinteger fields are not where the kernels read them")
    return meta, words


def _copy(state: dict) -> np.random.Generator:
    twin = np.random.Generator(np.random.PCG64(0))
    twin.bit_generator.state = state
    return twin


def _check_draws(state: dict) -> None:
    """Kernels on one copy of ``state`` against NumPy on another (see the module text)."""
    ours = _copy({**state, **_PROBE})
    meta, words = _views(ours.bit_generator)  # distinctive contents: no field can hide
    ours.bit_generator.state = state
    doubles = np.empty(_COUNT)
    ints = np.empty((_BOUNDS.size, _COUNT), dtype=np.int64)
    mixed_doubles, mixed_ints = np.empty(_MIXED.size), np.empty(_MIXED.size, dtype=np.int64)
    fills = np.empty((_FILL_BOUNDS.size, _COUNT), dtype=np.int64)
    _draws(meta, words, _BOUNDS, _MIXED, _FILL_BOUNDS, doubles, ints, mixed_doubles, mixed_ints, fills)
    theirs = _copy(state)
    agree = np.array_equal(doubles, theirs.random(_COUNT))
    for j, n in enumerate(_BOUNDS):
        agree &= np.array_equal(ints[j], theirs.integers(0, n, size=_COUNT))
    random_, integers_ = theirs.random, theirs.integers
    pairs = [(random_(), integers_(0, n)) for n in _MIXED.tolist()]
    agree &= np.array_equal(mixed_doubles, [d for d, _ in pairs])
    agree &= np.array_equal(mixed_ints, [i for _, i in pairs])
    for j, n in enumerate(_FILL_BOUNDS):
        agree &= np.array_equal(fills[j], theirs.integers(0, n, size=_COUNT))
    if not agree:
        raise _Doubt("the kernels' draws differ from NumPy's")
    # NumPy goes on from the kernels' state (a 32-bit half stays buffered), then the reverse
    agree = np.array_equal(ours.integers(0, 2**32, size=3), theirs.integers(0, 2**32, size=3))
    tail = np.empty(5, dtype=np.int64)
    integers_fill(meta, words, 2**32, tail)
    if not agree or not np.array_equal(tail, theirs.integers(0, 2**32, size=5)):
        raise _Doubt("the kernels and NumPy's C code disagree on the buffered 32-bit half")
    if ours.bit_generator.state != theirs.bit_generator.state:
        raise _Doubt("the kernels leave another state than NumPy's draws")


@njit(cache=True)
def _draws(meta, words, bounds, mixed, fill_bounds, doubles, ints, mixed_doubles, mixed_ints, fills):
    """What :func:`_check_draws` compares: every kind of draw the kernels make."""
    for i in range(doubles.size):
        doubles[i] = random(words)
    for j in range(bounds.size):
        for i in range(ints.shape[1]):
            ints[j, i] = integers(meta, words, bounds[j])
    for i in range(mixed.size):
        mixed_doubles[i] = random(words)
        mixed_ints[i] = integers(meta, words, mixed[i])
    for j in range(fill_bounds.size):
        integers_fill(meta, words, fill_bounds[j], fills[j])


@njit(cache=True)
def _mul_hi(a, b):
    """The upper 64 bits of the 128-bit product of two uint64."""
    a_lo, a_hi = a & _LOW32, a >> _U32
    b_lo, b_hi = b & _LOW32, b >> _U32
    lo_lo = a_lo * b_lo
    hi_lo = a_hi * b_lo
    lo_hi = a_lo * b_hi
    hi_hi = a_hi * b_hi
    cross = (lo_lo >> _U32) + (hi_lo & _LOW32) + lo_hi
    return (hi_lo >> _U32) + (cross >> _U32) + hi_hi


@njit(cache=True)
def next_uint64(words):
    """pcg64_random_r: state ← state · M + inc (mod 2^128), then XSL-RR of the new state."""
    s_lo, s_hi = words[0], words[1]
    lo = s_lo * _MULT_LO
    hi = _mul_hi(s_lo, _MULT_LO) + s_lo * _MULT_HI + s_hi * _MULT_LO
    new_lo = lo + words[2]
    carry = np.uint64(1) if new_lo < lo else np.uint64(0)
    new_hi = hi + words[3] + carry
    words[0], words[1] = new_lo, new_hi
    x = new_hi ^ new_lo
    rot = new_hi >> np.uint64(58)
    return (x >> rot) | (x << ((np.uint64(64) - rot) & np.uint64(63)))


@njit(cache=True)
def random(words):
    """``Generator.random()``: 53 random bits as a double in [0, 1)."""
    return np.float64(next_uint64(words) >> np.uint64(11)) * (1.0 / 9007199254740992.0)


@njit(cache=True)
def next_uint32(meta, words):
    """pcg64_next32: the buffered upper half of the last 64-bit draw, or a new draw."""
    if meta[2] != 0:
        meta[2] = 0
        return np.uint64(meta[3])
    value = next_uint64(words)
    meta[2] = 1
    meta[3] = np.uint32(value >> _U32)
    return value & _LOW32


@njit(cache=True)
def integers(meta, words, n):
    """``Generator.integers(0, n)`` for 1 ≤ n ≤ 2^32 (int64), NumPy's bounded Lemire draw."""
    rng = np.uint64(n - 1)
    if rng == 0:
        return 0
    if rng == _LOW32:
        return np.int64(next_uint32(meta, words))
    rng_excl = rng + np.uint64(1)
    m = next_uint32(meta, words) * rng_excl
    leftover = m & _LOW32
    if leftover < rng_excl:
        threshold = (_LOW32 - rng) % rng_excl
        while leftover < threshold:
            m = next_uint32(meta, words) * rng_excl
            leftover = m & _LOW32
    return np.int64(m >> _U32)


@njit(cache=True)
def integers_fill(meta, words, n, out):
    """``out[:] = Generator.integers(0, n, size=out.size)`` for 1 ≤ n ≤ 2^32."""
    for i in range(out.size):
        out[i] = integers(meta, words, n)
