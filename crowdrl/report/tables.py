"""Tables of the report: the paper's Tables I-II, rliable-style aggregates, the reward balance.

Each table is first built as a DataFrame of numbers (saved as CSV), then formatted as strings
and written as Markdown and LaTeX (booktabs) by hand, so no optional pandas dependency
(``tabulate``, ``jinja2``) is needed.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from crowdrl.io import write_text_atomic
from crowdrl.report.collect import (
    TABLE_NUMBERS,
    humans_label,
    method_label,
    method_order,
    reward_label,
    reward_order,
)
from crowdrl.report.paper import PAPER_FIELDS, PAPER_TABLES, paper_cell, paper_reward_group
from crowdrl.report.stats import (
    average_probability_of_improvement,
    bootstrap_ci,
    iqm,
    mean_pstd,
    mean_std,
    probability_of_improvement_ci,
    stratified_bootstrap_iqm,
    t_ci,
)

DASH = "–"
N_BOOT = 10000
BOOT_SEED = 0
PAPER_METRICS = ("SR", "NT", "PL", "PL_ref", "ITR")  # the best checkpoint's, in Tables I-II
SEED_METRICS = ("SR", "NT", "PL", "PL_ref", "ITR", "PL_success")  # over final models
BALANCE_TERMS = ("r_disc", "r_pred", "r_pot")


# ---------------------------------------------------------------------------- I/O
def write_table(df: pd.DataFrame, base: Path, *, markdown: str, latex: str | None = None
                ) -> list[Path]:
    """Write ``base``.csv (``df``), ``base``.md and optionally ``base``.tex; returns the paths."""
    paths = [write_text_atomic(base.with_suffix(".csv"), df.to_csv(index=False)),
             write_text_atomic(base.with_suffix(".md"), markdown)]
    if latex is not None:
        paths.append(write_text_atomic(base.with_suffix(".tex"), latex))
    return paths


# ---------------------------------------------------------------------------- formatting
def fmt(v: Any, digits: int = 2) -> str:
    """``v`` with ``digits`` decimals; an en dash for None / NaN / inf."""
    if v is None:
        return DASH
    try:
        f = float(v)
    except (TypeError, ValueError):
        return str(v)
    return f"{f:.{digits}f}" if math.isfinite(f) else DASH


def fmt_ci(lo: float, hi: float, digits: int = 1) -> str:
    """``[lo, hi]``, or an en dash when undefined."""
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return DASH
    return f"[{lo:.{digits}f}, {hi:.{digits}f}]"


def _blank_repeats(rows: list[list[str]], col: int) -> list[list[str]]:
    out, prev = [], None
    for r in rows:
        r = list(r)
        cur = r[col]
        if cur == prev:
            r[col] = ""
        prev = cur
        out.append(r)
    return out


def markdown_table(df: pd.DataFrame, group_col: str | None = None) -> str:
    """A GitHub-Markdown table of a string DataFrame; repeats of ``group_col`` are blanked."""
    cols = [str(c).replace("|", "\\|") for c in df.columns]
    rows = [[str(v).replace("|", "\\|") for v in r] for r in df.itertuples(index=False)]
    if group_col is not None:
        rows = _blank_repeats(rows, [str(c) for c in df.columns].index(group_col))
    lines = ["| " + " | ".join(cols) + " |", "|" + "|".join("---" for _ in cols) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines) + "\n"


_LATEX_ESCAPES = {"\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "$": r"\$", "#": r"\#",
                  "_": r"\_", "{": r"\{", "}": r"\}", "~": r"\textasciitilde{}",
                  "^": r"\textasciicircum{}", DASH: "--", "σ": r"$\sigma$", "Σ": r"$\Sigma$",
                  "²": r"$^2$", "×": r"$\times$", "§": r"\S{}"}


def latex_escape(s: str) -> str:
    """Escape LaTeX's special characters (and write the en dash, σ, Σ, ², × and § the LaTeX
    way)."""
    return "".join(_LATEX_ESCAPES.get(ch, ch) for ch in str(s))


_NUMERIC = re.compile(r"^[-+]?(\d|\.\d)")


def column_alignment(values: Iterable[Any]) -> str:
    """``"r"`` for a column of numbers (cells starting with a digit; "–" and blanks allowed, so
    a column of missing numbers is one too), else ``"l"``."""
    cells = [str(v) for v in values if str(v) not in ("", DASH)]
    return "r" if all(_NUMERIC.match(c) for c in cells) else "l"


def latex_table(df: pd.DataFrame, caption: str, label: str, group_col: str | None = None) -> str:
    """A booktabs ``table`` of a string DataFrame (numbers right-aligned); a ``\\midrule``
    between ``group_col`` groups."""
    cols = [str(c) for c in df.columns]
    gi = cols.index(group_col) if group_col is not None else None
    spec = "".join(column_alignment(df[c]) for c in df.columns)
    out = [r"\begin{table}[h]", rf"\caption{{{latex_escape(caption)}}}\label{{{label}}}",
           r"\begin{tabular}{@{}" + spec + "@{}}", r"\toprule",
           " & ".join(latex_escape(c) for c in cols) + r" \\", r"\midrule"]
    prev = None
    for r in df.itertuples(index=False):
        cells = [str(v) for v in r]
        if gi is not None:
            new_group = prev is None or cells[gi] != prev
            if prev is not None and new_group:
                out.append(r"\midrule")
            prev = cells[gi]
            if not new_group:
                cells[gi] = ""
        line = " & ".join(latex_escape(c) for c in cells) + r" \\"
        # "{}" keeps a leading "[" from being read as the optional argument of the last "\\"
        out.append("{}" + line if line.startswith("[") else line)
    out += [r"\bottomrule", r"\end{tabular}", r"\end{table}"]
    return "\n".join(out) + "\n"


# ---------------------------------------------------------------------------- groups
def reward_groups(df: pd.DataFrame) -> list[tuple[str, bool]]:
    """The ``(reward, reconstruction)`` pairs of ``df`` in the paper's order."""
    keys = {(str(r), bool(c)) for r, c in zip(df["reward"], df["reconstruction"], strict=True)}
    return sorted(keys, key=lambda k: (reward_order(k[0]), k[1]))


