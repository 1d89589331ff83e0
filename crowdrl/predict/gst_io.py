"""GST weight files: crowdrl's checkpoint format (config, plain state dict, metadata; checked
against the network on load) and the reference weights exported as arrays (test oracle)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from crowdrl.predict.gst import CHECKPOINT_FORMAT, GST, GSTConfig

__all__ = ["GSTCheckpoint", "load_gst", "load_npz_state_dict", "read_gst_checkpoint", "save_gst",
           "validate_state_dict"]


@dataclass
class GSTCheckpoint:
    """Contents of a crowdrl GST file: config, plain state dict, free-form metadata."""

    config: GSTConfig
    state_dict: dict[str, Tensor]
    meta: dict[str, Any]


def validate_state_dict(state_dict: Mapping[str, Tensor], model: nn.Module) -> None:
    """Raise ValueError naming the first missing/unexpected key or wrong shape vs ``model``."""
    expected = {k: tuple(v.shape) for k, v in model.state_dict().items()}
    for key, shape in expected.items():
        if key not in state_dict:
            raise ValueError(f"GST state dict is missing key '{key}' (expected shape {shape})")
        got = tuple(state_dict[key].shape)
        if got != shape:
            raise ValueError(f"GST state dict key '{key}' has shape {got}, expected {shape}")
    extra = sorted(set(state_dict) - set(expected))
    if extra:
        raise ValueError(f"GST state dict has unexpected keys {extra}; expected {sorted(expected)}")


def _check_plain(obj: Any, where: str = "meta") -> None:
    """Metadata must be plain data so ``torch.load(weights_only=True)`` can read it back."""
    if obj is None or isinstance(obj, bool | int | float | str):
        return
    if isinstance(obj, list | tuple):
        for i, x in enumerate(obj):
            _check_plain(x, f"{where}[{i}]")
        return
    if isinstance(obj, dict):
        for k, x in obj.items():
            if not isinstance(k, str):
                raise TypeError(f"{where}: keys must be str, got {k!r}")
            _check_plain(x, f"{where}[{k!r}]")
        return
    raise TypeError(f"{where} is {type(obj).__name__}; only None/bool/int/float/str/list/dict")


def save_gst(model: GST, path: str | Path, meta: dict[str, Any] | None = None) -> None:
    """Save config + CPU state dict + metadata (plain data only) with ``torch.save``."""
    meta = dict(meta or {})
    _check_plain(meta)
    payload = {
        "format": CHECKPOINT_FORMAT,
        "config": asdict(model.config),
        "state_dict": {k: v.detach().cpu().clone() for k, v in model.state_dict().items()},
        "meta": meta,
    }
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save(payload, path)


def _config_from_dict(raw: Mapping[str, Any]) -> GSTConfig:
    known = {f.name for f in fields(GSTConfig)}
    unknown = sorted(set(raw) - known)
    if unknown:
        raise ValueError(f"GST checkpoint config: unknown fields {unknown}; known {sorted(known)}")
    return GSTConfig(**raw)


def read_gst_checkpoint(path: str | Path, device: str | torch.device = "cpu") -> GSTCheckpoint:
    """Read a ``save_gst`` file (or a bare state dict) with ``torch.load(weights_only=True)``."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"GST checkpoint not found: {path}")
    obj = torch.load(path, map_location=device, weights_only=True)
    if not isinstance(obj, dict):
        raise ValueError(f"{path}: expected a dict, got {type(obj).__name__}")
    if "state_dict" in obj:
        config = _config_from_dict(obj.get("config", {}))
        return GSTCheckpoint(config, dict(obj["state_dict"]), dict(obj.get("meta", {})))
    return GSTCheckpoint(GSTConfig(), dict(obj), {})


def load_gst(path: str | Path, device: str | torch.device = "cpu") -> GST:
    """Build a GST from a checkpoint file, validate its weights, return it in eval mode."""
    ckpt = read_gst_checkpoint(path, device)
    model = GST(ckpt.config)
    validate_state_dict(ckpt.state_dict, model)
    model.load_state_dict(ckpt.state_dict)
    return model.to(device).eval()


def load_npz_state_dict(npz_path: str | Path) -> dict[str, Tensor]:
    """Reference weights exported as float32 arrays (test oracle: ``tests/data``)."""
    with np.load(Path(npz_path)) as data:
        return {k: torch.from_numpy(np.array(data[k], dtype=np.float32)) for k in data.files}
