"""The GPU check of issue #28, one JSON document (run it as ``bash benchmarks/cuda_check.sh``).

Stages, each in its own process with a time limit, each recorded even when it fails:

1. ``tests``: `tests/test_device.py` with ``CROWDRL_TEST_DEVICE`` = the device;
2. ``sim``: `sim_throughput.py` at 1,024 / 8,192 / 65,536 envs, ORCA and SF;
3. ``gst``: `predictor_throughput.py` at B = 1,024;
4. ``ppo``: `train_throughput.py`, env-steps/s of the ``paper`` and ``small`` (``cpu``) profiles;
5. ``train``: a ``train=paper`` run of ``--train-steps`` env-steps (1 M) and its SR on
   ``--eval-cases`` test cases.

``--dry-run`` runs the same stages on the CPU at tiny sizes (CI: tests/test_benchmarks.py), so
the script cannot rot before a GPU runs it. Budget on one GPU: ~10 minutes, most of it the
training run (``--train-steps`` shrinks it).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BENCH = ROOT / "benchmarks"

TRAIN_SNIPPET = """
import json, sys, tempfile
import torch
from crowdrl.evaluate import evaluate
from crowdrl.experiment import make_env
from crowdrl.train import RunSpec, preset, train
steps, cases, device = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3]
spec = RunSpec(method="constvel", humans="orca", reward="tgrf", seed=0, device=device)
cfg = preset("paper", total_env_steps=steps, checkpoint_series_every=0, progress=False,
             checkpoint_every=10**9, log_every=50)
with tempfile.TemporaryDirectory() as d:
    res = train(spec, cfg, d + "/run")
ac = res.model.eval()
def policy(td):
    with torch.no_grad():
        return ac.act(td, deterministic=True)
ev = evaluate(policy, lambda n: make_env(spec, n, phase="test"), num_cases=cases,
              batch_size=min(cases, 100), device=device, progress=False)
print(json.dumps({"env_steps": res.frames, "updates": res.updates, "wall_s": res.wall_s,
                  "env_steps_per_s": res.frames / res.wall_s, "eval_cases": cases,
                  **{k: ev.summary[k] for k in ("SR", "CR", "TR")}}))
"""


def stage(name: str, cmd: list[str], timeout: float, env: dict[str, str] | None = None,
          parse_json: bool = True) -> dict:
    """Run ``cmd`` from the repository root; its JSON (last stdout document) or its failure."""
    t0 = time.perf_counter()
    try:
        out = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=timeout,
                             env={**os.environ, **(env or {})})
    except subprocess.TimeoutExpired:
        return {"stage": name, "ok": False, "error": f"timed out after {timeout:.0f} s"}
    rec: dict = {"stage": name, "ok": out.returncode == 0, "returncode": out.returncode,
                 "seconds": time.perf_counter() - t0}
    if parse_json and out.returncode == 0:
        text = out.stdout.strip()
        try:
            rec["result"] = json.loads(text[text.index("{"):] if text.startswith("{")
                                       else text.splitlines()[-1])
        except (ValueError, IndexError):
            rec.update(ok=False, error="no JSON on stdout", stdout_tail=out.stdout[-2000:])
    elif not parse_json:
        rec["summary"] = (out.stdout.strip().splitlines() or [""])[-1]
    if out.returncode != 0:
        rec["stderr_tail"] = out.stderr[-3000:]
    return rec


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dry-run", action="store_true", help="CPU, tiny sizes (CI)")
    ap.add_argument("--device", default=None, help="default: cuda (cpu with --dry-run)")
    ap.add_argument("--train-steps", type=int, default=None, help="default 1,000,000")
    ap.add_argument("--eval-cases", type=int, default=None, help="default 500")
    ap.add_argument("--json", type=Path, default=None, help="also write the JSON here")
    args = ap.parse_args()
    dry = args.dry_run
    dev = args.device or ("cpu" if dry else "cuda")
    py = sys.executable
    sim_b = ["8", "16"] if dry else ["1024", "8192", "65536"]
    steps = args.train_steps or (480 if dry else 1_000_000)
    cases = args.eval_cases or (2 if dry else 500)
    ppo_sizes = ["small"] if dry else ["paper", "small"]
    t0 = time.perf_counter()
    stages = [
        stage("tests", [py, "-m", "pytest", "-q", "-x", "tests/test_device.py",
                        *(["-k", "constvel"] if dry else [])],
              timeout=600, env={"CROWDRL_TEST_DEVICE": dev}, parse_json=False),
        stage("sim", [py, str(BENCH / "sim_throughput.py"), "--batch", *sim_b,
                      "--humans", "orca", "sf", "--steps", "2" if dry else "20",
                      "--device", dev], timeout=300),
        stage("gst", [py, str(BENCH / "predictor_throughput.py"), "--batch-sizes",
                      "8" if dry else "1024", "--device", dev, "--repeats", "2" if dry else "20",
                      "--visible-fraction", "0.5"], timeout=120),
        stage("ppo", [py, str(BENCH / "train_throughput.py"), "--sizes", *ppo_sizes,
                      "--updates", "1" if dry else "4", "--device", dev], timeout=600),
        stage("train", [py, "-c", TRAIN_SNIPPET, str(steps), str(cases), dev],
              timeout=900),
    ]
    import torch

    from crowdrl.machine import cpu_model

    doc = {"benchmark": "cuda_check", "dry_run": dry, "device": dev,
           "gpu": torch.cuda.get_device_name() if dev.startswith("cuda") and
           torch.cuda.is_available() else None,
           "cpu": cpu_model(), "torch": torch.__version__, "train_steps": steps,
           "eval_cases": cases, "all_ok": all(s["ok"] for s in stages),
           "seconds": time.perf_counter() - t0, "stages": stages}
    text = json.dumps(doc, indent=2)
    print(text)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(text + "\n")
    sys.exit(0 if doc["all_ok"] else 1)


if __name__ == "__main__":
    main()
