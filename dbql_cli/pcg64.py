"""NumPy's PCG64 generator inside numba kernels, on the Python generator's own state.

numba accepts ``np.random.Generator`` arguments, but unboxing one costs ~14 µs per call
(it re-wires the bit generator's ctypes function pointers every time), more than the
decisions or the minibatch draw a kernel call replaces. A :class:`Stream` instead holds
two NumPy arrays that alias the C state of a ``PCG64`` bit generator (NumPy's default):

* ``meta`` (uint32[4]): the ``pcg64_state`` struct — pointer to the 128-bit state (two
  words), ``has_uint32`` and ``uinteger`` (the buffered upper half of a 64-bit draw);
* ``words`` (uint64[4]): ``state`` and ``inc``, each low word first.

The kernels below advance that state exactly as NumPy's C code does (pcg64.h, the XSL-RR
output of the 128-bit LCG step; distributions.c's ``next_double`` and Lemire's bounded
integers with 32-bit draws), so a draw in a kernel is the draw the Python ``Generator``
would have made and the Python object sees the advanced state. The layout is checked
against ``bit_generator.state`` when a stream is made (:func:`stream`: None where it does
not hold), and tests/test_pcg64.py compares long mixed sequences with NumPy's.
"""

from __future__ import annotations

import ctypes
from typing import NamedTuple

import numpy as np
from numba import njit

_MASK64 = (1 << 64) - 1
_MULT_HI, _MULT_LO = np.uint64(0x2360ED051FC65DA4), np.uint64(0x4385DF649FCCF645)
_LOW32 = np.uint64(0xFFFFFFFF)
_U32 = np.uint64(32)


class Stream(NamedTuple):
    """Views of a PCG64 generator's state (keep ``generator`` alive while they are used)."""

    meta: np.ndarray
    words: np.ndarray
    generator: np.random.Generator


def stream(generator: np.random.Generator) -> Stream | None:
    """The state views of ``generator``, or None if it is not a PCG64 laid out as above."""
    bits = generator.bit_generator
    if type(bits) is not np.random.PCG64:
        return None
    meta = np.ctypeslib.as_array((ctypes.c_uint32 * 4).from_address(bits.ctypes.state_address))
    pointer = int(meta[0]) | (int(meta[1]) << 32)
    words = np.ctypeslib.as_array((ctypes.c_uint64 * 4).from_address(pointer))
    state = bits.state
    expected = (
        state["state"]["state"] & _MASK64, state["state"]["state"] >> 64,
        state["state"]["inc"] & _MASK64, state["state"]["inc"] >> 64,
    )  # fmt: skip
    if tuple(int(w) for w in words) != expected or (int(meta[2]), int(meta[3])) != (
        state["has_uint32"],
        state["uinteger"],
    ):
        return None
    return Stream(meta, words, generator)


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
