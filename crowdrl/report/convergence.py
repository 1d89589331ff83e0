"""Is the budget converged? The test-SR trend over the last part of each run's checkpoint series.

Per complete run with a checkpoint series (``checkpoint_evals.csv``): the least-squares slope of
its whole-percent test SR against the fraction of the run's budget, over the checkpoints in the
last `LATE_FRACTION` of the budget (the last four of the `cpu` preset's eleven, 70-100%),
in percentage points per tenth of the budget. Per table row (sweep, humans, reward, method): the
seed mean of the slopes with a Student-t 95% CI, and

* **flat** when it lies within ±`FLAT_PP` points per tenth (a converged row; checked first, so
  a row that still creeps up by less than that is flat, not rising);
* **still rising** when the CI lies above 0 (more budget would likely raise the row's SR);
* **falling** when it lies below 0;
* **no clear trend** otherwise, and with one seed (no interval; the slope is still shown).

A row whose mean final-checkpoint SR is at least `CEILING_SR` is also marked *at its ceiling*:
within the analysis plan's 3-point margin of 100%, there is no room left to rise.

A test SR on 500 cases has a standard error of ~2 points, so one run's late slope is noisy; the
seed CI is what decides.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from crowdrl.report.collect import (
    humans_label,
    in_paper_order,
    method_label,
    reward_label,
)
from crowdrl.report.stats import t_ci
from crowdrl.report.tables import DASH, fmt_ci, markdown_table, whole_percent

LATE_FRACTION = 0.35  # the late part of the budget whose checkpoints the slope is fitted on
FLAT_PP = 2.0  # |CI| within this many points per tenth of the budget: flat
MIN_POINTS = 3
CEILING_SR = 97.0  # final SR (%) from which a row is "at its ceiling"
RISING, FALLING, FLAT, NO_TREND = "still rising", "falling", "flat", "no clear trend"
GROUP = ["sweep", "humans", "reward", "reconstruction", "method"]


def late_slope(ckpt: pd.DataFrame) -> tuple[float, int]:
    """``(slope, points)`` of one run's series (rows with ``frames`` and ``SR``): the
    whole-percent SR's least-squares slope per tenth of the budget over the checkpoints in its
    last `LATE_FRACTION` (NaN with fewer than `MIN_POINTS`)."""
    c = ckpt.sort_values("frames")
    frac = c["frames"].to_numpy(np.float64) / float(c["frames"].max())
    late = frac >= 1.0 - LATE_FRACTION - 1e-9
    x, y = frac[late] * 10.0, whole_percent(c["SR"].to_numpy(np.float64)[late])
    if x.size < MIN_POINTS:
        return math.nan, int(x.size)
    return float(np.polyfit(x, y, 1)[0]), int(x.size)


def trend(lo: float, hi: float, n: int) -> str:
    """The verdict of a row from the CI ``[lo, hi]`` of its mean late slope over ``n`` seeds."""
    if n < 2 or not (math.isfinite(lo) and math.isfinite(hi)):
        return NO_TREND
    if -FLAT_PP <= lo and hi <= FLAT_PP:
        return FLAT
    return RISING if lo > 0 else FALLING if hi < 0 else NO_TREND


def convergence_frame(checkpoints: pd.DataFrame) -> pd.DataFrame:
    """One row per table row with checkpoint series: seeds, the late slope's seed mean, its CI
    and range, the mean final-checkpoint SR and the `trend` verdict."""
    if checkpoints.empty:
        return pd.DataFrame()
    rows = []
    for key, g in checkpoints.groupby(GROUP, sort=False):
        per_run = [late_slope(r) for _, r in g.groupby("run", sort=True)]
        slopes = np.array([s for s, _ in per_run if math.isfinite(s)])
        if slopes.size == 0:
            continue
        lo, hi = t_ci(slopes) if slopes.size >= 2 else (math.nan, math.nan)
        final = g.sort_values("frames").groupby("run")["SR"].last().mean() * 100.0
        rows.append({**dict(zip(GROUP, key, strict=True)), "seeds": int(slopes.size),
                     "points": min(n for _, n in per_run), "slope": float(slopes.mean()),
                     "slope_lo": lo, "slope_hi": hi, "slope_min": float(slopes.min()),
                     "slope_max": float(slopes.max()), "final_SR": float(final),
                     "trend": trend(lo, hi, int(slopes.size)),
                     "at_ceiling": bool(final >= CEILING_SR)})
    out = pd.DataFrame(rows)
    if out.empty:
        return out
    return in_paper_order(out)


def convergence_markdown(conv: pd.DataFrame) -> str:
    """The Markdown of `convergence_frame`."""
    if conv.empty:
        return "No checkpoint series (`checkpoint_evals.csv`) with enough late checkpoints.\n"
    shown = pd.DataFrame({
        "Humans": conv["humans"].map(humans_label),
        "Reward": [reward_label(r, bool(c)) for r, c in
                   zip(conv["reward"], conv["reconstruction"], strict=True)],
        "Method": conv["method"].map(method_label),
        "seeds": conv["seeds"].astype(str),
        "late checkpoints": conv["points"].astype(str),
        "final SR (%)": [f"{v:.1f}" for v in conv["final_SR"]],
        "late slope (points per 10% of budget)": [
            f"{s:+.1f} {fmt_ci(lo, hi)}" if math.isfinite(lo) else f"{s:+.1f} [{DASH}]"
            for s, lo, hi in zip(conv["slope"], conv["slope_lo"], conv["slope_hi"],
                                 strict=True)],
        "seed range": [f"{a:+.1f} … {b:+.1f}" if n > 1 else DASH for a, b, n in
                       zip(conv["slope_min"], conv["slope_max"], conv["seeds"], strict=True)],
        "trend": [f"{t}, at its ceiling" if c else t for t, c in
                  zip(conv["trend"], conv["at_ceiling"], strict=True)]})
    return markdown_table(shown, "Humans")