def methods_of(df: pd.DataFrame) -> list[str]:
    """The methods of ``df`` in the paper's order."""
    return sorted({str(m) for m in df["method"]}, key=method_order)


def humans_of(df: pd.DataFrame) -> list[str]:
    """The human models of ``df``: orca, sf, then others alphabetically."""
    return sorted({str(h) for h in df["humans"]},
                  key=lambda h: (list(TABLE_NUMBERS).index(h) if h in TABLE_NUMBERS else 9, h))


def _select(df: pd.DataFrame, reward: tuple[str, bool], method: str | None = None
            ) -> pd.DataFrame:
    m = (df["reward"] == reward[0]) & (df["reconstruction"] == reward[1])
    if method is not None:
        m &= df["method"] == method
    return df[m]


# ---------------------------------------------------------------------------- Tables I-II
def table_name(humans: str) -> tuple[str, str]:
    """``(file stem, title)`` of the table of a human model: ``table1_orca`` / ``Table I``."""
    num = TABLE_NUMBERS.get(humans)
    if num is None:
        return f"table_{humans}", f"Table ({humans_label(humans)})"
    return f"table{list(TABLE_NUMBERS).index(humans) + 1}_{humans}", f"Table {num}"


def table_caption(humans: str) -> str:
    """The caption of Table I / II: which columns are the paper's statistic, and why."""
    _, title = table_name(humans)
    return (
        f"{title}: navigation results, humans follow {humans_label(humans)}. "
        "The 'paper stat.' columns correspond to the paper's: its Mean(σ) cells are means over "
        "n = 11 (DS-RNN: 10) whole-percent SR values with the population std (Σx and Σx² "
        "come out integral only with ddof 0, in 18/18 rows) and its SR(%) behaves like the "
        "best of those values "
        "(fidelity audit §4a), so here they are the mean and ddof-0 std of each run's "
        "checkpoint-series SR (checkpoint_evals.csv, rounded to whole percent) and the metrics "
        "of its best checkpoint (highest SR; ties: earliest), each computed per run over its "
        "checkpoints and then averaged over seeds. That whole-series Mean(σ) is a learning-"
        "curve statistic here (crowdrl's series start near 0% SR, the paper's sit on a "
        "plateau); the paper-comparable one is the 'from 0.96 M' column: the same statistic "
        "over the checkpoints from 0.96 M env-steps on, where the runs are near their "
        "plateau. The 'seed' columns are the final models (eval.json) over "
        "seeds: mean with a Student-t 95% CI (ddof 1, clipped to [0, 100]) for n >= 3 seeds, "
        "the range min–max for "
        "n = 2, '–' for n = 1. PL is crowdrl's mean path length over all test episodes, each "
        "ending with its real final move; PL_ref also counts the jump (about 6 m) to the next "
        "episode's start, as the reference code computes the paper's PL.")


