"""``bash benchmarks/cuda_check.sh --dry-run``: the GPU check's stages on the CPU at tiny sizes,
so that the script works the day a GPU runs it."""

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_cuda_check_dry_run_passes():
    out = subprocess.run(["bash", str(ROOT / "benchmarks" / "cuda_check.sh"), "--dry-run"],
                         capture_output=True, text=True, timeout=1200,
                         env={**os.environ, "PYTHON": sys.executable})
    doc = json.loads(out.stdout)
    failed = [s for s in doc["stages"] if not s["ok"]]
    assert out.returncode == 0 and doc["all_ok"], failed
    assert [s["stage"] for s in doc["stages"]] == ["tests", "sim", "gst", "ppo", "train"]
    assert doc["device"] == "cpu" and doc["dry_run"]
    train = next(s for s in doc["stages"] if s["stage"] == "train")["result"]
    assert train["env_steps"] == 480 and 0.0 <= train["SR"] <= 1.0
    sim = next(s for s in doc["stages"] if s["stage"] == "sim")["result"]
    assert sim["results"]
