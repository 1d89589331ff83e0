"""The neutral part of ``crowdrl-report``: per-group summaries, learning curves, every logged
reward term, and comparisons against a baseline the user names (``--baseline reward=tgrf``).

A *group* is the runs that differ only in their seed (same sweep, human model, method, reward
and crowd size). The statistics are the pre-registered ones of ``docs/analysis-plan.md``: seeds
are the unit; a group's mean has a Student-t 95% CI (`stats.t_ci`) and its IQM a bootstrap CI
(`stats.stratified_bootstrap_iqm`, one stratum); a comparison is a Welch difference of seed
means (`stats.stratified_welch` with one stratum, or with every stratum the baseline and the
other arm share for the pooled row) and the probability of improvement with a bootstrap CI
(`stats.probability_of_improvement_ci`, signed so that 1 means "always better").
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from crowdrl.report import stats as S
from crowdrl.report.collect import humans_label, method_label
from crowdrl.report.tables import fmt, markdown_table

# a group: the runs that differ only in their seed
GROUP_KEYS = ("sweep", "humans", "method", "reward", "reconstruction", "num_humans")
# what --baseline may name
BASELINE_KEYS = ("sweep", "humans", "method", "reward", "num_humans")
# metric -> (label, scale for display, +1 if higher is better else -1)
METRICS: dict[str, tuple[str, float, int]] = {
    "SR": ("SR %", 100.0, +1), "CR": ("CR %", 100.0, -1), "TR": ("TR %", 100.0, -1),
    "NT": ("NT s", 1.0, -1), "PL": ("PL m", 1.0, -1), "ITR": ("ITR %", 1.0, -1)}
COMPARED = ("SR", "CR", "NT", "ITR")  # the metrics of the comparison table
POI_MIN_SEEDS = 6  # P(better)'s bootstrap CI is shown from this many seeds a side (as claims')
N_BOOT = 2000
BOOT_SEED = 0
# the sweeps of the paper's grids (sweeps/table1*.yaml, table2*.yaml, fig8.yaml write into these)
PAPER_SWEEPS = frozenset({"table1", "table2", "table1_cpu"})


class BaselineError(ValueError):
    """A ``--baseline`` that cannot be parsed or matches no complete run (one line)."""


def is_paper_grid(sweeps: set[str]) -> bool:
    """Whether a results folder holds the paper's grid (one of `PAPER_SWEEPS`)."""
    return bool(PAPER_SWEEPS & sweeps)


def parse_baseline(text: str) -> dict[str, str]:
    """``"reward=tgrf"`` or ``"reward=tgrf,method=gst"`` -> ``{"reward": "tgrf", ...}``."""
    out: dict[str, str] = {}
    for part in filter(None, (p.strip() for p in text.replace(" ", ",").split(","))):
        key, eq, value = part.partition("=")
        if not eq or not value:
            raise BaselineError(f"--baseline {text!r}: expected KEY=VALUE, e.g. reward=tgrf")
        if key not in BASELINE_KEYS:
            raise BaselineError(f"--baseline {text!r}: unknown key {key!r}; valid: "
                                f"{', '.join(BASELINE_KEYS)}")
        out[key] = value
    if not out:
        raise BaselineError("--baseline is empty: expected KEY=VALUE, e.g. reward=tgrf")
    return out


def _matches(df: pd.DataFrame, spec: dict[str, str]) -> pd.Series:
    m = pd.Series(True, index=df.index)
    for k, v in spec.items():
        m &= df[k].astype(str) == str(v)
    return m


def group_name(row: Any, keys: tuple[str, ...] = ("method", "reward", "humans")) -> str:
    """``"constvel / tgrf / orca"`` (``keys`` of a group row)."""
    return " / ".join(str(getattr(row, k) if hasattr(row, k) else row[k]) for k in keys)


def _values(g: pd.DataFrame, metric: str) -> np.ndarray:
    return METRICS[metric][1] * pd.to_numeric(g[metric], errors="coerce").to_numpy(float)


def _groups(summary: pd.DataFrame) -> list[tuple[tuple[Any, ...], pd.DataFrame]]:
    return list(summary.groupby(list(GROUP_KEYS), sort=True, dropna=False))


