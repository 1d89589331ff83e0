"""Figures of the report (matplotlib, Agg canvas, no pyplot state).

* `fig8_figure`: the paper's Fig. 8 — SR, NT, PL, ITR over training (``checkpoint_evals.csv``,
  else ``curve.csv``) against env-steps or "paper updates" (env-steps / 480, the paper's
  "episodes"), one line per reward: the mean over seeds, banded as the tables' seed statistic
  (a Student-t 95% CI with >= 3 seeds, the range with 2; `seed_band`).
* `histogram_figure`: per-episode metric distributions of the test episodes, one outline per
  reward.
* `balance_figure`: mean per-step r_disc, r_pred and r_pot over training, one panel per reward.
* `claims_figure`: a forest plot of the claims' cells (paired difference, CI, verdict, paper).
* `restarts_figure`: each seed's early training return against its final SR, the seeds of a
  table row joined (does an early check predict the outcome?).
"""

from __future__ import annotations

import contextlib
import math
import warnings
from collections.abc import Iterator
from pathlib import Path

import matplotlib
import numpy as np
import pandas as pd
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from crowdrl.io import atomic_write
from crowdrl.report.collect import (
    CHECKPOINT_FILE,
    ID_COLUMNS,
    humans_label,
    method_label,
    method_order,
    reward_label,
)
from crowdrl.report.restarts import GROUP as RESTART_GROUP
from crowdrl.report.tables import BALANCE_TERMS, reward_groups, seed_spread

REWARD_COLORS = {"tgrf": "C0", "liu": "C1", "scan": "C2", "camrl": "C3", "dsrnn": "C4",
                 "liu_fork": "C5"}
# (metric, panel title, scale, upper bound of its band)
FIG8_PANELS = (("SR", "(a) SR (%)", 100.0, 100.0), ("NT", "(b) NT (s)", 1.0, math.inf),
               ("PL", "(c) PL (m)", 1.0, math.inf), ("ITR", "(d) ITR (%)", 1.0, 100.0))
X_LABELS = {"frames": "environment steps (frames)",
            "paper_updates": "paper updates (env-steps / 480)"}
FIG8_X = ("frames", "paper_updates")
PAPER_STEPS_PER_UPDATE = 480  # the reference's 16 envs x 30 steps per PPO update
# (title, candidate column names, successful episodes only)
KEY_HISTOGRAMS = (("NT of successful episodes (s)", ("nav_time", "nt", "time"), True),
                  ("PL of successful episodes (m)", ("path_length", "pl"), True),
                  ("min distance to a human (m)", ("min_dist", "d_min"), False),
                  ("ITR (%)", ("itr",), False))
NOT_HISTOGRAMMED = {*ID_COLUMNS, "case_id", "outcome", "outcome_name"}


DPI = 200
# figure styles: "default" (screen), "paper" (single-column width 3.5 in, 8 pt text)
STYLES: dict[str, dict] = {
    "default": {"width": None, "rc": {}},
    "paper": {"width": 3.5, "rc": {"font.size": 8, "axes.titlesize": 8, "axes.labelsize": 8,
                                   "xtick.labelsize": 7, "ytick.labelsize": 7,
                                   "legend.fontsize": 7, "lines.linewidth": 1.0,
                                   "lines.markersize": 3, "font.family": "serif"}},
}
_STYLE = {"name": "default"}


@contextlib.contextmanager
def figure_style(name: str) -> Iterator[None]:
    """Draw and save the figures made inside in style ``name`` (see `STYLES`)."""
    if name not in STYLES:
        raise ValueError(f"unknown figure style {name!r}; valid: {sorted(STYLES)}")
    old = _STYLE["name"]
    _STYLE["name"] = name
    try:
        with matplotlib.rc_context(STYLES[name]["rc"]):
            yield
    finally:
        _STYLE["name"] = old


