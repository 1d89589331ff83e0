"""The policies' native kernels against their torch twins: the ragged HH attention
(crowdrl/policies/csrc/attention.cpp) against PackedAttention, the GRU recurrence
(csrc/gru.cpp) against torch.gru_cell."""

from __future__ import annotations

import pytest
import torch

from crowdrl.policies import attention
from crowdrl.policies.attention import RaggedAttention, packed_attention
from crowdrl.policies.gru import GRU_EXT, GRURecurrence, ResetGRU

needs_attn = pytest.mark.skipif(not attention.EXT.available(),
                                reason=f"native attention unavailable: {attention.EXT.error}")
needs_gru = pytest.mark.skipif(not GRU_EXT.available(),
                               reason=f"native GRU unavailable: {GRU_EXT.error}")


def _case(dtype: torch.dtype, P: int = 40, h: int = 3, N: int = 9, d: int = 10, seed: int = 0,
          prefix: bool = True):
    """Packed (q, k, v) of P positions with 0..N valid rows each (every count, 0 and N
    included); head width 10 = one vector + a scalar tail on AVX2 and AVX-512."""
    g = torch.Generator().manual_seed(seed)
    if prefix:
        n = torch.arange(P) % (N + 1)
        valid = torch.arange(N) < n[:, None]
    else:  # any pattern: the rows of a position need not be its first ones
        valid = torch.rand(P, N, generator=g) < 0.5
    rows, cols = valid.nonzero(as_tuple=True)
    qkv = torch.randn(rows.numel(), 3, h, d, generator=g, dtype=dtype)
    return qkv, rows, cols, valid


@needs_attn
@pytest.mark.parametrize("prefix", [True, False])
@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_ragged_attention_is_packed_attention(dtype: torch.dtype, prefix: bool) -> None:
    """Values and gradients equal the padded-grid attention's (PackedAttention) at float
    rounding, positions with no valid row included."""
    qkv, rows, cols, valid = _case(dtype, prefix=prefix)
    w = torch.randn(rows.numel(), qkv.shape[2] * qkv.shape[3], dtype=dtype)
    out = {}
    for backend in ("torch", "native"):
        x = qkv.clone().requires_grad_()
        z = packed_attention(x, rows, cols, valid, backend=backend)
        (gx,) = torch.autograd.grad((z * w).sum(), x)
        out[backend] = (z.detach(), gx)
    tol = {"atol": 1e-12, "rtol": 1e-10} if dtype == torch.float64 else {"atol": 2e-6,
                                                                          "rtol": 1e-5}
    torch.testing.assert_close(out["native"][0], out["torch"][0], **tol)
    torch.testing.assert_close(out["native"][1], out["torch"][1], **tol)
    # without grad: the same output, no weights kept
    with torch.no_grad():
        z = packed_attention(qkv, rows, cols, valid, backend="native")
    assert torch.equal(z, out["native"][0])


@needs_attn
def test_ragged_attention_gradcheck() -> None:
    qkv, rows, cols, valid = _case(torch.float64, P=12, h=2, N=5, d=3)
    counts = valid.sum(1)
    offsets = torch.cat([torch.zeros(1, dtype=torch.long), counts.cumsum(0)])
    x = qkv.requires_grad_()
    assert torch.autograd.gradcheck(lambda t: RaggedAttention.apply(t, offsets, 0.7), (x,))


@needs_attn
def test_ragged_attention_does_not_depend_on_the_thread_count() -> None:
    qkv, rows, cols, valid = _case(torch.float32, P=700, h=4, N=20, d=16, seed=3)
    w = torch.randn(rows.numel(), 64)
    res = []
    threads = torch.get_num_threads()
    try:
        for n in (1, 2):
            torch.set_num_threads(n)
            x = qkv.clone().requires_grad_()
            z = packed_attention(x, rows, cols, valid, backend="native")
            (gx,) = torch.autograd.grad((z * w).sum(), x)
            res.append((z.detach(), gx))
    finally:
        torch.set_num_threads(threads)
    assert torch.equal(res[0][0], res[1][0]) and torch.equal(res[0][1], res[1][1])


@needs_attn
def test_ragged_attention_rejects_bad_offsets() -> None:
    ops = attention.EXT.require()
    qkv = torch.randn(5, 3, 2, 4)
    with pytest.raises(RuntimeError, match="end at the row count 5"):
        ops.forward(qkv, torch.tensor([0, 2, 4]), 0.5, False)
    with pytest.raises(RuntimeError, match="nondecreasing"):
        ops.forward(qkv, torch.tensor([0, 3, 2, 5]), 0.5, False)
    with pytest.raises(RuntimeError, match="qkv must be"):
        ops.forward(torch.randn(5, 2, 2, 4), torch.tensor([0, 5]), 0.5, False)


