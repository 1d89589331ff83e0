"""The GRU of the policies' trunks, with resets where an episode starts (`ResetGRU`), and its
native recurrence kernel (``csrc/gru.cpp``, `GRU_EXT`) with its autograd Function."""

from __future__ import annotations

from pathlib import Path

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from crowdrl._native import NativeExtension, ops_namespace, simd_cflags


def is_batched(x: Tensor) -> bool:
    """True under functorch vmap, where data-dependent shapes and custom ops do not apply."""
    try:
        return bool(torch._C._functorch.is_batchedtensor(x))
    except AttributeError:  # pragma: no cover
        return False


# the GRU recurrence kernel (csrc/gru.cpp); -fopenmp for at::parallel_for, no -ffast-math
GRU_EXT = NativeExtension(
    "gru", [Path(__file__).resolve().parent / "csrc" / "gru.cpp"],
    ops_namespace("crowdrl_gru", "forward", "backward"),
    extra_cflags=["-O3", "-fopenmp", "-Wno-psabi", *simd_cflags()], extra_ldflags=["-fopenmp"],
    what="native GRU recurrence")


class GRURecurrence(torch.autograd.Function):
    """The native GRU recurrence: ``gi`` ``[M, T, S, 3H]`` (the input projections of every
    step), ``h0`` ``[M, S, H]``, ``keep`` ``[M, T]`` (0 = reset before the step) ->
    hidden states ``[M, T, S, H]``; W_hh's and b_hh's gradients in one product each."""

    @staticmethod
    def forward(ctx, gi: Tensor, h0: Tensor, keep: Tensor, w_hh: Tensor, b_hh: Tensor
                ) -> Tensor:
        save = any(ctx.needs_input_grad)
        hs, gates = GRU_EXT.require().forward(gi, h0, keep, w_hh, b_hh, save)
        ctx.save_for_backward(h0, keep, hs, gates, w_hh)
        return hs

    @staticmethod
    def backward(ctx, grad_hs: Tensor):
        h0, keep, hs, gates, w_hh = ctx.saved_tensors
        dgi, dgh, dh0, hp = GRU_EXT.require().backward(grad_hs.contiguous(), h0, keep, hs,
                                                       gates, w_hh)
        H = hs.shape[-1]
        dgh = dgh.view(-1, 3 * H)
        return dgi, dh0, None, dgh.t() @ hp.view(-1, H), dgh.sum(0)


class ResetGRU(nn.Module):
    """A one-layer GRU stepped over ``T`` with a hidden-state reset at ``is_init`` steps.

    Parameters live in an ``nn.GRU`` (orthogonal weights, zero biases as in the reference's
    `RNNBase`); the recurrence is stepped by hand so that resets can happen at any step for any
    row: on the CPU by the native kernel `GRURecurrence` (``backend``: `crowdrl._native.BACKENDS`,
    None = the process default, ``CROWDRL_GRU_NATIVE=0`` = torch), else with `torch.gru_cell`
    (nn.GRU's math). Both compute the same function (float rounding differs). The same code
    serves the single-step (``T = 1``) and the sequence mode, so both give the same numbers.
    """

    def __init__(self, input_size: int, hidden_size: int, backend: str | None = None) -> None:
        super().__init__()
        self.gru = nn.GRU(input_size, hidden_size)
        for name, param in self.gru.named_parameters():
            if "bias" in name:
                nn.init.zeros_(param)
            else:
                nn.init.orthogonal_(param)
        self.hidden_size = hidden_size
        self.backend = backend

    def forward(self, x: Tensor, h0: Tensor, is_init: Tensor) -> Tensor:
        """Run the GRU.

        Args:
            x: inputs ``[M, T, *S, in]`` (``S``: extra per-row dims, e.g. the humans of DS-RNN).
            h0: hidden state before step 0, ``[M, *S, H]``.
            is_init: ``[M, T]`` bool; the hidden state is zeroed before step ``t`` where True.

        Returns:
            hidden states after every step, ``[M, T, *S, H]`` (for one layer = the outputs).
        """
        H, I = self.hidden_size, x.shape[-1]
        g = self.gru
        if GRU_EXT.applies(self.backend, x, h0, grad_ok=True) and not is_batched(x):
            M, T = x.shape[:2]
            gi = F.linear(x, g.weight_ih_l0, g.bias_ih_l0).reshape(M, T, -1, 3 * H)
            keep = (~is_init).to(x.dtype)
            hs = GRURecurrence.apply(gi, h0.reshape(M, -1, H).contiguous(), keep.contiguous(),
                                     g.weight_hh_l0, g.bias_hh_l0)
            return hs.view(*x.shape[:-1], H)
        # unbind (not x[:, t]) so that the backward is one stack, not a zero-filled full-size
        # gradient per step; torch.gru_cell runs the gates in C++ (the same ops as nn.GRU)
        xs = x.unbind(1)
        keep = (~is_init).to(x.dtype).reshape(*is_init.shape, *([1] * (h0.dim() - 1)))
        keep = keep.unbind(1)
        h = h0
        outs = []
        for t in range(len(xs)):
            h = torch.gru_cell(
                xs[t].reshape(-1, I),
                (h * keep[t]).reshape(-1, H),
                g.weight_ih_l0,
                g.weight_hh_l0,
                g.bias_ih_l0,
                g.bias_hh_l0,
            ).view(h0.shape)
            outs.append(h)
        return torch.stack(outs, 1)
