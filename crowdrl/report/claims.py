"""The paper's claims, each judged *reproduced*, *not reproduced* or *unclear* from the runs.

Every claim is split into cells (one comparison each: a human model, a method, a pair of rewards
or methods). A cell compares two groups of complete runs seed by seed: seed ``s`` of one group
is paired with seed ``s`` of the other (the same seed gives both the same training-case stream
and, like every run, the same test cases), and the decision is the Student-t 95% CI of the mean
paired difference, signed so that a positive difference is what the paper claims:

* **reproduced**: the CI lies above 0;
* **not reproduced**: the CI lies below 0 (the opposite holds significantly);
* **unclear**: the CI contains 0, or fewer than 2 paired seeds (no interval).

Beside it: the probability of improvement P(X > Y) of the two seed sets with its bootstrap CI
(`crowdrl.report.stats`, rliable's estimator; in the CSV always, in the markdown only from
`POI_MIN_SEEDS` seeds on, since with 3 v 3 seeds complete separation gives a degenerate
"1.00 [1.00, 1.00]"), the group means, and the paper's numbers (`crowdrl.report.paper`: its
Mean(σ) cells, whatever the cell's statistic). A claim over several cells is *reproduced* when
every cell is, *not reproduced* when any cell is, else *unclear*. Scores: the final models' test
metrics (``eval.json``); "learns faster" uses the mean SR over the checkpoint series (the area
under the test-SR curve), and claims 1 and 2 are judged on
that too, in a second cell beside each final-SR one, when both groups have checkpoint series.
That cell is a learning-curve statistic: crowdrl's series start near 0% SR and rise, where the
paper's sit on a plateau, so it is *not* the paper's Mean(σ) statistic (docs/results.md).
Claim 3 is one group's seed mean against a threshold.

These cells and their all-of rule predate the pre-registered analysis; they stay as evidence.
The verdicts are `crowdrl.report.primary`'s (docs/analysis-plan.md).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import PurePosixPath
from typing import Any

import numpy as np
import pandas as pd

from crowdrl.report.collect import PAPER_NUM_HUMANS, humans_label, method_label, reward_label
from crowdrl.report.paper import FIG8_MAX_SR, paper_cell
from crowdrl.report.stats import probability_of_improvement_ci, t_ci
from crowdrl.report.tables import (
    DASH,
    N_BOOT,
    fmt,
    fmt_ci,
    humans_of,
    markdown_table,
    methods_of,
    run_paper_statistic,
)

REPRODUCED, NOT_REPRODUCED, UNCLEAR = "reproduced", "not reproduced", "unclear"
COLLAPSE_SR = 20.0  # claim 3: "collapses" = seed-mean final SR below this (%); paper: 5.5
PROPOSED = "gst"  # the paper's method (GST + HH Attn), the subject of claims 2 and 5
WITHOUT = ("liu", "liu_fork")  # crowdrl's rewards that stand for the paper's "without TGRF" [13]
FIG8_OTHERS = ("liu", "scan", "camrl")
POI_MIN_SEEDS = 6  # P(A better) is shown from this many paired seeds on (markdown)

CLAIMS = {
    "1": "TGRF gives a higher SR than [13], for each method (Tables I-II)",
    "2": "GST + HH Attn is the best method with TGRF (Tables I-II)",
    "3": f"Truth + HH Attn without TGRF collapses (paper: 5.5% mean SR; here: seed-mean final "
         f"SR below {COLLAPSE_SR:.0f}%)",
    "4": "ITR is lower with TGRF than with [13], for each method (Tables I-II)",
    "5": "Fig. 8 (GST + HH Attn, ORCA): TGRF learns faster (mean SR over the checkpoint series) "
         "and higher (final SR) than [13], SCAN and CAM-RL",
}

COLUMNS = ["campaign", "claim", "humans", "scope", "statistic", "n", "a_mean", "b_mean", "diff",
           "diff_lo", "diff_hi", "poi", "poi_lo", "poi_hi", "paper_a", "paper_b", "paper_diff",
           "verdict"]


def decide(lo: float, hi: float, n: int) -> str:
    """The verdict of a cell from the 95% CI ``[lo, hi]`` of its signed difference."""
    if n < 2 or not (math.isfinite(lo) and math.isfinite(hi)):
        return UNCLEAR
    return REPRODUCED if lo > 0 else NOT_REPRODUCED if hi < 0 else UNCLEAR


def combine(verdicts: Iterable[str]) -> str:
    """A claim's verdict from its cells' (none: unclear)."""
    v = list(verdicts)
    if NOT_REPRODUCED in v:
        return NOT_REPRODUCED
    return REPRODUCED if v and all(x == REPRODUCED for x in v) else UNCLEAR


def paired_difference(a: dict[int, float], b: dict[int, float]) -> tuple[float, float, float, int]:
    """``(mean, lo, hi, n)`` of ``a[s] - b[s]`` over the seeds both have (finite values only),
    with a Student-t 95% CI (NaN bounds for n < 2)."""
    d = np.array([a[s] - b[s] for s in sorted(set(a) & set(b))
                  if math.isfinite(a[s]) and math.isfinite(b[s])], dtype=np.float64)
    if d.size == 0:
        return math.nan, math.nan, math.nan, 0
    lo, hi = t_ci(d)
    return float(d.mean()), lo, hi, int(d.size)


@dataclass(frozen=True)
class Score:
    """What a cell compares: a per-run score (``SR`` in %, ``ITR`` in %, the checkpoint mean)
    and whether higher is the paper's direction."""

    name: str
    of: Callable[[pd.DataFrame], pd.Series]  # summary rows -> one value per row
    higher_is_better: bool = True


