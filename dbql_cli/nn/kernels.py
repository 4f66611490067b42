"""The numba kernels of the ``numba`` implementation (``train.backprop=numba``, the default):
on tiny networks a NumPy or torch step is mostly per-call overhead, so each kernel does one
piece of arithmetic in one call, equal to its reference (torch, ``agents/targets.py``) up
to float32 rounding (tests/test_nn_kernels.py). ``error_model="numpy"``: IEEE division
without Python's zero check, which keeps the loops vectorizable.
"""

from __future__ import annotations

import numpy as np
from numba import config, njit


def kernel_cpu() -> str:
    """The CPU the kernels are compiled for (``NUMBA_CPU_NAME``, else the host's): LLVM
    vectorizes and fuses float arithmetic per CPU, so a seed repeats its returns exactly only
    on the same one (summary.json ``cpu``; docs/internals.md "Float order and denormals")."""
    from llvmlite import binding

    return config.CPU_NAME or binding.get_host_cpu_name()


@njit(cache=True, error_model="numpy")
def _two_layer(x, w1, b1, w2, b2):
    """(hidden, output) of a Linear–ReLU–Linear network."""
    h = np.dot(x, w1.T)
    h += b1
    h = np.maximum(h, np.float32(0.0))
    out = np.dot(h, w2.T)
    out += b2
    return h, out


@njit(cache=True, error_model="numpy")
def _three_layer(x, w1, b1, w2, b2, w3, b3):
    h1 = np.maximum(np.dot(x, w1.T) + b1, np.float32(0.0))
    h2, out = _two_layer(h1, w2, b2, w3, b3)
    return h1, h2, out


@njit(cache=True)
def dp_tree(roots, n, state_ptr, pair_ptr, out_next, terminal, mark):
    """The n-step DP tree of ``roots``: ``nodes[ptr[k] : ptr[k + 1]]`` are the distinct states of
    depth k (the roots, then the non-terminal outcomes of depth k − 1), each root's position
    in depth 0, and a memoizing recursion's lookups. ``mark`` (−1s) is scratch, left as found."""
    nodes = np.empty(max(16, 2 * roots.size), np.int64)
    ptr = np.zeros(n + 2, np.int64)
    k, root_inv = _distinct(roots, mark, nodes)
    lookups = roots.size
    for depth in range(n + 1):
        ptr[depth + 1] = k
        for j in range(ptr[depth], k):
            mark[nodes[j]] = -1
        if depth == n:
            break
        for j in range(ptr[depth], ptr[depth + 1]):
            s = nodes[j]
            for o in range(pair_ptr[state_ptr[s]], pair_ptr[state_ptr[s + 1]]):
                t = out_next[o]
                if not terminal[t]:
                    lookups += 1
                    if mark[t] < 0:
                        if k == nodes.size:
                            nodes = np.concatenate((nodes, np.empty(nodes.size, np.int64)))
                        mark[t] = k
                        nodes[k] = t
                        k += 1
    return nodes[:k], ptr, root_inv, lookups


