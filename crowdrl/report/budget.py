"""Budget and profile: do the verdicts survive 4x the budget and the paper's own training profile?

The decision rules of docs/analysis-plan.md section 2, over a results root that holds the `cpu`
campaign (``paper_cpu``) beside the follow-up campaigns:

* **2.1, claim 1 at 8 M env-steps** (``paper_cpu8m``, ORCA Const vel + HH Attn): per [13]
  reading, Δ8 = TGRF − [13] at 8 M (Welch over seeds), Δ2 = the same contrast of the 2 M runs,
  and the change Δ8 − Δ2 (SE² = SE8² + SE2², Welch-Satterthwaite df); Holm over the two
  readings, separately for the four-way verdict of Δ8 and for the change (budget-dependent /
  budget-stable by TOST within ±3 / unclear). The 2 M verdict *survives* when Δ8's verdict is
  the Const vel verdict at 2 M. Beside them, the 2 M-step checkpoint inside each 8 M run
  (a like-for-like point in env-steps, not in schedule; never tested).
* **2.2, claim 3 under the paper's profile** (``paper_profile``, ORCA Truth + HH Attn): per run
  the mean test SR over its checkpoints from 0.96 M env-steps on; the collapse is reproduced
  when Truth + [13]'s 95% t-CI lies below 20% and TGRF − [13] is > 0 (Welch p < 0.05), not
  reproduced when that CI lies above 20%, "neither learns" when both arms' CIs lie below 20%.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pandas as pd

from crowdrl.report.claims import COLLAPSE_SR, NOT_REPRODUCED, REPRODUCED, UNCLEAR
from crowdrl.report.primary import ALPHA, EQUIVALENT, SR_MARGIN
from crowdrl.report.stats import holm, stratified_welch, t_ci, tost_p, welch_difference
from crowdrl.report.tables import PLATEAU_FROM, whole_percent

CPU, LONG, PROFILE = "paper_cpu", "paper_cpu8m", "paper_profile"  # the campaigns compared
TWO_M = 2_000_640  # env-steps of the cpu preset's final update (521 x 3840)
WITHOUT = ("liu", "liu_fork")
BUDGET_DEPENDENT, BUDGET_STABLE = "budget-dependent", "budget-stable"
NEITHER = "neither learns"

BUDGET_COLUMNS = ["reading", "n_8m", "n_2m", "delta_8m", "lo_8m", "hi_8m", "p_8m", "p_8m_holm",
                  "p_tost_8m_holm", "verdict_8m", "delta_2m", "verdict_2m", "survives",
                  "change", "change_lo", "change_hi", "p_change_holm", "p_tost_change_holm",
                  "budget", "inner_2m_tgrf", "inner_2m_other"]


def _sr(s: pd.DataFrame, campaign: str, reward: str, method: str = "constvel") -> np.ndarray:
    """Final SR (%) of a campaign's complete ORCA runs of one reward and method."""
    g = s[(s["campaign"] == campaign) & (s["humans"] == "orca") & (s["reward"] == reward)
          & (s["method"] == method)]
    return 100.0 * g["SR"].astype(float).to_numpy()


def _verdict(est: float, p_holm: float, p_tost_holm: float) -> str:
    if math.isfinite(p_holm) and p_holm < ALPHA:
        return REPRODUCED if est > 0 else NOT_REPRODUCED
    if math.isfinite(p_tost_holm) and p_tost_holm < ALPHA:
        return EQUIVALENT
    return UNCLEAR


def _inner_2m(ckpts: pd.DataFrame, runs: set[str]) -> float:
    """Seed mean of the test SR (%) at the 2 M-step checkpoint inside the given 8 M runs."""
    if ckpts is None or ckpts.empty:
        return math.nan
    at = ckpts[ckpts["run"].isin(runs) & (ckpts["frames"] == TWO_M)]
    return float(100 * at["SR"].mean()) if len(at) else math.nan


