"""GST's inputs and outputs on the env's history windows (the CrowdNav++ wrapper path, gst.md
§5, §2.5): the displacement-valid mask, the observed displacements, and the absolute
predictions decoded from the network's per-step Gaussians (`predict_positions`)."""

from __future__ import annotations

import torch
from torch import Tensor

from crowdrl.predict.gst import GST

__all__ = ["build_rel_mask", "cumulative_stats", "observed_displacements", "predict_positions"]


def build_rel_mask(visible: Tensor, mask_quirk: bool = False) -> Tensor:
    """Displacement-valid mask [B, M, N] (bool) from visibility [B, M, N].

    Intended: ``rel_0 = m_0``, ``rel_t = m_{t-1} m_t``. With ``mask_quirk`` the CrowdNav++
    wrapper's form ``[m_0, m_0 m_last, m_1 m_last, ..., m_{M-2} m_last]`` (which treats a
    displacement into an unseen step as valid); both agree at the last step.
    """
    vis = visible.bool()
    tail = vis[:, -1:] if mask_quirk else vis[:, 1:]
    return torch.cat((vis[:, :1], vis[:, :-1] & tail), dim=1)


def observed_displacements(positions: Tensor, rel: Tensor) -> Tensor:
    """``d_t = p_t - p_{t-1}`` with ``d_0 = 0``, zeroed where ``rel`` is False: [B, M, N, 2]."""
    d = torch.cat((torch.zeros_like(positions[:, :1]), positions.diff(dim=1)), dim=1)
    return torch.where(rel.unsqueeze(-1), d, torch.zeros_like(d))


def cumulative_stats(params: Tensor) -> Tensor:
    """Cumulative (Sx, Sy, R) [..., K, 3] of independent per-step Gaussians ``params`` [..., K, 5].

    ``Sx_k = sqrt(sum_{j<=k} sx_j^2)``, ``Sy_k`` likewise, ``R_k = sum rho sx sy / (Sx Sy)``.
    """
    sx, sy, rho = params[..., 2], params[..., 3], params[..., 4]
    big_sx = (sx * sx).cumsum(-1).sqrt()
    big_sy = (sy * sy).cumsum(-1).sqrt()
    r = (rho * sx * sy).cumsum(-1) / (big_sx * big_sy)
    return torch.stack((big_sx, big_sy, r), dim=-1)


def predict_positions(
    model: GST, positions: Tensor, visible: Tensor, *, mask_quirk: bool = False,
    with_stats: bool = True,
) -> tuple[Tensor, Tensor, Tensor | None]:
    """Absolute predictions of the CrowdNav++ wrapper path (mean decoding, ``sampling=False``).

    Args:
        model: a GST; its train/eval mode and the grad mode are the caller's (the env wrapper
            ``GSTPredictor`` uses eval + no_grad).
        positions: [B, M, N, 2] absolute positions, oldest first (entries where not visible are
            ignored except under ``mask_quirk``, which reads them as the reference does).
        visible: [B, M, N] bool detections.
        mask_quirk: reproduce the reference wrapper's input-mask quirk (see ``build_rel_mask``).
        with_stats: also return the cumulative uncertainty (the env does not need it).

    Returns:
        pred_pos [B, N, K, 2]: ``p_last + cumsum(mu)``; where pred_mask is False it is filled with
            the last history position ``positions[:, -1]`` (the reference writes -999 there;
            consumers must use pred_mask).
        pred_mask [B, N] bool: seen at both of the last two observed steps.
        stats [B, N, K, 3]: cumulative (Sx, Sy, R), unmasked as in the reference (None without
            ``with_stats``).
    """
    if positions.dim() != 4 or positions.shape[-1] != 2 or visible.shape != positions.shape[:-1]:
        raise ValueError(
            f"expected positions [B, M, N, 2] and visible [B, M, N], got "
            f"{tuple(positions.shape)} and {tuple(visible.shape)}"
        )
    dtype = model.hidden2pos.weight.dtype
    rel = build_rel_mask(visible, mask_quirk)
    disp = observed_displacements(positions, rel).to(dtype)
    params, pred_mask = model(disp, rel)
    last = positions[:, -1].unsqueeze(2)  # [B, N, 1, 2]
    pred = last + params[..., :2].to(positions.dtype).cumsum(dim=2)
    pred = torch.where(pred_mask[:, :, None, None], pred, last.expand_as(pred))
    return pred, pred_mask, cumulative_stats(params) if with_stats else None
