"""``crowdrl-report RESULTS_DIR [--baseline KEY=VALUE] [--paper] [--out DIR]``: the report.

`build_report` reads every run under ``RESULTS_DIR`` (see `crowdrl.report.collect`) and writes
into ``DIR`` (default ``RESULTS_DIR/report``) one ``report.md`` linking its tables and figures.
The general report is neutral (`crowdrl.report.neutral`): a summary per group of seeds (mean
with CI, IQM, learning curves), comparisons against the baseline the user names, per-episode
histograms, every logged reward term, compute, and the partial and corrupted runs. The paper's
Tables I-II, claims, Fig. 8 and its extra analyses (`_paper_report`) are added when the folder
holds the paper's grid (`neutral.PAPER_SWEEPS`) or with ``--paper``. See ``docs/reporting.md``.

Methods are named by the `naming.MethodNaming` handed in (``naming=``), else by the one in force
(`naming.PLAIN` by default: a method's whole config record is its row key and label). The
``crowdrl-report`` command is `crowdrl.experiment.report.main`, which hands in the paper's
(variant rows, the paper's labels and order); ``python -m crowdrl.report.cli`` runs this
module's `main`, with the plain keys.
"""

from __future__ import annotations

import argparse
import contextlib
import re
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from crowdrl.report import budget as BU
from crowdrl.report import claims as C
from crowdrl.report import compute as W
from crowdrl.report import convergence as V
from crowdrl.report import figures as F
from crowdrl.report import grids as G
from crowdrl.report import neutral as N
from crowdrl.report import primary as PR
from crowdrl.report import restarts as R
from crowdrl.report import tables as T
from crowdrl.report.collect import (
    PAPER_NUM_HUMANS,
    TABLE_NUMBERS,
    Run,
    checkpoint_frame,
    collect_runs,
    episodes_frame,
    humans_label,
    learning_frame,
    method_label,
    progress_frame,
    summary_frame,
)
from crowdrl.report.naming import MethodNaming, using_naming


@dataclass
class _Built:
    out: Path
    figures: bool = True  # draw the figures (else only tables and data CSVs)
    tables_md: list[str] = field(default_factory=list)  # printed by the CLI
    runs: list[Run] = field(default_factory=list)
    paper: bool = False  # the paper's part was built

NO_FIGURES = "Figures skipped (`--no-figures`).\n"


def _safe(name: str) -> str:
    """``name`` usable as a file name part."""
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name) or "_"


def _link(path: Path, out: Path, text: str | None = None) -> str:
    rel = path.relative_to(out).as_posix()
    return f"[{text or path.suffix.lstrip('.')}]({rel})"


def _links(paths: list[Path], out: Path) -> str:
    return " · ".join(_link(p, out) for p in paths)


def _pairs(df: pd.DataFrame) -> list[tuple[str, str]]:
    """The ``(humans, method)`` pairs of ``df`` in table order."""
    if df.empty:
        return []
    return [(h, m) for h in T.humans_of(df) for m in T.methods_of(df[df["humans"] == h])]


def _hm(df: pd.DataFrame, humans: str, method: str) -> pd.DataFrame:
    return df[(df["humans"] == humans) & (df["method"] == method)]


def _tables_section(summary: pd.DataFrame, ckpts: pd.DataFrame, seen: set[str], d: Path,
                    out: Path, built: _Built) -> list[str]:
    """Table I / II of each human model the sweep has runs of (``seen``; complete or not)."""
    lines = ["### Tables I and II\n"]
    present = T.humans_of(summary) if not summary.empty else []
    for h in [*[h for h in TABLE_NUMBERS if h in seen],
              *[h for h in present if h not in TABLE_NUMBERS]]:
        stem, title = T.table_name(h)
        if h not in present:
            lines.append(f"**{title}** ({humans_label(h)}): no complete runs with humans = {h}; "
                         "not produced.\n")
            continue
        sh = summary[summary["humans"] == h]
        raw = T.paper_table(sh, ckpts)
        shown = T.format_paper_table(raw)
        caption = T.table_caption(h)
        notes = T.table_notes(raw) + _crowd_note(sh)
        md = f"{caption}\n\n{T.markdown_table(shown, 'Reward')}" + (f"\n{notes}" if notes else "")
        paths = T.write_table(raw, d / "tables" / stem, markdown=md,
                              latex=T.latex_table(shown, T.latex_caption(h), f"tab:{stem}",
                                                  "Reward"))
        built.tables_md.append(md)
        lines += [f"**{title}** ({humans_label(h)}) — {_links(paths, out)}\n", md]
        paper_crowd = sh[sh["num_humans"] == PAPER_NUM_HUMANS]
        if not paper_crowd.empty:
            same = len(paper_crowd) == len(sh)
            lines += _comparison(raw if same else T.paper_table(paper_crowd, ckpts), h, d, out)
    return lines