@njit(cache=True, error_model="numpy")
def dp_values(
    nodes, ptr, state_ptr, pair_ptr, out_next, out_prob, out_reward, terminal, features,
    w1, b1, w2, b2, w3, b3, gamma, bonus, dense,
):  # fmt: skip
    """``targets.dp_targets`` on a :func:`dp_tree`: the values of depth 0. ``bonus``: one per outcome
    of ``nodes[:ptr[n]]`` in :func:`outcome_transitions`' order, or empty; ``dense`` is scratch."""
    n = ptr.size - 2
    leaves = nodes[ptr[n] : ptr[n + 1]]
    v = _three_layer(features[leaves], w1, b1, w2, b2, w3, b3)[2]
    for j in range(leaves.size):  # (not dense[leaves] = …: see _put)
        dense[leaves[j]] = v[j, 0]
    starts = np.zeros(n + 1, np.int64)  # the bonus of depth k starts at starts[k]
    for depth in range(n):
        starts[depth + 1] = starts[depth]
        for j in range(ptr[depth], ptr[depth + 1]):
            s = nodes[j]
            starts[depth + 1] += pair_ptr[state_ptr[s + 1]] - pair_ptr[state_ptr[s]]
    with_bonus = bonus.size > 0
    values = np.zeros(0)
    for depth in range(n - 1, -1, -1):
        values = np.zeros(ptr[depth + 1] - ptr[depth])
        o_index = starts[depth]
        for j in range(values.size):
            s = nodes[ptr[depth] + j]
            best = -np.inf
            for p in range(state_ptr[s], state_ptr[s + 1]):
                q = 0.0
                for o in range(pair_ptr[p], pair_ptr[p + 1]):
                    r = np.float64(out_reward[o])
                    if with_bonus:
                        r += bonus[o_index]
                    o_index += 1
                    t = out_next[o]
                    q += out_prob[o] * (r + (0.0 if terminal[t] else gamma * dense[t]))
                if q > best:
                    best = q
            if best > -np.inf:
                values[j] = best
        for j in range(values.size):  # depth k + 1 is read completely: depth k replaces it
            dense[nodes[ptr[depth] + j]] = values[j]
    return values


@njit(cache=True, error_model="numpy")
def path_values(ptr, ret, coef, leaf, features, w1, b1, w2, b2, w3, b3, mark, uniq):
    """``targets.matrix_targets``: max_i (R̂_i + C_i·V(S_i)) per root (0 without paths); ``mark``
    (−1s) and ``uniq`` are scratch of the model's size, left as found."""
    live = np.flatnonzero(coef > 0)
    x, slot = _distinct_rows(leaf[live], features, mark, uniq)
    _, _, v = _three_layer(x, w1, b1, w2, b2, w3, b3)
    value = ret.copy()
    for j in range(live.size):
        value[live[j]] += coef[live[j]] * np.float64(v[slot[j], 0])
    out = np.zeros(ptr.size - 1)
    for b in range(out.size):
        if ptr[b + 1] > ptr[b]:
            out[b] = value[ptr[b] : ptr[b + 1]].max()
    return out


@njit(cache=True, error_model="numpy")
def _three_layer_backward(x, h1, h2, d_out, w2, w3, dw1, db1, dw2, db2, dw3, db3):
    """Gradients of a Linear–ReLU–Linear–ReLU–Linear network into dw1 … db3."""
    _put(dw3, np.dot(d_out.T, h2))
    _column_sums(d_out, db3)
    d2 = np.dot(d_out, w3)
    d2 *= h2 > 0
    _hidden_backward(x, h1, d2, w2, dw1, db1, dw2, db2)


@njit(cache=True, error_model="numpy")
def _put(dst, src):
    """``dst[:] = src`` for 2-D arrays of one shape. A slice assignment from an array makes
    numba compile its shape-mismatch message (string formatting): ~3 s of CPU per process."""
    for i in range(dst.shape[0]):
        for j in range(dst.shape[1]):
            dst[i, j] = src[i, j]


@njit(cache=True, error_model="numpy")
def _column_sums(d, out):
    for j in range(out.size):
        out[j] = d[:, j].sum()


@njit(cache=True, error_model="numpy")
def mlp_forward(x, w1, b1, w2, b2, w3, b3):
    """The output of a Linear–ReLU–Linear–ReLU–Linear network on a float32 batch."""
    return _three_layer(x, w1, b1, w2, b2, w3, b3)[2]


@njit(cache=True, error_model="numpy")
def regression_gradients(x, columns, y, scale, w1, b1, w2, b2, w3, b3, dw1, db1, dw2, db2, dw3, db3):
    """dL/dθ of L = Σ_i scale_i·(out[i, columns_i] − y_i)² into the gradient views (overwritten);
    returns the learning diagnostics (loss, mean |error|, mean row max of ``out``, mean y)."""
    n = x.shape[0]
    h1, h2, out = _three_layer(x, w1, b1, w2, b2, w3, b3)
    d = np.zeros_like(out)
    loss = abs_error = value = target = 0.0
    for i in range(n):
        c = columns[i]
        d[i, c] = np.float32(2.0 * scale[i]) * (out[i, c] - np.float32(y[i]))
        error = np.float64(out[i, c]) - y[i]
        loss += scale[i] * error * error
        abs_error += abs(error)
        value += np.float64(out[i].max())
        target += y[i]
    _three_layer_backward(x, h1, h2, d, w2, w3, dw1, db1, dw2, db2, dw3, db3)
    return loss, abs_error / n, value / n, target / n


