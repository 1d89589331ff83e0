"""End-to-end PPO throughput of this checkout against another code version, interleaved.

Runs ``benchmarks/train_throughput.py`` of each tree in its own process, alternating
(new, base, new, base, ...) for ``--rounds`` rounds with the same settings, so that both see the
same machine load; reports every round's env-steps/s and phase times, the means and the ratio
new / base, with the CPU model and thread count. Prints one JSON document.

    git worktree add /tmp/base c81fec6
    python benchmarks/train_speedup.py --base /tmp/base --sizes small paper --rounds 3 \\
        --threads 2 --json docs/results/benchmarks/train_speedup_amd_t2.json
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

import torch

from crowdrl.machine import cpu_model

HERE = Path(__file__).resolve().parents[1]


def commit_of(tree: Path) -> str:
    """HEAD of the checkout ``tree``."""
    return subprocess.run(["git", "-C", str(tree), "rev-parse", "HEAD"], capture_output=True,
                          text=True, check=True).stdout.strip()


def run_tree(tree: Path, size: str, updates: int, threads: int, method: str) -> dict:
    """One ``train_throughput.py`` run of the code in ``tree`` (its own package first on the
    path); its one result row."""
    cmd = [sys.executable, str(tree / "benchmarks" / "train_throughput.py"), "--sizes", size,
           "--updates", str(updates), "--threads", str(threads), "--method", method,
           "--device", "cpu"]
    env = {**os.environ, "PYTHONPATH": str(tree)}
    out = subprocess.run(cmd, cwd=tree, env=env, capture_output=True, text=True, check=True)
    return json.loads(out.stdout)["results"][0]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", type=Path, required=True, help="checkout of the reference code")
    ap.add_argument("--sizes", nargs="+", default=["small", "paper"])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--updates", type=int, default=6)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--method", default="constvel")
    ap.add_argument("--note", default="", help="recorded as is (e.g. the machine's state)")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    trees = {"new": HERE, "base": args.base.resolve()}
    doc = {"benchmark": "train_speedup", "method": args.method, "updates_timed": args.updates,
           "results": [], "commits": {k: commit_of(t) for k, t in trees.items()},
           "cpu": cpu_model(), "threads": args.threads, "torch": torch.__version__,
           "note": args.note}
    for size in args.sizes:
        res: dict = {"size": size, "rounds": []}
        doc["results"].append(res)
        for r in range(args.rounds):
            for name, tree in trees.items():
                row = run_tree(tree, size, args.updates, args.threads, args.method)
                res["rounds"].append({"round": r, "code": name,
                                      "env_steps_per_s": row["env_steps_per_s"],
                                      "seconds_per_update": row["seconds_per_update"]})
                print(f"[train_speedup] {size} round {r} {name}: "
                      f"{row['env_steps_per_s']:.0f} env-steps/s", file=sys.stderr, flush=True)
            done = {k: [x["env_steps_per_s"] for x in res["rounds"] if x["code"] == k]
                    for k in trees}
            res["mean_env_steps_per_s"] = {k: statistics.mean(v) for k, v in done.items()}
            res["ratio_new_over_base"] = (res["mean_env_steps_per_s"]["new"]
                                          / res["mean_env_steps_per_s"]["base"])
            # per round (each pair ran back to back): the spread the machine's load gives
            res["round_ratios"] = [n / b for n, b in zip(done["new"], done["base"], strict=True)]
            if args.json is not None:  # written after every round: a cut-off run keeps them
                args.json.parent.mkdir(parents=True, exist_ok=True)
                args.json.write_text(json.dumps(doc, indent=2) + "\n")
    print(json.dumps(doc, indent=2))


if __name__ == "__main__":
    main()