def latex_caption(humans: str) -> str:
    """Table I / II's LaTeX caption: what the columns are, without implementation notes."""
    _, title = table_name(humans)
    return (f"Navigation results, humans follow {humans_label(humans)} ({title}). Paper "
            "statistic: mean (population std) of SR over each run's checkpoints and the best "
            "checkpoint's metrics, as the published Mean(sigma) and SR(%) cells; seed statistic: "
            "final models, mean [95% CI] over seeds (a range for 2 seeds). PL_ref includes the "
            "jump to the next episode's start, as the reference code's PL.")


def whole_percent(sr: np.ndarray | pd.Series) -> np.ndarray:
    """SR fractions as whole percents, halves rounded up (the paper's cells are integral)."""
    return np.floor(100.0 * np.asarray(sr, dtype=np.float64) + 0.5 + 1e-9)


def run_paper_statistic(ckpt: pd.DataFrame) -> dict[str, float]:
    """The paper's statistic of one run's checkpoint series (rows sorted by update).

    Mean and population std (ddof 0) of the whole-percent SRs, and SR / NT / PL / PL_ref / ITR
    of the best checkpoint (highest SR; ties: the earliest).
    """
    mean, std = mean_pstd(whole_percent(ckpt["SR"]))
    best = ckpt.iloc[int(np.argmax(ckpt["SR"].to_numpy(dtype=np.float64)))]
    out = {"n_ckpt": float(len(ckpt)), "SR_mean_pct": mean, "SR_std_pct": std,
           "best_update": float(best["update"])}
    for k in PAPER_METRICS:
        out[f"best_{k}"] = float(best[k]) if k in best.index and pd.notna(best[k]) else math.nan
    return out


def _nanmean(values: Iterable[float]) -> float:
    a = np.asarray(list(values), dtype=np.float64)
    return float(np.nanmean(a)) if np.isfinite(a).any() else math.nan


# the near-plateau window: checkpoints from here on (env-steps) sit where the paper's series sit,
# on a plateau (science audit §3: 6 of the `cpu` preset's 11 checkpoints, DS-RNN's 9)
PLATEAU_FROM = 960_000


def late_statistic(ckpt: pd.DataFrame, start: int = PLATEAU_FROM) -> dict[str, float]:
    """Mean and population std (ddof 0) of one run's whole-percent checkpoint SRs from
    ``start`` env-steps on, and how many there are (NaNs when none or no ``frames``)."""
    late = ckpt[ckpt["frames"] >= start] if "frames" in ckpt.columns else ckpt.iloc[0:0]
    mean, std = mean_pstd(whole_percent(late["SR"])) if len(late) else (math.nan, math.nan)
    return {"late_SR_mean_pct": mean, "late_SR_std_pct": std, "late_n_ckpt": float(len(late))}


def paper_statistic(ckpts: pd.DataFrame) -> dict[str, Any]:
    """`run_paper_statistic` and `late_statistic` of every run of ``ckpts`` (one row group's
    seeds), averaged over the runs; ``paper_n_runs`` = 0 and NaNs when there are no checkpoint
    evaluations."""
    per_run = [{**run_paper_statistic(g), **late_statistic(g)} for g in
               (g.sort_values("update", kind="stable") for _, g in
                ckpts.groupby("run", sort=True))] if not ckpts.empty else []
    keys = ["SR_mean_pct", "SR_std_pct", "late_SR_mean_pct", "late_SR_std_pct",
            *[f"best_{k}" for k in PAPER_METRICS]]
    out: dict[str, Any] = {f"paper_{k}": _nanmean(r[k] for r in per_run) for k in keys}
    late = [int(r["late_n_ckpt"]) for r in per_run]
    out.update({"paper_late_n_ckpt_min": min(late, default=0),
                "paper_late_n_ckpt_max": max(late, default=0)})
    n = [int(r["n_ckpt"]) for r in per_run]
    cases = sorted({int(c) for c in ckpts.get("cases", pd.Series(dtype=float)).dropna()})
    out.update({"paper_n_runs": len(per_run), "paper_n_ckpt_min": min(n, default=0),
                "paper_n_ckpt_max": max(n, default=0),
                "paper_best_updates": " ".join(str(int(r["best_update"])) for r in per_run),
                "paper_cases": " ".join(map(str, cases))})
    return out