def _final(metric: str, scale: float = 1.0) -> Callable[[pd.DataFrame], pd.Series]:
    return lambda g: g[metric].astype(float) * scale


FINAL_SR = Score("final SR (%)", _final("SR", 100.0))
FINAL_ITR = Score("final ITR (%)", _final("ITR"), higher_is_better=False)
CKPT_SR = Score("mean SR over the checkpoint series (%)", lambda g: g["ckpt_SR_mean"])


def _by_seed(g: pd.DataFrame, score: Score) -> dict[int, float]:
    return {int(s): float(v) for s, v in zip(g["seed"], score.of(g), strict=True)}


def _mean(values: Iterable[float]) -> float:
    a = np.asarray([v for v in values if math.isfinite(v)], dtype=np.float64)
    return float(a.mean()) if a.size else math.nan


def compare(a: pd.DataFrame, b: pd.DataFrame, score: Score) -> dict[str, Any]:
    """A cell's numbers: group means, the signed paired difference with its CI, P(A better
    than B) with its CI (both seed sets resampled), and the verdict."""
    xa, xb = _by_seed(a, score), _by_seed(b, score)
    sign = 1.0 if score.higher_is_better else -1.0
    diff, lo, hi, n = paired_difference({s: sign * v for s, v in xa.items()},
                                        {s: sign * v for s, v in xb.items()})
    pa = [sign * v for v in xa.values() if math.isfinite(v)]
    pb = [sign * v for v in xb.values() if math.isfinite(v)]
    poi = probability_of_improvement_ci(pa, pb, N_BOOT, seed=0) if pa and pb else \
        (math.nan, math.nan, math.nan)
    if len(pa) < 2 and len(pb) < 2:  # one seed a side: the bootstrap interval is the point
        poi = (poi[0], math.nan, math.nan)
    return {"statistic": score.name, "n": n, "a_mean": _mean(xa.values()),
            "b_mean": _mean(xb.values()), "diff": diff, "diff_lo": lo, "diff_hi": hi,
            "poi": poi[0], "poi_lo": poi[1], "poi_hi": poi[2], "verdict": decide(lo, hi, n)}


def with_checkpoint_means(summary: pd.DataFrame, checkpoints: pd.DataFrame | None
                          ) -> pd.DataFrame:
    """``summary`` with ``ckpt_SR_mean``: each run's mean whole-percent SR over its checkpoint
    series (NaN for a run without ``checkpoint_evals.csv``)."""
    out = summary.copy()
    means: dict[str, float] = {}
    if checkpoints is not None and not checkpoints.empty:
        means = {str(r): run_paper_statistic(g.sort_values("update"))["SR_mean_pct"]
                 for r, g in checkpoints.groupby("run", sort=False)}
    out["ckpt_SR_mean"] = [means.get(str(r), math.nan) for r in out["run"]]
    return out


