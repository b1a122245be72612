"""Mish (Misra, 2019), the activation of every ExICL network, computed with one ``exp``.

``torch.nn.Mish`` is the same function, but its CPU kernel (torch 2.13 CPU build) was
the largest single cost in a profile of the planner (13.6 s of 75 s). The form below
takes 1.7-2x less time per forward and backward pass, which makes guided sampling
about 1.1x and the 100-episode planner evaluation about 1.2x faster; a training step
does not change (``results/mish_speed.md``, ``results/planner_speed/``). With ``n = exp(x)``:

    mish(x) = x * tanh(softplus(x)) = x * n (n + 2) / (n (n + 2) + 2)

and ``mish'(x) = t + x (1 - t^2) sigmoid(x)`` with ``t = tanh(softplus(x))``.
``x`` is clamped at 20 inside ``exp`` only (t is 1 in float32 beyond that). The
module has no parameters, so checkpoints written with ``torch.nn.Mish`` load
unchanged; outputs agree with it to float32 rounding (``tests/test_activations.py``).
"""

from __future__ import annotations

import torch
from torch import nn
from torch.autograd.function import once_differentiable

_EXP_CLAMP = 20.0  # beyond this, tanh(softplus(x)) == 1 in float32


class _MishFunction(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x: torch.Tensor) -> torch.Tensor:
        n = torch.exp(x.clamp(max=_EXP_CLAMP))
        m = n * (n + 2)
        t = m / (m + 2)  # tanh(softplus(x))
        ctx.save_for_backward(x, n, t)
        return x * t

    @staticmethod
    @once_differentiable  # the guide needs first derivatives only
    def backward(ctx, grad_output: torch.Tensor) -> torch.Tensor:
        x, n, t = ctx.saved_tensors
        sigmoid = n / (1 + n)
        return grad_output * (t + x * (1 - t * t) * sigmoid)


def mish(x: torch.Tensor) -> torch.Tensor:
    """``x * tanh(softplus(x))`` elementwise."""
    return _MishFunction.apply(x)


class Mish(nn.Module):
    """Drop-in for ``torch.nn.Mish``, faster on CPU."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return mish(x)
