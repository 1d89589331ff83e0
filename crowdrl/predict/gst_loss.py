"""GST's training objectives (gst.md §3): the bivariate Gaussian NLL of the true displacements
and the position error of the mean prediction, averaged per scene over the valid humans."""

from __future__ import annotations

import torch
from torch import Tensor

__all__ = ["gst_nll_loss", "gst_position_error"]


def _scene_mean(values: Tensor, mask: Tensor) -> Tensor:
    """Loss reduction shared by the GST objectives: each scene's mean of ``values`` over its
    ``mask`` [B, ...], then the mean over scenes with at least one valid entry (0 if none)."""
    maskf = mask.to(values.dtype)
    count = maskf.flatten(1).sum(1)
    per_scene = (values * maskf).flatten(1).sum(1) / count.clamp_min(1.0)
    has_valid = (count > 0).to(values.dtype)
    return (per_scene * has_valid).sum() / has_valid.sum().clamp_min(1.0)


def gst_nll_loss(outputs: Tensor, target_disp: Tensor, loss_mask: Tensor) -> Tensor:
    """Masked bivariate Gaussian NLL of per-step displacements (ln 2*pi omitted).

    outputs [B, N, K, 5] (``GST.forward`` params), target_disp [B, N, K, 2], loss_mask [B, N, K]
    (``pred_mask[n] * rel[n, obs_len + k]``). Masked entries are evaluated with mu = rho = d = 0,
    sigma = 1 (no NaN from garbage). Per scene ``sum M L / sum M``, then the mean over scenes with
    at least one valid entry (0 if none).
    """
    mask = loss_mask.bool()
    m2 = mask.unsqueeze(-1)
    zeros2 = torch.zeros_like(target_disp)
    mu = torch.where(m2, outputs[..., :2], zeros2)
    d = torch.where(m2, target_disp, zeros2)
    sigma = torch.where(m2, outputs[..., 2:4], torch.ones_like(target_disp))
    rho = torch.where(mask, outputs[..., 4], torch.zeros_like(outputs[..., 4]))
    z = (d - mu) / sigma
    zx, zy = z[..., 0], z[..., 1]
    one_m_r2 = 1.0 - rho * rho
    nll = (sigma.log().sum(-1) + 0.5 * one_m_r2.log()
           + (zx * zx - 2.0 * rho * zx * zy + zy * zy) / (2.0 * one_m_r2))
    return _scene_mean(nll, mask)


def gst_position_error(outputs: Tensor, target_disp: Tensor, loss_mask: Tensor, *,
                       squared: bool = False) -> Tensor:
    """Masked error of the mean *positions* ``cumsum(mu)`` against the true ones: Euclidean (m,
    the ADE of the mean prediction) or, with ``squared``, squared (m^2; the reference's
    ``--deterministic`` objective).

    Step k counts where steps 0..k are all in ``loss_mask`` (a position needs every displacement
    before it); scenes are averaged as in :func:`gst_nll_loss`. Added to the NLL
    (``train_gst pos_weight=``) it pulls the mean toward the prediction that ADE / FDE score: the
    NLL alone weights each error by ``1 / sigma^2`` and targets the mean, not the median.
    """
    valid = loss_mask.bool()
    mask = valid.to(torch.int32).cumprod(-1).bool()
    zeros2 = torch.zeros_like(target_disp)
    mu = torch.where(valid.unsqueeze(-1), outputs[..., :2], zeros2)
    d = torch.where(valid.unsqueeze(-1), target_disp, zeros2)
    err = torch.where(mask.unsqueeze(-1), mu.cumsum(-2) - d.cumsum(-2), zeros2)
    se = (err * err).sum(-1)
    e = se if squared else torch.sqrt(se + 1e-12)  # smooth at 0 error
    return _scene_mean(e, mask)