def _crowd_note(summary: pd.DataFrame) -> str:
    """A table note when runs have another crowd size than the paper's (e.g. the demo's 6),
    which also keeps them out of the side-by-side table and the claims."""
    sizes = sorted({int(n) for n in summary["num_humans"]} - {PAPER_NUM_HUMANS})
    if not sizes:
        return ""
    return (f"- Crowd: {', '.join(map(str, sizes))} humans in some runs, the paper's "
            f"{PAPER_NUM_HUMANS} in its tables: those runs are not set beside the paper's "
            "numbers or judged against its claims.\n")


def _comparison(raw: pd.DataFrame, humans: str, d: Path, out: Path) -> list[str]:
    """Every row of the paper's table beside crowdrl's numbers for it."""
    stem, title = T.table_name(humans)
    cmp = T.comparison_frame(raw, humans)
    if cmp.empty:
        return []
    shown = T.format_comparison(cmp)
    caption = (f"{title} beside the paper: for each of the paper's rows (and crowdrl's extra "
               "rows), the published number, crowdrl's number with the paper's statistic "
               "(Mean(σ) over the checkpoint series; the best checkpoint's metrics) and "
               "crowdrl's seed mean of the final models [95% CI]. '–': no crowdrl runs, or a "
               "row the paper does not have. The paper's 'without TGRF' rows stand beside "
               "crowdrl's `liu` (and `liu_fork`) runs.")
    md = f"{caption}\n\n{T.markdown_table(shown, 'Reward')}"
    paths = T.write_table(cmp, d / "tables" / f"{stem}_vs_paper", markdown=md,
                          latex=T.latex_table(shown, f"{title} beside the paper",
                                              f"tab:{stem}_vs_paper", "Reward"))
    sr_md = (f"{title}'s SR beside the paper (the SR columns of the table below).\n\n"
             f"{T.markdown_table(T.format_comparison(cmp, ()), 'Reward')}")
    sr = T.write_text_atomic(d / "tables" / f"{stem}_vs_paper_sr.md", sr_md)
    return [f"**{title}'s SR beside the paper** ({humans_label(humans)}) — {_link(sr, out)}\n",
            sr_md,
            f"**{title} beside the paper** ({humans_label(humans)}) — {_links(paths, out)}\n",
            md]


def _claims_figures(cells: pd.DataFrame, out: Path, built: _Built) -> list[str]:
    """One forest plot per campaign (embedded), or the no-figures line."""
    if cells.empty:
        return []
    if not built.figures:
        return [NO_FIGURES]
    lines = []
    for camp in sorted(set(cells["campaign"])):
        stem = "claims" if camp == "." else f"claims_{_safe(camp)}"
        paths = F.save_figure(F.claims_figure(cells, camp), out / "figures" / stem)
        lines.append(f"![claims, campaign {camp}]({paths[0].relative_to(out).as_posix()}) "
                     f"({_links(paths, out)})\n")
    return lines


def _primary_section(runs: list[Run], out: Path, built: _Built) -> list[str]:
    """The pre-registered primary contrasts and their four-way verdicts (first in the report:
    docs/analysis-plan.md)."""
    s = C.with_checkpoint_means(summary_frame(runs), checkpoint_frame(runs))
    s["campaign"] = [C.campaign_of(r) for r in s["run"]]
    cpu = W.compute_frame(runs).set_index("run")["cpu"]  # for the per-machine sensitivity rows
    s["cpu"] = [cpu.get(r, "?") for r in s["run"]]
    rows = PR.primary_frame(s)
    if rows.empty:
        return []
    md = PR.primary_markdown(rows)
    main = PR.primary_only(rows)
    paths = T.write_table(main, out / "tables" / "claims_primary", markdown=md)
    paths.append(T.write_text_atomic(out / "tables" / "claims_sensitivity.csv",
                                     rows.drop(main.index).to_csv(index=False)))
    figures = []
    if built.figures:
        for camp in sorted(set(main["campaign"])):
            stem = "claims_primary" if camp == "." else f"claims_primary_{_safe(camp)}"
            fig = F.save_figure(F.primary_figure(main, camp), out / "figures" / stem)
            figures.append(f"![primary contrasts, campaign {camp}]"
                           f"({fig[0].relative_to(out).as_posix()}) ({_links(fig, out)})\n")
    return ["## The paper's claims: pre-registered verdicts\n",
            "The primary contrasts of docs/analysis-plan.md, fixed before the follow-up runs: "
            "per claim a few pooled contrasts (method-stratified Welch over seeds, Holm within "
            "the claim's family, TOST at a stated margin) with a four-way verdict: "
            "**reproduced**, **not reproduced**, **equivalent** (within the margin) or "
            "**unclear**. Only the plan's runs enter (the labelled extras appear in the "
            "`+truth` sensitivity rows alone). The per-cell tables are at the end of the "
            "report, as evidence. See `crowdrl.report.primary`.\n",
            f"Files: {_links(paths, out)}\n", *figures, md]


