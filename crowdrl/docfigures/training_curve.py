"""Plot a run's training curve (``progress.csv``) with deterministic test-set evaluations.

    python -m crowdrl.docfigures.training_curve RUN_DIR [--evals evals.csv] \
        [--out docs/figures/x.png]

``evals.csv`` (optional) has columns ``frames, SR, CR, TR`` of evaluations of checkpoints on the
500 test cases.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import pandas as pd  # noqa: E402

from crowdrl.docfigures import save  # noqa: E402


def plot(run_dir: Path, evals: Path | None, out: Path) -> Path:
    prog = pd.read_csv(run_dir / "progress.csv")
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    ax = axes[0]
    for k, c in (("SR", "tab:green"), ("CR", "tab:red"), ("TR", "tab:grey")):
        ax.plot(prog["frames"] / 1e6, prog[k].rolling(5, min_periods=1).mean(), c=c,
                label=f"{k} (training, last 100 episodes)")
    if evals is not None and evals.exists():
        ev = pd.read_csv(evals)
        ax.plot(ev["frames"] / 1e6, ev["SR"], "o-", c="darkgreen",
                label="SR (500 test cases, mean action)")
    ax.axhline(0.8, ls=":", c="k", lw=0.8)
    ax.set_xlabel("env-steps (millions)")
    ax.set_ylabel("rate")
    ax.set_ylim(0, 1)
    ax.legend(fontsize=7)
    ax = axes[1]
    ax.plot(prog["frames"] / 1e6, prog["episode_return"].rolling(5, min_periods=1).mean())
    ax.set_xlabel("env-steps (millions)")
    ax.set_ylabel("episode return (training)")
    return save(fig, out)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("--evals", type=Path, default=None)
    ap.add_argument("--out", type=Path, default=Path("docs/figures/cpu_run.png"))
    a = ap.parse_args()
    print(plot(a.run_dir, a.evals, a.out))


if __name__ == "__main__":
    main()