def summary_table(summary: pd.DataFrame) -> pd.DataFrame:
    """One row per group: seeds, and per metric the seed mean with its t-CI and the IQM with
    its bootstrap CI (SR, CR, TR in %)."""
    rows = []
    for key, g in _groups(summary):
        row: dict[str, Any] = dict(zip(GROUP_KEYS, key, strict=True))
        row["n_seeds"] = len(g)
        row["seeds"] = " ".join(str(s) for s in sorted(g["seed"]))
        for m in METRICS:
            v = _values(g, m)
            lo, hi = S.t_ci(v)
            row.update({f"{m}_mean": float(np.nanmean(v)) if np.isfinite(v).any() else math.nan,
                        f"{m}_lo": lo, f"{m}_hi": hi})
            q, qlo, qhi = S.stratified_bootstrap_iqm([v], n=N_BOOT, seed=BOOT_SEED)
            row.update({f"{m}_iqm": q, f"{m}_iqm_lo": qlo, f"{m}_iqm_hi": qhi})
        rows.append(row)
    return pd.DataFrame(rows)


def _ci(est: float, lo: float, hi: float, digits: int = 1) -> str:
    return f"{fmt(est, digits)} [{fmt(lo, digits)}, {fmt(hi, digits)}]"


def _id_columns(df: pd.DataFrame) -> dict[str, list[str]]:
    cols = {"Method": [method_label(m) for m in df["method"]],
            "Reward": [r + (" (reconstruction)" if c else "")
                       for r, c in zip(df["reward"], df["reconstruction"], strict=True)],
            "Humans": [f"{humans_label(h)} ({int(n)})"
                       for h, n in zip(df["humans"], df["num_humans"], strict=True)]}
    if df["sweep"].nunique() > 1:
        cols = {"Sweep": list(df["sweep"].astype(str)), **cols}
    return cols


def summary_markdown(table: pd.DataFrame) -> str:
    """Markdown of `summary_table`: mean [95% t-CI] per metric, and the SR IQM [bootstrap CI]."""
    if table.empty:
        return "No complete runs: nothing to summarise.\n"
    cols = _id_columns(table)
    cols["seeds"] = [f"{n} ({s})" for n, s in zip(table["n_seeds"], table["seeds"], strict=True)]
    for m, (label, *_) in METRICS.items():
        cols[label] = [_ci(*r) for r in table[[f"{m}_mean", f"{m}_lo", f"{m}_hi"]].to_numpy()]
        if m == "SR":
            cols["SR % IQM"] = [_ci(*r) for r in
                                table[["SR_iqm", "SR_iqm_lo", "SR_iqm_hi"]].to_numpy()]
    return markdown_table(pd.DataFrame(cols))


def _compare(a: pd.DataFrame, b: pd.DataFrame, metric: str) -> dict[str, float]:
    """Welch difference ``a - b`` (display units) and P(a better than b) for one stratum."""
    va, vb = _values(a, metric), _values(b, metric)
    w = S.stratified_welch([(va, vb)])
    sign = METRICS[metric][2]
    poi = S.probability_of_improvement_ci(sign * va, sign * vb, n=N_BOOT, seed=BOOT_SEED)
    return {"diff": w["estimate"], "lo": w["lo"], "hi": w["hi"], "p": w["p"], "df": w["df"],
            "poi": poi[0], "poi_lo": poi[1], "poi_hi": poi[2]}


def _compare_pooled(pairs: list[tuple[pd.DataFrame, pd.DataFrame]], metric: str
                    ) -> dict[str, float]:
    """The method-stratified Welch contrast over every stratum and the mean P(improvement)."""
    vals = [(_values(a, metric), _values(b, metric)) for a, b in pairs]
    w = S.stratified_welch(vals)
    sign = METRICS[metric][2]
    poi = S.average_probability_of_improvement([(sign * a, sign * b) for a, b in vals],
                                               n=N_BOOT, seed=BOOT_SEED)
    return {"diff": w["estimate"], "lo": w["lo"], "hi": w["hi"], "p": w["p"], "df": w["df"],
            "poi": poi[0], "poi_lo": poi[1], "poi_hi": poi[2]}