def _budget_section(runs: list[Run], out: Path, built: _Built) -> list[str]:
    """Plan section 2 (claim 1 at 8 M env-steps, claim 3 under the paper's profile), when the
    root holds those campaigns beside the `cpu` one (`crowdrl.report.budget`)."""
    s, ck = summary_frame(runs), checkpoint_frame(runs)
    if s.empty:
        return []
    s["campaign"] = [C.campaign_of(r) for r in s["run"]]
    if not {BU.LONG, BU.PROFILE} & set(s["campaign"]):
        return []
    ck = ck.assign(run=ck["run"].astype(str)) if not ck.empty else ck
    frame, prof = BU.budget_frame(s, ck), BU.profile_verdict(s, ck)
    md = BU.budget_markdown(frame, prof)
    paths = T.write_table(frame, out / "tables" / "budget", markdown=md)
    lines = ["## Budget and profile (docs/analysis-plan.md section 2)\n",
             f"Files: {_links(paths, out)}\n", md]
    if built.figures and not ck.empty:
        for make, name, alt in ((BU.budget_figure, "budget_curves", "8 M beside 2 M"),
                                (BU.profile_figure, "profile_curves", "paper profile runs")):
            fig = make(s, ck)
            if fig is not None:
                paths = F.save_figure(fig, out / "figures" / name)
                lines.append(f"![{alt}]({paths[0].relative_to(out).as_posix()}) "
                             f"({_links(paths, out)})\n")
    return lines


def _claims_section(runs: list[Run], out: Path, built: _Built) -> list[str]:
    """The paper's claims cell by cell over every complete run (campaign by campaign)."""
    cells, notes = C.claims_frame(summary_frame(runs), checkpoint_frame(runs))
    md = C.claims_markdown(cells, notes)
    paths = T.write_table(cells, out / "tables" / "claims", markdown=md)
    verdicts = T.write_text_atomic(out / "tables" / "claim_verdicts.csv",
                                   C.claim_verdicts(cells).to_csv(index=False))
    figures = _claims_figures(cells, out, built)
    return ["## Appendix: the paper's claims cell by cell\n",
            "Evidence beside the pre-registered verdicts above, not a verdict of its own. "
            "Each claim is split into cells; a cell pairs seed s of one group of complete runs "
            "with seed s of the other and is **reproduced** when the Student-t 95% CI of the "
            "mean paired difference (signed so that positive is the paper's direction) lies "
            "above 0, **not reproduced** when it lies below 0, **unclear** otherwise (or with "
            "fewer than 2 paired seeds). A claim is reproduced when all its cells are, not "
            "reproduced when any is: an all-of rule without multiplicity control, kept as it "
            "was before the analysis plan. P(A better) is the probability of improvement of "
            "the two seed sets with a bootstrap CI, shown only where each side has at least "
            f"{C.POI_MIN_SEEDS} seeds (with fewer, its bootstrap interval is degenerate); the "
            "paper's numbers are its Mean(σ) cells whatever the cell's statistic (Fig. 8: "
            "the maximum SRs its text gives). See `crowdrl.report.claims`.\n",
            f"Files: {_links(paths, out)} · {_link(verdicts, out)}\n", *figures, md]


def _compute_section(runs: list[Run], out: Path) -> list[str]:
    """Wall time and CPU-hours of the complete runs, per method and in all."""
    frame = W.compute_frame(runs)
    table = W.compute_table(frame)
    md = W.compute_markdown(table)
    paths = T.write_table(table, out / "tables" / "compute", markdown=md)
    per_run = T.write_text_atomic(out / "tables" / "compute_runs.csv",
                                  frame.to_csv(index=False))
    return ["## Compute\n",
            "Wall time of every complete run, from its `COMPLETE`: training (all its parts, "
            "if resumed), the checkpoint series' test evaluations, and the run's total; "
            "CPU-hours are the total times the torch threads (a CUDA run counts GPU-hours). "
            "Rows split by the native backends a run used and by its machine (CPU model and "
            "threads, or GPU), since native and torch kernels, and CPU models, cost "
            "differently. Times are as measured: runs that shared a machine took longer "
            "than they would alone. See `crowdrl.report.compute`.\n",
            f"Files: {_links(paths, out)} · per run: {_link(per_run, out)}\n", md]


def _fig8_section(curves: pd.DataFrame, d: Path, out: Path, built: _Built) -> list[str]:
    lines = ["### Fig. 8: learning curves\n",
             "Test SR, NT, PL and ITR over training, from each run's checkpoint evaluations "
             "(`checkpoint_evals.csv`) when it has them, else its learning-curve evaluations "
             "(`curve.csv`); each figure says which file and how many test cases. x: "
             "environment steps, and paper updates (env-steps / 480): the paper's \"episodes\" "
             "are PPO updates of 16 envs x 30 steps, so its 20000 are about 1e7 steps (fidelity "
             "audit §4.5). Lines: mean over seeds at each update; bands: as the tables' seed "
             "statistic, the Student-t 95% CI of that mean where >= 3 seeds have the point, "
             "the range of the seeds where 2 do (`band` in the CSV). Partial runs are "
             "included.\n"]
    pairs = _pairs(curves)
    if not pairs:
        return [*lines, "No learning curves (`checkpoint_evals.csv` or `curve.csv`) found.\n"]
    for h, m in pairs:
        data = F.fig8_data(_hm(curves, h, m))
        if data.empty:
            continue
        stem = f"fig8_{_safe(h)}_{_safe(m)}"
        csv = T.write_text_atomic(d / "figures" / f"{stem}.csv", data.to_csv(index=False))
        lines.append(f"**{method_label(m)}, humans {humans_label(h)}**\n")
        lines += [f"- Data: {src}" for src in F.fig8_sources(data)] + [""]
        for x in F.FIG8_X:
            if x not in data.columns or not built.figures:
                continue
            paths = F.save_figure(F.fig8_figure(data, h, m, x), d / "figures" / f"{stem}_{x}")
            lines.append(f"![Fig. 8, {m}, {h}, x = {x}]({paths[0].relative_to(out).as_posix()})"
                         f"\n\nx = {x}: {_links(paths, out)}\n")
        lines.append(f"Plotted numbers: {_link(csv, out)}\n")
    return lines if built.figures else [*lines, NO_FIGURES]