def seed_spread(x: Iterable[float]) -> tuple[str, float, float, int]:
    """``(kind, lo, hi, n)`` of a seed statistic: a Student-t 95% CI (``"ci"``) for n >= 3, the
    range (``"range"``) for n = 2, nothing (``"none"``) for n <= 1."""
    a = np.asarray(list(x), dtype=np.float64)
    a = a[np.isfinite(a)]
    if a.size >= 3:
        return ("ci", *t_ci(a), int(a.size))
    if a.size == 2:
        return "range", float(a.min()), float(a.max()), 2
    return "none", math.nan, math.nan, int(a.size)


def seed_statistic(g: pd.DataFrame) -> dict[str, Any]:
    """Mean, sample std (ddof 1) and `seed_spread` over the final models (eval.json rows ``g``)
    of each of `SEED_METRICS` (the SR interval clipped to [0, 1])."""
    out: dict[str, Any] = {"seed_spread": seed_spread(g["SR"])[0]}
    for k in SEED_METRICS:
        x = g[k] if k in g.columns else pd.Series(dtype=float)
        mean, std = mean_std(x)
        _, lo, hi, _ = seed_spread(x)
        if k == "SR":  # a t interval can leave [0, 1]; SR cannot
            lo, hi = max(lo, 0.0), min(hi, 1.0)
        out.update({f"seed_{k}_mean": mean, f"seed_{k}_std": std, f"seed_{k}_lo": lo,
                    f"seed_{k}_hi": hi})
    return out


def paper_table(summary: pd.DataFrame, checkpoints: pd.DataFrame | None = None
                ) -> pd.DataFrame:
    """The numbers of Table I / II for the complete runs of one sweep and human model.

    One row per reward x method variant (paper order): the paper's statistic over the runs'
    checkpoint series (`paper_statistic`, percents as ``*_pct``, other SRs as fractions) and
    the seed statistic over their final models (`seed_statistic`).
    """
    ck = checkpoints if checkpoints is not None else pd.DataFrame(columns=["run"])
    rows = []
    for rk in reward_groups(summary):
        for m in methods_of(_select(summary, rk)):
            g = _select(summary, rk, m)
            runs = set(g["run"])
            missing = sorted(runs - set(ck["run"]))
            rows.append({
                "reward": rk[0], "reconstruction": rk[1], "reward_label": reward_label(*rk),
                "method": m, "method_label": method_label(m), "n_seeds": len(g),
                "seeds": " ".join(str(s) for s in sorted(g["seed"])),
                **paper_statistic(ck[ck["run"].isin(runs)]),
                "runs_without_checkpoints": " ".join(missing),
                **seed_statistic(g)})
    return pd.DataFrame(rows)


def _n_text(values: Iterable[int]) -> str:
    """``"3"`` or ``"2–3"``: the value(s) of a count over rows."""
    v = sorted(set(values))
    return DASH if not v else str(v[0]) if len(v) == 1 else f"{v[0]}{DASH}{v[-1]}"


def _spread_cell(mean: float, kind: str, lo: float, hi: float, digits: int) -> str:
    """``mean [lo, hi]`` (CI), ``mean [range lo–hi]`` or ``mean [–]``."""
    if not math.isfinite(mean):
        return DASH
    if kind == "ci":
        return f"{mean:.{digits}f} {fmt_ci(lo, hi, digits)}"
    if kind == "range" and math.isfinite(lo) and math.isfinite(hi):
        return f"{mean:.{digits}f} [range {lo:.{digits}f}{DASH}{hi:.{digits}f}]"
    return f"{mean:.{digits}f} [{DASH}]"


def _seed_header(t: pd.DataFrame) -> str:
    kinds, n = set(t["seed_spread"]), _n_text(t["n_seeds"])
    if kinds == {"ci"}:
        spread = "[95% CI]"
    elif kinds == {"range"}:
        spread = "[range]"
    elif kinds == {"none"}:
        return f"SR (%), seed mean [{DASH}: one seed], n={n}"
    else:
        spread = "[95% CI; range if n=2; – if n=1]"
    return f"SR (%), seed mean {spread}, n={n}"


def _paper_n(r: Any) -> str:
    if r.paper_n_runs == 0:
        return DASH
    return f"{_n_text([r.paper_n_ckpt_min, r.paper_n_ckpt_max])} × {r.paper_n_runs}"


def has_pl_ref(t: pd.DataFrame) -> bool:
    """Whether any row of a `paper_table` has a PL_ref value (checkpoint or final model)."""
    cols = [c for c in ("paper_best_PL_ref", "seed_PL_ref_mean") if c in t.columns]
    return bool(t[cols].notna().any().any()) if cols else False


