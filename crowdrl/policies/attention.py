"""Masked multi-head attention over a few keys (HH Attn's human-human attention).

`F.scaled_dot_product_attention` on the CPU runs its flash kernel, built for long sequences:
with 20 humans per row its backward pass was half of a PPO minibatch step (small net, 960
sequences-steps per minibatch; `benchmarks/attention.py`). `SmallAttention` computes the same
softmax(q k^T / sqrt(d) + mask) v with batched matrix products on contiguous operands, forward
and backward written out, ~2.5x faster on the CPU there. On other devices the fused kernel is
used. Both compute the same function; they differ by float rounding (~1e-6), not bit for bit.

`PackedAttention` (HH Attn's packed CPU path) takes and returns only the detected humans' rows
and scatters / gathers them straight into the layout the products read: bit-identical to
padding the rows and calling `SmallAttention`, with ~2/3 less data movement (the padded
tensors' permute copies and their backward); the PPO update ~15% faster at the `cpu` preset.

`RaggedAttention` (the default of `packed_attention` on the CPU): the native kernel
``csrc/attention.cpp`` attends among each position's valid rows only, n^2 instead of N^2 score
entries per head, with no padded tensor at all. Same function as `PackedAttention`, not bit for
bit (float rounding ~1e-7 relative). ``CROWDRL_ATTN_NATIVE=0`` (or ``backend="torch"``) selects
`PackedAttention`.
"""

from __future__ import annotations

import math
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import Tensor

from crowdrl._native import NativeExtension, ops_namespace, simd_cflags

# -fopenmp: at::parallel_for is inline and uses OpenMP; no -ffast-math (see gst_native.py)
EXT = NativeExtension(
    "attn", [Path(__file__).resolve().parent / "csrc" / "attention.cpp"],
    ops_namespace("crowdrl_attn", "forward", "backward"),
    extra_cflags=["-O3", "-fopenmp", "-Wno-psabi", *simd_cflags()], extra_ldflags=["-fopenmp"],
    what="native HH-attention kernel")


def _attend(q: Tensor, k: Tensor, v: Tensor, valid: Tensor, scale: float) -> tuple[Tensor, Tensor]:
    """``(softmax(q k^T * scale, masked) v, the softmax)`` for ``[B, N, d]`` operands."""
    B, N, _ = q.shape
    s = torch.bmm(q, k.transpose(1, 2).contiguous()).view(valid.shape[0], -1, N, N)
    s = s.mul_(scale).masked_fill_(~valid[:, None, None, :], float("-inf"))
    p = torch.softmax(s, -1).view(B, N, N)
    return torch.bmm(p, v), p


def _attend_backward(q: Tensor, k: Tensor, v: Tensor, p: Tensor, do: Tensor, scale: float,
                     out: tuple[Tensor, Tensor, Tensor]) -> None:
    """Gradients of `_attend` w.r.t. (q, k, v), written into ``out`` (contiguous ``[B, N, d]``)."""
    gq, gk, gv = out
    torch.bmm(p.transpose(1, 2).contiguous(), do, out=gv)
    dp = torch.bmm(do, v.transpose(1, 2).contiguous())
    ds = p * (dp - (dp * p).sum(-1, keepdim=True))
    ds.mul_(scale)
    torch.bmm(ds, k, out=gq)
    torch.bmm(ds.transpose(1, 2).contiguous(), q, out=gk)


class SmallAttention(torch.autograd.Function):
    """``softmax(q k^T * scale, masked) v`` for ``[B, N, d]`` operands; ``masked`` ``[B', N]``
    (True = may be attended; every row needs at least one) broadcast over ``B = B' * heads``."""

    @staticmethod
    def forward(ctx, q: Tensor, k: Tensor, v: Tensor, valid: Tensor, scale: float) -> Tensor:
        z, p = _attend(q, k, v, valid, scale)
        ctx.save_for_backward(q, k, v, p)
        ctx.scale = scale
        return z

    @staticmethod
    def backward(ctx, grad_out: Tensor):
        q, k, v, p = ctx.saved_tensors
        grads = tuple(torch.empty_like(x) for x in (q, k, v))
        _attend_backward(q, k, v, p, grad_out.contiguous(), ctx.scale, grads)
        return *grads, None, None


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