def _group(s: pd.DataFrame, humans: str, reward: str, method: str,
           reconstruction: bool | None = False) -> pd.DataFrame:
    """Runs of one humans / reward / method; ``reconstruction=None``: reconstructed or not
    (SCAN and CAM-RL are reconstructions)."""
    m = (s["humans"] == humans) & (s["reward"] == reward) & (s["method"] == method)
    if reconstruction is not None:
        m &= s["reconstruction"].astype(bool) == reconstruction
    return s[m]


def _paper(humans: str, reward: str, method: str, field: str) -> float:
    cell = paper_cell(humans, reward, method)
    return math.nan if cell is None else float(getattr(cell, field))


def _row(campaign: str, claim: str, humans: str, scope: str, numbers: dict[str, Any],
         paper_a: float = math.nan, paper_b: float = math.nan, higher: bool = True
         ) -> dict[str, Any]:
    sign = 1.0 if higher else -1.0
    return {"campaign": campaign, "claim": claim, "humans": humans, "scope": scope, **numbers,
            "paper_a": paper_a, "paper_b": paper_b, "paper_diff": sign * (paper_a - paper_b)}


def _methods(s: pd.DataFrame, humans: str, reward: str) -> list[str]:
    """The paper's methods among the runs (variants such as ``gst+sfgst`` are crowdrl's labelled
    extras: in the tables, not in the claims)."""
    g = s[(s["humans"] == humans) & (s["reward"] == reward)]
    return [m for m in methods_of(g) if "+" not in m] if not g.empty else []


def _sr_scores(a: pd.DataFrame, b: pd.DataFrame) -> list[Score]:
    """The SR statistics of a claim 1 / 2 cell: the final SR, and the paper's (the checkpoint
    series' mean) when both groups have series."""
    both = all("ckpt_SR_mean" in g and g["ckpt_SR_mean"].notna().any() for g in (a, b))
    return [FINAL_SR, CKPT_SR] if both else [FINAL_SR]


def _humans(s: pd.DataFrame) -> list[str]:
    return humans_of(s) if not s.empty else []