@needs_attn
def test_attention_torch_backend_switch(monkeypatch: pytest.MonkeyPatch) -> None:
    """CROWDRL_ATTN_NATIVE=0 selects PackedAttention (the torch path)."""
    qkv, rows, cols, valid = _case(torch.float32)
    x = qkv.clone().requires_grad_()
    monkeypatch.setenv("CROWDRL_ATTN_NATIVE", "0")
    z = packed_attention(x, rows, cols, valid)
    assert z.grad_fn is not None and "PackedAttention" in type(z.grad_fn).__name__
    monkeypatch.delenv("CROWDRL_ATTN_NATIVE")
    z = packed_attention(x, rows, cols, valid)
    assert "RaggedAttention" in type(z.grad_fn).__name__


def _gru_case(dtype: torch.dtype, S: tuple[int, ...] = (4,), H: int = 12, seed: int = 0):
    """A GRU with non-trivial biases, inputs [M, T, *S, I], h0 and resets at random steps
    (H = 12: one float64 AVX2 vector... and a tail; every width has a scalar tail)."""
    torch.manual_seed(seed)
    gru = ResetGRU(5, H).to(dtype)
    with torch.no_grad():
        for p in gru.parameters():
            p.add_(0.3 * torch.randn_like(p))
    M, T = 3, 7
    x = torch.randn(M, T, *S, 5, dtype=dtype)
    h0 = torch.randn(M, *S, H, dtype=dtype)
    is_init = torch.rand(M, T) < 0.3
    is_init[0, 0] = is_init[1, 3] = True
    return gru, x, h0, is_init


@needs_gru
@pytest.mark.parametrize("S", [(), (4,), (2, 3)])
@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_native_gru_is_gru_cell(dtype: torch.dtype, S: tuple[int, ...]) -> None:
    """Hidden states and the gradients of inputs, h0 and every parameter equal the
    torch.gru_cell recurrence's at float rounding, resets included."""
    gru, x, h0, is_init = _gru_case(dtype, S)
    w = torch.randn(*x.shape[:-1], gru.hidden_size, dtype=dtype)
    out = {}
    for backend in ("torch", "native"):
        gru.backend = backend
        xs, hs = x.clone().requires_grad_(), h0.clone().requires_grad_()
        y = gru(xs, hs, is_init)
        grads = torch.autograd.grad((y * w).sum(), [xs, hs, *gru.parameters()])
        out[backend] = (y.detach(), grads)
    tol = {"atol": 1e-12, "rtol": 1e-10} if dtype == torch.float64 else {"atol": 1e-5,
                                                                          "rtol": 1e-4}
    torch.testing.assert_close(out["native"][0], out["torch"][0], **tol)
    for a, b in zip(out["native"][1], out["torch"][1], strict=True):
        torch.testing.assert_close(a, b, **tol)
    # a reset step forgets h0: the gradient of h0 for a row reset at t = 0 is exactly 0
    assert out["native"][1][1][0].abs().max() == 0
    with torch.no_grad():
        gru.backend = "native"
        assert torch.equal(gru(x, h0, is_init), out["native"][0])


@needs_gru
def test_native_gru_gradcheck() -> None:
    gru, x, h0, is_init = _gru_case(torch.float64, (2,), H=3)
    gi = torch.nn.functional.linear(x, gru.gru.weight_ih_l0, gru.gru.bias_ih_l0)
    gi = gi.reshape(3, 7, 2, 9).detach().requires_grad_()
    keep = (~is_init).double()
    args = (gi, h0.detach().requires_grad_(), keep,
            gru.gru.weight_hh_l0.detach().requires_grad_(),
            gru.gru.bias_hh_l0.detach().requires_grad_())
    assert torch.autograd.gradcheck(GRURecurrence.apply, args)


@needs_gru
def test_native_gru_torch_switch_and_bad_input(monkeypatch: pytest.MonkeyPatch) -> None:
    gru, x, h0, is_init = _gru_case(torch.float32)
    monkeypatch.setenv("CROWDRL_GRU_NATIVE", "0")
    y = gru(x.requires_grad_(), h0, is_init)
    assert "Stack" in type(y.grad_fn).__name__  # the gru_cell loop
    monkeypatch.delenv("CROWDRL_GRU_NATIVE")
    y = gru(x, h0, is_init)
    assert "GRURecurrence" in type(y.grad_fn.next_functions[0][0]).__name__
    ops = GRU_EXT.require()
    g = gru.gru
    with pytest.raises(RuntimeError, match="h0 has shape"):
        ops.forward(torch.zeros(3, 7, 4, 36), torch.zeros(3, 5, 12), torch.ones(3, 7),
                    g.weight_hh_l0.detach(), g.bias_hh_l0.detach(), False)
