"""An extra, labelled analysis: what the table would read had poor runs been restarted.

The paper's author restarted runs whose training reward was low after "approximately 6000
episodes" (TGRF issue #3; fidelity audit §4.3), so its cells describe runs that survived an
early check. crowdrl's tables keep every seed. This emulates the check on top of the complete
set, without dropping anything from it: per table row with >= 2 complete seeds, the run kept is
the one with the highest mean training ``episode_return`` (``progress.csv``) over the window
``(CHECK_FRACTION - WINDOW, CHECK_FRACTION]`` of its budget, the seed a researcher restarting
the others would have kept (ties: the lowest seed). Its final and checkpoint-series SRs are set
beside the all-seed means and the paper's cells.

The paper's 6000 "episodes" are PPO updates (audit §4.5) of about 20833 in its 1e7-step budget,
hence `CHECK_FRACTION` = 0.29 of each run's budget. The table also says, per row, whether the
early pick is the seed with the best final SR, and how many seed pairs the early score orders
as the final SR does, i.e. whether an early check predicts the outcome.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pandas as pd

from crowdrl.report.collect import (
    humans_label,
    in_paper_order,
    method_label,
    reward_label,
)
from crowdrl.report.paper import paper_cell
from crowdrl.report.tables import DASH, markdown_table, run_paper_statistic

CHECK_FRACTION = 6000 / 20833  # the author's check, as a fraction of the 1e7-step budget
WINDOW = 0.05  # the early score averages the training log over this much budget before it
GROUP = ["sweep", "humans", "reward", "reconstruction", "method"]


def early_return(progress: pd.DataFrame) -> float:
    """One run's early score: the mean ``episode_return`` of its ``progress.csv`` rows whose
    ``frames`` lie in ``(CHECK_FRACTION - WINDOW, CHECK_FRACTION]`` of its budget (the largest
    ``frames`` logged; a complete run reaches its budget). NaN when no row lies there."""
    if progress.empty or "episode_return" not in progress.columns:
        return math.nan
    frames = pd.to_numeric(progress["frames"], errors="coerce").to_numpy(np.float64)
    ret = pd.to_numeric(progress["episode_return"], errors="coerce").to_numpy(np.float64)
    frac = frames / np.nanmax(frames)
    sel = (frac > CHECK_FRACTION - WINDOW - 1e-9) & (frac <= CHECK_FRACTION + 1e-9)
    sel &= np.isfinite(ret)
    return float(ret[sel].mean()) if sel.any() else math.nan


def kept_seed(scores: dict[int, float]) -> int | None:
    """The seed with the highest finite early score (ties: the lowest seed); None if none."""
    finite = sorted((s, v) for s, v in scores.items() if math.isfinite(v))
    if not finite:
        return None
    best = max(v for _, v in finite)
    return next(s for s, v in finite if v == best)


def seed_frame(summary: pd.DataFrame, progress: pd.DataFrame) -> pd.DataFrame:
    """One row per complete run of a table row with >= 2 complete seeds: its `GROUP` keys,
    seed, early score (`early_return`) and final SR (%), seeds in order."""
    if summary.empty:
        return pd.DataFrame(columns=[*GROUP, "seed", "run", "early_return", "final_SR"])
    early = {run: early_return(p) for run, p in progress.groupby("run")} \
        if not progress.empty else {}
    summary = summary.reset_index(drop=True)
    sizes = summary.groupby(GROUP, sort=False)["run"].transform("size")
    out = summary.loc[sizes >= 2, [*GROUP, "seed", "run"]].copy()
    out["seed"] = out["seed"].astype(int)
    out["early_return"] = [early.get(r, math.nan) for r in out["run"]]
    out["final_SR"] = 100.0 * summary.loc[sizes >= 2, "SR"].astype(float)
    return out.sort_values([*GROUP, "seed"], kind="stable").reset_index(drop=True)


def concordance(seeds: pd.DataFrame) -> tuple[int, int]:
    """Within each table row, the pairs of seeds whose early scores and final SRs both differ:
    ``(pairs ordered the same way by both, all such pairs)``. Half is what a coin would get;
    all of them means the early check predicts which seed ends best."""
    same = total = 0
    for _, g in seeds.groupby(GROUP, sort=False):
        e, f = g["early_return"].to_numpy(np.float64), g["final_SR"].to_numpy(np.float64)
        for i, j in itertools.combinations(range(len(g)), 2):
            de, df = e[i] - e[j], f[i] - f[j]
            if math.isfinite(de) and de != 0 and df != 0:
                total += 1
                same += int((de > 0) == (df > 0))
    return same, total


def restart_frame(summary: pd.DataFrame, progress: pd.DataFrame,
                  checkpoints: pd.DataFrame, seeds: pd.DataFrame | None = None) -> pd.DataFrame:
    """One row per table row with >= 2 complete seeds: every seed's early score, the kept
    seed, its final SR and checkpoint-series statistic beside the all-seed means (percents),
    whether it is the best-final seed, and the paper's cells. ``seeds``: their `seed_frame`,
    when the caller has it already."""
    seeds = seed_frame(summary, progress) if seeds is None else seeds
    if seeds.empty:
        return pd.DataFrame()
    stats = {run: run_paper_statistic(c.sort_values("update", kind="stable"))
             for run, c in checkpoints.groupby("run")} if not checkpoints.empty else {}
    rows = []
    for key, g in seeds.groupby(GROUP, sort=False):
        seed_run = dict(zip(g["seed"], g["run"], strict=True))
        scores = dict(zip(g["seed"], g["early_return"], strict=True))
        keep = kept_seed(scores)
        if keep is None:
            continue
        final = dict(zip(g["seed"], g["final_SR"], strict=True))
        series = {s: stats[run] for s, run in seed_run.items() if run in stats}
        ident = dict(zip(GROUP, key, strict=True))
        cell = paper_cell(ident["humans"], ident["reward"], ident["method"])
        kept_series = series.get(keep, {})
        rows.append({
            **ident, "seeds": len(g),
            "early_returns": ", ".join(f"s{s} {v:.2f}" for s, v in scores.items()),
            "kept_seed": keep, "kept_final_SR": final[keep],
            "all_final_SR": float(np.mean(list(final.values()))),
            "kept_is_best_final": final[keep] == max(final.values()),
            "kept_series_mean_SR": kept_series.get("SR_mean_pct", math.nan),
            "kept_best_ckpt_SR": 100.0 * kept_series.get("best_SR", math.nan),
            "all_series_mean_SR": float(np.mean([v["SR_mean_pct"] for v in series.values()]))
            if series else math.nan,
            "paper_SR_mean": cell.SR_mean if cell else math.nan,
            "paper_SR": cell.SR if cell else math.nan})
    out = pd.DataFrame(rows)
    if out.empty:
        return out
    return in_paper_order(out)


def _num(v: float, digits: int = 1) -> str:
    return f"{v:.{digits}f}" if isinstance(v, int | float) and math.isfinite(v) else DASH


def restart_markdown(rs: pd.DataFrame, seeds: pd.DataFrame | None = None) -> str:
    """The Markdown of `restart_frame`, with a closing line: how often the early pick is the
    best-final seed and its mean gain over the all-seed mean, and (given `seed_frame`) how
    many seed pairs the early score orders as the final SR does (`concordance`)."""
    if rs.empty:
        return ("No table row with two or more complete seeds that logged a training return "
                "(`progress.csv` `episode_return`) in the check window.\n")
    shown = pd.DataFrame({
        "Humans": rs["humans"].map(humans_label),
        "Reward": [reward_label(r, bool(c)) for r, c in
                   zip(rs["reward"], rs["reconstruction"], strict=True)],
        "Method": rs["method"].map(method_label),
        "early return per seed": rs["early_returns"],
        "kept": [f"s{s}" for s in rs["kept_seed"]],
        "final SR (%), kept / all seeds": [f"{_num(a)} / {_num(b)}" for a, b in
                                           zip(rs["kept_final_SR"], rs["all_final_SR"],
                                               strict=True)],
        "kept = best final": ["yes" if v else "no" for v in rs["kept_is_best_final"]],
        "series mean SR (%), kept / all": [f"{_num(a)} / {_num(b)}" for a, b in
                                           zip(rs["kept_series_mean_SR"],
                                               rs["all_series_mean_SR"], strict=True)],
        "best ckpt SR (%), kept": [_num(v) for v in rs["kept_best_ckpt_SR"]],
        "paper Mean / SR (%)": [f"{_num(a)} / {_num(b, 0)}" for a, b in
                                zip(rs["paper_SR_mean"], rs["paper_SR"], strict=True)]})
    gain = rs["kept_final_SR"] - rs["all_final_SR"]
    hits = int(rs["kept_is_best_final"].sum())
    same, pairs = concordance(seeds) if seeds is not None else (0, 0)
    order = (f" Within rows, the early score orders {same} of {pairs} seed pairs as their "
             "final SRs are ordered (a coin: half)." if pairs else "")
    return (markdown_table(shown, "Humans") + "\n"
            f"The early pick is the best-final seed in {hits} of {len(rs)} rows; it raises the "
            f"row's final SR by {gain.mean():+.1f} points on average over the all-seed mean "
            f"(range {gain.min():+.1f} … {gain.max():+.1f}).{order}\n")