def _convergence_section(ckpts: pd.DataFrame, d: Path, out: Path) -> list[str]:
    lines = ["### Convergence: the test-SR trend at the end of the budget\n",
             "Per row, each run's least-squares slope of its whole-percent checkpoint SR over "
             f"the last {V.LATE_FRACTION:.0%} of its budget, in points per tenth of the budget; "
             "the seed mean with its Student-t 95% CI decides: still rising (CI above 0), "
             f"falling (below 0), flat (within ±{V.FLAT_PP:g}), no clear trend otherwise or "
             "with one seed. See `crowdrl.report.convergence`.\n"]
    conv = V.convergence_frame(ckpts)
    md = V.convergence_markdown(conv)
    if conv.empty:
        return [*lines, md]
    paths = T.write_table(conv, d / "tables" / "convergence", markdown=md)
    return [*lines, f"Files: {_links(paths, out)}\n", md]


def _restarts_section(summary: pd.DataFrame, progress: pd.DataFrame, ckpts: pd.DataFrame,
                      d: Path, out: Path, built: _Built) -> list[str]:
    lines = ["### Extra analysis: restarting poor runs, emulated\n",
             "**Selected runs, not the table's statistic.** The paper's author restarted runs "
             "whose training reward was low after about 6000 updates (TGRF issue #3). Per row "
             "with >= 2 complete seeds, the run kept here is the one with the highest mean "
             "training return over the log window "
             f"({R.CHECK_FRACTION - R.WINDOW:.0%}, {R.CHECK_FRACTION:.0%}] of its budget; "
             "every seed stays in the tables above. See `crowdrl.report.restarts`.\n"]
    seeds = R.seed_frame(summary, progress)
    rs = R.restart_frame(summary, progress, ckpts, seeds)
    md = R.restart_markdown(rs, seeds)
    if rs.empty:
        return [*lines, md]
    paths = T.write_table(rs, d / "tables" / "restarts", markdown=md)
    lines += [f"Files: {_links(paths, out)}\n", md]
    if built.figures:
        paths = F.save_figure(F.restarts_figure(seeds, rs), d / "figures" / "restarts")
        lines.append(f"![early return vs final SR]({paths[0].relative_to(out).as_posix()}) "
                     f"({_links(paths, out)}). Each reward has its own return scale: compare "
                     "the seeds of one row (joined), not rows.\n")
    return lines


def _aggregates_section(summary: pd.DataFrame, d: Path, out: Path) -> list[str]:
    lines = ["### Aggregates (rliable-style)\n"]
    agg = T.aggregates_frame(summary) if not summary.empty else pd.DataFrame()
    md = T.aggregates_markdown(agg)
    paths = T.write_table(agg, d / "tables" / "aggregates", markdown=md)
    return [*lines, f"Files: {_links(paths, out)}\n", md]


def _episodes_section(episodes: pd.DataFrame, d: Path, out: Path, built: _Built) -> list[str]:
    lines = ["### Per-episode distributions\n",
             "Test episodes of the complete runs, all seeds pooled; density histograms with "
             "shared bins, one outline per reward (n = episodes).\n"]
    pairs = _pairs(episodes)
    if not pairs:
        return [*lines, "No per-episode tables (`episodes.csv`) found.\n"]
    if not built.figures:
        return [*lines, NO_FIGURES]
    for h, m in pairs:
        ep = _hm(episodes, h, m)
        stem = d / "figures" / f"episodes_{_safe(h)}_{_safe(m)}"
        key = F.histogram_panels(ep, key_only=True)
        every = F.histogram_panels(ep, key_only=False)
        lines.append(f"**{method_label(m)}, humans {humans_label(h)}**\n")
        if key:
            paths = F.save_figure(F.histogram_figure(ep, key, h, m), stem, ("png",))
            lines.append(f"![episodes {m} {h}]({paths[0].relative_to(out).as_posix()})\n")
        if every:
            paths = F.save_figure(F.histogram_figure(ep, every, h, m, ncols=4),
                                  stem.with_name(stem.name + "_all"), ("png",))
            lines.append(f"Every numeric column of `episodes.csv`: {_link(paths[0], out)}\n")
    return lines


