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
from crowdrl.predict.gst import GSTPredictor, load_gst

ASSETS = Path(__file__).resolve().parents[1] / "assets"
HUMAN_MODELS = ("orca", "sf")  # the shipped weights (the reference ran the ORCA one everywhere)


def gst_weights_path(humans: str) -> Path:
    """Where the shipped GST weights for ``humans`` ("orca" | "sf") live."""
    if humans not in HUMAN_MODELS:
        raise ValueError(f"no GST weights for humans={humans!r}; valid: {HUMAN_MODELS}")
    return ASSETS / f"gst_{humans}.pt"


class EnvGSTPredictor(Predictor):
    """GST over the env's history buffers: all envs and humans in one batched call."""

    name = "gst"
    needs_history = True
    r_pred_timing = "post_move"  # the reference's GST wrapper scores the moved robot

    def __init__(self, inner: GSTPredictor) -> None:
        cfg = inner.model.config
        super().__init__(horizon=cfg.pred_len, history=cfg.obs_len)
        if (cfg.pred_len, cfg.obs_len) != (PRED_STEPS, HISTORY_STEPS):
            raise ValueError(f"GST weights predict {cfg.pred_len} steps from {cfg.obs_len}; "
                             f"the environment uses {PRED_STEPS} from {HISTORY_STEPS}")
        self.inner = inner
        self.in_keys = list(inner.in_keys)

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        self.check_history(td.get("human_pos_history"))
        return self.inner(td)


def make_gst_predictor(*, humans: str = "orca", weights: str | Path | None = None,
                       device: str | torch.device = "cpu",
                       mask_quirk: bool = False) -> EnvGSTPredictor:
    """Load GST weights (the shipped ones for ``humans`` unless ``weights`` is given)."""
    path = Path(weights) if weights is not None else gst_weights_path(humans)
    if not path.exists():
        raise FileNotFoundError(
            f"GST weights not found: {path} (expected a file saved by crowdrl.predict.gst."
            "save_gst; train them with python -m crowdrl.predict.train_gst)")
    return EnvGSTPredictor(GSTPredictor(load_gst(path, device), mask_quirk=mask_quirk))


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
         weights: str | Path | None = None, mask_quirk: bool = False, **_) -> EnvGSTPredictor:
    """The registry's factory: ``weights`` (a file), else the shipped ``gst_weights``, else the
    shipped weights of the env's ``humans``."""
    if weights is None and gst_weights is not None:
        weights = gst_weights_path(gst_weights)
    return make_gst_predictor(humans=humans, weights=weights, device=device,
                              mask_quirk=mask_quirk)


register_predictor("gst", _gst, options=GSTOptions)