def _compact(fig: Figure, width: float) -> None:
    """Refit ``fig`` to ``width`` inches for a paper column: no suptitle (the caption says it),
    figure legends in one column under the axes, the axes re-laid out."""
    w, h = fig.get_size_inches()
    fig.set_size_inches(width, width * h / w)
    if fig._suptitle is not None:
        fig._suptitle.set_visible(False)
    for leg in list(fig.legends):
        handles, labels = leg.legend_handles, [t.get_text() for t in leg.texts]
        leg.remove()
        fig.legend(handles, labels, loc="upper center", ncol=1, bbox_to_anchor=(0.5, 0.0),
                   frameon=False)
    with warnings.catch_warnings():  # wide histogram grids: tight_layout does what it can
        warnings.simplefilter("ignore", UserWarning)
        fig.tight_layout()


def save_figure(fig: Figure, base: Path, formats: tuple[str, ...] = ("png", "pdf")) -> list[Path]:
    """Save ``fig`` as ``base``.png (200 dpi) and ``base``.pdf, each atomically (`crowdrl.io`);
    the ``paper`` style rescales it to the single-column width first."""
    width = STYLES[_STYLE["name"]]["width"]
    if width is not None:
        _compact(fig, width)
    FigureCanvasAgg(fig)
    return [atomic_write(base.with_name(f"{base.name}.{ext}"),
                         lambda tmp, ext=ext: fig.savefig(tmp, format=ext, dpi=DPI,
                                                          bbox_inches="tight"))
            for ext in formats]


def reward_style(reward: str, reconstruction: bool, index: int) -> dict[str, object]:
    """Line colour (the paper's: TGRF blue, [13] orange, [16] green, [31] red) and style
    (dashed for reconstructions)."""
    color = REWARD_COLORS.get(reward, f"C{5 + index % 5}")
    return {"color": color, "linestyle": "--" if reconstruction else "-"}


# ---------------------------------------------------------------------------- Fig. 8
def paper_updates(frames: pd.Series | np.ndarray | float) -> pd.Series | np.ndarray | float:
    """Env-steps in the paper's Fig. 8 unit: its "episodes" are PPO updates of 16 envs x 30
    steps = 480 env-steps (20000 "episodes" ~ 1e7 steps; fidelity audit §4.5)."""
    return frames / PAPER_STEPS_PER_UPDATE


BAND_KINDS = {"ci": "t", "range": "range", "none": ""}  # tables.seed_spread kind -> CSV's band


def seed_band(v: np.ndarray, upper: float = math.inf) -> tuple[float, float, str]:
    """``(lo, hi, kind)`` over seeds: the tables' `seed_spread` (a Student-t 95% CI, ``kind``
    "t", with >= 3 values, clipped here to ``[0, upper]`` since every Fig. 8 metric is
    non-negative; the range with 2; NaNs and "" with fewer). A percentile bootstrap of 2-3
    seeds would be far narrower than a 95% interval (`stats.t_ci`)."""
    kind, lo, hi, _ = seed_spread(v)
    if kind == "ci":
        lo, hi = max(lo, 0.0), min(hi, upper)
    return lo, hi, BAND_KINDS[kind]


def aggregate_curve(curves: pd.DataFrame, metric: str, scale: float = 1.0,
                    upper: float = math.inf) -> pd.DataFrame:
    """Mean and `seed_band` over seeds of ``metric`` (times ``scale``, at most ``upper``) at
    each logged ``update``.

    ``curves``: the stacked rows of one reward's runs from one source. Seeds are aligned by
    update (the same number of frames); the x values are the mean frames of the seeds at that
    update and `paper_updates` of it.
    """
    rows = []
    for update, g in curves.groupby("update", sort=True):
        v = scale * pd.to_numeric(g[metric], errors="coerce").to_numpy(dtype=float)
        v = v[np.isfinite(v)]
        lo, hi, band = seed_band(v, upper)
        frames = float(pd.to_numeric(g["frames"], errors="coerce").mean())
        row = {"update": update, "frames": frames, "paper_updates": paper_updates(frames),
               "n": int(v.size), "mean": float(v.mean()) if v.size else math.nan,
               "lo": lo, "hi": hi, "band": band}
        if "episodes" in g.columns:
            row["episodes"] = float(pd.to_numeric(g["episodes"], errors="coerce").mean())
        rows.append(row)
    return pd.DataFrame(rows)