def format_paper_table(t: pd.DataFrame) -> pd.DataFrame:
    """The string table: Reward, Method, the paper's statistic (SR in %), its n, then the seed
    statistic of the final models; PL_ref columns only when some run has PL_ref."""
    ref = has_pl_ref(t)
    ns = [r for r in t.itertuples(index=False) if r.paper_n_runs]
    pn = (f"n={_n_text([r.paper_n_ckpt_min for r in ns] + [r.paper_n_ckpt_max for r in ns])} "
          f"ckpts × {_n_text(r.paper_n_runs for r in ns)} seeds") if ns else "no ckpts"
    metrics = [("NT", "NT (s)", 1.0), ("PL", "PL (m)", 1.0),
               *([("PL_ref", "PL_ref (m)", 1.0)] if ref else []), ("ITR", "ITR (%)", 1.0)]
    n = _n_text(t["n_seeds"])
    late = _n_text([r.paper_late_n_ckpt_min for r in ns] + [r.paper_late_n_ckpt_max for r in ns])
    cols = ["Reward", "Method", f"Mean(σ) of SR (%), whole learning curve, {pn}",
            f"Mean(σ) of SR (%) from 0.96 M env-steps (paper-comparable), n={late} ckpts",
            "SR (%), paper stat. (best ckpt)",
            *[f"{label}, best ckpt" for _, label, _ in metrics], "ckpts × seeds",
            _seed_header(t), *[f"{label}, seed mean, n={n}" for _, label, _ in metrics]]
    rows = []
    for r in t.itertuples(index=False):
        d = r._asdict()
        paper = DASH if not r.paper_n_runs else \
            f"{fmt(r.paper_SR_mean_pct, 3)} ({fmt(r.paper_SR_std_pct, 3)})"
        plateau = DASH if not math.isfinite(r.paper_late_SR_mean_pct) else \
            f"{fmt(r.paper_late_SR_mean_pct, 3)} ({fmt(r.paper_late_SR_std_pct, 3)})"
        rows.append([r.reward_label, r.method_label, paper, plateau,
                     fmt(100 * r.paper_best_SR, 1),
                     *[fmt(d[f"paper_best_{k}"]) for k, _, _ in metrics], _paper_n(r),
                     _spread_cell(100 * r.seed_SR_mean, r.seed_spread, 100 * r.seed_SR_lo,
                                  100 * r.seed_SR_hi, 1),
                     *[fmt(d[f"seed_{k}_mean"]) for k, _, _ in metrics]])
    return pd.DataFrame(rows, columns=cols)


def table_notes(t: pd.DataFrame) -> str:
    """Markdown notes under a table: runs without ``checkpoint_evals.csv`` (paper-stat. cells
    '–' or over fewer seeds) and the test cases per checkpoint evaluation."""
    lines = []
    for r in t.itertuples(index=False):
        if r.runs_without_checkpoints:
            what = "cells '–'" if not r.paper_n_runs else f"over {r.paper_n_runs} seed(s) only"
            lines.append(f"- {r.reward_label}, {r.method_label}: no usable checkpoint_evals.csv in "
                         f"{', '.join(f'`{x}`' for x in r.runs_without_checkpoints.split())} "
                         f"(paper stat. {what}).")
    cases = sorted({c for c in t["paper_cases"] if c})
    if cases:
        lines.append(f"- Test cases per checkpoint evaluation: {', '.join(cases)}.")
    return "\n".join(lines) + ("\n" if lines else "")


# ---------------------------------------------------------------------------- paper vs crowdrl
PAPER_GROUP_REWARD = {"tgrf": "tgrf", "without": "liu"}  # the reward shown for a paper-only row
COMPARED = (("NT", "NT (s)"), ("PL", "PL (m)"), ("ITR", "ITR (%)"))


