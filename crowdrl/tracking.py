"""Experiment trackers: TensorBoard / W&B / MLflow beside the CSV files a run always writes.

``logger=csv`` (the default) is the CSV files alone (`make_tracker` gives None); the others are
torchrl's loggers, writing into ``<run>/<kind>/``, stepped by env-steps. The trainer logs its
``progress.csv`` and ``curve.csv`` rows through `log_row`; a finished run its checkpoint
evaluations and, with `log_hparams`, its config beside its final test metrics.
"""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path
from typing import Any

LOGGERS = ("csv", "tensorboard", "wandb", "mlflow")
_LOGGER_PACKAGES = {"tensorboard": "tensorboard", "wandb": "wandb", "mlflow": "mlflow"}


def check_logger(kind: str) -> None:
    """Raise ``ValueError`` if ``kind`` is unknown or its package is not installed."""
    if kind not in LOGGERS:
        raise ValueError(f"logger={kind!r} is not one of {LOGGERS}")
    if kind in _LOGGER_PACKAGES and importlib.util.find_spec(_LOGGER_PACKAGES[kind]) is None:
        raise ValueError(f"logger={kind} needs the {_LOGGER_PACKAGES[kind]} package "
                         f"(pip install {_LOGGER_PACKAGES[kind]})")


def make_tracker(kind: str, run_dir: Path):
    """A torchrl logger writing into ``run_dir/<kind>/`` (None for ``csv``: the CSV files are
    always written and stay the report's source). Scalars are stepped by env-steps."""
    check_logger(kind)
    if kind == "csv":
        return None
    from torchrl.record.loggers import get_logger

    return get_logger(kind, logger_name=str(Path(run_dir) / kind),
                      experiment_name=Path(run_dir).name)


def close_tracker(tracker) -> None:
    """Flush and close a tracker from `make_tracker` (None: nothing to do)."""
    close = getattr(getattr(tracker, "experiment", None), "close", None)
    if callable(close):
        close()


def log_row(tracker, prefix: str, row: dict[str, Any]) -> None:
    """The finite numbers of a CSV row as ``<prefix>/<column>`` scalars at ``row["frames"]``."""
    if tracker is None:
        return
    for k, v in row.items():
        if k not in ("update", "frames") and isinstance(v, int | float) and math.isfinite(v):
            tracker.log_scalar(f"{prefix}/{k}", float(v), step=int(row["frames"]))


def flat_record(record: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """``{"train.lr": 0.001, ...}``: scalars as they are, anything else as its text."""
    out: dict[str, Any] = {}
    for k, v in record.items():
        if isinstance(v, dict):
            out.update(flat_record(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v if isinstance(v, bool | int | float | str) else str(v)
    return out


def log_hparams(tracker: Any, record: dict[str, Any], final: dict[str, Any]) -> None:
    """The run's config as hyperparameters beside its final test metrics (``final/SR``, ...):
    TensorBoard's HParams tab, in the tracker's own event file; other trackers' log_hparams."""
    hp = flat_record(record)
    metrics = {f"final/{k}": float(final[k]) for k in ("SR", "CR", "TR", "NT", "PL", "ITR")
               if isinstance(final.get(k), int | float)}
    writer = getattr(tracker, "experiment", None)
    if writer is not None and hasattr(writer, "file_writer"):  # a tensorboard SummaryWriter
        from torch.utils.tensorboard.summary import hparams

        for summary in hparams(hp, metrics):
            writer.file_writer.add_summary(summary)
        for k, v in metrics.items():
            writer.add_scalar(k, v)
    else:
        tracker.log_hparams({**hp, **metrics})
