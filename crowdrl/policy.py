"""Inference: ``crowdrl.policy.load(run_dir)`` -> a callable from observations to actions.

The loaded policy carries its method's predictor (through the environment it builds with
:meth:`LoadedPolicy.make_env`) and its recurrent state (in the TensorDict, reset by
``is_init``), and returns deterministic (mean) actions.
"""

from __future__ import annotations

from dataclasses import fields
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDictBase

from crowdrl.io import load_torch
from crowdrl.methods import get_method, with_legacy_options
from crowdrl.train import RunSpec, TrainConfig, make_actor_critic, make_env


class LoadedPolicy:
    """A trained actor: ``policy(td)`` writes ``"action"`` (and the next recurrent state)."""

    def __init__(self, spec: RunSpec, train_cfg: TrainConfig, state_dict: dict[str, Any]):
        self.spec, self.train_cfg = spec, train_cfg
        self.method = get_method(spec.method)
        probe = self.make_env(1)
        # [N humans, edge dim]: 2 without predictions, 2 (K + 1) with them
        self.edges_shape = (probe.cfg.num_humans, probe.edge_dim)
        self.ac = make_actor_critic(self.method, probe, train_cfg.net_size, spec.device)
        self.ac.load_state_dict(state_dict)
        self.ac.eval()

    def make_env(self, num_envs: int, *, phase: str = "test", **overrides: Any):
        """An environment with this policy's predictor, reward and simulator options."""
        spec = self.spec
        if overrides:
            spec = RunSpec(**{**spec.__dict__, **{k: v for k, v in overrides.items()
                                                 if k in RunSpec.__dataclass_fields__}})
        return make_env(spec, num_envs, phase=phase, compute_intrusion=phase == "test")

    def check_layout(self, td: TensorDictBase) -> None:
        """Raise ``ValueError`` naming both layouts if ``td``'s observation is not this policy's
        (e.g. a GST policy in an env without predictions), instead of a matmul shape error."""
        got = tuple(td.get("spatial_edges").shape[-2:])
        if got != self.edges_shape:
            want, m = self.edges_shape, self.method
            raise ValueError(
                f"observation spatial_edges is [{got[0]} humans, {got[1]}] but this policy "
                f"({m.label}, predictor {m.predictor}) was trained on [{want[0]} humans, "
                f"{want[1]}] (2 = positions only, 12 = positions + 5 predicted steps); build the "
                "env with policy.make_env(n)")

    @torch.no_grad()
    def __call__(self, td: TensorDictBase) -> torch.Tensor:
        return self.step(td)["action"]

    @torch.no_grad()
    def step(self, td: TensorDictBase) -> TensorDictBase:
        """Like ``__call__`` but returns the TensorDict (action and next recurrent state)."""
        self.check_layout(td)
        return self.ac.act(td, deterministic=True)


def _spec_from(record: dict[str, Any], device: str | None) -> tuple[RunSpec, TrainConfig]:
    spec_d = dict(record["spec"])
    if "method_options" not in spec_d:  # saved before the options existed: what ran then
        legacy = with_legacy_options({"name": spec_d["method"]}, spec_d["humans"])
        spec_d["method_options"] = {k: v for k, v in legacy.items() if k != "name"}
    spec = RunSpec(**spec_d, device=device or "cpu")
    known = {f.name for f in fields(TrainConfig)}
    cfg = TrainConfig(**{k: v for k, v in record["train"].items() if k in known})
    return spec, cfg


def load(run_dir: str | Path, *, device: str | None = None) -> LoadedPolicy:
    """Load ``run_dir/model.pt`` (or the last checkpoint of an unfinished run), or a model /
    checkpoint file itself (e.g. a kept copy of ``checkpoints/last.pt``)."""
    run_dir = Path(run_dir)
    if run_dir.is_file():
        path = run_dir
    else:
        path = run_dir / "model.pt"
        if not path.exists():
            path = run_dir / "checkpoints" / "last.pt"
        if not path.exists():
            raise FileNotFoundError(f"no model.pt or checkpoints/last.pt in {run_dir}")
    if device is not None and str(device).startswith("cuda") and not torch.cuda.is_available():
        raise ValueError(f"device={device} but CUDA is not available on this machine")
    saved = load_torch(path, map_location=device or "cpu",
                       fix="not a crowdrl model or checkpoint, or a damaged one")
    if not isinstance(saved, dict) or "config" not in saved or "model" not in saved:
        raise ValueError(f"{path} is not a crowdrl model or checkpoint (no 'config' / 'model')")
    spec, cfg = _spec_from(saved["config"], device)
    return LoadedPolicy(spec, cfg, saved["model"])
