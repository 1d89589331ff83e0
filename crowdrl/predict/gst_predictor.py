"""The GST predictor as the environment uses it, with the weights crowdrl ships.

crowdrl trains its own GST per human model (``python -m crowdrl.predict.train_gst``) and ships
the weights in ``crowdrl/assets/gst_<humans>.pt`` with a sidecar ``gst_<humans>.json`` that
records how they were made. (The original CrowdNav++ checkpoints are used by the tests only.)
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch
from tensordict import TensorDictBase

from crowdrl.predict.base import (
    HISTORY_STEPS,
    PRED_STEPS,
    Predictor,
    check_choice,
    option,
    register_predictor,
)
from crowdrl.predict.gst import GST
from crowdrl.predict.gst_data import predict_positions
from crowdrl.predict.gst_io import load_gst

ASSETS = Path(__file__).resolve().parents[1] / "assets"
HUMAN_MODELS = ("orca", "sf")  # the shipped weights (the reference ran the ORCA one everywhere)


def gst_weights_path(humans: str) -> Path:
    """Where the shipped GST weights for ``humans`` ("orca" | "sf") live."""
    if humans not in HUMAN_MODELS:
        raise ValueError(f"no GST weights for humans={humans!r}; valid: {HUMAN_MODELS}")
    return ASSETS / f"gst_{humans}.pt"


class GSTPredictor(Predictor):
    """GST over the env's history buffers, all envs and humans in one batched call:
    ``human_pos_history`` [*, M, N, 2] + ``human_visible_history`` [*, M, N] -> ``pred_pos``
    [*, N, K, 2], ``pred_mask`` [*, N] (the network in eval mode, no_grad; its mode restored)."""

    name = "gst"
    needs_history = True
    r_pred_timing = "post_move"  # the reference's GST wrapper scores the moved robot

    def __init__(self, model: GST, *, mask_quirk: bool = False) -> None:
        cfg = model.config
        super().__init__(horizon=cfg.pred_len, history=cfg.obs_len)
        self.in_keys = ["human_pos_history", "human_visible_history"]
        self.model = model
        self.mask_quirk = mask_quirk

    @classmethod
    def from_file(cls, path: str | Path, device: str | torch.device = "cpu", *,
                  mask_quirk: bool = False) -> GSTPredictor:
        return cls(load_gst(path, device), mask_quirk=mask_quirk)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        pos = tensordict.get("human_pos_history")
        vis = tensordict.get("human_visible_history")
        m = self.model.config.obs_len
        if pos.dim() < 3 or pos.shape[-3] != m or pos.shape[-1] != 2:
            raise ValueError(
                f"human_pos_history must be [..., M={m}, N, 2] (GST obs_len={m}), "
                f"got {tuple(pos.shape)}"
            )
        if vis.shape != pos.shape[:-1]:
            raise ValueError(
                f"human_visible_history must be {tuple(pos.shape[:-1])}, got {tuple(vis.shape)}"
            )
        lead, n = pos.shape[:-3], pos.shape[-2]
        was_training = self.model.training
        self.model.eval()
        try:
            with torch.no_grad():
                pred, mask, _ = predict_positions(
                    self.model, pos.reshape(-1, m, n, 2), vis.reshape(-1, m, n),
                    mask_quirk=self.mask_quirk, with_stats=False,
                )
        finally:
            self.model.train(was_training)
        k = pred.shape[-2]
        tensordict.set("pred_pos", pred.reshape(*lead, n, k, 2))
        tensordict.set("pred_mask", mask.reshape(*lead, n))
        return tensordict


def make_gst_predictor(*, humans: str = "orca", weights: str | Path | None = None,
                       device: str | torch.device = "cpu",
                       mask_quirk: bool = False) -> GSTPredictor:
    """Load GST weights (the shipped ones for ``humans`` unless ``weights`` is given) as the
    env's predictor (ValueError unless they predict the env's K steps from its M)."""
    path = Path(weights) if weights is not None else gst_weights_path(humans)
    if not path.exists():
        raise FileNotFoundError(
            f"GST weights not found: {path} (expected a file saved by crowdrl.predict.gst_io."
            "save_gst; train them with python -m crowdrl.predict.train_gst)")
    model = load_gst(path, device)
    cfg = model.config
    if (cfg.pred_len, cfg.obs_len) != (PRED_STEPS, HISTORY_STEPS):
        raise ValueError(f"GST weights predict {cfg.pred_len} steps from {cfg.obs_len}; "
                         f"the environment uses {PRED_STEPS} from {HISTORY_STEPS}")
    return GSTPredictor(model, mask_quirk=mask_quirk)


@dataclass(frozen=True)
class GSTOptions:
    """``gst``'s option: which shipped weights it loads (``method.gst_weights``)."""

    gst_weights: str = option("orca", tags={"sf": ("sfgst", "SF-trained GST")},
                              legacy=lambda humans: humans,
                              doc='"orca" (the reference\'s, for every human model) | "sf"')

    def __post_init__(self) -> None:
        path = gst_weights_path(check_choice("gst_weights", self.gst_weights, HUMAN_MODELS))
        if not path.exists():
            raise ValueError(f"gst_weights={self.gst_weights}: {path} is missing (train them "
                             "with python -m crowdrl.predict.train_gst)")


def _gst(*, humans: str, device: str | torch.device, gst_weights: str | None = None,
         weights: str | Path | None = None, mask_quirk: bool = False, **_) -> GSTPredictor:
    """The registry's factory: ``weights`` (a file), else the shipped ``gst_weights``, else the
    shipped weights of the env's ``humans``."""
    if weights is None and gst_weights is not None:
        weights = gst_weights_path(gst_weights)
    return make_gst_predictor(humans=humans, weights=weights, device=device,
                              mask_quirk=mask_quirk)


register_predictor("gst", _gst, options=GSTOptions)