@njit(cache=True, error_model="numpy")
def adam_update(theta, grad, m, v, one_minus_beta1, beta2, one_minus_beta2, eps_root, step_size, flush):
    """θ ← θ − step_size · m / (√v + eps_root) after m ← m + (1−β1)(g − m), v ← β2·v + (1−β2)·g²,
    in float32. ``flush``: subnormal moments become 0 (a mostly-zero gradient's moment decays
    through the subnormals, where every operation is much slower)."""
    tiny = np.float32(1.1754944e-38)
    for i in range(theta.size):
        g = grad[i]
        mi = m[i] + (g - m[i]) * one_minus_beta1
        vi = v[i] * beta2 + (g * g) * one_minus_beta2
        if flush:
            if abs(mi) < tiny:
                mi = np.float32(0.0)
            if vi < tiny:
                vi = np.float32(0.0)
        m[i] = mi
        v[i] = vi
        theta[i] -= (mi / (np.sqrt(vi) + eps_root)) * step_size


@njit(cache=True, fastmath={"contract"})
def soft_update(target, online, tau):
    """θ' ← θ' + τ·(θ − θ') (spec §3 **fix**); ``contract`` lets LLVM fuse the multiply-add as
    torch's ``lerp_`` does for τ < ½, for its bits (tested)."""
    for i in range(target.size):
        target[i] = target[i] + tau * (online[i] - target[i])


@njit(cache=True, error_model="numpy")
def greedy_action(
    state, state_ptr, pair_ptr, pair_action, out_next, out_prob, out_reward, terminal, features,
    w1, b1, w2, b2, w3, b3, gamma,
):  # fmt: skip
    """The first action maximizing Σ_{s'} p·[r + γ·V(s')] (V(terminal) = 0); −1 without actions."""
    p0, p1 = state_ptr[state], state_ptr[state + 1]
    if p0 == p1:
        return -1
    o0, o1 = pair_ptr[p0], pair_ptr[p1]
    _, _, v = _three_layer(features[out_next[o0:o1]], w1, b1, w2, b2, w3, b3)
    best, action = -np.inf, -1
    for p in range(p0, p1):
        q = 0.0
        for o in range(pair_ptr[p], pair_ptr[p + 1]):
            cont = 0.0 if terminal[out_next[o]] else np.float64(v[o - o0, 0])
            q += out_prob[o] * (out_reward[o] + gamma * cont)
        if q > best:
            best, action = q, pair_action[p]
    return action


# -- the curiosity modules' networks (Linear, ReLU, Linear) ----------------------------------


@njit(cache=True, error_model="numpy")
def _hidden_backward(x, h, d_out, w2, dw1, db1, dw2, db2):
    """Gradients of a Linear–ReLU–Linear network into dw1 … db2; returns dL/d(first layer's output)."""
    _put(dw2, np.dot(d_out.T, h))
    _column_sums(d_out, db2)
    dh = np.dot(d_out, w2)
    dh *= h > 0
    _put(dw1, np.dot(dh.T, x))
    _column_sums(dh, db1)
    return dh