def claim_cells(summary: pd.DataFrame, campaign: str = ".") -> pd.DataFrame:
    """Every cell of claims 1-5 the complete runs of one campaign allow (`COLUMNS`).

    ``summary``: `crowdrl.report.collect.summary_frame` rows with ``ckpt_SR_mean``
    (`with_checkpoint_means`). A cell needs runs on both sides; the verdict needs >= 2 paired
    seeds.
    """
    s, rows = summary, []
    for h in _humans(s):
        for other in WITHOUT:  # (1) and (4): TGRF vs [13], method by method
            for m in _methods(s, h, "tgrf"):
                a, b = _group(s, h, "tgrf", m), _group(s, h, other, m)
                if b.empty:
                    continue
                scope = f"{method_label(m)}: TGRF vs {reward_label(other)}"
                for score in _sr_scores(a, b):
                    rows.append(_row(campaign, "1", h, scope, compare(a, b, score),
                                     _paper(h, "tgrf", m, "SR_mean"),
                                     _paper(h, other, m, "SR_mean")))
                rows.append(_row(campaign, "4", h, scope, compare(a, b, FINAL_ITR),
                                 _paper(h, "tgrf", m, "ITR"), _paper(h, other, m, "ITR"),
                                 higher=False))
        gst = _group(s, h, "tgrf", PROPOSED)  # (2): GST vs every other method, with TGRF
        for m in _methods(s, h, "tgrf"):
            if m == PROPOSED or gst.empty:
                continue
            b = _group(s, h, "tgrf", m)
            for score in _sr_scores(gst, b):
                rows.append(_row(campaign, "2", h, f"GST + HH Attn vs {method_label(m)} (TGRF)",
                                 compare(gst, b, score), _paper(h, "tgrf", PROPOSED, "SR_mean"),
                                 _paper(h, "tgrf", m, "SR_mean")))
        for other in WITHOUT:  # (3): Truth without TGRF, against the threshold
            g = _group(s, h, other, "truth")
            if g.empty:
                continue
            sr = 100.0 * g["SR"].astype(float).to_numpy()
            lo, hi = t_ci(sr)
            # signed so that "below the threshold" is positive: CI of COLLAPSE_SR - SR
            rows.append(_row(campaign, "3", h, f"Truth + HH Attn, {reward_label(other)}", {
                "statistic": "final SR (%) vs the collapse threshold", "n": int(sr.size),
                "a_mean": float(sr.mean()), "b_mean": COLLAPSE_SR,
                "diff": COLLAPSE_SR - float(sr.mean()), "diff_lo": COLLAPSE_SR - hi,
                "diff_hi": COLLAPSE_SR - lo, "poi": math.nan, "poi_lo": math.nan,
                "poi_hi": math.nan, "verdict": decide(COLLAPSE_SR - hi, COLLAPSE_SR - lo,
                                                      int(sr.size))},
                _paper(h, other, "truth", "SR_mean"), COLLAPSE_SR, higher=False))
    tg = _group(s, "orca", "tgrf", PROPOSED)  # (5): Fig. 8
    for other in FIG8_OTHERS:
        b = _group(s, "orca", other, PROPOSED, reconstruction=None)
        if tg.empty or b.empty:
            continue
        label = reward_label(other, bool(b["reconstruction"].astype(bool).any()))
        rows.append(_row(campaign, "5", "orca", f"faster: TGRF vs {label}",
                         compare(tg, b, CKPT_SR), _paper("orca", "tgrf", PROPOSED, "SR_mean"),
                         _paper("orca", other, PROPOSED, "SR_mean")))
        rows.append(_row(campaign, "5", "orca", f"higher: TGRF vs {label}",
                         compare(tg, b, FINAL_SR), FIG8_MAX_SR["tgrf"], FIG8_MAX_SR["others"]))
    return pd.DataFrame(rows, columns=COLUMNS)


def campaign_of(run: str) -> str:
    """The campaign of a run, from its path ``<campaign>/<sweep>/<run>`` under the report's
    root (``"."`` for ``<sweep>/<run>``): one ``results_dir`` of ``crowdrl.run``."""
    parts = PurePosixPath(run).parts
    return PurePosixPath(*parts[:-2]).as_posix() if len(parts) > 2 else "."


def claims_frame(summary: pd.DataFrame, checkpoints: pd.DataFrame | None = None
                 ) -> tuple[pd.DataFrame, list[str]]:
    """`claim_cells` of every campaign under the report's root, and notes.

    Only runs in the paper's crowd (`PAPER_NUM_HUMANS`) are judged; the others are counted in
    the notes.
    Runs of one campaign are judged together (Table I, Table II and Fig. 8 sweeps side by
    side); when a run's humans / reward / method / seed repeats in two sweeps of a campaign the
    pairing is ambiguous, so that campaign is judged sweep by sweep (said in the notes).
    """
    if summary.empty:
        return pd.DataFrame(columns=COLUMNS), []
    s = with_checkpoint_means(summary, checkpoints)
    s["campaign"] = [campaign_of(r) for r in s["run"]]
    frames, notes = [], []
    if "num_humans" in s.columns:
        other = s[s["num_humans"] != PAPER_NUM_HUMANS]
        if not other.empty:
            sizes = ", ".join(str(n) for n in sorted(set(other["num_humans"])))
            notes.append(f"{len(other)} complete run(s) with a crowd of {sizes} humans (the "
                         f"paper's: {PAPER_NUM_HUMANS}) are not judged against its claims.")
        s = s[s["num_humans"] == PAPER_NUM_HUMANS]
    for camp, g in s.groupby("campaign", sort=True):
        key = ["humans", "reward", "reconstruction", "method", "seed"]
        if g.duplicated(key).any():
            notes.append(f"Campaign `{camp}`: runs repeat across sweeps "
                         f"({', '.join(sorted(set(g['sweep'])))}); judged sweep by sweep.")
            frames += [claim_cells(gs, f"{camp}/{sw}" if camp != "." else sw)
                       for sw, gs in g.groupby("sweep", sort=True)]
        else:
            frames.append(claim_cells(g, str(camp)))
    frames = [f for f in frames if not f.empty]
    return (pd.concat(frames, ignore_index=True) if frames else pd.DataFrame(columns=COLUMNS),
            notes)