def _balance_section(progress: pd.DataFrame, d: Path, out: Path, built: _Built) -> list[str]:
    lines = ["### Reward-term balance\n",
             "Mean reward per step of every logged reward term (each `<term>_per_step` column "
             "of `progress.csv`, plugin terms included) over training (the trainer's window of "
             "recent episodes), mean over seeds; the table gives each run's last logged values "
             "(mean over seeds) and |r_pred| / |r_disc| (the paper, §II-B, argues that [13]'s "
             "r_pred outweighs its r_disc about nine-fold).\n"]
    if progress.empty or not T.balance_columns(progress):
        return [*lines, "No per-term columns (`r_disc_per_step`, ...) in `progress.csv`.\n"]
    for h, m in _pairs(progress) if built.figures else []:
        title = (f"Reward terms during training, {method_label(m)}, humans {humans_label(h)} "
                 "(mean over seeds)")
        paths = F.save_figure(N.balance_figure(_hm(progress, h, m), title),
                              d / "figures" / f"balance_{_safe(h)}_{_safe(m)}", ("png",))
        lines.append(f"![balance {m} {h}]({paths[0].relative_to(out).as_posix()})\n")
    bal = T.reward_balance_frame(progress)
    if not bal.empty:
        md = T.reward_balance_markdown(bal)
        paths = T.write_table(bal, d / "tables" / "reward_balance", markdown=md)
        lines += [f"Files: {_links(paths, out)}\n", md]
    return lines


def _episode_section(runs: list[Run], d: Path, out: Path) -> list[str]:
    """The rendered test episodes of the runs that have one (``<run>/episode.gif``, written by
    a single ``crowdrl.run``), copied next to the report."""
    import shutil

    from crowdrl.report.collect import EPISODE_GIF

    gifs = [(r, r.path / EPISODE_GIF) for r in runs if (r.path / EPISODE_GIF).is_file()]
    if not gifs:
        return []
    lines = ["### A test episode\n",
             "Test case 0 driven by the run's final policy (mean actions), as "
             "`python -m crowdrl.render --run RUN` draws it.\n"]
    for r, gif in gifs:
        dest = d / "figures" / f"episode_{_safe(r.rel)}.gif"
        dest.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(gif, dest)
        lines.append(f"**`{r.rel}`**\n\n![test episode of {r.rel}]"
                     f"({dest.relative_to(out).as_posix()})\n")
    return lines


def _sweep_section(runs: list[Run], d: Path, out: Path, built: _Built) -> list[str]:
    """The general sections of one sweep: its test episode, convergence, per-episode
    distributions and reward terms."""
    lines = _episode_section([r for r in runs if r.status == "complete"], d, out)
    lines += _convergence_section(checkpoint_frame(runs), d, out)
    lines += _episodes_section(episodes_frame(runs), d, out, built)
    lines += _balance_section(progress_frame(runs), d, out, built)
    return lines


def _paper_sweep_section(runs: list[Run], d: Path, out: Path, built: _Built) -> list[str]:
    """The paper's sections of one sweep: Tables I/II (beside the paper), Fig. 8, the emulated
    restarts and the rliable-style aggregates with P(TGRF > other)."""
    summary, ckpts = summary_frame(runs), checkpoint_frame(runs)
    lines = _tables_section(summary, ckpts, {r.humans for r in runs}, d, out, built)
    lines += _fig8_section(learning_frame(runs), d, out, built)
    lines += _restarts_section(summary, progress_frame(runs), ckpts, d, out, built)
    lines += _aggregates_section(summary, d, out)
    return lines


def _sweep_dirs(runs: list[Run], dest: Path) -> list[tuple[str, Path, list[Run]]]:
    """``(sweep, output folder, its readable runs)``; one folder per sweep when several."""
    ok = [r for r in runs if r.identified]
    sweeps = sorted({r.sweep for r in ok})
    return [(s, dest / _safe(s) if len(sweeps) > 1 else dest, [r for r in ok if r.sweep == s])
            for s in sweeps]


def _paper_report(runs: list[Run], dest: Path, built: _Built) -> tuple[list[str], list[str]]:
    """Everything specific to the paper, built only for the paper's grid or ``--paper``, as
    ``(opening, closing)``: the pre-registered verdicts open the report; its closing part is,
    per sweep, Tables I/II, Fig. 8 and the extra analyses, then the claims cell by cell."""
    opening = _primary_section(runs, dest, built) + _budget_section(runs, dest, built)
    closing = ["# The paper's tables, claims and Fig. 8\n",
               "The reproduction of Kim et al.'s Tables I-II, claims and Fig. 8 (built because "
               "the folder holds the paper's grid, or `--paper`).\n"]
    for sweep, d, sr in _sweep_dirs(runs, dest):
        closing.append(f"## The paper's tables, sweep `{sweep or '.'}`\n")
        closing += _paper_sweep_section(sr, d, dest, built)
    closing += _claims_section(runs, dest, built)
    return opening, closing


