"""Every script in examples/ runs (at a smoke budget where it trains)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from crowdrl.policy import list_pretrained

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"


def _run(cmd: list[str], **env: str) -> str:
    out = subprocess.run(cmd, cwd=ROOT, env={**os.environ, **env}, capture_output=True,
                         text=True, timeout=900)
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-3000:]
    return out.stdout


def test_every_example_has_a_test():
    tested = {"custom_predictor.py", "gym_pretrained.py", "slurm_grid.sh"}
    assert {p.name for p in EXAMPLES.iterdir() if p.suffix in (".py", ".sh")} == tested


def test_custom_predictor(tmp_path):
    out = _run([sys.executable, str(EXAMPLES / "custom_predictor.py"), "--smoke",
                "--out", str(tmp_path / "run")])
    assert "dampedvel: SR" in out and (tmp_path / "run" / "model.pt").exists()


def test_gym_pretrained():
    name = list_pretrained()[0]
    out = _run([sys.executable, str(EXAMPLES / "gym_pretrained.py"), "--policy", name,
                "--cases", "2"])
    assert out.count("case ") == 2 and f"{name}: " in out


def test_slurm_grid_locally(tmp_path):
    _run(["bash", str(EXAMPLES / "slurm_grid.sh"), "hydra.launcher.timeout_min=10",
          "method=constvel", "reward=tgrf", "seed=0", "train=smoke", "eval.num_cases=4",
          "eval.batch_size=4", "train.threads=1", f"results_dir={tmp_path}"],
         LAUNCHER="submitit_local")
    run = tmp_path / "table1" / "constvel-tgrf-orca-s0"
    assert (run / "COMPLETE").exists() and (run / "eval.json").exists()
