"""Compare a reward of your own with TGRF: a grid, then a neutral report against the baseline.

    python examples/compare_rewards.py --out results/heading      # the cpu preset, 3 seeds
    python examples/compare_rewards.py --smoke                    # minutes: the wiring only

The researcher's workflow end to end, with the heading term of ``custom_reward.py`` (its preset
``tgrf_heading`` = TGRF + r_heading): a Hydra grid of ``reward=tgrf,tgrf_heading`` x seeds, run
with the plugin (``plugins=[custom_reward]``, no YAML), then

    crowdrl-report OUT/compare --baseline reward=tgrf

whose ``report.md`` has a summary per group (mean with its 95% CI over seeds, IQM, learning
curves), every logged reward term (r_heading included) and, per metric, tgrf_heading minus tgrf
with its Welch 95% CI, p and the probability of improvement (``tables/comparison.csv``).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
SMOKE = ["train=smoke", "eval.num_cases=6", "eval.batch_size=6", "env.num_humans=5"]


def grid(out: Path, seeds: str, smoke: bool) -> None:
    """Train and evaluate ``reward=tgrf,tgrf_heading`` x ``seeds`` into ``out/compare``."""
    cmd = [sys.executable, "-m", "crowdrl.run", "-m", "plugins=[custom_reward]",
           "reward=tgrf,tgrf_heading", f"seed={seeds}", "method=constvel", "train.threads=1",
           f"results_dir={out}", "sweep=compare", "report=false",
           *(SMOKE if smoke else ["train=cpu"])]
    path = os.pathsep.join(p for p in (str(HERE), os.environ.get("PYTHONPATH", "")) if p)
    subprocess.run(cmd, check=True, env={**os.environ, "PYTHONPATH": path})


def report(sweep: Path) -> Path:
    """The neutral report of the grid, TGRF as the baseline; returns its report.md."""
    from crowdrl.experiment.report import main as crowdrl_report

    code = crowdrl_report([str(sweep), "--baseline", "reward=tgrf", "--no-figures", "-q"])
    if code:
        raise SystemExit(f"crowdrl-report exited {code}")
    return sweep / "report" / "report.md"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--smoke", action="store_true", help="a minutes-long budget (tests)")
    ap.add_argument("--seeds", default="0,1,2", help="seeds, comma-separated (>= 2 for a CI)")
    ap.add_argument("--out", default=None,
                    help="results folder to keep (default: a temporary one, removed at the end)")
    args = ap.parse_args()
    with contextlib.ExitStack() as stack:
        out = Path(args.out or stack.enter_context(tempfile.TemporaryDirectory(prefix="cmp-")))
        grid(out, "0,1" if args.smoke and args.seeds == "0,1,2" else args.seeds, args.smoke)
        md = report(out / "compare")
        text = md.read_text()
        start = text.index("**SR %**")
        print(text[start:text.index("\n\n", text.index("|---", start)) + 1])
        print(f"report: {md}" + ("" if args.out else " (temporary, removed)"))


if __name__ == "__main__":
    main()