def _neutral_section(runs: list[Run], dest: Path, built: _Built,
                     baseline: dict[str, str] | None) -> list[str]:
    """The summary per group of seeds, its learning curves, and the baseline comparisons."""
    summary = summary_frame(runs)
    table = N.summary_table(summary) if not summary.empty else pd.DataFrame()
    md = N.summary_markdown(table)
    built.tables_md.append(md)
    lines = ["## Summary per group\n",
             "A group is the complete runs that differ only in their seed (same sweep, human "
             "model and crowd size, method and reward). Per metric: the mean over seeds with "
             "its Student-t 95% CI (seeds are the unit; '–' with one seed) and, for SR, the "
             "IQM with its bootstrap 95% CI; the final model on the run's test cases "
             "(`eval.json`). See `crowdrl.report.neutral`.\n"]
    if not table.empty:
        paths = T.write_table(table, dest / "tables" / "summary", markdown=md)
        lines.append(f"Files: {_links(paths, dest)}\n")
    lines += [md, *_curves_section(runs, dest, built)]
    return lines + _baseline_section(summary, dest, built, baseline)


def _curves_section(runs: list[Run], dest: Path, built: _Built) -> list[str]:
    """Test SR over training, one line per group, one figure per sweep."""
    lines = ["### Learning curves\n",
             "Test SR over training per group, from each run's `checkpoint_evals.csv` (or "
             "`curve.csv`): mean over seeds, band = Student-t 95% CI with >= 3 seeds, the range "
             "with 2. Partial runs are included.\n"]
    curves = learning_frame(runs)
    if curves.empty:
        return [*lines, "No learning curves (`checkpoint_evals.csv` or `curve.csv`) found.\n"]
    for sweep, d, _ in _sweep_dirs(runs, dest):
        data = N.curves_data(curves[curves["sweep"] == sweep], F.aggregate_curve)
        if data.empty:
            continue
        csv = T.write_text_atomic(d / "figures" / "curves_sr.csv", data.to_csv(index=False))
        lines.append(f"**Sweep `{sweep or '.'}`** — plotted numbers: {_link(csv, dest)}\n")
        if built.figures:
            paths = F.save_figure(N.curves_figure(data, f"Test SR, sweep {sweep or '.'}"),
                                  d / "figures" / "curves_sr")
            lines.append(f"![learning curves {sweep}]({paths[0].relative_to(dest).as_posix()})"
                         f" ({_links(paths, dest)})\n")
    return lines if built.figures else [*lines, NO_FIGURES]


def _baseline_section(summary: pd.DataFrame, dest: Path, built: _Built,
                      baseline: dict[str, str] | None) -> list[str]:
    """Every group against the baseline the user named (or how to name one)."""
    if baseline is None:
        return ["## Comparison against a baseline\n",
                "None asked for: `crowdrl-report RESULTS_DIR --baseline reward=tgrf` compares "
                "every group with the group of its stratum that has reward = tgrf (any of "
                f"{', '.join(N.BASELINE_KEYS)}; several as `reward=tgrf,method=gst`).\n"]
    name = ", ".join(f"{k} = {v}" for k, v in baseline.items())
    cmp = N.comparison_frame(summary, baseline)
    md = N.comparison_markdown(cmp, baseline)
    built.tables_md.append(f"Against the baseline {name}:\n\n{md}")
    lines = [f"## Comparison against the baseline ({name})\n",
             "Each group against the baseline group of its stratum (the runs that agree with it "
             "on everything the baseline does not name). Δ: the difference of seed means, group "
             "minus baseline, with its Welch 95% CI and two-sided p (seeds are the unit; "
             "Welch-Satterthwaite df; docs/analysis-plan.md); rows 'all K': the "
             "method-stratified Welch contrast, the unweighted mean of the K strata's "
             "differences. P(better): the probability that a seed of the group beats a seed of "
             "the baseline (ties count half) with a bootstrap 95% CI (shown from "
             f"{N.POI_MIN_SEEDS} seeds a side: with fewer it is degenerate); 'all K' rows "
             "average it over the strata. No multiplicity correction: these are "
             "descriptive unless you pre-registered them.\n"]
    if not cmp.empty:
        paths = T.write_table(cmp, dest / "tables" / "comparison", markdown=md)
        lines.append(f"Files: {_links(paths, dest)}\n")
    return [*lines, md]


def _num(v: object, digits: int = 2) -> str:
    """A table cell: floats with ``digits`` decimals, anything else as it is."""
    return T.fmt(v, digits) if isinstance(v, float) else str(v)