@njit(cache=True, error_model="numpy")
def icm_gradients(
    x, actions, x_next, eta, beta,
    e_w1, e_b1, e_w2, e_b2, i_w1, i_b1, i_w2, i_b2, f_w1, f_b1, f_w2, f_b2,
    de_w1, de_b1, de_w2, de_b2, di_w1, di_b1, di_w2, di_b2, df_w1, df_b1, df_w2, df_b2,
):  # fmt: skip
    """ICM's loss β·½·mean‖f(φ(s), a) − φ(s')‖² + (1 − β)·CE(inverse(φ(s), φ(s')), a) (φ(s')
    detached in the forward term); returns the raw rewards ½η‖f − φ(s')‖²."""
    n, k = x.shape[0], e_w2.shape[0]
    both = np.empty((2 * n, x.shape[1]), np.float32)
    _put(both[:n], x)
    _put(both[n:], x_next)
    h_e, phi_both = _two_layer(both, e_w1, e_b1, e_w2, e_b2)
    pair = np.empty((n, 2 * k), np.float32)
    _put(pair[:, :k], phi_both[:n])
    _put(pair[:, k:], phi_both[n:])
    h_i, logits = _two_layer(pair, i_w1, i_b1, i_w2, i_b2)
    p = np.empty_like(logits)
    scale = np.float32((1.0 - beta) / n)
    for i in range(n):
        row = logits[i]
        e = np.exp(row - row.max())
        e /= e.sum()
        e[actions[i]] -= np.float32(1.0)
        for j in range(e.size):
            p[i, j] = e[j] * scale
    d_pair = np.dot(_hidden_backward(pair, h_i, p, i_w2, di_w1, di_b1, di_w2, di_b2), i_w1)
    # forward model on cat(φ(s), one-hot a): the one-hot product is a column of its weight
    w_phi = np.ascontiguousarray(f_w1[:, :k])
    pre = np.dot(phi_both[:n], w_phi.T)
    for i in range(n):
        column = k + actions[i]
        for j in range(pre.shape[1]):
            pre[i, j] += f_w1[j, column]
    pre += f_b1
    h_f = np.maximum(pre, np.float32(0.0))
    predicted = np.dot(h_f, f_w2.T)
    predicted += f_b2
    error = predicted - phi_both[n:]
    raw = _scaled_norms(error, np.float32(0.5 * eta))
    error *= np.float32(beta / n)
    dh = _hidden_backward(phi_both[:n], h_f, error, f_w2, df_w1[:, :k], df_b1, df_w2, df_b2)
    df_w1[:, k:] = 0.0
    for i in range(n):
        column = k + actions[i]
        for j in range(dh.shape[1]):
            df_w1[j, column] += dh[i, j]
    d_in = np.dot(dh, w_phi)
    d_both = np.empty((2 * n, k), np.float32)
    _put(d_both[:n], d_pair[:, :k] + d_in[:, :k])
    _put(d_both[n:], d_pair[:, k:])
    _hidden_backward(both, h_e, d_both, e_w2, de_w1, de_b1, de_w2, de_b2)  # no dL/dx: s is data
    return raw


@njit(cache=True, error_model="numpy")
def _scaled_norms(a, scale):
    """``scale · (a[i] * a[i]).sum()`` per row, without temporary rows: float32, summed in order."""
    out = np.empty(a.shape[0], np.float32)
    for i in range(out.size):
        total = np.float32(0.0)
        for j in range(a.shape[1]):
            total += a[i, j] * a[i, j]
        out[i] = scale * total
    return out


@njit(cache=True, error_model="numpy")
def _squared_distance(a, i, b, r):
    """``((a[i] − b[r]) ** 2).sum()`` as :func:`_scaled_norms` sums a row."""
    total = np.float32(0.0)
    for j in range(a.shape[1]):
        e = a[i, j] - b[r, j]
        total += e * e
    return total


@njit(cache=True)
def _distinct(states, mark, out):
    """(count, each input's position): the first occurrences of ``states`` written to ``out``
    and marked in ``mark`` (−1: unseen) with their position."""
    u = 0
    slot = np.empty(states.size, np.int64)
    for i in range(states.size):
        s = states[i]
        if mark[s] < 0:
            mark[s] = u
            out[u] = s
            u += 1
        slot[i] = mark[s]
    return u, slot


@njit(cache=True, error_model="numpy")
def _distinct_rows(states, table, mark, uniq):
    """(the rows of the distinct ``states``, each input's row among them); ``mark`` (−1s) and
    ``uniq`` are scratch of the model's size, left as found."""
    u, slot = _distinct(states, mark, uniq)
    mark[uniq[:u]] = -1
    return table[uniq[:u]], slot