def budget_frame(summary: pd.DataFrame, checkpoints: pd.DataFrame | None = None,
                 margin: float = SR_MARGIN) -> pd.DataFrame:
    """Plan 2.1: one row per [13] reading with 8 M runs on both sides (`BUDGET_COLUMNS`).

    ``summary``: `collect.summary_frame` rows with a ``campaign`` column; ``checkpoints``: the
    `collect.checkpoint_frame` (for the 2 M point inside the 8 M runs).
    """
    rows = []
    for other in WITHOUT:
        a8, b8 = _sr(summary, LONG, "tgrf"), _sr(summary, LONG, other)
        a2, b2 = _sr(summary, CPU, "tgrf"), _sr(summary, CPU, other)
        w8, w2 = stratified_welch([(a8, b8)]), stratified_welch([(a2, b2)])
        if not math.isfinite(w8["estimate"]):
            continue
        change = welch_difference(w8, w2, margin)
        long = summary[(summary["campaign"] == LONG) & (summary["method"] == "constvel")]
        rows.append({"reading": other, "n_8m": f"{a8.size}/{b8.size}",
                     "n_2m": f"{a2.size}/{b2.size}", "delta_8m": w8["estimate"],
                     "lo_8m": w8["lo"], "hi_8m": w8["hi"], "p_8m": w8["p"],
                     "p_tost_8m": tost_p(w8["estimate"], w8["se"], w8["df"], margin),
                     "delta_2m": w2["estimate"], "p_2m": w2["p"],
                     "p_tost_2m": tost_p(w2["estimate"], w2["se"], w2["df"], margin),
                     "change": change["estimate"], "change_lo": change["lo"],
                     "change_hi": change["hi"], "p_change": change["p"],
                     "p_tost_change": change["p_tost"],
                     "inner_2m_tgrf": _inner_2m(checkpoints, set(
                         long.loc[long["reward"] == "tgrf", "run"])),
                     "inner_2m_other": _inner_2m(checkpoints, set(
                         long.loc[long["reward"] == other, "run"]))})
    out = pd.DataFrame(rows)
    if out.empty:
        return pd.DataFrame(columns=BUDGET_COLUMNS)
    for col in ("p_8m", "p_tost_8m", "p_2m", "p_tost_2m", "p_change", "p_tost_change"):
        out[f"{col}_holm"] = holm(out[col].tolist())
    out["verdict_8m"] = [_verdict(r.delta_8m, r.p_8m_holm, r.p_tost_8m_holm)
                         for r in out.itertuples()]
    out["verdict_2m"] = [_verdict(r.delta_2m, r.p_2m_holm, r.p_tost_2m_holm)
                         for r in out.itertuples()]
    out["survives"] = out["verdict_8m"] == out["verdict_2m"]
    out["budget"] = [BUDGET_DEPENDENT if math.isfinite(p) and p < ALPHA else
                     BUDGET_STABLE if math.isfinite(q) and q < ALPHA else UNCLEAR
                     for p, q in zip(out["p_change_holm"], out["p_tost_change_holm"],
                                     strict=True)]
    return out[BUDGET_COLUMNS]


def window_means(checkpoints: pd.DataFrame, start: int = PLATEAU_FROM) -> pd.Series:
    """Per run: the mean whole-percent test SR over its checkpoints from ``start`` env-steps."""
    late = checkpoints[checkpoints["frames"] >= start]
    return late.groupby("run")["SR"].apply(lambda x: float(whole_percent(x).mean()))


