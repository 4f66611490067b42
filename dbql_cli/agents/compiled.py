"""Compiled kernels of the learning step (``train.backprop=numba``, the default).

With ``train.backprop=numpy`` a DBQL learning step is ~100 NumPy calls on arrays of a few
dozen rows (a 25-state minibatch, 2 × 64 MLPs): ~230 µs, almost all of it per-call
overhead. These numba kernels do the same arithmetic in three calls:

* :func:`expected_values` — the 1-step expected target (``dp_targets`` with n = 1) of a
  batch of distinct states straight from the model's CSR arrays: V_θ' of each distinct
  non-terminal successor once (a marker array instead of ``np.unique``), then
  max_a Σ p·[r (+ bonus) + γ·V] in the order of ``expected_pair_values``;
* :func:`value_gradients` — forward and backward of Σ mean((V_θ(s) − y)²) for the value
  MLP (Linear, ReLU, Linear, ReLU, Linear), into the flat gradient buffer;
* :func:`adam_update` — :class:`~.backprop.NumpyAdam`'s float32 arithmetic in one loop:
  the same operations in the same order, so the same bits as the NumPy form (tested);
* :func:`greedy_action` — the acting rule argmax_a Σ p·[r + γ·V_θ(s')] of one state
  (``targets.greedy_action``) from the CSR arrays, for the decisions the greedy-action
  cache does not serve.

The matrix products go through BLAS (``np.dot`` in numba), as NumPy's do, but through
SciPy's BLAS build and with sums in a plain loop, so targets and gradients equal the NumPy
mode's up to float32 rounding, not bit for bit: a run's numbers differ from
``train.backprop=numpy`` (which keeps the previous results) by rounding, as that mode's
differ from ``torch``'s. tests/test_agents_compiled.py checks each kernel against the
NumPy and torch forms. Kernels are compiled once per machine (numba's on-disk cache
next to this file; ~8 s the first time) and loaded in well under a second afterwards.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit
from torch import nn


class ValueMLP(NamedTuple):
    """NumPy views of a Linear–ReLU–Linear–ReLU–Linear network's parameters (they follow
    every in-place update: Adam steps, soft updates, ``load_state_dict``)."""

    w1: np.ndarray
    b1: np.ndarray
    w2: np.ndarray
    b2: np.ndarray
    w3: np.ndarray
    b3: np.ndarray


def value_mlp(net: nn.Module, arrays: list[np.ndarray] | None = None) -> ValueMLP | None:
    """The views of ``net`` (or ``arrays`` in ``net.parameters()`` order, e.g. gradient
    views) if it is the agents' plain value network — Linear, ReLU, Linear, ReLU, Linear
    with one output — else None (other shapes keep the NumPy path)."""
    layers = list(net.children()) if isinstance(net, nn.Sequential) else []
    kinds = [type(m) for m in layers]
    if kinds != [nn.Linear, nn.ReLU, nn.Linear, nn.ReLU, nn.Linear] or layers[-1].out_features != 1:
        return None
    if arrays is None:
        arrays = [p.detach().numpy() for p in net.parameters()]
    if any(a.dtype != np.float32 for a in arrays):
        return None
    return ValueMLP(*arrays)


@njit(cache=True)
def _forward_value(x, w1, b1, w2, b2, w3, b3):
    h1 = np.dot(x, w1.T)
    h1 += b1
    h1 = np.maximum(h1, np.float32(0.0))
    h2 = np.dot(h1, w2.T)
    h2 += b2
    h2 = np.maximum(h2, np.float32(0.0))
    out = np.dot(h2, w3.T)
    out += b3
    return h1, h2, out


@njit(cache=True)
def expected_values(
    roots, state_ptr, pair_ptr, out_next, out_prob, out_reward, terminal, features,
    w1, b1, w2, b2, w3, b3, gamma, bonus, mark, uniq,
):  # fmt: skip
    """(max_a Σ_{s'} p·[r + bonus + γ·V(s')] per root, outcomes looked up, distinct
    successors evaluated). ``bonus`` is one value per outcome of the roots in CSR order
    (``model.successors(roots)``), or empty; ``mark`` (−1 everywhere) and ``uniq`` are
    scratch arrays of the model's size, left as they were found."""
    k = 0
    live = 0
    for i in range(roots.size):
        s = roots[i]
        for p in range(state_ptr[s], state_ptr[s + 1]):
            for o in range(pair_ptr[p], pair_ptr[p + 1]):
                t = out_next[o]
                if not terminal[t]:
                    live += 1
                    if mark[t] < 0:
                        mark[t] = k
                        uniq[k] = t
                        k += 1
    x = np.empty((k, features.shape[1]), np.float32)
    for j in range(k):
        x[j] = features[uniq[j]]
    _, _, v = _forward_value(x, w1, b1, w2, b2, w3, b3)
    values = np.zeros(roots.size)
    o_index = 0
    with_bonus = bonus.size > 0
    for i in range(roots.size):
        s = roots[i]
        best = -np.inf
        for p in range(state_ptr[s], state_ptr[s + 1]):
            q = 0.0
            for o in range(pair_ptr[p], pair_ptr[p + 1]):
                r = np.float64(out_reward[o])
                if with_bonus:
                    r = r + bonus[o_index]
                o_index += 1
                t = out_next[o]
                cont = 0.0 if terminal[t] else np.float64(v[mark[t], 0])
                q += out_prob[o] * (r + gamma * cont)
            if q > best:
                best = q
        if best > -np.inf:
            values[i] = best
    for j in range(k):
        mark[uniq[j]] = -1
    return values, live, k


