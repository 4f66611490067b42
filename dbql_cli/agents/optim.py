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


def zero_grad(params: list[torch.Tensor]) -> None:
    """``optimizer.zero_grad(set_to_none=True)`` without its profiler hook."""
    for p in params:
        p.grad = None