class PackedAttention(torch.autograd.Function):
    """Multi-head attention over padded rows whose inputs and outputs are the packed rows only.

    ``qkv`` ``[R, 3, h, d]`` holds (q, k, v) of the R valid positions ``(rows[r], cols[r])`` of a
    ``[P, N]`` grid (``valid``, True at exactly those positions); the result is the attention
    output of those positions, ``[R, h * d]``. Forward and backward scatter the packed rows
    straight into (and gather them from) the ``[3, P * h, N, d]`` layout the batched products
    read, so no padded tensor is permuted or copied twice. Same arithmetic as `SmallAttention`
    on the scattered operands (the padded rows are zeros).
    """

    @staticmethod
    def forward(ctx, qkv: Tensor, rows: Tensor, cols: Tensor, valid: Tensor, scale: float
                ) -> Tensor:
        R, _, h, d = qkv.shape
        P, N = valid.shape
        dense = qkv.new_zeros(3, P, h, N, d)
        dense.permute(1, 3, 0, 2, 4).index_put_((rows, cols), qkv)
        q, k, v = (x.view(P * h, N, d) for x in dense.unbind(0))
        z, p = _attend(q, k, v, valid, scale)
        ctx.save_for_backward(dense, p, rows, cols)
        ctx.scale = scale
        return z.view(P, h, N, d).permute(0, 2, 1, 3)[rows, cols].reshape(R, h * d)

    @staticmethod
    def backward(ctx, grad_out: Tensor):
        dense, p, rows, cols = ctx.saved_tensors
        _, P, h, N, d = dense.shape
        q, k, v = (x.view(P * h, N, d) for x in dense.unbind(0))
        do = grad_out.new_zeros(P, h, N, d)
        do.permute(0, 2, 1, 3).index_put_((rows, cols), grad_out.view(-1, h, d))
        g = torch.empty_like(dense)
        _attend_backward(q, k, v, p, do.view(P * h, N, d), ctx.scale,
                         tuple(x.view(P * h, N, d) for x in g.unbind(0)))
        return g.permute(1, 3, 0, 2, 4)[rows, cols], None, None, None, None


class RaggedAttention(torch.autograd.Function):
    """`PackedAttention` by the native kernel: ``qkv`` ``[R, 3, h, d]`` holds the rows of P
    positions one after the other (position p: rows ``offsets[p] .. offsets[p + 1]``), which
    attend among themselves; returns ``[R, h * d]``."""

    @staticmethod
    def forward(ctx, qkv: Tensor, offsets: Tensor, scale: float) -> Tensor:
        R, _, h, d = qkv.shape
        save = ctx.needs_input_grad[0]  # keep the softmax weights for backward
        z, weights = EXT.require().forward(qkv.contiguous(), offsets, scale, save)
        ctx.save_for_backward(qkv, offsets, weights)
        ctx.scale = scale
        return z.view(R, h * d)

    @staticmethod
    def backward(ctx, grad_out: Tensor):
        qkv, offsets, weights = ctx.saved_tensors
        R, _, h, d = qkv.shape
        g = EXT.require().backward(qkv.contiguous(), offsets, weights,
                                   grad_out.contiguous().view(R, h, d), ctx.scale)
        return g, None, None


def packed_attention(qkv: Tensor, rows: Tensor, cols: Tensor, valid: Tensor,
                     backend: str | None = None) -> Tensor:
    """Attention among the valid rows of each position: ``[R, 3, h, d]`` packed (q, k, v) ->
    ``[R, h * d]`` (HH Attn's CPU path). The rows are ``valid``'s True entries in row-major
    order (as ``valid.nonzero()`` lists them), at ``(rows, cols)``.

    ``backend`` (`crowdrl._native.BACKENDS`; None = the process default, see
    ``CROWDRL_ATTN_NATIVE``): `RaggedAttention` where the native kernel applies (CPU, float32 /
    float64), else `PackedAttention`.
    """
    scale = 1.0 / math.sqrt(qkv.shape[-1])
    if EXT.applies(backend, qkv, grad_ok=True):
        counts = valid.sum(1)
        offsets = torch.zeros(counts.numel() + 1, dtype=torch.long, device=counts.device)
        torch.cumsum(counts, 0, out=offsets[1:])
        return RaggedAttention.apply(qkv, offsets, scale)
    return PackedAttention.apply(qkv, rows, cols, valid, scale)