def _cases_text(cases: pd.Series) -> str:
    c = sorted({int(v) for v in pd.to_numeric(cases, errors="coerce").dropna()})
    return "/".join(map(str, c)) if c else "unknown"


def fig8_data(curves: pd.DataFrame) -> pd.DataFrame:
    """`aggregate_curve` of every Fig. 8 metric, reward and data source of one humans x method
    (rows of `crowdrl.report.collect.learning_frame`); ``source`` and ``cases`` say which file
    and how many test cases each line's points come from."""
    parts = []
    for rk in reward_groups(curves):
        g = curves[(curves["reward"] == rk[0]) & (curves["reconstruction"] == rk[1])]
        for src, gs in g.groupby("source", sort=True):
            for metric, _, scale, upper in FIG8_PANELS:
                if metric not in gs.columns:
                    continue
                a = aggregate_curve(gs, metric, scale, upper)
                a.insert(0, "metric", metric)
                a.insert(0, "cases", _cases_text(gs["cases"]))
                a.insert(0, "source", src)
                a.insert(0, "reconstruction", rk[1])
                a.insert(0, "reward", rk[0])
                parts.append(a)
    return pd.concat(parts, ignore_index=True) if parts else pd.DataFrame()


def fig8_sources(data: pd.DataFrame) -> list[str]:
    """One line per reward x source of `fig8_data`: ``label: file (cases test cases, n seeds)``."""
    out = []
    for rk in reward_groups(data):
        d = data[(data["reward"] == rk[0]) & (data["reconstruction"] == rk[1])]
        for src, g in d.groupby("source", sort=True):
            n = int(g["n"].max())
            out.append(f"{reward_label(*rk)}: {src} ({g['cases'].iloc[0]} test cases, "
                       f"n={n} seed{'' if n == 1 else 's'})")
    return out


def fig8_figure(data: pd.DataFrame, humans: str, method: str, x: str = "frames") -> Figure:
    """The 2x2 Fig. 8 panels from `fig8_data` against ``x`` ("frames" or "paper_updates")."""
    fig = Figure(figsize=(10, 7.5))
    axes = fig.subplots(2, 2).ravel()
    for i, rk in enumerate(reward_groups(data)):
        d = data[(data["reward"] == rk[0]) & (data["reconstruction"] == rk[1])]
        style = reward_style(*rk, i)
        for src, ds in d.groupby("source", sort=True):
            n = int(ds["n"].max()) if len(ds) else 0
            marker = "o" if src == CHECKPOINT_FILE else "x"
            label = f"{reward_label(*rk)} (n={n}; {src}, {ds['cases'].iloc[0]} cases)"
            for ax, (metric, *_) in zip(axes, FIG8_PANELS, strict=True):
                m = ds[ds["metric"] == metric].sort_values("update")
                if m.empty or x not in m.columns:
                    continue
                ax.plot(m[x], m["mean"], marker=marker, markersize=3, label=label, **style)
                ax.fill_between(m[x], m["lo"], m["hi"], color=style["color"], alpha=0.2,
                                linewidth=0)
    for ax, (_, title, *_) in zip(axes, FIG8_PANELS, strict=True):
        ax.set_title(title)
        ax.set_xlabel(X_LABELS.get(x, x))
        ax.ticklabel_format(axis="x", style="sci", scilimits=(-3, 4))
        ax.grid(alpha=0.3)
    handles, labels = axes[0].get_legend_handles_labels()
    if handles:
        fig.legend(handles, labels, loc="lower center", ncol=min(len(labels), 2), fontsize=8,
                   bbox_to_anchor=(0.5, 0.0))
    fig.suptitle(f"{method_label(method)}, humans {humans_label(humans)}: mean over seeds, "
                 "band: 95% Student-t CI (3+ seeds) or range (2)")
    fig.tight_layout(rect=(0, 0.08, 1, 0.96))
    return fig