def comparison_frame(summary: pd.DataFrame, baseline: dict[str, str]) -> pd.DataFrame:
    """Every group against the baseline group of its stratum (the groups that agree with it on
    every key the baseline does not name), per metric of `COMPARED`; plus, for an arm present in
    >= 2 strata, a pooled row over them (``stratum`` "all"). Raises `BaselineError` when the
    baseline matches no complete run."""
    base_mask = _matches(summary, baseline)
    if not base_mask.any():
        found = {k: sorted({str(v) for v in summary[k]}) for k in baseline}
        raise BaselineError(f"--baseline {','.join(f'{k}={v}' for k, v in baseline.items())}: "
                            f"no complete run has it; found {found}")
    strat_keys = [k for k in GROUP_KEYS if k not in baseline]
    arm_keys = [k for k in GROUP_KEYS if k in baseline or k == "reconstruction"]
    rows: list[dict[str, Any]] = []
    arms: dict[tuple[Any, ...], list[tuple[pd.DataFrame, pd.DataFrame]]] = {}
    for skey, stratum in summary.groupby(strat_keys, sort=True, dropna=False):
        skey = skey if isinstance(skey, tuple) else (skey,)
        base = stratum[_matches(stratum, baseline)]
        if base.empty or base.groupby(arm_keys, dropna=False).ngroups != 1:
            continue  # no baseline here, or an ambiguous one (e.g. reconstruction or not)
        for akey, arm in stratum[~_matches(stratum, baseline)].groupby(arm_keys, dropna=False):
            akey = akey if isinstance(akey, tuple) else (akey,)
            arms.setdefault(akey, []).append((arm, base))
            ident = {**dict(zip(strat_keys, skey, strict=True)),
                     **dict(zip(arm_keys, akey, strict=True))}
            for m in COMPARED:
                rows.append({**ident, "stratum": "one", "metric": m, "n": len(arm),
                             "n_base": len(base), **_compare(arm, base, m)})
    for akey, pairs in arms.items():
        if len(pairs) < 2:
            continue
        ident = {**{k: "all" for k in strat_keys}, **dict(zip(arm_keys, akey, strict=True))}
        for m in COMPARED:
            rows.append({**ident, "stratum": f"all {len(pairs)}", "metric": m,
                         "n": sum(len(a) for a, _ in pairs),
                         "n_base": sum(len(b) for _, b in pairs), **_compare_pooled(pairs, m)})
    return pd.DataFrame(rows)


def _poi_text(r: Any) -> str:
    """P(better) [CI]; the CI only from `POI_MIN_SEEDS` seeds a side (with fewer, a bootstrap
    of complete separation is a degenerate [1, 1])."""
    if min(r.n, r.n_base) < POI_MIN_SEEDS:
        return f"{fmt(r.poi, 2)} [–]"
    return _ci(r.poi, r.poi_lo, r.poi_hi, digits=2)


def comparison_markdown(cmp: pd.DataFrame, baseline: dict[str, str]) -> str:
    """One table per metric: difference from the baseline [95% Welch CI], p, P(better)."""
    name = ", ".join(f"{k} = {v}" for k, v in baseline.items())
    if cmp.empty:
        return (f"No group shares a stratum with the baseline ({name}): nothing to compare "
                "(a comparison needs the baseline and another group that differ only in the "
                "baseline's keys).\n")
    out = []
    for m in COMPARED:
        c = cmp[cmp["metric"] == m]
        label, _, sign = METRICS[m]
        cols: dict[str, list[str]] = {}
        for k in GROUP_KEYS:
            vals = {str(v) for v in c[k]} - {"all"}
            if k == "reconstruction" or len(vals) <= 1 and k not in baseline:
                continue  # the same in every row: said once, in the heading
            cols[k] = [str(v) for v in c[k]]
        cols["seeds (vs baseline)"] = [f"{n} vs {nb}" for n, nb in
                                       zip(c["n"], c["n_base"], strict=True)]
        cols[f"Δ {label} [95% CI]"] = [_ci(*r, digits=2) for r in
                                       c[["diff", "lo", "hi"]].to_numpy()]
        cols["p (Welch)"] = [fmt(v, 3) for v in c["p"]]
        cols["P(better) [95% CI]"] = [_poi_text(r) for r in c.itertuples()]
        better = "higher" if sign > 0 else "lower"
        out += [f"**{label}** (Δ = group − baseline; {better} is better)\n",
                markdown_table(pd.DataFrame(cols)), ""]
    return "\n".join(out)


