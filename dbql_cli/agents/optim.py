"""A lean Adam step for tiny networks: ``torch.optim.Adam.step`` without its Python overhead.

For a 2 × 64 MLP, the tensor arithmetic of one Adam step takes a few dozen microseconds,
but ``Optimizer.step`` spends ~0.3 ms around it (profiler hooks, grouping tensors by
device and dtype, per-parameter state lookups, one ``.item()`` per step counter), a
quarter of a DBQL learning step. :func:`adam_step` issues exactly the ``torch._foreach_*``
calls of torch's own multi-tensor implementation (``torch/optim/adam.py``,
``_multi_tensor_adam``, non-capturable branch) on the same tensors with the same scalars,
so the parameters and the optimizer's ``state_dict`` are bit-for-bit those of
``optimizer.step()`` (tested in tests/test_agents_optim.py). Configurations outside the
plain case (amsgrad, weight decay, maximize, tensor lr, missing grads, a first step that
initializes the state) go through ``optimizer.step()`` itself.
"""

from __future__ import annotations

import torch

_ONE = torch.tensor(1.0)  # as torch wraps it once for CPU step counters


def _plain(group: dict) -> bool:
    return (
        not group["amsgrad"]
        and group["weight_decay"] == 0
        and not group["maximize"]
        and not group["capturable"]
        and not group["differentiable"]
        and not group.get("fused")
        and not group.get("decoupled_weight_decay", False)
        and isinstance(group["lr"], float)
        and all(isinstance(b, float) for b in group["betas"])
    )


@torch.no_grad()
def adam_step(optimizer: torch.optim.Adam) -> None:
    """``optimizer.step()``, bit-identical, faster for small CPU float32 networks."""
    for group in optimizer.param_groups:
        params = group["params"]
        states = [optimizer.state.get(p) for p in params]
        if (
            not _plain(group)
            or any(p.grad is None or not p.is_cpu or p.dtype != torch.float32 for p in params)
            or any(not s or "exp_avg" not in s for s in states)
        ):
            optimizer.step()  # the general case, and the first step (state initialization)
            return
    for group in optimizer.param_groups:
        params = group["params"]
        states = [optimizer.state[p] for p in params]
        grads = [p.grad for p in params]
        exp_avgs = [s["exp_avg"] for s in states]
        exp_avg_sqs = [s["exp_avg_sq"] for s in states]
        steps = [s["step"] for s in states]
        lr, eps = group["lr"], group["eps"]
        beta1, beta2 = group["betas"]
        torch._foreach_add_(steps, _ONE, alpha=1.0)
        torch._foreach_lerp_(exp_avgs, grads, 1 - beta1)
        torch._foreach_mul_(exp_avg_sqs, beta2)
        torch._foreach_addcmul_(exp_avg_sqs, grads, grads, 1 - beta2)
        step_values = [s.item() for s in steps]
        bias_correction1 = [1 - beta1**t for t in step_values]
        bias_correction2 = [1 - beta2**t for t in step_values]
        step_size = [(lr / bc) * -1 for bc in bias_correction1]
        bias_correction2_sqrt = [bc**0.5 for bc in bias_correction2]
        exp_avg_sq_sqrt = torch._foreach_sqrt(exp_avg_sqs)
        torch._foreach_div_(exp_avg_sq_sqrt, bias_correction2_sqrt)
        torch._foreach_add_(exp_avg_sq_sqrt, eps)
        torch._foreach_addcdiv_(params, exp_avgs, exp_avg_sq_sqrt, step_size)


class FlatParameters:
    """A module's parameters made views into one flat tensor (values unchanged), so that
    elementwise updates (Adam, the soft update) take one kernel per operation instead of
    one per tensor. Create it before anything keeps references to the parameters' old
    storage (NumPy views for acting, optimizers, deep copies)."""

    def __init__(self, module: torch.nn.Module) -> None:
        self.params = list(module.parameters())
        with torch.no_grad():
            self.flat = torch.cat([p.detach().reshape(-1) for p in self.params])
            offset = 0
            for p in self.params:
                p.data = self.flat[offset : offset + p.numel()].view_as(p)
                offset += p.numel()
        self._pointers = [p.data_ptr() for p in self.params]

    def intact(self) -> bool:
        """Still views of :attr:`flat` (``module.double()`` or a ``.data`` swap breaks it)?"""
        return [p.data_ptr() for p in self.params] == self._pointers  # ints: one list comparison


class _FlatState:
    """Adam's moments of flat parameters as flat tensors, with the per-parameter views
    that ``optimizer.state`` holds (so that ``state_dict`` keeps torch's format)."""

    def __init__(self, params: list[torch.Tensor], states: list[dict]) -> None:
        self.exp_avg, self.avg_views = self._flatten(params, [s["exp_avg"] for s in states])
        self.exp_avg_sq, self.sq_views = self._flatten(params, [s["exp_avg_sq"] for s in states])
        for s, avg, sq in zip(states, self.avg_views, self.sq_views, strict=True):
            s["exp_avg"], s["exp_avg_sq"] = avg, sq

    @staticmethod
    def _flatten(params: list[torch.Tensor], tensors: list[torch.Tensor]) -> tuple[torch.Tensor, list]:
        flat = torch.cat([t.reshape(-1) for t in tensors])
        views, offset = [], 0
        for p in params:
            views.append(flat[offset : offset + p.numel()].view_as(p))
            offset += p.numel()
        return flat, views

    def current(self, states: list[dict]) -> bool:
        """Still the tensors of ``optimizer.state`` (not replaced by ``load_state_dict``)?"""
        return all(
            s["exp_avg"] is a and s["exp_avg_sq"] is q
            for s, a, q in zip(states, self.avg_views, self.sq_views, strict=True)
        )