def profile_verdict(summary: pd.DataFrame, checkpoints: pd.DataFrame) -> dict[str, Any]:
    """Plan 2.2's numbers and verdict (an empty dict without paper-profile Truth runs)."""
    s = summary[(summary["campaign"] == PROFILE) & (summary["humans"] == "orca")
                & (summary["method"] == "truth")]
    if s.empty or checkpoints is None or checkpoints.empty:
        return {}
    means = window_means(checkpoints[checkpoints["run"].isin(set(s["run"]))])
    arm = {r: means.reindex(s.loc[s["reward"] == r, "run"]).dropna().to_numpy()
           for r in ("liu", "tgrf")}
    (lo_l, hi_l), (lo_t, hi_t) = t_ci(arm["liu"]), t_ci(arm["tgrf"])
    w = stratified_welch([(arm["tgrf"], arm["liu"])])
    if math.isfinite(hi_l) and math.isfinite(hi_t) and hi_l < COLLAPSE_SR and hi_t < COLLAPSE_SR:
        verdict = NEITHER
    elif math.isfinite(hi_l) and hi_l < COLLAPSE_SR and w["p"] < ALPHA and w["estimate"] > 0:
        verdict = REPRODUCED
    elif math.isfinite(lo_l) and lo_l > COLLAPSE_SR:
        verdict = NOT_REPRODUCED
    else:
        verdict = UNCLEAR
    return {"n_liu": int(arm["liu"].size), "n_tgrf": int(arm["tgrf"].size),
            "liu_mean": float(arm["liu"].mean()) if arm["liu"].size else math.nan,
            "liu_lo": lo_l, "liu_hi": hi_l,
            "tgrf_mean": float(arm["tgrf"].mean()) if arm["tgrf"].size else math.nan,
            "tgrf_lo": lo_t, "tgrf_hi": hi_t, "diff": w["estimate"], "diff_lo": w["lo"],
            "diff_hi": w["hi"], "p": w["p"], "verdict": verdict}


def _f(v: float, signed: bool = True) -> str:
    return "–" if not math.isfinite(v) else f"{v:+.1f}" if signed else f"{v:.1f}"


def budget_markdown(b: pd.DataFrame, prof: dict[str, Any]) -> str:
    """The section text: plan 2.1's table and plan 2.2's verdict (what is there of them)."""
    parts = []
    if not b.empty:
        lines = ["| [13] | seeds 8 M (TGRF/[13]) | TGRF − [13] at 8 M [95% CI] | verdict at 8 M | "
                 "at 2 M (seeds) | verdict at 2 M | survives | change 8 M − 2 M [95% CI] | "
                 "budget | 2 M point inside the 8 M runs (TGRF, [13]) |",
                 "|---|---|---|---|---|---|---|---|---|---|"]
        for r in b.itertuples():
            lines.append(
                f"| `{r.reading}` | {r.n_8m} | {_f(r.delta_8m)} [{_f(r.lo_8m)}, {_f(r.hi_8m)}]"
                f" | {r.verdict_8m} | {_f(r.delta_2m)} ({r.n_2m}) | {r.verdict_2m} | "
                f"{'yes' if r.survives else 'no'} | {_f(r.change)} [{_f(r.change_lo)}, "
                f"{_f(r.change_hi)}] | {r.budget} | {_f(r.inner_2m_tgrf, False)}, "
                f"{_f(r.inner_2m_other, False)} |")
        parts += ["**Claim 1 at 8 M env-steps** (ORCA, Const vel + HH Attn; final SR, Welch "
                  "over seeds, Holm over the two [13] readings; TOST ±3):\n",
                  "\n".join(lines) + "\n"]
    if prof:
        parts.append(
            f"**Claim 3 under the paper's profile** (Truth + HH Attn, ORCA; mean test SR over "
            f"the checkpoints from 0.96 M env-steps on): [13] {_f(prof['liu_mean'], False)}% "
            f"[{_f(prof['liu_lo'], False)}, {_f(prof['liu_hi'], False)}] (n = {prof['n_liu']}), "
            f"TGRF {_f(prof['tgrf_mean'], False)}% [{_f(prof['tgrf_lo'], False)}, "
            f"{_f(prof['tgrf_hi'], False)}] (n = {prof['n_tgrf']}); TGRF − [13] "
            f"{_f(prof['diff'])} [{_f(prof['diff_lo'])}, {_f(prof['diff_hi'])}]. "
            f"Collapse: **{prof['verdict']}**.\n")
    if not parts:
        return ("No runs of the budget (`paper_cpu8m`) or profile (`paper_profile`) "
                "experiments yet.\n")
    return "\n".join(parts)