def _grids_section(runs: list[Run], dest: Path, built: _Built) -> list[str]:
    """Runs evaluated on a grid of test settings (``eval.grid``): every run x cell in
    ``tables/cross_eval.csv``, and where the runs cross training and test human models the
    cross-evaluation of docs/analysis-plan.md section 3 (`crowdrl.report.grids`)."""
    frame = G.grid_frame(runs)
    if frame.empty:
        return []
    csv = T.write_text_atomic(dest / "tables" / "cross_eval.csv", frame.to_csv(index=False))
    lines = ["## Evaluation grids (`eval.grid`)\n",
             f"{frame['run'].nunique()} complete run(s) evaluated on {len(frame)} (run, cell) "
             f"pairs, each cell on the run's test cases: {_link(csv, dest)} (one row per run x "
             "cell; `test_humans` is the grid's human model, `humans` the training one).\n"]
    effects = G.cross_effects(frame)
    if not effects.empty:
        md = G.effects_markdown(effects)
        built.tables_md.append(md)
        paths = T.write_table(effects, dest / "tables" / "cross_effects", markdown=md)
        lines += ["### Trained with one crowd, tested with another (plan section 3)\n",
                  "SR points. E_test: test under ORCA minus under SF, within each run; E_train: "
                  "trained under ORCA minus under SF (reward-stratified, each run's mean over "
                  "both test models); M: matched minus mismatched (test model = training "
                  "model); D = |E_train| - |E_test|. 95% percentile intervals of a bootstrap "
                  f"over runs within each (reward, training model) cell ({G.N_BOOT:,} resamples, "
                  "seed 0). The verdict is the primary setting's (circular crossing, robot "
                  "invisible), on D; the other rows are descriptive. "
                  f"Files: {_links(paths, dest)}\n", md]
        if built.figures:
            fig = F.save_figure(G.cross_figure(frame), dest / "figures" / "cross_eval_sr")
            lines.append(f"![SR per training and test model]"
                         f"({fig[0].relative_to(dest).as_posix()}) ({_links(fig, dest)}): "
                         "robot invisible; markers the mean over seeds, bars their range.\n")
    diffs = G.reward_differences(frame)
    if not diffs.empty:
        paths = T.write_table(diffs, dest / "tables" / "grid_reward_differences",
                              markdown=T.markdown_table(diffs.map(_num)))
        lines.append("TGRF - `liu` per training model and test setting (SR points, Welch over "
                     f"runs, descriptive): {_links(paths, dest)}\n")
    costs = G.human_cost_table(frame)
    if not costs.empty:
        paths = T.write_table(costs, dest / "tables" / "grid_human_costs",
                              markdown=T.markdown_table(costs.map(lambda v: _num(v, 3))))
        lines.append("What the robot costs the humans where it is visible (mean over runs, with "
                     f"the runs' range; docs/evaluation.md): {_links(paths, dest)}\n")
    return lines


def _inventory(runs: list[Run], out: Path) -> list[str]:
    counts = {s: sum(r.status == s for r in runs) for s in ("complete", "partial", "corrupted")}
    rows = [{"run": r.rel, "status": r.status, "sweep": r.sweep, "humans": r.humans,
             "reward": r.reward, "reconstruction": r.reconstruction, "method": r.method,
             "seed": r.seed if r.identified else None, "reasons": "; ".join(r.reasons),
             "warnings": "; ".join(r.warnings)} for r in runs]
    csv = T.write_text_atomic(out / "runs.csv", pd.DataFrame(
        rows, columns=["run", "status", "sweep", "humans", "reward", "reconstruction", "method",
                       "seed", "reasons", "warnings"]).to_csv(index=False))
    lines = ["## Runs\n",
             f"{len(runs)} run folder(s): {counts['complete']} complete, {counts['partial']} "
             f"partial, {counts['corrupted']} corrupted or excluded. Only complete runs enter "
             "the tables and aggregates; learning curves of every run with a readable config "
             f"are plotted. Every run: {_link(csv, out)}.\n"]
    for status, title in (("partial", "Incomplete (partial) runs"),
                          ("corrupted", "Corrupted or excluded runs")):
        bad = [r for r in runs if r.status == status]
        lines.append(f"### {title}\n")
        lines += [f"- `{r.rel}`: {'; '.join(r.reasons)}" for r in bad] or ["None."]
        lines.append("")
    warned = [r for r in runs if r.warnings]
    if warned:
        lines.append("### Warnings\n")
        lines += [f"- `{r.rel}` ({r.status}): {'; '.join(r.warnings)}" for r in warned]
        lines.append("")
    return lines


def _build(results_dir: str | Path, out: str | Path | None, figures: bool,
           paper: bool | None = None, baseline: dict[str, str] | None = None) -> _Built:
    root = Path(results_dir).expanduser()
    if not root.exists():
        raise FileNotFoundError(f"results directory {root} does not exist")
    if not root.is_dir():
        raise NotADirectoryError(f"results directory {root} is not a directory")
    dest = Path(out).expanduser() if out is not None else root / "report"
    dest.mkdir(parents=True, exist_ok=True)
    runs = collect_runs(root, exclude=(dest,))
    built = _Built(dest, figures=figures, runs=runs)
    lines = [f"# crowdrl report: `{root.as_posix()}`\n",
             "Statistics and layout: see `docs/reporting.md`. Reward labels marked "
             "*(reconstruction)* are rewards rebuilt here because the original could not be "
             "retrieved (config `reward.is_reconstruction: true`).\n"]
    lines += _inventory(runs, dest)
    ok = [r for r in runs if r.identified]
    built.paper = N.is_paper_grid({r.sweep for r in ok}) if paper is None else paper
    opening, closing = _paper_report(runs, dest, built) if built.paper else ([], [])
    lines += opening
    if not ok:
        lines.append(f"No readable runs under `{root}`: nothing to tabulate.\n")
    lines += _neutral_section(runs, dest, built, baseline)
    lines += _grids_section(runs, dest, built)
    for sweep, d, sr in _sweep_dirs(runs, dest):
        lines.append(f"## Sweep `{sweep or '.'}`\n")
        lines += _sweep_section(sr, d, dest, built)
    lines += _compute_section(runs, dest)
    lines += closing
    T.write_text_atomic(dest / "report.md", "\n".join(lines).rstrip() + "\n")
    return built