@njit(cache=True, error_model="numpy")
def icm_raw_intrinsic(
    states, actions, next_states, table, mark, uniq, e_w1, e_b1, e_w2, e_b2, f_w1, f_b1, f_w2, f_b2, eta
):  # fmt: skip
    """``ICM.raw_intrinsic``: ½η‖f(φ(s), a) − φ(s')‖², φ once per distinct state (scratch as
    :func:`_distinct_rows`')."""
    n = states.size
    x, slot = _distinct_rows(np.concatenate((states, next_states)), table, mark, uniq)
    _, phi = _two_layer(x, e_w1, e_b1, e_w2, e_b2)
    k = phi.shape[1]
    projected = np.dot(phi, np.ascontiguousarray(f_w1[:, :k]).T)
    width = f_w1.shape[0]
    hidden = np.empty((n, width), np.float32)
    for i in range(n):  # element by element: no temporary rows (the same float32 sums)
        row, column = slot[i], k + actions[i]
        for j in range(width):
            hidden[i, j] = projected[row, j] + f_w1[j, column] + f_b1[j]
    hidden = np.maximum(hidden, np.float32(0.0))
    predicted = np.dot(hidden, f_w2.T)
    predicted += f_b2
    raw = np.empty(n, np.float32)
    half_eta = np.float32(0.5 * eta)
    for i in range(n):
        raw[i] = half_eta * _squared_distance(predicted, i, phi, slot[n + i])
    return raw


@njit(cache=True, error_model="numpy")
def rnd_gradients(
    x, scale, p_w1, p_b1, p_w2, p_b2, p_w3, p_b3, t_w1, t_b1, t_w2, t_b2, t_w3, t_b3,
    dw1, db1, dw2, db2, dw3, db3,
):  # fmt: skip
    """dL/dθ of mean ‖predictor(s') − target(s')‖² into the predictor's gradient views; returns
    the raw rewards scale·‖predictor − target‖²."""
    h1, h2, error = _three_layer(x, p_w1, p_b1, p_w2, p_b2, p_w3, p_b3)
    error -= _three_layer(x, t_w1, t_b1, t_w2, t_b2, t_w3, t_b3)[2]
    raw = _scaled_norms(error, np.float32(scale))
    error *= np.float32(2.0 / x.shape[0])
    _three_layer_backward(x, h1, h2, error, p_w2, p_w3, dw1, db1, dw2, db2, dw3, db3)
    return raw


@njit(cache=True, error_model="numpy")
def rnd_raw_intrinsic(
    next_states, table, mark, uniq, p_w1, p_b1, p_w2, p_b2, p_w3, p_b3, t_w1, t_b1, t_w2, t_b2, t_w3, t_b3, scale
):  # fmt: skip
    """``RND.raw_intrinsic``: scale·‖predictor(s') − target(s')‖², once per distinct s'."""
    x, slot = _distinct_rows(next_states, table, mark, uniq)
    _, _, error = _three_layer(x, p_w1, p_b1, p_w2, p_b2, p_w3, p_b3)
    error -= _three_layer(x, t_w1, t_b1, t_w2, t_b2, t_w3, t_b3)[2]
    return _scaled_norms(error, np.float32(scale))[slot]


# -- DQN ----------------------------------------------------------------------------------


@njit(cache=True, error_model="numpy")
def q_targets(rewards, next_states, done, features, action_mask, masked, w1, b1, w2, b2, w3, b3, gamma):
    """``targets.dqn_targets``: r + γ·max_{a' (available)} Q_θ'(s', a'); r after termination."""
    n = next_states.size
    _, _, q = _three_layer(features[next_states], w1, b1, w2, b2, w3, b3)
    y = np.empty(n)
    for i in range(n):
        best = -np.inf
        for a in range(q.shape[1]):
            if (not masked or action_mask[next_states[i], a]) and q[i, a] > best:
                best = q[i, a]
        live = not done[i] and best > -np.inf
        y[i] = np.float64(rewards[i]) + gamma * (np.float64(best) if live else 0.0)
    return y


