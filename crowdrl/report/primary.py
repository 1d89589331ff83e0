"""The pre-registered primary contrasts of the paper's claims (docs/analysis-plan.md).

Each contrast compares two sides over one or more method strata (e.g. TGRF − [13] over the
predictor rows) by the method-stratified Welch estimate (`crowdrl.report.stats.stratified_welch`:
seeds are the unit, strata weigh equally), with Holm's correction within each claim's family and
a TOST equivalence test at a margin fixed in the plan. Its verdict is four-way:

* **reproduced**: Holm-adjusted two-sided p < 0.05, difference in the paper's direction;
* **not reproduced**: the same, against it;
* **equivalent**: neither, and the Holm-adjusted TOST p < 0.05 (within ±margin);
* **unclear**: none of these.

Claim 3 is one group's seed mean against the collapse threshold (its t-CI below: reproduced,
above: not reproduced). Beside each: the paired estimate (a sensitivity column, never a verdict),
the paper's own difference (its Mean(σ) statistic) and whether every stratum has the seeds the
plan fixes (`PLANNED_SEEDS`); a contrast short of them is **interim**.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from crowdrl.report.claims import (
    CKPT_SR,
    COLLAPSE_SR,
    FINAL_ITR,
    FINAL_SR,
    NOT_REPRODUCED,
    REPRODUCED,
    UNCLEAR,
    Score,
    _by_seed,
    _group,
)
from crowdrl.report.collect import PAPER_NUM_HUMANS, humans_label, method_label
from crowdrl.report.paper import paper_cell
from crowdrl.report.stats import holm, stratified_welch, tost_p

EQUIVALENT = "equivalent"
ALPHA = 0.05
SR_MARGIN, ITR_MARGIN = 3.0, 0.5  # points, fixed in docs/analysis-plan.md before the data
PREDICTORS = ("constvel", "gst", "truth")
# seeds per group that the plan fixes: the eight Tier-1 groups get seeds 0-7, all others 0-2
TIER1 = {("orca", r, m) for r in ("tgrf", "liu", "liu_fork") for m in ("constvel", "gst")} | {
    ("sf", r, "gst") for r in ("tgrf", "liu")}


def planned_seeds(humans: str, reward: str, method: str) -> int:
    """The seeds the analysis plan fixes for a group (8 for Tier 1, else 3)."""
    return 8 if (humans, reward, method) in TIER1 else 3


@dataclass(frozen=True)
class Side:
    """One side of a stratum: a reward and a method (SCAN / CAM-RL: reconstructions)."""

    reward: str
    method: str
    reconstruction: bool | None = False


@dataclass(frozen=True)
class Contrast:
    """A primary contrast: ``strata`` of (A, B) sides under one human model, a score, a
    margin; > 0 is the paper's direction (the score's sign applied to both sides)."""

    id: str
    claim: str
    humans: str
    text: str
    strata: tuple[tuple[Side, Side], ...]
    score: Score = FINAL_SR
    margin: float = SR_MARGIN
    threshold: float | None = None  # claim 3: side A's mean against this, no B
    family: str = field(default="")

    @property
    def fam(self) -> str:
        return self.family or self.claim


def _vs(humans: str, other: str, methods: tuple[str, ...]) -> tuple[tuple[Side, Side], ...]:
    return tuple((Side("tgrf", m), Side(other, m)) for m in methods
                 if humans == "orca" or m != "truth")


CONTRASTS: tuple[Contrast, ...] = (
    Contrast("1a", "1", "orca", "TGRF − [13] (CN++ constants), predictor rows",
             _vs("orca", "liu", PREDICTORS)),
    Contrast("1b", "1", "orca", "TGRF − [13] (TGRF-fork constants: the r_disc-shape ablation)",
             _vs("orca", "liu_fork", ("constvel", "gst"))),
    Contrast("1c", "1", "sf", "TGRF − [13] (CN++ constants), predictor rows",
             _vs("sf", "liu", PREDICTORS)),
    Contrast("2a", "2", "orca", "GST − Const vel (TGRF)",
             ((Side("tgrf", "gst"), Side("tgrf", "constvel")),)),
    Contrast("2b", "2", "orca", "GST − Truth (TGRF)",
             ((Side("tgrf", "gst"), Side("tgrf", "truth")),)),
    Contrast("2c", "2", "sf", "GST − Const vel (TGRF)",
             ((Side("tgrf", "gst"), Side("tgrf", "constvel")),)),
    Contrast("3a", "3", "orca", "Truth + [13] (CN++ constants) below the collapse threshold",
             ((Side("liu", "truth"), Side("liu", "truth")),), threshold=COLLAPSE_SR),
    Contrast("4a", "4", "orca", "ITR: [13] (CN++) − TGRF, predictor rows",
             _vs("orca", "liu", PREDICTORS), FINAL_ITR, ITR_MARGIN),
    Contrast("4b", "4", "orca", "ITR: [13] (TGRF fork) − TGRF, predictor rows",
             _vs("orca", "liu_fork", ("constvel", "gst")), FINAL_ITR, ITR_MARGIN),
    Contrast("4c", "4", "sf", "ITR: [13] (CN++) − TGRF, predictor rows",
             _vs("sf", "liu", PREDICTORS), FINAL_ITR, ITR_MARGIN),
    *(Contrast(f"5{k}", "5", "orca", f"learning-curve area, GST: TGRF − {label}",
               ((Side("tgrf", "gst"), Side(other, "gst", None)),), CKPT_SR)
      for k, other, label in (("a", "liu", "[13] (CN++)"), ("b", "liu_fork", "[13] (TGRF fork)"),
                              ("c", "scan", "SCAN [16]"), ("d", "camrl", "CAM-RL [31]"))),
)

# sensitivity (never a verdict): 1b / 4b with the labelled extra Truth + liu_fork stratum, and
# 1c / 4c with crowdrl's SF-trained GST (the extra `gst+sfgst`) in place of the ORCA-trained one
SFGST = "gst+sfgst"
SENSITIVITY: tuple[Contrast, ...] = (
    *(Contrast(f"{c.id}+truth", c.claim, c.humans, c.text + ", with the extra Truth stratum",
               _vs("orca", "liu_fork", PREDICTORS), c.score, c.margin,
               family=f"sensitivity {c.claim}")
      for c in CONTRASTS if c.id in ("1b", "4b")),
    *(Contrast(f"{c.id}~sfgst", c.claim, c.humans, c.text + ", SF-trained GST (extra)",
               _vs("sf", "liu", ("constvel", SFGST)), c.score, c.margin,
               family=f"sensitivity sfgst {c.claim}")
      for c in CONTRASTS if c.id in ("1c", "4c")),
)

COLUMNS = ["campaign", "id", "claim", "humans", "contrast", "statistic", "strata", "n_a", "n_b",
           "estimate", "lo", "hi", "df", "p", "p_holm", "margin", "p_tost", "p_tost_holm",
           "within_margin", "verdict", "complete", "paired_estimate", "paired_lo", "paired_hi",
           "paper"]


def _values(s: pd.DataFrame, humans: str, side: Side, score: Score) -> dict[int, float]:
    """Seed -> signed score of one side's runs (the paper's direction is +)."""
    sign = 1.0 if score.higher_is_better else -1.0
    g = _group(s, humans, side.reward, side.method, side.reconstruction)
    return {k: sign * v for k, v in _by_seed(g, score).items() if math.isfinite(v)}


def _paper_diff(c: Contrast) -> float:
    """The paper's own difference (mean over strata of its Mean(σ) / ITR cells), NaN when it
    has no cell for a side (SCAN, CAM-RL, the collapse threshold)."""
    attr = "ITR" if c.score is FINAL_ITR else "SR_mean"
    sign = 1.0 if c.score.higher_is_better else -1.0
    diffs = []
    for a, b in c.strata:
        ca, cb = paper_cell(c.humans, a.reward, a.method), paper_cell(c.humans, b.reward, b.method)
        if ca is None or cb is None:
            return math.nan
        diffs.append(sign * (getattr(ca, attr) - getattr(cb, attr)))
    if c.threshold is not None:  # claim 3: the threshold minus the paper's own mean
        return c.threshold - float(getattr(ca, attr))
    return float(np.mean(diffs)) if diffs else math.nan


def _paired(pairs: list[tuple[dict[int, float], dict[int, float]]]) -> dict[str, float]:
    """The stratified paired estimate: per stratum the seed-by-seed differences (their variance
    over the common seeds), pooled as `stratified_welch` pools (against a zero side)."""
    diffs = [np.array([a[k] - b[k] for k in sorted(set(a) & set(b))]) for a, b in pairs]
    return stratified_welch([(d, np.zeros(d.size)) for d in diffs])


def evaluate(s: pd.DataFrame, c: Contrast) -> dict[str, Any]:
    """The numbers of one contrast over the summary rows ``s`` (one campaign)."""
    pairs = [(_values(s, c.humans, a, c.score), _values(s, c.humans, b, c.score))
             for a, b in c.strata]
    complete = all(len(va) >= planned_seeds(c.humans, a.reward, a.method)
                   and len(vb) >= planned_seeds(c.humans, b.reward, b.method)
                   for (a, b), (va, vb) in zip(c.strata, pairs, strict=True))
    if c.threshold is not None:  # claim 3: the threshold minus side A (below it is +)
        a = np.array(list(pairs[0][0].values()))
        w = stratified_welch([(np.full(max(a.size, 2), c.threshold), a)])
        strata = f"{method_label(c.strata[0][0].method)} {a.size}"
        n_a, n_b, paired = a.size, 0, {}
    else:
        w = stratified_welch([(list(va.values()), list(vb.values())) for va, vb in pairs])
        strata = ", ".join(
            f"{method_label(a.method)} {len(va)}/{len(vb)}" if a.method == b.method else
            f"{method_label(a.method)} {len(va)} / {method_label(b.method)} {len(vb)}"
            for (a, b), (va, vb) in zip(c.strata, pairs, strict=True))
        n_a, n_b = sum(len(va) for va, _ in pairs), sum(len(vb) for _, vb in pairs)
        paired = _paired(pairs)
    return {"id": c.id, "claim": c.claim, "humans": c.humans, "contrast": c.text,
            "statistic": c.score.name, "strata": strata, "n_a": n_a, "n_b": n_b,
            "estimate": w["estimate"], "lo": w["lo"], "hi": w["hi"], "df": w["df"], "p": w["p"],
            "margin": math.nan if c.threshold is not None else c.margin,
            "p_tost": math.nan if c.threshold is not None else
            tost_p(w["estimate"], w["se"], w["df"], c.margin),
            "complete": complete, "paired_estimate": paired.get("estimate", math.nan),
            "paired_lo": paired.get("lo", math.nan), "paired_hi": paired.get("hi", math.nan),
            "paper": _paper_diff(c)}


def verdict(row: dict[str, Any]) -> str:
    """The four-way verdict of a row with Holm-adjusted ``p_holm`` / ``p_tost_holm``."""
    est, p, pt = row["estimate"], row["p_holm"], row["p_tost_holm"]
    if row["claim"] == "3":  # the CI of threshold − mean: above 0 = below the threshold
        lo, hi = row["lo"], row["hi"]
        if not (math.isfinite(lo) and math.isfinite(hi)):
            return UNCLEAR
        return REPRODUCED if lo > 0 else NOT_REPRODUCED if hi < 0 else UNCLEAR
    if math.isfinite(p) and p < ALPHA:
        return REPRODUCED if est > 0 else NOT_REPRODUCED
    if math.isfinite(pt) and pt < ALPHA:
        return EQUIVALENT
    return UNCLEAR


def contrast_rows(s: pd.DataFrame, contrasts: tuple[Contrast, ...] = CONTRASTS,
                  campaign: str = ".") -> pd.DataFrame:
    """Every contrast with runs on both sides, Holm-adjusted within its family, with verdicts
    (`COLUMNS`)."""
    rows = [{"campaign": campaign, **evaluate(s, c), "family": c.fam} for c in contrasts]
    # a contrast needs a stratum with >= 2 seeds in each arm (else no estimate)
    rows = [r for r in rows if math.isfinite(r["estimate"])]
    out = pd.DataFrame(rows)
    if out.empty:
        return pd.DataFrame(columns=COLUMNS)
    for col, src in (("p_holm", "p"), ("p_tost_holm", "p_tost")):
        out[col] = math.nan
        for _, idx in out.groupby("family").groups.items():
            out.loc[idx, col] = holm(out.loc[idx, src].tolist())
    out["verdict"] = [verdict(r) for r in out.to_dict("records")]
    out["within_margin"] = [bool(math.isfinite(r["lo"]) and math.isfinite(r["margin"])
                                 and -r["margin"] < r["lo"] and r["hi"] < r["margin"])
                            for r in out.to_dict("records")]
    return out[COLUMNS]


def primary_frame(summary: pd.DataFrame) -> pd.DataFrame:
    """`contrast_rows` of every campaign under the report's root, paper's crowd only, and the
    per-machine sensitivity rows (`by_machine`).

    ``summary``: `collect.summary_frame` rows with ``ckpt_SR_mean``
    (`claims.with_checkpoint_means`), a ``campaign`` column (`claims.campaign_of`) and
    optionally ``cpu`` (the CPU model from each run's ``COMPLETE``). Labelled extras (methods
    such as ``gst+sfgst``, and Truth + ``liu_fork`` outside the sensitivity rows) never enter
    a verdict
    because no primary contrast names them.
    """
    if summary.empty:
        return pd.DataFrame(columns=COLUMNS)
    s = summary
    if "num_humans" in s.columns:
        s = s[s["num_humans"] == PAPER_NUM_HUMANS]
    frames = []
    for camp, g in s.groupby("campaign", sort=True):
        frames.append(contrast_rows(g, CONTRASTS + SENSITIVITY, str(camp)))
        frames.append(by_machine(g, str(camp)))
    frames = [f for f in frames if not f.empty]
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame(columns=COLUMNS)


def by_machine(s: pd.DataFrame, campaign: str) -> pd.DataFrame:
    """Each primary contrast restricted to the runs of one CPU model (``cpu`` column), where
    some stratum has >= 2 seeds in each arm on it; ids ``<id>@<cpu>``, Holm within each claim
    per model (a sensitivity family: float rounding differs across CPU models, so the same seed
    is another draw)."""
    if "cpu" not in s.columns or s["cpu"].nunique() < 2:
        return pd.DataFrame(columns=COLUMNS)
    frames = []
    for cpu, g in s.groupby("cpu", sort=True):
        own = tuple(Contrast(f"{c.id}@{cpu}", c.claim, c.humans, f"{c.text}, {cpu} only",
                             c.strata, c.score, c.margin, c.threshold,
                             family=f"machine {cpu} {c.claim}") for c in CONTRASTS)
        rows = contrast_rows(g, own, campaign)
        frames.append(rows[rows["claim"] != "3"])
    frames = [f for f in frames if not f.empty]
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame(columns=COLUMNS)


PRIMARY_IDS = frozenset(c.id for c in CONTRASTS)


def primary_only(rows: pd.DataFrame) -> pd.DataFrame:
    """The rows of the pre-registered primary contrasts (no sensitivity rows)."""
    return rows[rows["id"].isin(PRIMARY_IDS)]


def _num(v: float, digits: int = 1, signed: bool = True) -> str:
    if not math.isfinite(v):
        return "–"
    return f"{v:+.{digits}f}" if signed else f"{v:.{digits}f}"


def _p(v: float) -> str:
    return "–" if not math.isfinite(v) else "< 0.001" if v < 0.001 else f"{v:.3f}"


def _table(g: pd.DataFrame) -> str:
    """The markdown table of contrast rows ``g``."""
    lines = ["| id | humans | contrast | statistic | strata (seeds A/B) | estimate [95% CI] | "
             "p (Holm) | TOST p (Holm; margin) | paired [95% CI] | paper | verdict |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in g.itertuples():
        v = r.verdict + (" (within the margin)" if r.within_margin and r.verdict in (
            REPRODUCED, NOT_REPRODUCED) else "")
        v = f"{v} *(interim)*" if not r.complete else f"**{v}**"
        margin = "–" if not math.isfinite(r.margin) else (
            f"{_p(r.p_tost)} ({_p(r.p_tost_holm)}; ±{r.margin:g})")
        lines.append(
            f"| {r.id} | {humans_label(r.humans)} | {r.contrast} | "
            f"{r.statistic.removesuffix(' (%)')} | {r.strata} | {_num(r.estimate)} "
            f"[{_num(r.lo)}, {_num(r.hi)}] | {_p(r.p)} ({_p(r.p_holm)}) | {margin} | "
            f"{_num(r.paired_estimate)} [{_num(r.paired_lo)}, {_num(r.paired_hi)}] | "
            f"{_num(r.paper)} | {v} |")
    return "\n".join(lines) + "\n"


def primary_markdown(rows: pd.DataFrame) -> str:
    """The verdict table: one line per primary contrast, then the sensitivity rows."""
    if rows.empty:
        return ("No primary contrast has runs on both sides (docs/analysis-plan.md lists "
                "them).\n")
    parts = []
    for camp, g in rows.groupby("campaign", sort=True):
        if rows["campaign"].nunique() > 1 or camp != ".":
            parts.append(f"\n#### Campaign `{camp}`\n")
        main = primary_only(g)
        if not main["complete"].all():
            short = ", ".join(main.loc[~main["complete"], "id"])
            parts.append(f"**Interim**: the plan's seeds are not all in yet ({short}), so these "
                         "are not verdicts.\n")
        parts.append(_table(main))
        rest = g[~g["id"].isin(PRIMARY_IDS)]
        if not rest.empty:
            parts += ["Sensitivity analyses (docs/analysis-plan.md 1.7; never verdicts):\n",
                      _table(rest)]
    parts.append(
        "Estimates in points, signed so that > 0 is the paper's claim (claim 3: the collapse "
        f"threshold {COLLAPSE_SR:g}% minus Truth + [13]'s seed mean; claim 4: [13]'s ITR minus "
        "TGRF's). Method-stratified Welch over seeds, strata equally weighted; Holm within "
        "each claim's family (the sensitivity rows `+truth`, `~sfgst` and `@<CPU model>` are "
        "families of their own and never verdicts); TOST at the margin fixed in "
        f"docs/analysis-plan.md (SR ±{SR_MARGIN:g}, ITR ±{ITR_MARGIN:g} points). 'paired' is "
        "the seed-paired sensitivity estimate; 'paper' is the paper's own difference of its "
        "Mean(σ) (SR) or ITR cells.\n")
    return "\n".join(parts)