# ---------------------------------------------------------------------------- histograms
def success_mask(ep: pd.DataFrame) -> pd.Series:
    """Successful episodes: ``outcome == 2`` (GOAL) or ``outcome_name == "goal"``; all if
    neither column exists."""
    if "outcome" in ep.columns and pd.api.types.is_numeric_dtype(ep["outcome"]):
        return ep["outcome"] == 2
    if "outcome_name" in ep.columns:
        return ep["outcome_name"] == "goal"
    return pd.Series(True, index=ep.index)


def histogram_panels(ep: pd.DataFrame, key_only: bool = True) -> list[tuple[str, str, bool]]:
    """``(title, column, success only)`` of the panels to draw for the columns of ``ep``.

    ``key_only``: NT / PL of successful episodes, min distance and ITR (those present); else
    every numeric per-episode column.
    """
    if key_only:
        out = []
        for title, names, succ in KEY_HISTOGRAMS:
            col = next((c for c in names if c in ep.columns), None)
            if col is not None and pd.api.types.is_numeric_dtype(ep[col]):
                out.append((title, col, succ))
        return out
    return [(c, c, False) for c in ep.columns
            if c not in NOT_HISTOGRAMMED and pd.api.types.is_numeric_dtype(ep[c])
            and not pd.api.types.is_bool_dtype(ep[c])]


def histogram_figure(ep: pd.DataFrame, panels: list[tuple[str, str, bool]], humans: str,
                     method: str, ncols: int = 2) -> Figure:
    """Density histograms (shared bins) of each panel's column, one outline per reward."""
    nrows = max(1, math.ceil(len(panels) / ncols))
    fig = Figure(figsize=(5 * ncols, 3.4 * nrows))
    axes = np.atleast_1d(fig.subplots(nrows, ncols)).ravel()
    ok = success_mask(ep)
    rks = reward_groups(ep)
    for ax, (title, col, succ) in zip(axes, panels, strict=False):
        vals = pd.to_numeric(ep[col], errors="coerce").astype(float)
        if succ:
            vals = vals.where(ok)
        finite = vals[np.isfinite(vals)]
        if finite.empty:
            ax.set_title(f"{title}: no finite values")
            continue
        lo, hi = float(finite.min()), float(finite.max())
        bins = np.linspace(lo, hi if hi > lo else lo + 1.0, 31)
        for i, rk in enumerate(rks):
            sel = (ep["reward"] == rk[0]) & (ep["reconstruction"] == rk[1])
            v = vals[sel]
            v = v[np.isfinite(v)]
            if v.empty:
                continue
            style = reward_style(*rk, i)
            ax.hist(v, bins=bins, density=True, histtype="step", linewidth=1.5,
                    label=f"{reward_label(*rk)} (n={len(v)}, mean {v.mean():.3g})", **style)
        ax.set_title(title)
        ax.set_ylabel("density")
        ax.legend(fontsize=7, loc="best")
        ax.grid(alpha=0.3)
    for ax in axes[len(panels):]:
        ax.set_visible(False)
    fig.suptitle(f"Test episodes, {method_label(method)}, humans {humans_label(humans)} "
                 "(all seeds pooled)")
    fig.tight_layout(rect=(0, 0, 1, 0.97))
    return fig


