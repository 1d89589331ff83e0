"""Native CPU inference of :class:`crowdrl.predict.gst.GST` (C++ extension ``csrc/gst.cpp``).

The torch forward pass at B = 1 is bound by a few hundred small kernels; the extension runs the
whole eval-mode forward (spatial transformer on every observed step, LSTM, recursive decoding
with mu fed back) of each scene in one call, parallel over scenes with ``at::parallel_for``
(follows ``torch.set_num_threads``). It computes the same function as ``GST.forward`` for
``sampling=False`` and the default attention mask (float32 to ~1e-6, float64 to ~1e-13); the
masks ``rel`` / ``pred_mask`` are read as booleans (nonzero = valid). No autograd.

``GST.forward`` dispatches here by itself (``GST.backend``: ``"auto"`` | ``"torch"`` |
``"native"``) for CPU float32 / float64 inference (eval mode, grad disabled, ``sampling=False``,
``att_mask=None``). The extension is built on first use (see :mod:`crowdrl._native`);
``CROWDRL_GST_NATIVE=0`` disables it.

The weights are packed once (matrices transposed to [in, out], LSTM biases summed) and cached on
the module; the cache key holds each parameter's identity, storage pointer and autograd version
counter, so optimizer steps, ``load_state_dict``, ``.to()`` and in-place updates under
``torch.no_grad()`` all invalidate it. In-place writes through ``param.data`` bypass version
counters: call :func:`clear_cache` after those.
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import Tensor, nn

from crowdrl._native import NativeExtension, simd_cflags

__all__ = ["EXT", "clear_cache", "gst_forward_native", "native_available", "native_error",
           "packed_weights"]

_SOURCE = Path(__file__).resolve().parent / "csrc" / "gst.cpp"
# -fopenmp: at::parallel_for is inline and uses OpenMP (torch's own libgomp at run time). FMA
# contraction is allowed (tolerance-level rounding only); no -ffast-math, no -march=native (the
# hot code is compiled per ISA level with target_clones instead; the vector width follows the
# CPU, see simd_cflags).
EXT = NativeExtension(
    "gst", [_SOURCE], lambda: torch.ops.crowdrl_gst.forward,
    extra_cflags=["-O3", "-fopenmp", "-Wno-psabi", *simd_cflags()], extra_ldflags=["-fopenmp"],
    what="native GST backend",
)
_CACHE_ATTR = "_gst_native_cache"

native_error: str | None
"""Why the native backend is unavailable (None while it is, or before the first attempt)."""


__getattr__ = EXT.module_getattr(__name__)


native_available = EXT.available  # builds on the first call; never raises


def _raw_params(model: nn.Module) -> list[Tensor]:
    """The parameters the kernel reads, in its order (see ``packed_weights``)."""
    sp = model.gumbel_social_transformer
    out = [sp.node_embedding.weight, sp.node_embedding.bias]
    for ly in sp.node_encoder_layers:
        out += [ly.norm_node.weight, ly.norm_node.bias, ly.self_attn.in_proj_weight,
                ly.self_attn.in_proj_bias, ly.self_attn.out_proj.weight,
                ly.self_attn.out_proj.bias, ly.norm1_node.weight, ly.norm1_node.bias,
                ly.linear1.weight, ly.linear1.bias, ly.linear2.weight, ly.linear2.bias]
    lstm = model.lstm
    out += [lstm.weight_ih_l0, lstm.weight_hh_l0, lstm.bias_ih_l0, lstm.bias_hh_l0,
            model.hidden2pos.weight, model.hidden2pos.bias]
    return out


def _key(params: list[Tensor]) -> tuple | None:
    try:
        return tuple((id(p), p.data_ptr(), p._version) for p in params)
    except RuntimeError:  # inference tensors have no version counter: never cache
        return None


def _pack(params: list[Tensor], n_layers: int) -> list[Tensor]:
    with torch.no_grad():
        def t(w: Tensor) -> Tensor:
            return w.detach().t().contiguous()

        def c(w: Tensor) -> Tensor:
            return w.detach().contiguous().clone()

        emb_w, emb_b = params[0], params[1]
        out = [t(emb_w), c(emb_b)]
        for i in range(n_layers):
            q = params[2 + 12 * i: 14 + 12 * i]
            out += [c(q[0]), c(q[1]), t(q[2]), c(q[3]), t(q[4]), c(q[5]), c(q[6]), c(q[7]),
                    t(q[8]), c(q[9]), t(q[10]), c(q[11])]
        wih, whh, bih, bhh, hw, hb = params[2 + 12 * n_layers:]
        out += [t(wih), t(whh), (bih.detach() + bhh.detach()).contiguous(), c(hw), c(hb)]
    return out


def packed_weights(model: nn.Module) -> list[Tensor]:
    """The kernel's weights (cached on ``model``; rebuilt when a parameter changed)."""
    params = _raw_params(model)
    key = _key(params)
    cached = getattr(model, _CACHE_ATTR, None)
    if key is not None and cached is not None and cached[0] == key:
        return cached[1]
    packed = _pack(params, len(model.gumbel_social_transformer.node_encoder_layers))
    if key is not None:
        object.__setattr__(model, _CACHE_ATTR, (key, packed))  # not a submodule / buffer
    return packed