def claim_verdicts(cells: pd.DataFrame) -> pd.DataFrame:
    """One row per campaign x claim x humans: the combined verdict and the cell counts."""
    rows = []
    for (camp, claim, h), g in cells.groupby(["campaign", "claim", "humans"], sort=True):
        v = list(g["verdict"])
        rows.append({"campaign": camp, "claim": claim, "humans": h, "verdict": combine(v),
                     "cells": len(v), **{k: v.count(k) for k in
                                         (REPRODUCED, NOT_REPRODUCED, UNCLEAR)}})
    return pd.DataFrame(rows, columns=["campaign", "claim", "humans", "verdict", "cells",
                                       REPRODUCED, NOT_REPRODUCED, UNCLEAR])


def _pp(v: float, lo: float, hi: float) -> str:
    if not math.isfinite(v):
        return DASH
    return f"{v:+.1f} {fmt_ci(lo, hi)}" if math.isfinite(lo) else f"{v:+.1f} [{DASH}]"


def claims_markdown(cells: pd.DataFrame, notes: list[str] | None = None) -> str:
    """The claims section: per claim its text, the verdict per human model, then its cells."""
    parts = [f"- {n}" for n in notes or []]
    if cells.empty:
        return "\n".join([*parts, "No complete runs that any claim compares (it needs, e.g., "
                                   "TGRF and [13] runs of one method in the paper's crowd).\n"])
    verdicts = claim_verdicts(cells)
    for camp in sorted(set(cells["campaign"])):
        if len(set(cells["campaign"])) > 1 or camp != ".":
            parts.append(f"\n#### Campaign `{camp}`\n")
        for claim, text in CLAIMS.items():
            c = cells[(cells["campaign"] == camp) & (cells["claim"] == claim)]
            v = verdicts[(verdicts["campaign"] == camp) & (verdicts["claim"] == claim)]
            if c.empty:
                parts.append(f"**({claim}) {text}**: no runs to compare; unclear.\n")
                continue
            summary = "; ".join(
                f"{humans_label(r.humans)}: **{r.verdict}** ({r.reproduced} of {r.cells} cells "
                f"reproduced, {getattr(r, 'not_reproduced', 0)} not, {r.unclear} unclear)"
                for r in v.rename(columns={NOT_REPRODUCED: "not_reproduced"}).itertuples())
            t = pd.DataFrame({
                "Humans": c["humans"].map(humans_label), "Comparison": c["scope"],
                "Statistic": c["statistic"], "paired seeds": c["n"].astype(str),
                "means (A, B)": [f"{fmt(x, 1)}, {fmt(y, 1)}" for x, y in
                                 zip(c["a_mean"], c["b_mean"], strict=True)],
                "difference [95% t-CI]": [_pp(x, lo, hi) for x, lo, hi in
                                          zip(c["diff"], c["diff_lo"], c["diff_hi"], strict=True)],
                "P(A better) [95% CI]": [DASH if not math.isfinite(p) or n < POI_MIN_SEEDS
                                         else f"{p:.2f} {fmt_ci(lo, hi, 2)}" if
                                         math.isfinite(lo) else f"{p:.2f} [{DASH}]"
                                         for p, lo, hi, n in zip(c["poi"], c["poi_lo"],
                                                                 c["poi_hi"], c["n"],
                                                                 strict=True)],
                "paper Mean(σ) or ITR (A, B; difference)": [
                    DASH if not math.isfinite(d) else f"{fmt(x, 1)}, {fmt(y, 1)}; {d:+.1f}"
                    for x, y, d in zip(c["paper_a"], c["paper_b"], c["paper_diff"], strict=True)],
                "verdict": c["verdict"]})
            parts += [f"**({claim}) {text}** — {summary}\n", markdown_table(t, "Humans")]
    return "\n".join(parts)