def comparison_frame(t: pd.DataFrame, humans: str) -> pd.DataFrame:
    """Every row of the paper's Table I / II beside crowdrl's numbers for it.

    ``t``: the `paper_table` of the human model. Rows: crowdrl's reward x method groups, plus
    each paper row that no crowdrl group stands for (crowdrl columns NaN). ``paper_*``: the
    published cell (SR in %); ``ours_*``: crowdrl's paper statistic (checkpoint series) and its
    seed statistic (final models), as in `paper_table`.
    """
    rows: list[dict[str, Any]] = []
    covered = set()
    for r in t.itertuples(index=False):
        cell = paper_cell(humans, r.reward, r.method) if not r.reconstruction else None
        if cell is not None:
            covered.add((paper_reward_group(r.reward), r.method))
        rows.append({"reward": r.reward, "reconstruction": r.reconstruction,
                     "reward_label": r.reward_label, "method": r.method,
                     "method_label": r.method_label, "n_seeds": r.n_seeds,
                     **{f"paper_{k}": getattr(cell, k) if cell else math.nan
                        for k in PAPER_FIELDS},
                     "ours_SR_mean": r.paper_SR_mean_pct, "ours_SR_std": r.paper_SR_std_pct,
                     "ours_late_SR_mean": r.paper_late_SR_mean_pct,
                     "ours_late_SR_std": r.paper_late_SR_std_pct,
                     "ours_best_SR": 100 * r.paper_best_SR,
                     **{f"ours_best_{k}": getattr(r, f"paper_best_{k}") for k, _ in COMPARED},
                     "seed_spread": r.seed_spread,
                     **{f"seed_{k}_{q}": getattr(r, f"seed_{k}_{q}") * (100 if k == "SR" else 1)
                        for k in ("SR", *(k for k, _ in COMPARED)) for q in ("mean", "lo", "hi")}})
    for (h, group, m), cell in PAPER_TABLES.items():
        if h != humans or (group, m) in covered:
            continue
        reward = PAPER_GROUP_REWARD[group]
        rows.append({"reward": reward, "reconstruction": False,
                     "reward_label": reward_label(reward), "method": m,
                     "method_label": method_label(m), "n_seeds": 0,
                     **{f"paper_{k}": getattr(cell, k) for k in PAPER_FIELDS}})
    out = pd.DataFrame(rows)
    if out.empty:
        return out
    order = sorted(range(len(out)), key=lambda i: (reward_order(out["reward"][i]),
                                                   bool(out["reconstruction"][i]),
                                                   method_order(out["method"][i])))
    return out.iloc[order].reset_index(drop=True)


def format_comparison(c: pd.DataFrame, metrics: tuple[tuple[str, str], ...] = COMPARED
                      ) -> pd.DataFrame:
    """The string table of `comparison_frame`: per metric (SR, then ``metrics``) the paper's
    number, crowdrl's with the paper's statistic, and crowdrl's seed mean [95% CI] (a range
    for 2 seeds); ``metrics=()`` gives the SR columns alone."""
    def seed(r: Any, k: str, digits: int) -> str:
        d = r._asdict()
        if not r.n_seeds or not math.isfinite(d.get(f"seed_{k}_mean", math.nan)):
            return DASH
        return _spread_cell(d[f"seed_{k}_mean"], r.seed_spread, d[f"seed_{k}_lo"],
                            d[f"seed_{k}_hi"], digits)

    def ms(m: float, s: float) -> str:
        return DASH if not math.isfinite(m) else f"{fmt(m, 1)} ({fmt(s, 1)})"

    cols = ["Reward", "Method", "Mean(σ) of SR: paper",
            "Mean(σ) of SR: crowdrl, from 0.96 M env-steps (paper-comparable)",
            "Mean(σ) of SR: crowdrl, whole learning curve", "SR (%): paper",
            "SR (%): crowdrl, best ckpt", "SR (%): crowdrl, seed mean"]
    for _, label in metrics:
        cols += [f"{label}: paper", f"{label}: crowdrl, best ckpt",
                 f"{label}: crowdrl, seed mean"]
    rows = []
    for r in c.itertuples(index=False):
        d = r._asdict()
        mine = bool(r.n_seeds)
        row = [r.reward_label, r.method_label, ms(r.paper_SR_mean, r.paper_SR_std),
               ms(d.get("ours_late_SR_mean", math.nan), d.get("ours_late_SR_std", math.nan))
               if mine else DASH,
               ms(d.get("ours_SR_mean", math.nan), d.get("ours_SR_std", math.nan)) if mine
               else DASH, fmt(r.paper_SR, 1), fmt(d.get("ours_best_SR"), 1) if mine else DASH,
               seed(r, "SR", 1)]
        for k, _ in metrics:
            row += [fmt(d[f"paper_{k}"]), fmt(d.get(f"ours_best_{k}")) if mine else DASH,
                    seed(r, k, 2)]
        rows.append(row)
    return pd.DataFrame(rows, columns=cols)