def curves_data(curves: pd.DataFrame, aggregate: Any) -> pd.DataFrame:
    """Test SR (%) over training per group: mean and seed band at each update
    (``aggregate``: `crowdrl.report.figures.aggregate_curve`), from each run's learning file."""
    parts = []
    keys = [k for k in GROUP_KEYS if k in curves.columns]
    for key, g in curves.groupby([*keys, "source"], sort=True, dropna=False):
        a = aggregate(g, "SR", 100.0, 100.0)
        for k, v in zip([*keys, "source"], key, strict=True):
            a[k] = v
        parts.append(a)
    return pd.concat(parts, ignore_index=True) if parts else pd.DataFrame()


def curves_figure(data: pd.DataFrame, title: str) -> Figure:
    """One line per group (mean over seeds) with its seed band, test SR against env-steps."""
    fig = Figure(figsize=(7.0, 4.5))
    ax = fig.subplots()
    for i, (key, g) in enumerate(data.groupby(["method", "reward", "humans", "source"],
                                              sort=True)):
        g = g.sort_values("frames")
        n = int(g["n"].max())
        ax.plot(g["frames"], g["mean"], color=f"C{i % 10}", marker=".",
                label=f"{' / '.join(map(str, key[:3]))} (n={n}, {key[3]})")
        ax.fill_between(g["frames"], g["lo"], g["hi"], color=f"C{i % 10}", alpha=0.2, lw=0)
    ax.set_xlabel("environment steps (frames)")
    ax.set_ylabel("test SR (%)")
    ax.set_ylim(0, 100)
    ax.grid(alpha=0.3)
    ax.ticklabel_format(axis="x", style="sci", scilimits=(-3, 4))
    ax.legend(fontsize=7, loc="lower right")
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    return fig


def balance_terms(progress: pd.DataFrame) -> list[str]:
    """Every reward term logged in ``progress.csv`` (``<term>_per_step`` columns)."""
    from crowdrl.report.tables import balance_columns

    return [c.removesuffix("_per_step") for c in balance_columns(progress)]


def balance_figure(progress: pd.DataFrame, title: str) -> Figure:
    """Mean reward per step of every logged term over training, one panel per reward (mean over
    seeds at each logged update)."""
    rewards = sorted({str(r) for r in progress["reward"]})
    fig = Figure(figsize=(4.5 * max(1, len(rewards)), 4.0))
    axes = np.atleast_1d(fig.subplots(1, max(1, len(rewards)), sharey=True)).ravel()
    x = "frames" if "frames" in progress.columns else "update"
    terms = balance_terms(progress)
    for ax, r in zip(axes, rewards, strict=False):
        g = progress[progress["reward"] == r]
        for j, term in enumerate(terms):
            col = pd.to_numeric(g[f"{term}_per_step"], errors="coerce")
            if not col.notna().any():
                continue
            m = g.assign(_y=col).groupby("update", sort=True).agg(x=(x, "mean"), y=("_y", "mean"))
            ax.plot(m["x"], m["y"], color=f"C{j % 10}", label=term)
        ax.axhline(0.0, color="k", linewidth=0.5)
        ax.set_title(r, fontsize=9)
        ax.set_xlabel(x)
        ax.ticklabel_format(axis="x", style="sci", scilimits=(-3, 4))
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("mean reward per step")
    handles, labels = [], []
    for ax in axes:
        for h, lab in zip(*ax.get_legend_handles_labels(), strict=True):
            if lab not in labels:
                handles.append(h)
                labels.append(lab)
    if handles:
        fig.legend(handles, labels, loc="lower center", ncol=min(len(labels), 6), fontsize=8)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout(rect=(0, 0.1, 1, 0.93))
    return fig
