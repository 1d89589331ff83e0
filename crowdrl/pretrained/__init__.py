"""Trained policies shipped with the package: ``crowdrl.policy.load("pretrained:<name>")``.

Each is ``<name>.pt`` (the final weights and run config of a run trained here, the file
``crowdrl.policy.load`` reads) and ``<name>.json`` (where it came from: run, code commit, the
run's 500-case evaluation, and the first test episodes as a check that a load reproduces them).

    python -m crowdrl.pretrained                     # list them with their 500-case SR
    python -m crowdrl.pretrained --export RUN NAME   # ship a finished run (maintainers)
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from crowdrl.io import load_torch, save_torch_atomic, write_text_atomic

DIR = Path(__file__).resolve().parent
PREFIX = "pretrained:"
CHECK_CASES = 8  # test episodes kept in the sidecar (re-run by tests/test_pretrained.py)
EPISODE_FIELDS = ("case_id", "outcome", "steps", "nav_time", "path_length")


def list_pretrained(root: Path = DIR) -> list[str]:
    """Names of the shipped policies (``<name>.pt`` with its ``<name>.json``)."""
    return sorted(p.stem for p in root.glob("*.pt") if p.with_suffix(".json").exists())


def pretrained_path(name: str, root: Path = DIR) -> Path:
    """``<name>.pt`` (``name`` with or without the ``pretrained:`` prefix)."""
    name = name.removeprefix(PREFIX)
    path = root / f"{name}.pt"
    if not path.exists() or not path.with_suffix(".json").exists():
        raise ValueError(f"no pretrained policy {name!r}; available: {list_pretrained(root)}")
    return path


def pretrained_info(name: str, root: Path = DIR) -> dict[str, Any]:
    """The sidecar: source run, commit, config, 500-case ``eval`` summary, check ``episodes``."""
    return json.loads(pretrained_path(name, root).with_suffix(".json").read_text())


def export(run_dir: str | Path, name: str, root: Path = DIR) -> Path:
    """Ship the finished run ``run_dir`` as ``<name>``: its final weights (``model.pt``, no
    optimiser) and a sidecar from its ``COMPLETE``, ``eval.json`` and ``episodes.csv``."""
    import pandas as pd

    run_dir = Path(run_dir)
    for f in ("COMPLETE", "model.pt", "eval.json", "episodes.csv"):
        if not (run_dir / f).exists():
            raise FileNotFoundError(f"{run_dir / f} is missing: export a finished run")
    saved = load_torch(run_dir / "model.pt", fix="not a crowdrl model")
    complete = json.loads((run_dir / "COMPLETE").read_text())
    ev = json.loads((run_dir / "eval.json").read_text())
    eps = pd.read_csv(run_dir / "episodes.csv").sort_values("case_id").head(CHECK_CASES)
    info = {
        "name": name, "source_run": f"{run_dir.parent.name}/{run_dir.name}",
        "commit": complete.get("commit"), "machine": complete.get("machine"),
        "native": complete.get("native"), "config": saved["config"],
        "eval": {k: ev[k] for k in ("num_cases", "SR", "CR", "TR", "NT", "PL", "ITR") if k in ev},
        "episodes": eps[list(EPISODE_FIELDS)].to_dict("records"),
    }
    path = save_torch_atomic({"model": saved["model"], "config": saved["config"]},
                             root / f"{name}.pt")
    write_info(path, info)
    return path


def write_info(path: Path, info: dict[str, Any]) -> None:
    """Write the sidecar of the shipped policy ``path`` (``<name>.pt``), atomically."""
    write_text_atomic(path.with_suffix(".json"), json.dumps(info, indent=2) + "\n")


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(prog="python -m crowdrl.pretrained", description=__doc__)
    ap.add_argument("--export", nargs=2, metavar=("RUN", "NAME"), help="ship a finished run")
    args = ap.parse_args(argv)
    if args.export:
        print(export(*args.export))
        return
    for name in list_pretrained():
        ev = pretrained_info(name)["eval"]
        print(f"{PREFIX}{name}: SR {ev['SR']:.3f} on {ev['num_cases']} test cases")