# ---------------------------------------------------------------------------- reward balance
def balance_figure(progress: pd.DataFrame, humans: str, method: str) -> Figure:
    """Mean per-step r_disc, r_pred, r_pot over training (x = frames), one panel per reward;
    lines are the mean over seeds at each logged update."""
    rks = reward_groups(progress)
    fig = Figure(figsize=(4.5 * max(1, len(rks)), 4.0))
    axes = np.atleast_1d(fig.subplots(1, max(1, len(rks)), sharey=True)).ravel()
    x = "frames" if "frames" in progress.columns else "update"
    for ax, rk in zip(axes, rks, strict=False):
        g = progress[(progress["reward"] == rk[0]) & (progress["reconstruction"] == rk[1])]
        for j, term in enumerate(BALANCE_TERMS):
            col = f"{term}_per_step"
            if col not in g.columns:
                continue
            m = g.groupby("update", sort=True).agg(x=(x, "mean"), y=(col, "mean"))
            ax.plot(m["x"], m["y"], color=f"C{j + 5}", label=term)
        ax.axhline(0.0, color="k", linewidth=0.5)
        ax.set_title(reward_label(*rk), fontsize=9)
        ax.set_xlabel(X_LABELS.get(x, x))
        ax.ticklabel_format(axis="x", style="sci", scilimits=(-3, 4))
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("mean reward per step")
    handles, labels = axes[0].get_legend_handles_labels()
    if handles:
        fig.legend(handles, labels, loc="lower center", ncol=len(labels))
    fig.suptitle(f"Reward-term balance during training, {method_label(method)}, humans "
                 f"{humans_label(humans)} (mean over seeds)", fontsize=10)
    fig.tight_layout(rect=(0, 0.07, 1, 0.93))
    return fig


# ---------------------------------------------------------------------------- claims
VERDICT_COLORS = {"reproduced": "C2", "not reproduced": "C3", "unclear": "0.5"}
CLAIMS_XLIM = 100.0  # the claims' forest plot: x from -100 to 100 percentage points


def claims_figure(cells: pd.DataFrame, campaign: str) -> Figure:
    """Forest plot of one campaign's claim cells (`crowdrl.report.claims.claim_cells`): per
    cell the mean paired difference with its 95% t-CI, signed so that > 0 is the paper's
    direction and coloured by verdict, beside the paper's own difference (hollow diamond).
    The axis spans ±`CLAIMS_XLIM` points (a difference of two percentages cannot leave ±100):
    an interval reaching past it is cut at the edge, with an arrowhead there."""
    c = cells[cells["campaign"] == campaign].reset_index(drop=True)
    fig = Figure(figsize=(11, 1.6 + 0.28 * max(len(c), 1)))
    ax = fig.subplots()
    y = np.arange(len(c))[::-1]
    for yi, r in zip(y, c.itertuples(), strict=True):
        color = VERDICT_COLORS.get(r.verdict, "0.5")
        if math.isfinite(r.diff_lo) and math.isfinite(r.diff_hi):
            lo, hi = max(r.diff_lo, -CLAIMS_XLIM), min(r.diff_hi, CLAIMS_XLIM)
            ax.plot([lo, hi], [yi, yi], color=color, linewidth=2)
            for end, cut, marker in ((lo, r.diff_lo < -CLAIMS_XLIM, "<"),
                                     (hi, r.diff_hi > CLAIMS_XLIM, ">")):
                if cut:
                    ax.plot(end, yi, marker, color=color, markersize=6)
        if math.isfinite(r.diff):
            ax.plot(r.diff, yi, "o", color=color, markersize=5)
        if math.isfinite(r.paper_diff):
            ax.plot(r.paper_diff, yi, "D", markerfacecolor="none", markeredgecolor="k",
                    markersize=5)
    ax.axvline(0.0, color="k", linewidth=0.8)
    ax.set_yticks(y, [f"({r.claim}) {humans_label(r.humans)} · {r.scope} · "
                      f"{r.statistic.removesuffix(' (%)')}" for r in c.itertuples()], fontsize=7)
    ax.set_xlabel("signed difference (points; > 0: the paper's direction)")
    ax.grid(axis="x", alpha=0.3)
    handles = [ax.plot([], [], "o-", color=col, label=v)[0] for v, col in VERDICT_COLORS.items()]
    handles.append(ax.plot([], [], "D", markerfacecolor="none", markeredgecolor="k",
                           label="paper")[0])
    ax.set_xlim(-CLAIMS_XLIM - 5, CLAIMS_XLIM + 5)
    fig.legend(handles=handles, fontsize=7, loc="lower center", ncol=len(handles))
    where = "" if campaign == "." else f", campaign `{campaign}`"
    fig.suptitle(f"The paper's claims{where}: mean paired difference over seeds, 95% t-CI")
    fig.tight_layout(rect=(0, 0.6 / fig.get_figheight(), 1, 1))
    return fig


