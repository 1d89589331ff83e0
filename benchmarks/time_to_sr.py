"""Time to a trained policy: wall minutes until a checkpoint reaches SR >= 0.85 on the test cases.

The protocol of the time-to-result target: Const vel + HH Attn, TGRF, ORCA humans, the ``cpu``
preset's budget; every ``--eval-every`` updates the current policy (mean actions) is evaluated on
the 500 test cases (``curve.csv``); the clock starts with training and includes the evaluations.
Per seed: the first evaluation with SR >= ``--target`` (minutes, env-steps), the final SR (of the
budget's last update: no late collapse), and the throughput. Prints one JSON document.

    python benchmarks/time_to_sr.py --seeds 0 1 2 [--json OUT] [--preset cpu] [--threads 2]
    python benchmarks/time_to_sr.py --seeds 0 1 2 --val   # validation cases (tuning), not tests

The evaluations skip the intrusion metrics (ITR needs each human's true future every step,
~1.5x the cost; SR does not depend on it). ``--val`` evaluates on cases 100000.. instead
(disjoint from the 500 test cases): choose settings there, then report them on the test cases.
``--set key=value`` overrides preset fields.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import json
import math
import platform
import statistics
import sys
import tempfile
import time
from dataclasses import asdict
from pathlib import Path

import torch
import torchrl

from crowdrl._native import native_status
from crowdrl.io import code_commit
from crowdrl.machine import cpu_model
from crowdrl.train import RunSpec, preset, train

VAL_OFFSET = 100_000


def _value(text: str):
    for cast in (int, float):
        try:
            return cast(text)
        except ValueError:
            pass
    return {"true": True, "false": False}.get(text.lower(), text)


def run_seed(seed: int, args: argparse.Namespace, overrides: dict, out: Path) -> dict:
    cfg = preset(args.preset, eval_every=args.eval_every, eval_cases=args.cases,
                 eval_batch=min(args.cases, 500), checkpoint_series=0, checkpoint_series_every=0,
                 eval_case_offset=VAL_OFFSET if args.val else 0, progress=True,
                 eval_intrusion=False,
                 **overrides)
    spec = RunSpec(method=args.method, humans=args.humans, reward=args.reward, seed=seed,
                   device=args.device)
    d = out / f"s{seed}"
    t0 = time.perf_counter()
    # stdout carries only the JSON: the progress bar and the library's notices go to stderr
    with contextlib.redirect_stdout(sys.stderr):
        res = train(spec, cfg, d, resume=False)
    wall = time.perf_counter() - t0
    rows = list(csv.DictReader((d / "curve.csv").open()))
    hit = next((r for r in rows if float(r["SR"]) >= args.target), None)
    reached = "never" if hit is None else f"{float(hit['wall_s']) / 60:.1f} min"
    print(f"[time_to_sr] seed {seed}: SR >= {args.target} after {reached}, final SR "
          f"{float(rows[-1]['SR']):.3f}, {wall / 60:.1f} min", file=sys.stderr, flush=True)
    return {"seed": seed,
            "minutes_to_sr": None if hit is None else float(hit["wall_s"]) / 60,
            "env_steps_to_sr": None if hit is None else int(hit["frames"]),
            "final_sr": float(rows[-1]["SR"]), "best_sr": max(float(r["SR"]) for r in rows),
            "env_steps_per_s": res.frames / wall, "wall_minutes": wall / 60,
            "curve": [{k: float(r[k]) for k in ("update", "frames", "wall_s", "SR", "CR", "TR")}
                      for r in rows]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--preset", default="cpu")
    ap.add_argument("--method", default="constvel")
    ap.add_argument("--humans", default="orca")
    ap.add_argument("--reward", default="tgrf")
    ap.add_argument("--target", type=float, default=0.85)
    ap.add_argument("--eval-every", type=int, default=50, help="updates between evaluations")
    ap.add_argument("--cases", type=int, default=500)
    ap.add_argument("--val", action="store_true", help="validation cases 100000.. (tuning)")
    ap.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE",
                    help="preset overrides, e.g. lr=5e-4 epochs=3")
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--out-dir", type=Path, default=None, help="keep the run folders here")
    ap.add_argument("--json", type=Path, default=None, help="also write the JSON here")
    args = ap.parse_args()
    commit = code_commit()  # the code that runs (the checkout may change during the runs)
    if args.threads:
        torch.set_num_threads(args.threads)
    overrides = {}
    for kv in args.set:
        if "=" not in kv:
            ap.error(f"--set expects KEY=VALUE, got {kv!r}")
        k, v = kv.split("=", 1)
        overrides[k] = _value(v)
    try:  # bad overrides fail before any training, in one line
        preset(args.preset, **overrides).validate()
    except (ValueError, TypeError) as e:
        ap.error(f"--preset / --set: {e}")
    with tempfile.TemporaryDirectory() as tmp:
        out = args.out_dir or Path(tmp)
        runs = [run_seed(s, args, overrides, out) for s in args.seeds]
    # a seed that never reached the target counts as infinitely slow; an infinite median is null
    median = statistics.median(math.inf if r["minutes_to_sr"] is None else r["minutes_to_sr"]
                               for r in runs)
    doc = {"benchmark": "time_to_sr", "target_sr": args.target, "preset": args.preset,
           "overrides": overrides, "method": args.method, "humans": args.humans,
           "reward": args.reward, "cases": "validation" if args.val else "test",
           "num_cases": args.cases, "eval_every": args.eval_every,
           "runs": runs, "median_minutes_to_sr": median if math.isfinite(median) else None,
           "all_final_sr_at_target": all(r["final_sr"] >= args.target for r in runs),
           "cpu": cpu_model(), "threads": torch.get_num_threads(), "native": native_status(),
           "torch": torch.__version__, "torchrl": torchrl.__version__,
           "python": platform.python_version(), "commit": commit,
           "config": asdict(preset(args.preset, **overrides))}
    text = json.dumps(doc, indent=2, allow_nan=False)
    print(text)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(text + "\n")


if __name__ == "__main__":
    main()
