"""Compare training-preset candidates: validation curves (the selection) and test checkpoints.

    python -m crowdrl.docfigures.tuning SWEEP_DIR [SWEEP_DIR ...] [--target 0.85] \
        [--out docs/figures/tuning.png] [--table docs/results/tuning/summary.md] [--select]

Each ``SWEEP_DIR`` holds one candidate's runs (one folder per seed, as ``crowdrl.run`` writes
them): ``curve.csv`` are the learning-curve evaluations (validation cases when the runs set
``train.eval_case_offset``), ``checkpoint_evals.csv`` the checkpoint series on the 500 test
cases. The candidates are chosen on the first; the second is reported, never used to choose.
Per run the table gives the env-steps and training minutes to the first evaluation at or above
``--target``, the final SR and the mean over the last three evaluations, for both.

A candidate folder may hold several arms (rewards: ``constvel-<reward>-orca-s<seed>``);
``--select`` applies the selection rule of docs/analysis-plan.md section 1.6 to each arm
(`select`) and prints its best candidate.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import pandas as pd  # noqa: E402

from crowdrl.docfigures import save  # noqa: E402
from crowdrl.report.tables import markdown_table  # noqa: E402

COLUMNS = ["candidate", "arm", "seed", "complete", "val_steps_to_target",
           "val_minutes_to_target", "val_final_SR", "val_last3_SR", "test_steps_to_target",
           "test_final_SR", "test_last3_SR", "wall_minutes", "env_steps_per_s"]


def _runs(sweep: Path) -> list[Path]:
    return sorted(p for p in sweep.iterdir() if (p / "curve.csv").exists())


def _seed(run: Path) -> int:
    return int(run.name.rsplit("-s", 1)[1])


def _arm(run: Path) -> str:
    """The reward of a run folder ``<method>-<reward>-<humans>-s<seed>``."""
    return run.name.split("-")[1]


def _first(df: pd.DataFrame, target: float, col: str) -> float:
    hit = df[df["SR"] >= target]
    return float(hit[col].iloc[0]) if len(hit) else float("nan")


def summarize(sweeps: list[Path], target: float) -> pd.DataFrame:
    """One row per run of every candidate (`COLUMNS`); NaN where a file or a hit is missing."""
    rows = []
    for sweep in sweeps:
        for run in _runs(sweep):
            val = pd.read_csv(run / "curve.csv")
            ck = run / "checkpoint_evals.csv"
            test = pd.read_csv(ck) if ck.exists() else pd.DataFrame(columns=["frames", "SR"])
            prog = pd.read_csv(run / "progress.csv")
            wall = float(val["wall_s"].iloc[-1]) if "wall_s" in val else float("nan")
            rows.append({
                "candidate": sweep.name, "arm": _arm(run), "seed": _seed(run),
                "complete": (run / "COMPLETE").exists(),
                "val_steps_to_target": _first(val, target, "frames"),
                "val_minutes_to_target": _first(val, target, "wall_s") / 60
                if "wall_s" in val else float("nan"),
                "val_final_SR": float(val["SR"].iloc[-1]),
                "val_last3_SR": float(val["SR"].tail(3).mean()),
                "test_steps_to_target": _first(test, target, "frames") if len(test) else
                float("nan"),
                "test_final_SR": float(test["SR"].iloc[-1]) if len(test) else float("nan"),
                "test_last3_SR": float(test["SR"].tail(3).mean()) if len(test) else float("nan"),
                "wall_minutes": wall / 60,
                "env_steps_per_s": float(prog["env_steps_per_s"].median())})
    return pd.DataFrame(rows, columns=COLUMNS)


PRESET = "lr1e-3_lin_e5"  # the cpu preset: a remaining tie goes to it
SELECT_COLUMNS = ["arm", "candidate", "seeds", "qualifies", "median_val_steps_to_target",
                  "mean_val_last3_SR", "best", "complete"]


def select(t: pd.DataFrame, target: float, seeds: int = 3,
           preset: str = PRESET) -> pd.DataFrame:
    """The selection rule per arm over its candidates (docs/analysis-plan.md 1.6), one row per
    arm x candidate, ``best`` marking the winner.

    A candidate **qualifies** when each of its ``seeds`` complete runs ends (mean of its last
    three validation evaluations) at >= ``target``; of the qualifying ones the lower median
    env-steps to the first validation evaluation >= ``target`` wins; if none qualifies, the
    higher mean final validation SR; a remaining tie goes to ``preset``. An arm with a
    candidate short of ``seeds`` complete runs gets no winner (``complete`` False).
    """
    rows = []
    for (arm, cand), g in t[t["complete"]].groupby(["arm", "candidate"], sort=True):
        rows.append({"arm": arm, "candidate": cand, "seeds": len(g),
                     "qualifies": len(g) >= seeds and bool((g["val_last3_SR"] >= target).all()),
                     "median_val_steps_to_target": float(g["val_steps_to_target"].median()),
                     "mean_val_last3_SR": float(g["val_last3_SR"].mean())})
    out = pd.DataFrame(rows, columns=SELECT_COLUMNS[:-2])
    out["best"], out["complete"] = False, False
    for arm, g in out.groupby("arm", sort=False):
        cands = set(t.loc[t["arm"] == arm, "candidate"])
        if (g["seeds"] < seeds).any() or set(g["candidate"]) != cands:
            continue
        pool = g[g["qualifies"]]
        key = ("median_val_steps_to_target", True) if len(pool) else ("mean_val_last3_SR", False)
        pool = pool if len(pool) else g
        best = pool[key[0]].min() if key[1] else pool[key[0]].max()
        tied = pool[pool[key[0]] == best]
        win = preset if preset in set(tied["candidate"]) else tied["candidate"].iloc[0]
        out.loc[g.index, "complete"] = True
        out.loc[g.index[g["candidate"] == win], "best"] = True
    return out


def plot(sweeps: list[Path], target: float, out: Path) -> Path:
    """Validation SR (left) and test-checkpoint SR (right) vs env-steps: one colour per
    candidate, thin lines per seed, the thick line their mean."""
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8), sharey=True)
    for i, sweep in enumerate(sweeps):
        color = f"C{i}"
        for ax, name in zip(axes, ("curve.csv", "checkpoint_evals.csv"), strict=True):
            frames = []
            for run in _runs(sweep):
                if not (run / name).exists():
                    continue
                d = pd.read_csv(run / name)
                ax.plot(d["frames"] / 1e6, d["SR"], color=color, lw=0.7, alpha=0.5)
                frames.append(d.set_index("frames")["SR"])
            if frames:
                mean = pd.concat(frames, axis=1).mean(axis=1)
                ax.plot(mean.index / 1e6, mean.values, color=color, lw=2,
                        label=f"{sweep.name} (n={len(frames)})")
    for ax, title in zip(axes, ("validation cases (selection)", "500 test cases (checkpoints)"),
                         strict=True):
        ax.axhline(target, ls=":", c="k", lw=0.8)
        ax.set_title(title)
        ax.set_xlabel("env-steps (millions)")
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7, loc="lower right")
    axes[0].set_ylabel("SR (mean action)")
    axes[0].set_ylim(0, 1)
    return save(fig, out, dpi=100)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("sweeps", type=Path, nargs="+")
    ap.add_argument("--target", type=float, default=0.85)
    ap.add_argument("--out", type=Path, default=Path("docs/figures/tuning.png"))
    ap.add_argument("--table", type=Path, default=None, help="also write the table (.md/.csv)")
    ap.add_argument("--select", action="store_true",
                    help="apply the selection rule per arm (docs/analysis-plan.md 1.6)")
    a = ap.parse_args()
    for s in a.sweeps:
        if not s.is_dir():
            ap.error(f"sweeps: {s} is not a directory")
    t = summarize(a.sweeps, a.target)
    shown = t.map(lambda v: "-" if v != v else f"{v:.3g}" if isinstance(v, float) else str(v))
    text = markdown_table(shown, "candidate") if a.table is None or a.table.suffix == ".md" \
        else t.to_csv(index=False)
    if a.table is not None:
        a.table.parent.mkdir(parents=True, exist_ok=True)
        a.table.write_text(text + "\n")
    print(text)
    if a.select:
        sel = select(t, a.target)
        print(markdown_table(sel.map(lambda v: f"{v:.3g}" if isinstance(v, float) else str(v)),
                             "arm"))
    print(plot(a.sweeps, a.target, a.out))


if __name__ == "__main__":
    main()