@torch.no_grad()
def flat_adam_step(optimizer: torch.optim.Adam, flat: FlatParameters) -> None:
    """:func:`adam_step` for parameters made flat by :class:`FlatParameters`: the same
    arithmetic, element by element, on one tensor per quantity (bit-identical to
    ``optimizer.step()``: CPU elementwise kernels give each element the same result
    wherever it sits in a tensor; tests/test_agents_optim.py checks it)."""
    params = optimizer.param_groups[0]["params"] if len(optimizer.param_groups) == 1 else []
    same = len(params) == len(flat.params) and all(a is b for a, b in zip(params, flat.params))
    if not same or flat.flat.dtype != torch.float32 or not flat.intact():
        adam_step(optimizer)
        return
    group = optimizer.param_groups[0]
    states = [optimizer.state.get(p) for p in params]
    if (
        not _plain(group)
        or any(p.grad is None for p in params)
        or any(not s or "exp_avg" not in s for s in states)
    ):
        optimizer.step()  # the general case, and the first step (state initialization)
        return
    moments = optimizer.__dict__.get("_dbql_flat")
    if moments is None or not moments.current(states):
        moments = optimizer.__dict__["_dbql_flat"] = _FlatState(params, states)
    grads = torch.cat([p.grad.reshape(-1) for p in params])
    lr, eps = group["lr"], group["eps"]
    beta1, beta2 = group["betas"]
    steps = [s["step"] for s in states]
    torch._foreach_add_(steps, _ONE, alpha=1.0)
    moments.exp_avg.lerp_(grads, 1 - beta1)
    moments.exp_avg_sq.mul_(beta2)
    moments.exp_avg_sq.addcmul_(grads, grads, value=1 - beta2)
    step = steps[0].item()  # all parameters share the count
    bias_correction1 = 1 - beta1**step
    bias_correction2 = 1 - beta2**step
    step_size = (lr / bias_correction1) * -1
    denom = moments.exp_avg_sq.sqrt()
    denom.div_(bias_correction2**0.5)
    denom.add_(eps)
    flat.flat.addcdiv_(moments.exp_avg, denom, value=step_size)


def zero_grad(params: list[torch.Tensor]) -> None:
    """``optimizer.zero_grad(set_to_none=True)`` without its profiler hook."""
    for p in params:
        p.grad = None


@torch.no_grad()
def fused_adam_step(optimizer: torch.optim.Adam) -> None:
    """``optimizer.step()`` of an Adam built with ``fused=True``, bit-identical: the two
    calls of torch's ``_fused_adam`` (``torch._foreach_add_`` on the step counters, then
    ``torch._fused_adam_``) on the same tensor lists with the same scalars (tested in
    tests/test_agents_optim.py), without
    ``Optimizer.step``'s ~0.15 ms of Python around a ~30 µs kernel (the curiosity
    modules make one step per 20 environment steps). Anything outside the plain case
    (amsgrad, weight decay, maximize, tensor lr or betas, grad scaling, missing grads, a
    first step that initializes the state) goes through ``optimizer.step()`` itself."""
    if (
        getattr(optimizer, "grad_scale", None) is not None
        or getattr(optimizer, "found_inf", None) is not None
    ):
        optimizer.step()
        return
    lists = []
    for group in optimizer.param_groups:
        params = group["params"]
        states = [optimizer.state.get(p) for p in params]
        plain = (
            group.get("fused")
            and not group["amsgrad"]
            and group["weight_decay"] == 0
            and not group["maximize"]
            and not group["differentiable"]
            and not group.get("decoupled_weight_decay", False)
            and isinstance(group["lr"], float)
            and all(isinstance(b, float) for b in group["betas"])
        )
        if (
            not plain
            or any(p.grad is None or not p.is_cpu or p.dtype != torch.float32 for p in params)
            or any(not s or "exp_avg" not in s for s in states)
        ):
            optimizer.step()  # the general case, and the first step (state initialization)
            return
        lists.append((group, params, states))
    for group, params, states in lists:
        steps = [s["step"] for s in states]
        beta1, beta2 = group["betas"]
        # torch adds the Python int 1; the counters hold integers, so adding the tensor 1.0
        # (torch's faster foreach overload, as in adam_step) gives the same values
        torch._foreach_add_(steps, _ONE, alpha=1.0)
        torch._fused_adam_(
            params,
            [p.grad for p in params],
            [s["exp_avg"] for s in states],
            [s["exp_avg_sq"] for s in states],
            [],
            steps,
            amsgrad=False,
            lr=group["lr"],
            beta1=beta1,
            beta2=beta2,
            weight_decay=group["weight_decay"],
            eps=group["eps"],
            maximize=False,
            grad_scale=None,
            found_inf=None,
        )