# ---------------------------------------------------------------------------- aggregates
def aggregates_frame(summary: pd.DataFrame, n_boot: int = N_BOOT, seed: int = BOOT_SEED
                     ) -> pd.DataFrame:
    """rliable-style aggregates of test SR (fractions) over the complete runs of one sweep.

    Rows by ``kind``: ``iqm`` (per humans x reward x method, bootstrap over seeds),
    ``iqm_pooled`` (per humans x reward, all methods' seeds pooled, stratified bootstrap over
    methods), ``poi`` (P(TGRF > other reward) per humans x method, independent bootstrap of
    both seed sets) and ``poi_mean`` (mean of ``poi`` over the methods both rewards have,
    stratified bootstrap).
    """
    rows: list[dict[str, Any]] = []

    def add(kind: str, humans: str, rk: tuple[str, bool], method: str, est: tuple[float, ...],
            n: int, other: tuple[str, bool] | None = None, n_other: int = 0,
            single: bool = False) -> None:
        if single:  # one seed per resampled group: the "interval" is the point; print "–"
            est = (est[0], math.nan, math.nan)
        rows.append({"kind": kind, "humans": humans, "reward": rk[0],
                     "reward_label": reward_label(*rk), "method": method,
                     "method_label": method_label(method) if method != "*" else "all methods",
                     "other": other[0] if other else "",
                     "other_label": reward_label(*other) if other else "",
                     "n": n, "n_other": n_other, "estimate": est[0], "ci_lo": est[1],
                     "ci_hi": est[2]})

    for h in humans_of(summary):
        sh = summary[summary["humans"] == h]
        rks = reward_groups(sh)
        for rk in rks:
            sr = _select(sh, rk)
            ms = methods_of(sr)
            for m in ms:
                x = _select(sr, rk, m)["SR"].to_numpy()
                add("iqm", h, rk, m, (iqm(x), *bootstrap_ci(x, iqm, n_boot, seed=seed)), len(x),
                    single=len(x) < 2)
            strata = [_select(sr, rk, m)["SR"].to_numpy() for m in ms]
            add("iqm_pooled", h, rk, "*", stratified_bootstrap_iqm(strata, n_boot, seed=seed),
                len(sr), single=all(len(g) < 2 for g in strata))
        for tg in (k for k in rks if k[0] == "tgrf"):
            for other in (k for k in rks if k != tg):
                pairs = []
                for m in methods_of(_select(sh, tg)):
                    y = _select(sh, other, m)["SR"].to_numpy()
                    if not len(y):
                        continue
                    x = _select(sh, tg, m)["SR"].to_numpy()
                    pairs.append((x, y))
                    add("poi", h, tg, m, probability_of_improvement_ci(x, y, n_boot, seed=seed),
                        len(x), other, len(y), single=len(x) < 2 and len(y) < 2)
                if len(pairs) > 1:
                    add("poi_mean", h, tg, "*",
                        average_probability_of_improvement(pairs, n_boot, seed=seed),
                        sum(len(p[0]) for p in pairs), other, sum(len(p[1]) for p in pairs),
                        single=all(len(a) < 2 and len(b) < 2 for a, b in pairs))
    return pd.DataFrame(rows, columns=["kind", "humans", "reward", "reward_label", "method",
                                       "method_label", "other", "other_label", "n", "n_other",
                                       "estimate", "ci_lo", "ci_hi"])