PRIMARY_COLORS = {**VERDICT_COLORS, "equivalent": "C0"}


def primary_figure(rows: pd.DataFrame, campaign: str) -> Figure:
    """The claims a reader reads first: one row per pre-registered primary contrast
    (`crowdrl.report.primary`), its stratified Welch estimate with the 95% CI coloured by
    verdict, the equivalence band (±margin, shaded), 0, and the paper's own difference (hollow
    diamond). The axis fits the two-group contrasts; what reaches past it (claim 3's distance
    from its threshold, a paper value) is cut at the edge with an arrowhead. Hollow estimates
    are interim."""
    r = rows[rows["campaign"] == campaign].reset_index(drop=True)
    fig = Figure(figsize=(11, 1.5 + 0.34 * max(len(r), 1)))
    ax = fig.subplots()
    y = np.arange(len(r))[::-1]
    two = r[r["claim"] != "3"]
    finite = [abs(v) for v in (*two["lo"], *two["hi"]) if math.isfinite(v)]
    edge = max(12.0, 1.1 * max(finite)) if finite else 12.0

    def clip(v: float) -> float:
        return min(max(v, -edge), edge)

    def cut(v: float, yi: float, **style) -> None:
        if abs(v) > edge:
            ax.plot(clip(v), yi, ">" if v > 0 else "<", **style)

    for yi, c in zip(y, r.itertuples(), strict=True):
        color = PRIMARY_COLORS.get(c.verdict, "0.5")
        if math.isfinite(c.margin):
            ax.fill_betweenx([yi - 0.35, yi + 0.35], -c.margin, c.margin, color="C0",
                             alpha=0.12, linewidth=0)
        if math.isfinite(c.lo) and math.isfinite(c.hi):
            ax.plot([clip(c.lo), clip(c.hi)], [yi, yi], color=color, linewidth=2.2)
            for end in (c.lo, c.hi):
                cut(end, yi, color=color, markersize=6)
        if math.isfinite(c.estimate) and abs(c.estimate) <= edge:
            ax.plot(c.estimate, yi, "o", color=color, markersize=6,
                    markerfacecolor=color if c.complete else "white")
        elif math.isfinite(c.estimate):  # off the axis: its value at the edge
            ax.annotate(f"{c.estimate:+.1f}", (clip(c.estimate), yi), xytext=(0, 5),
                        textcoords="offset points", ha="center", fontsize=7, color=color)
        if math.isfinite(c.paper):
            paper = {"markerfacecolor": "none", "markeredgecolor": "k", "markersize": 6}
            if abs(c.paper) <= edge:
                ax.plot(c.paper, yi, "D", **paper)
            cut(c.paper, yi, **paper)
    ax.axvline(0.0, color="k", linewidth=0.8)
    ax.set_xlim(-edge * 1.04, edge * 1.04)
    ax.set_yticks(y, [f"{c.id} · {humans_label(c.humans)} · {c.contrast}" for c in r.itertuples()],
                  fontsize=7)
    ax.set_xlabel("difference (points; > 0: the paper's claim)")
    ax.grid(axis="x", alpha=0.3)
    handles = [ax.plot([], [], "o-", color=col, label=v)[0] for v, col in PRIMARY_COLORS.items()]
    handles += [ax.fill_between([], [], color="C0", alpha=0.12, label="equivalence margin"),
                ax.plot([], [], "D", markerfacecolor="none", markeredgecolor="k",
                        label="paper")[0],
                ax.plot([], [], "o", color="0.3", markerfacecolor="white", label="interim")[0]]
    fig.legend(handles=handles, fontsize=7, loc="lower center", ncol=len(handles))
    where = "" if campaign == "." else f", campaign `{campaign}`"
    fig.suptitle(f"Primary contrasts{where}: stratified Welch estimate, 95% CI, Holm within "
                 "claims", fontsize=10)
    fig.tight_layout(rect=(0, 0.45 / fig.get_figheight(), 1, 1))
    return fig