def _named(naming: MethodNaming | None) -> contextlib.AbstractContextManager[object]:
    """The block a build runs in: under ``naming``, or under the naming in force if None."""
    return using_naming(naming) if naming is not None else contextlib.nullcontext()


def build_report(results_dir: str | Path, out: str | Path | None = None, *,
                 figures: bool = True, style: str = "default", paper: bool | None = None,
                 baseline: str | dict[str, str] | None = None,
                 naming: MethodNaming | None = None) -> Path:
    """Build the report of every run under ``results_dir`` into ``out`` (default
    ``results_dir/report``); returns the output folder (it holds ``report.md``).

    ``figures=False`` skips drawing (tables, aggregates and the plotted data CSVs only).
    ``paper``: add the paper's tables, claims and Fig. 8 (None: when the folder holds the
    paper's grid). ``baseline``: ``"reward=tgrf"`` (or its dict) to compare every group with.
    ``naming``: how methods are keyed, labelled and ordered (None: the naming in force,
    `naming.PLAIN` unless set; `crowdrl.experiment.report.build_report` passes the paper's).

    Raises ``FileNotFoundError`` / ``NotADirectoryError`` for a bad ``results_dir`` and
    `neutral.BaselineError` for a bad baseline; broken runs never raise, they are listed in
    ``report.md``.
    """
    if isinstance(baseline, str):
        baseline = N.parse_baseline(baseline)
    with _named(naming), F.figure_style(style):
        return _build(results_dir, out, figures, paper, baseline).out


def main(argv: Sequence[str] | None = None, naming: MethodNaming | None = None) -> int:
    """The ``crowdrl-report`` command line; ``naming`` as for `build_report` (the console
    script, `crowdrl.experiment.report.main`, passes the paper's)."""
    p = argparse.ArgumentParser(
        prog="crowdrl-report",
        description="Summary, learning curves and baseline comparisons of a crowdrl results "
                    "tree; the paper's Tables I-II, claims and Fig. 8 for the paper's grid.")
    p.add_argument("results_dir", metavar="RESULTS_DIR", help="folder holding run folders")
    p.add_argument("--out", metavar="DIR", default=None,
                   help="output folder (default: RESULTS_DIR/report)")
    p.add_argument("--style", choices=sorted(F.STYLES), default="default",
                   help="figures: default (screen) or paper (single-column 3.5 in, 8 pt)")
    p.add_argument("--no-figures", action="store_true",
                   help="skip the figures (much faster; tables, aggregates and data only)")
    p.add_argument("-q", "--quiet", action="store_true", help="do not print the tables")
    p.add_argument("--baseline", metavar="KEY=VALUE", default=None,
                   help="compare every group with this one, e.g. reward=tgrf (keys: "
                        f"{', '.join(N.BASELINE_KEYS)}; several: reward=tgrf,method=gst)")
    p.add_argument("--paper", action=argparse.BooleanOptionalAction, default=None,
                   help="add (or, --no-paper, leave out) the paper's Tables I-II, claims and "
                        "Fig. 8 (default: only when the folder holds the paper's grid)")
    args = p.parse_args(argv)
    try:
        baseline = N.parse_baseline(args.baseline) if args.baseline is not None else None
        with _named(naming), F.figure_style(args.style):
            built = _build(args.results_dir, args.out, not args.no_figures, args.paper,
                           baseline)
    except (FileNotFoundError, NotADirectoryError, N.BaselineError) as e:
        raise SystemExit(f"crowdrl-report: error: {e}") from None
    if not args.quiet:
        for md in built.tables_md:
            print(md)
    bad = [r for r in built.runs if r.status != "complete"]
    if not any(r.status == "complete" for r in built.runs):
        print(f"crowdrl-report: error: nothing to report under {args.results_dir}: "
              f"{_found(built.runs, Path(args.results_dir))}; wrote "
              f"{built.out / 'report.md'}", file=sys.stderr)
        return 1
    if bad:
        print(f"crowdrl-report: {len(bad)} of {len(built.runs)} runs partial or corrupted "
              "(listed in report.md)", file=sys.stderr)
    print(f"crowdrl-report: wrote {built.out / 'report.md'}")
    return 0


def _found(runs: list[Run], root: Path) -> str:
    """What a folder without complete runs holds, in a few words."""
    if runs:
        counts = {s: sum(r.status == s for r in runs) for s in ("partial", "corrupted")}
        return (f"{len(runs)} run folder(s), none complete ({counts['partial']} partial, "
                f"{counts['corrupted']} corrupted)")
    entries = sorted(p.name for p in root.iterdir() if p.name != "report")
    shown = ", ".join(entries[:5]) + (", ..." if len(entries) > 5 else "")
    return ("no run folders (a run folder holds config.yaml and COMPLETE)"
            + (f"; it holds {shown}" if entries else "; it is empty"))


if __name__ == "__main__":
    sys.exit(main())