def aggregates_markdown(agg: pd.DataFrame) -> str:
    """The three aggregate tables as Markdown (IQM in %, probabilities as 0-1)."""
    if agg.empty:
        return "No complete runs: no aggregates.\n"
    parts = []
    a = agg[agg["kind"] == "iqm"]
    t = pd.DataFrame({"Humans": a["humans"].map(humans_label), "Reward": a["reward_label"],
                      "Method": a["method_label"], "n seeds": a["n"].astype(str),
                      "IQM SR (%)": [fmt(100 * v, 1) for v in a["estimate"]],
                      "95% CI": [fmt_ci(100 * lo, 100 * hi) for lo, hi in
                                 zip(a["ci_lo"], a["ci_hi"], strict=True)]})
    parts += ["**IQM of test SR across seeds** (percentile bootstrap over seeds, "
              f"{N_BOOT:,} resamples)\n", markdown_table(t, "Humans")]
    a = agg[agg["kind"] == "iqm_pooled"]
    t = pd.DataFrame({"Humans": a["humans"].map(humans_label), "Reward": a["reward_label"],
                      "n runs": a["n"].astype(str),
                      "IQM SR (%)": [fmt(100 * v, 1) for v in a["estimate"]],
                      "95% CI": [fmt_ci(100 * lo, 100 * hi) for lo, hi in
                                 zip(a["ci_lo"], a["ci_hi"], strict=True)]})
    parts += ["\n**IQM of test SR across all runs of a reward** (every method's seeds pooled; "
              "stratified bootstrap: seeds resampled within each method; compare rewards only "
              "over the same methods)\n", markdown_table(t, "Humans")]
    a = agg[agg["kind"].isin(["poi", "poi_mean"])]
    if a.empty:
        parts.append("\nNo TGRF runs with a comparable reward: no probability of improvement.\n")
    else:
        t = pd.DataFrame({"Humans": a["humans"].map(humans_label), "Method": a["method_label"],
                          "Other reward": a["other_label"],
                          "n (TGRF, other)": [f"{x}, {y}" for x, y in
                                              zip(a["n"], a["n_other"], strict=True)],
                          "P(TGRF > other)": [fmt(v) for v in a["estimate"]],
                          "95% CI": [fmt_ci(lo, hi, 2) for lo, hi in
                                     zip(a["ci_lo"], a["ci_hi"], strict=True)]})
        parts += ["\n**Probability of improvement** P(TGRF > other) of test SR over seeds: "
                  "P(X > Y) + 0.5 P(X = Y) over all seed pairs; CI: both seed sets resampled "
                  "independently; 'all methods' = mean over methods, stratified bootstrap\n",
                  markdown_table(t, "Humans")]
    return "\n".join(parts)


# ---------------------------------------------------------------------------- reward balance
def balance_columns(progress: pd.DataFrame) -> list[str]:
    """Every logged reward term's column (``<term>_per_step``): `BALANCE_TERMS` first, then the
    others (the sparse r_goal / r_col / r_timeout, plugin terms) in logged order."""
    logged = [c for c in progress.columns if str(c).endswith("_per_step")]
    first = [f"{t}_per_step" for t in BALANCE_TERMS if f"{t}_per_step" in logged]
    return first + [c for c in logged if c not in first]


def reward_balance_frame(progress: pd.DataFrame) -> pd.DataFrame:
    """Per humans x method x reward: each run's last logged per-step reward terms, averaged over
    seeds, and the ratio |r_pred| / |r_disc|."""
    cols = balance_columns(progress)
    if not cols or progress.empty:
        return pd.DataFrame()
    order = "frames" if "frames" in progress.columns else "update"
    last = progress.sort_values(order).groupby("run", sort=False).tail(1)
    rows = []
    for h in humans_of(last):
        lh = last[last["humans"] == h]
        for m in methods_of(lh):
            lm = lh[lh["method"] == m]
            for rk in reward_groups(lm):
                g = _select(lm, rk)
                vals = {c: float(np.nanmean(g[c])) if g[c].notna().any() else math.nan
                        for c in cols}
                d, p = vals.get("r_disc_per_step", math.nan), vals.get("r_pred_per_step", math.nan)
                ratio = abs(p) / abs(d) if math.isfinite(p) and math.isfinite(d) and d else math.nan
                rows.append({"humans": h, "method": m, "reward": rk[0],
                             "reward_label": reward_label(*rk), "n_runs": len(g),
                             "frames": float(g[order].mean()), **vals, "pred_over_disc": ratio})
    return pd.DataFrame(rows)


def reward_balance_markdown(bal: pd.DataFrame) -> str:
    """Markdown of `reward_balance_frame`."""
    cols = [c for c in bal.columns if c.endswith("_per_step")]
    t = pd.DataFrame({"Humans": bal["humans"].map(humans_label),
                      "Method": bal["method"].map(method_label),
                      # the config's name, not the paper's label: neutral for one's own runs
                      "Reward": [r + (" (reconstruction)" if "(reconstruction)" in lab else "")
                                 for r, lab in zip(bal["reward"], bal["reward_label"],
                                                   strict=True)],
                      "runs": bal["n_runs"].astype(str),
                      **{c.removesuffix("_per_step") + " / step": [fmt(v, 4) for v in bal[c]]
                         for c in cols},
                      "|r_pred| / |r_disc|": [fmt(v) for v in bal["pred_over_disc"]]})
    return markdown_table(t, "Humans")


def concat_nonempty(frames: Iterable[pd.DataFrame]) -> pd.DataFrame:
    """``pd.concat`` of the non-empty frames (an empty frame if none)."""
    fs = [f for f in frames if not f.empty]
    return pd.concat(fs, ignore_index=True) if fs else pd.DataFrame()