# ---------------------------------------------------------------------------- restarts
REWARD_MARKERS = {"tgrf": "o", "liu": "s", "liu_fork": "^", "scan": "v", "camrl": "D"}


def restarts_figure(seeds: pd.DataFrame, kept: pd.DataFrame) -> Figure:
    """Per seed (`crowdrl.report.restarts.seed_frame`) its early training return (x) and
    final SR (y), one panel per human model; colour = method, marker = reward, the seeds of a
    table row joined by a thin line, the seed an early check keeps (``kept``: its
    `restart_frame`) ringed in black."""
    humans = list(dict.fromkeys(seeds["humans"]))
    fig = Figure(figsize=(5.0 * max(1, len(humans)), 4.4))
    axes = np.atleast_1d(fig.subplots(1, max(1, len(humans)))).ravel()
    methods = sorted(dict.fromkeys(seeds["method"]), key=method_order)
    keys = list(RESTART_GROUP)  # sweep, humans, reward, reconstruction, method
    keep = {(*k, s) for k, s in zip(kept[keys].itertuples(index=False, name=None),
                                    kept["kept_seed"], strict=True)} if not kept.empty else set()
    for ax, h in zip(axes, humans, strict=False):
        for key, g in seeds[seeds["humans"] == h].groupby(keys, sort=False):
            color = f"C{methods.index(key[-1]) % 10}"
            marker = REWARD_MARKERS.get(key[2], "o")
            fill = "none" if key[3] else color
            ax.plot(g["early_return"], g["final_SR"], color=color, linewidth=0.6, alpha=0.5)
            ax.scatter(g["early_return"], g["final_SR"], marker=marker, s=28,
                       facecolors=fill, edgecolors=color)
            ringed = g[[(*key, s) in keep for s in g["seed"]]]
            ax.scatter(ringed["early_return"], ringed["final_SR"], marker=marker, s=80,
                       facecolors="none", edgecolors="k", linewidths=1.0)
        ax.set_title(f"humans {humans_label(h)}", fontsize=9)
        ax.set_xlabel("mean training return, early-check window")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("final SR (%), 500 test cases")
    handles = [axes[0].plot([], [], "o", color=f"C{i % 10}", label=method_label(m))[0]
               for i, m in enumerate(methods)]
    rewards = list(dict.fromkeys(zip(seeds["reward"], seeds["reconstruction"], strict=True)))
    handles += [axes[0].plot([], [], REWARD_MARKERS.get(r, "o"), color="0.4",
                             markerfacecolor="none" if c else "0.4",
                             label=reward_label(r, bool(c)))[0] for r, c in rewards]
    handles.append(axes[0].plot([], [], "o", markerfacecolor="none", markeredgecolor="k",
                                markersize=9, label="kept by the early check")[0])
    fig.legend(handles=handles, loc="lower center", ncol=min(len(handles), 4), fontsize=7)
    fig.suptitle("Early training return vs final SR per seed (extra analysis: restarting "
                 "poor runs, emulated)", fontsize=10)
    fig.tight_layout(rect=(0, 0.02 + 0.045 * math.ceil(len(handles) / 4), 1, 0.94))
    return fig
