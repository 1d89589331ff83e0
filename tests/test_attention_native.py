"""The native ragged HH attention (crowdrl/policies/csrc/attention.cpp) against PackedAttention."""

from __future__ import annotations

import pytest
import torch

from crowdrl.policies import attention
from crowdrl.policies.attention import RaggedAttention, packed_attention

pytestmark = pytest.mark.skipif(not attention.EXT.available(),
                                reason=f"native attention unavailable: {attention.EXT.error}")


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


def test_ragged_attention_gradcheck() -> None:
    qkv, rows, cols, valid = _case(torch.float64, P=12, h=2, N=5, d=3)
    counts = valid.sum(1)
    offsets = torch.cat([torch.zeros(1, dtype=torch.long), counts.cumsum(0)])
    x = qkv.requires_grad_()
    assert torch.autograd.gradcheck(lambda t: RaggedAttention.apply(t, offsets, 0.7), (x,))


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


def test_ragged_attention_rejects_bad_offsets() -> None:
    ops = attention.EXT.require()
    qkv = torch.randn(5, 3, 2, 4)
    with pytest.raises(RuntimeError, match="end at the row count 5"):
        ops.forward(qkv, torch.tensor([0, 2, 4]), 0.5, False)
    with pytest.raises(RuntimeError, match="nondecreasing"):
        ops.forward(qkv, torch.tensor([0, 3, 2, 5]), 0.5, False)
    with pytest.raises(RuntimeError, match="qkv must be"):
        ops.forward(torch.randn(5, 2, 2, 4), torch.tensor([0, 5]), 0.5, False)


def test_torch_backend_switch(monkeypatch: pytest.MonkeyPatch) -> None:
    """CROWDRL_ATTN_NATIVE=0 selects PackedAttention (the torch path)."""
    qkv, rows, cols, valid = _case(torch.float32)
    x = qkv.clone().requires_grad_()
    monkeypatch.setenv("CROWDRL_ATTN_NATIVE", "0")
    z = packed_attention(x, rows, cols, valid)
    assert z.grad_fn is not None and "PackedAttention" in type(z.grad_fn).__name__
    monkeypatch.delenv("CROWDRL_ATTN_NATIVE")
    z = packed_attention(x, rows, cols, valid)
    assert "RaggedAttention" in type(z.grad_fn).__name__
