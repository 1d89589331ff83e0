"""Artefacts are byte-identical when their contents are (issue #32, item 13): torch's zip
records are named after the file it writes, so crowdrl saves to memory first."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from crowdrl.io import load_torch, save_torch_atomic

ROOT = Path(__file__).resolve().parents[1]


def test_equal_contents_give_equal_bytes_whatever_the_file_name(tmp_path: Path) -> None:
    obj = {"model": {"w": torch.arange(6.0).reshape(2, 3)}, "config": {"seed": 0}}
    a = save_torch_atomic(obj, tmp_path / "a" / "model.pt")
    b = save_torch_atomic(obj, tmp_path / "b" / "other_name.pt")
    assert a.read_bytes() == b.read_bytes()
    assert torch.equal(load_torch(b)["model"]["w"], obj["model"]["w"])
    c = save_torch_atomic({**obj, "config": {"seed": 1}}, tmp_path / "c.pt")
    assert c.read_bytes() != a.read_bytes()  # the comparison can fail
    assert not list(tmp_path.rglob("*.tmp*"))


@pytest.mark.slow  # two trainings, ~1-2 min
def test_two_identical_runs_write_byte_identical_models(tmp_path: Path) -> None:
    """Two runs of the same config in different folders: the same model.pt, byte for byte."""
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    models = []
    for name in ("one", "two"):
        args = ["train=smoke", "eval.num_cases=2", "eval.batch_size=2", "env.num_humans=3",
                "train.threads=1", "report=false", f"results_dir={tmp_path / name}"]
        out = subprocess.run([sys.executable, "-m", "crowdrl.run", *args], cwd=ROOT, env=env,
                             capture_output=True, text=True, timeout=600)
        assert out.returncode == 0, out.stderr[-2000:]
        models.append(tmp_path / name / "default" / "constvel-tgrf-orca-s0" / "model.pt")
    assert models[0].read_bytes() == models[1].read_bytes()