@njit(cache=True, error_model="numpy")
def q_greedy_action(state, features, action_mask, masked, w1, b1, w2, b2, w3, b3):
    """The first action maximizing Q_θ(s, ·) (available ones if ``masked``; −1 if none)."""
    _, _, q = _three_layer(features[state : state + 1], w1, b1, w2, b2, w3, b3)
    best, action = -np.inf, -1
    for a in range(q.shape[1]):
        if (not masked or action_mask[state, a]) and (action < 0 or q[0, a] > best):
            best, action = q[0, a], a
    return action


# -- NoisyNet ---------------------------------------------------------------------------------


@njit(cache=True, error_model="numpy")
def build_noisy_layer(e_out, e_in, sigma_w, mu_w, w, sigma_b, mu_b, b):
    """w = (ε_out ⊗ ε_in)⊙σ_w + μ_w and b = σ_b⊙ε_out + μ_b, in NumPy's float32 operation order."""
    for i in range(w.shape[0]):
        for j in range(w.shape[1]):
            w[i, j] = (e_out[i] * e_in[j]) * sigma_w[i, j] + mu_w[i, j]
        b[i] = sigma_b[i] * e_out[i] + mu_b[i]


@njit(cache=True, error_model="numpy")
def _noisy_layer_gradients(dw, db, e_in, e_out, d_mu, d_mu_b, d_sigma, d_sigma_b):
    """dμ = dW, dσ = dW ⊙ (ε_out ⊗ ε_in), dμ_b = db, dσ_b = db ⊙ ε_out of a noisy layer."""
    _put(d_mu, dw)
    for i in range(dw.shape[0]):
        d_mu_b[i] = db[i]
        d_sigma_b[i] = db[i] * e_out[i]
        for j in range(dw.shape[1]):
            d_sigma[i, j] = dw[i, j] * (e_out[i] * e_in[j])


@njit(cache=True, error_model="numpy")
def noisy_gradients(
    x, columns, y, scale, w1, b1, w2, b2, w3, b3, e_in1, e_out1, e_in2, e_out2, e_in3, e_out3,
    d_mu1, d_mu_b1, d_sigma1, d_sigma_b1, d_mu2, d_mu_b2, d_sigma2, d_sigma_b2,
    d_mu3, d_mu_b3, d_sigma3, d_sigma_b3,
):  # fmt: skip
    """:func:`regression_gradients` of three noisy layers under their current noise sample."""
    dw1, dw2, dw3 = np.empty_like(w1), np.empty_like(w2), np.empty_like(w3)
    db1, db2, db3 = np.empty_like(b1), np.empty_like(b2), np.empty_like(b3)
    stats = regression_gradients(x, columns, y, scale, w1, b1, w2, b2, w3, b3, dw1, db1, dw2, db2, dw3, db3)
    _noisy_layer_gradients(dw1, db1, e_in1, e_out1, d_mu1, d_mu_b1, d_sigma1, d_sigma_b1)
    _noisy_layer_gradients(dw2, db2, e_in2, e_out2, d_mu2, d_mu_b2, d_sigma2, d_sigma_b2)
    _noisy_layer_gradients(dw3, db3, e_in3, e_out3, d_mu3, d_mu_b3, d_sigma3, d_sigma_b3)
    return stats


@njit(cache=True, error_model="numpy")
def outcome_transitions(roots, state_ptr, pair_ptr, pair_action, out_next):
    """(s, a, s') of every outcome of every action of ``roots``, in ``model.successors``' order."""
    total = 0
    for s in roots:
        total += pair_ptr[state_ptr[s + 1]] - pair_ptr[state_ptr[s]]
    states = np.empty(total, np.int64)
    actions = np.empty(total, np.int64)
    nexts = np.empty(total, np.int64)
    k = 0
    for s in roots:
        for p in range(state_ptr[s], state_ptr[s + 1]):
            for o in range(pair_ptr[p], pair_ptr[p + 1]):
                states[k], actions[k], nexts[k] = s, pair_action[p], out_next[o]
                k += 1
    return states, actions, nexts
