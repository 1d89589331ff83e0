"""benchmarks/time_to_sr.py: the time-to-result protocol's JSON, at the smoke budget."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_time_to_sr_json_has_the_protocol_fields(tmp_path: Path):
    out = tmp_path / "t.json"
    res = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "time_to_sr.py"), "--preset", "smoke",
         "--seeds", "0", "--cases", "4", "--eval-every", "1", "--threads", "1",
         "--target", "0.0", "--json", str(out), "--set", "lr=1e-3"],
        cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-2000:]
    doc = json.loads(out.read_text())
    (run,) = doc["runs"]
    # target 0: the first evaluation (update 1 of 3, 80 env-steps) is the hit
    assert run["seed"] == 0 and run["env_steps_to_sr"] == 80
    assert run["minutes_to_sr"] == run["curve"][0]["wall_s"] / 60
    assert [p["update"] for p in run["curve"]] == [1.0, 2.0, 3.0]
    assert run["final_sr"] == run["curve"][-1]["SR"]
    assert doc["median_minutes_to_sr"] == run["minutes_to_sr"]
    assert doc["cases"] == "test" and doc["threads"] == 1 and doc["config"]["lr"] == 1e-3
    assert {"cpu", "native", "commit", "torch"} <= set(doc)


def test_time_to_sr_rejects_a_bad_override_before_training(tmp_path: Path):
    res = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "time_to_sr.py"), "--preset", "smoke",
         "--set", "epochs=0"], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert res.returncode == 2 and "--set: epochs must be >= 1" in res.stderr
    assert "Traceback" not in res.stderr


def test_time_to_sr_stdout_is_only_the_json(tmp_path: Path):
    """The library's notices (DS-RNN: r_pred zeroed) and the progress go to stderr, with one
    line per seed; stdout parses as the JSON document."""
    res = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "time_to_sr.py"), "--preset", "smoke",
         "--method", "dsrnn", "--seeds", "0", "--cases", "4", "--eval-every", "1",
         "--threads", "1"], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-2000:]
    assert json.loads(res.stdout)["method"] == "dsrnn"
    assert "r_pred of reward 'tgrf' is zeroed" in res.stderr
    assert "[time_to_sr] seed 0: SR >= 0.85 after" in res.stderr