def clear_cache(model: nn.Module) -> None:
    """Drop the packed weights of ``model`` (needed only after writes through ``param.data``)."""
    if hasattr(model, _CACHE_ATTR):
        object.__delattr__(model, _CACHE_ATTR)


def unsupported_reason(model: nn.Module, disp: Tensor, *, sampling: bool = False,
                       att_mask: Tensor | None = None) -> str | None:
    """Why this call cannot use the native backend (None: it can, if the extension builds)."""
    if disp.device.type != "cpu":
        return f"the native GST backend is CPU only (got {disp.device})"
    if disp.dtype not in (torch.float32, torch.float64):
        return f"the native GST backend needs float32 or float64 (got {disp.dtype})"
    wdtype = model.hidden2pos.weight.dtype
    if wdtype != disp.dtype or model.hidden2pos.weight.device.type != "cpu":
        return (f"the model's parameters ({wdtype}, {model.hidden2pos.weight.device}) do not "
                f"match the input ({disp.dtype}, cpu)")
    if model.training:
        return "the native GST backend is inference only (the model is in train mode)"
    if torch.is_grad_enabled():
        return "the native GST backend has no autograd (use torch.no_grad / inference_mode)"
    if sampling:
        return "the native GST backend does not sample (sampling=False only)"
    if att_mask is not None:
        return "the native GST backend supports the default attention mask only (att_mask=None)"
    return None


def gst_forward_native(model: nn.Module, disp: Tensor, rel: Tensor,
                       pred_mask: Tensor | None = None) -> tuple[Tensor, Tensor]:
    """``GST.forward(disp, rel, pred_mask=pred_mask)`` (eval, ``sampling=False``, default
    attention mask) computed by the C++ extension: params [B, N, K, 5], pred_mask [B, N] bool.

    Raises RuntimeError if the extension is unavailable (with the build error) or ValueError if
    the call is not supported (see :func:`unsupported_reason`).
    """
    reason = unsupported_reason(model, disp)
    if reason is not None:
        raise ValueError(reason)
    cfg = model.config
    if disp.dim() != 4 or disp.shape[-1] != 2 or disp.shape[1] != cfg.obs_len:
        raise ValueError(f"expected disp [B, M={cfg.obs_len}, N, 2], got {tuple(disp.shape)}")
    rel = rel.bool()
    pm = rel[:, -1] if pred_mask is None else pred_mask > 0
    return native_params(model, disp, rel, pm), pm


def native_params(model: nn.Module, disp: Tensor, rel: Tensor, pm: Tensor) -> Tensor:
    """The op call behind :func:`gst_forward_native` (no checks of the mode; ``rel`` / ``pm``
    bool). Used by ``GST.forward`` after its own dispatch checks."""
    op = EXT.require()
    cfg = model.config
    layers = model.gumbel_social_transformer.node_encoder_layers
    return op(disp.contiguous(), rel.contiguous(), pm.contiguous(), packed_weights(model),
              cfg.n_heads, len(layers), cfg.pred_len, float(layers[0].norm_node.eps))