def _curves(summary: pd.DataFrame, checkpoints: pd.DataFrame, campaign: str, method: str,
            reward: str) -> pd.DataFrame:
    """Test SR (%) per checkpoint of one arm's complete ORCA runs (rows: run, frames, SR)."""
    runs = summary.loc[(summary["campaign"] == campaign) & (summary["humans"] == "orca")
                       & (summary["method"] == method) & (summary["reward"] == reward), "run"]
    ck = checkpoints[checkpoints["run"].isin(set(runs))]
    return ck.assign(SR=100.0 * ck["SR"].astype(float))[["run", "frames", "SR"]]


def _band(ck: pd.DataFrame) -> pd.DataFrame:
    """Per checkpoint position: mean SR over seeds and its t-CI (frames: their mean)."""
    rows = []
    for frames, g in ck.groupby("frames", sort=True):
        lo, hi = t_ci(g["SR"].to_numpy())
        rows.append({"frames": float(frames), "mean": float(g["SR"].mean()), "lo": lo,
                     "hi": hi, "n": len(g)})
    return pd.DataFrame(rows)


def budget_figure(summary: pd.DataFrame, checkpoints: pd.DataFrame):
    """Plan 2.1's learning curves: per reward (TGRF, the two [13] readings) the 8 M runs' test
    SR over env-steps (solid: mean over seeds, band: its t-CI) beside the 2 M runs of the
    `cpu` campaign (dashed), ORCA Const vel + HH Attn; the 2 M point marked. None without 8 M
    checkpoints."""
    import matplotlib.pyplot as plt

    rewards = ("tgrf", *WITHOUT)
    long = {w: _curves(summary, checkpoints, LONG, "constvel", w) for w in rewards}
    if all(c.empty for c in long.values()):
        return None
    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    for i, w in enumerate(rewards):
        color = f"C{i}"
        for camp, style, label in ((LONG, "-", "8 M"), (CPU, "--", "2 M")):
            band = _band(long[w] if camp == LONG else _curves(summary, checkpoints, CPU,
                                                              "constvel", w))
            if band.empty:
                continue
            x = band["frames"] / 1e6
            ax.plot(x, band["mean"], style, color=color,
                    label=f"{w} {label} (n = {int(band['n'].max())})")
            ax.fill_between(x, band["lo"], band["hi"], color=color, alpha=0.12, lw=0)
    ax.axvline(TWO_M / 1e6, color="0.6", lw=0.8, ls=":")
    ax.set_xlabel("env-steps (M)")
    ax.set_ylabel("test SR (%)")
    ax.set_ylim(0, 100)
    ax.legend(fontsize=7, ncol=2, loc="lower right")
    ax.set_title("Claim 1 at 8 M env-steps beside the 2 M runs (ORCA, Const vel + HH Attn)",
                 fontsize=9)
    fig.tight_layout()
    return fig


def profile_figure(summary: pd.DataFrame, checkpoints: pd.DataFrame):
    """Plan 2.2's learning curves, every run drawn: Truth + HH Attn under the paper's profile,
    test SR per checkpoint, one line per run, coloured by reward, with the collapse line (20%)
    and the plateau window's start. None without such runs."""
    import matplotlib.pyplot as plt

    arms = {w: _curves(summary, checkpoints, PROFILE, "truth", w) for w in ("liu", "tgrf")}
    if all(c.empty for c in arms.values()):
        return None
    fig, ax = plt.subplots(figsize=(6.4, 3.4))
    for i, (w, ck) in enumerate(arms.items()):
        for j, (_, g) in enumerate(ck.groupby("run", sort=True)):
            g = g.sort_values("frames")
            ax.plot(g["frames"] / 1e6, g["SR"], "o-", ms=3, color=f"C{i}", alpha=0.8,
                    label=w if j == 0 else None)
    ax.axhline(COLLAPSE_SR, color="0.5", lw=0.8, ls="--")
    ax.axvline(PLATEAU_FROM / 1e6, color="0.6", lw=0.8, ls=":")
    ax.set_xlabel("env-steps (M)")
    ax.set_ylabel("test SR (%)")
    ax.set_ylim(0, 100)
    ax.legend(fontsize=8)
    ax.set_title("Claim 3 under the paper's profile: every Truth + HH Attn run", fontsize=9)
    fig.tight_layout()
    return fig
