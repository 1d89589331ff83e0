"""Masked multi-head attention over a few keys (HH Attn's human-human attention).

`F.scaled_dot_product_attention` on the CPU runs its flash kernel, built for long sequences:
with 20 humans per row its backward pass was half of a PPO minibatch step (small net, 960
sequences-steps per minibatch; `benchmarks/attention.py`). `SmallAttention` computes the same
softmax(q k^T / sqrt(d) + mask) v with batched matrix products on contiguous operands, forward
and backward written out, ~2.5x faster on the CPU there. On other devices the fused kernel is
used. Both compute the same function; they differ by float rounding (~1e-6), not bit for bit.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor


class SmallAttention(torch.autograd.Function):
    """``softmax(q k^T * scale, masked) v`` for ``[B, N, d]`` operands; ``masked`` ``[B', N]``
    (True = may be attended; every row needs at least one) broadcast over ``B = B' * heads``."""

    @staticmethod
    def forward(ctx, q: Tensor, k: Tensor, v: Tensor, valid: Tensor, scale: float) -> Tensor:
        B, N, _ = q.shape
        s = torch.bmm(q, k.transpose(1, 2).contiguous()).view(valid.shape[0], -1, N, N)
        s = s.mul_(scale).masked_fill_(~valid[:, None, None, :], float("-inf"))
        p = torch.softmax(s, -1).view(B, N, N)
        ctx.save_for_backward(q, k, v, p)
        ctx.scale = scale
        return torch.bmm(p, v)

    @staticmethod
    def backward(ctx, grad_out: Tensor):
        q, k, v, p = ctx.saved_tensors
        do = grad_out.contiguous()
        dv = torch.bmm(p.transpose(1, 2).contiguous(), do)
        dp = torch.bmm(do, v.transpose(1, 2).contiguous())
        ds = p * (dp - (dp * p).sum(-1, keepdim=True))
        ds.mul_(ctx.scale)
        dq = torch.bmm(ds, k)
        dk = torch.bmm(ds.transpose(1, 2).contiguous(), q)
        return dq, dk, dv, None, None


IMPLS = ("auto", "small", "sdpa")


def masked_attention(q: Tensor, k: Tensor, v: Tensor, valid: Tensor, impl: str = "auto") -> Tensor:
    """Multi-head attention ``[P, h, N, d]`` -> ``[P, h, N, d]`` with keys ``valid`` ``[P, N]``.

    ``impl="auto"``: `SmallAttention` on the CPU, `F.scaled_dot_product_attention` elsewhere
    (``"small"`` / ``"sdpa"`` force one, for tests and `benchmarks/attention.py`).
    """
    if impl not in IMPLS:
        raise ValueError(f"impl={impl!r} is not one of {IMPLS}")
    if impl == "sdpa" or (impl == "auto" and q.device.type != "cpu"):
        return F.scaled_dot_product_attention(q, k, v, attn_mask=valid[:, None, None, :])
    P, h, N, d = q.shape
    flat = [x.reshape(P * h, N, d) for x in (q, k, v)]
    return SmallAttention.apply(*flat, valid, 1.0 / math.sqrt(d)).view(P, h, N, d)