@njit(cache=True)
def value_gradients(x, y, w1, b1, w2, b2, w3, b3, dw1, db1, dw2, db2, dw3, db3):
    """dL/dθ of L = mean((V_θ(x) − y)²) into the gradient views (overwritten)."""
    n = x.shape[0]
    h1, h2, out = _forward_value(x, w1, b1, w2, b2, w3, b3)
    scale = np.float32(2.0 / n)
    d = np.empty_like(out)
    for i in range(n):
        d[i, 0] = scale * (out[i, 0] - np.float32(y[i]))
    dw3[:] = np.dot(d.T, h2)
    db3[0] = d[:, 0].sum()
    d2 = np.dot(d, w3)
    d2 *= h2 > 0
    dw2[:] = np.dot(d2.T, h1)
    for j in range(db2.size):
        db2[j] = d2[:, j].sum()
    d1 = np.dot(d2, w2)
    d1 *= h1 > 0
    dw1[:] = np.dot(d1.T, x)
    for j in range(db1.size):
        db1[j] = d1[:, j].sum()


@njit(cache=True)
def adam_update(theta, grad, m, v, one_minus_beta1, beta2, one_minus_beta2, eps_root, step_size):
    """θ ← θ − step_size · m / (√v + eps_root) after the moment updates, element by
    element with NumpyAdam's float32 operations in its order (all scalars float32)."""
    for i in range(theta.size):
        g = grad[i]
        mi = m[i] + (g - m[i]) * one_minus_beta1
        vi = v[i] * beta2 + (g * g) * one_minus_beta2
        m[i] = mi
        v[i] = vi
        theta[i] -= (mi / (np.sqrt(vi) + eps_root)) * step_size


@njit(cache=True)
def greedy_action(
    state, state_ptr, pair_ptr, pair_action, out_next, out_prob, out_reward, terminal, features,
    w1, b1, w2, b2, w3, b3, gamma,
):  # fmt: skip
    """The first action maximizing Σ_{s'} p·[r + γ·V(s')] (V = 0 at terminal s'), or −1
    for a state without actions."""
    p0, p1 = state_ptr[state], state_ptr[state + 1]
    if p0 == p1:
        return -1
    o0, o1 = pair_ptr[p0], pair_ptr[p1]
    x = np.empty((o1 - o0, features.shape[1]), np.float32)
    for o in range(o0, o1):
        x[o - o0] = features[out_next[o]]
    _, _, v = _forward_value(x, w1, b1, w2, b2, w3, b3)
    best, action = -np.inf, -1
    for p in range(p0, p1):
        q = 0.0
        for o in range(pair_ptr[p], pair_ptr[p + 1]):
            cont = 0.0 if terminal[out_next[o]] else np.float64(v[o - o0, 0])
            q += out_prob[o] * (out_reward[o] + gamma * cont)
        if q > best:
            best, action = q, pair_action[p]
    return action
