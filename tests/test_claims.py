"""The paper's numbers and the claim verdicts of the report (crowdrl.report.paper / .claims)."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from crowdrl.report import claims as C
from crowdrl.report.cli import build_report
from crowdrl.report.paper import PAPER_TABLES, paper_cell
from crowdrl.report.tables import comparison_frame, format_comparison, paper_table

# the method keys, labels and order below are the paper's (crowdrl.experiment.report)
pytestmark = pytest.mark.usefixtures("paper_names")

DATA = Path(__file__).parent / "data"
LABELS = {"DS-RNN": "dsrnn", "No pred + HH Attn": "nopred", "Const vel + HH Attn": "constvel",
          "Truth + HH Attn": "truth", "GST + HH Attn": "gst"}
T975_DF2 = 4.302652729911275  # Student t, 0.975 quantile, 2 degrees of freedom


def parse_paper_tables(tex: str) -> dict[tuple[str, str, str], tuple[float, ...]]:
    """The cells of the paper's two tables: the first is ORCA, the second SF; within each, the
    rows before ``\\botrule`` are "without TGRF", those after it "with TGRF"."""
    out = {}
    tables = tex.split(r"\begin{table}")[1:]
    assert len(tables) == 2
    for humans, body in zip(("orca", "sf"), tables, strict=True):
        without, with_ = body.split(r"\botrule")
        for group, part in (("without", without), ("tgrf", with_)):
            for label, key in LABELS.items():
                m = re.search(re.escape(label) + r"\s*&\s*([\d.]+)\s*\(([\d.]+)\)\s*&\s*([\d.]+)"
                              r"\s*&\s*([\d.]+)\s*&\s*([\d.]+)\s*&\s*([\d.]+)", part)
                if m:
                    out[(humans, group, key)] = tuple(float(x) for x in m.groups())
    return out


def test_paper_tables_match_the_papers_latex():
    cells = parse_paper_tables((DATA / "tgrf_paper_tables.tex").read_text())
    assert len(cells) == 18  # 5 + 5 ORCA rows, 4 + 4 SF rows (no Truth under SF)
    assert set(cells) == set(PAPER_TABLES)
    for key, values in cells.items():
        c = PAPER_TABLES[key]
        assert (c.SR_mean, c.SR_std, c.SR, c.NT, c.PL, c.ITR) == values, key
    assert paper_cell("orca", "liu_fork", "gst") == PAPER_TABLES[("orca", "without", "gst")]
    assert paper_cell("sf", "tgrf", "truth") is None
    assert paper_cell("orca", "scan", "gst") is None
    assert paper_cell("orca", "tgrf", "gst+sfgst") is None


def test_decide_and_combine():
    assert C.decide(0.1, 5.0, 3) == C.REPRODUCED
    assert C.decide(-5.0, -0.1, 3) == C.NOT_REPRODUCED
    assert C.decide(-1.0, 1.0, 3) == C.UNCLEAR
    assert C.decide(1.0, 2.0, 1) == C.UNCLEAR  # no interval from one seed
    assert C.decide(math.nan, math.nan, 3) == C.UNCLEAR
    assert C.combine([C.REPRODUCED, C.REPRODUCED]) == C.REPRODUCED
    assert C.combine([C.REPRODUCED, C.UNCLEAR]) == C.UNCLEAR
    assert C.combine([C.REPRODUCED, C.NOT_REPRODUCED, C.UNCLEAR]) == C.NOT_REPRODUCED
    assert C.combine([]) == C.UNCLEAR


def test_paired_difference_pairs_seeds_and_uses_student_t():
    a = {0: 90.0, 1: 80.0, 2: 85.0, 7: 99.0}  # seed 7 has no partner
    b = {0: 70.0, 1: 75.0, 2: 70.0, 5: 10.0}
    mean, lo, hi, n = C.paired_difference(a, b)
    d = [20.0, 5.0, 15.0]
    sd = math.sqrt(sum((x - 40 / 3) ** 2 for x in d) / 2)
    half = T975_DF2 * sd / math.sqrt(3)
    assert n == 3 and mean == pytest.approx(40 / 3)
    assert (lo, hi) == (pytest.approx(40 / 3 - half, rel=1e-6), pytest.approx(40 / 3 + half,
                                                                               rel=1e-6))
    assert C.paired_difference({0: 1.0}, {1: 1.0})[3] == 0


def _rows(humans: str, reward: str, method: str, srs: list[float], itrs: list[float] | None = None,
          recon: bool = False) -> list[dict]:
    return [{"run": f"camp/t/{method}-{reward}-{humans}-s{s}", "sweep": "t", "humans": humans,
             "reward": reward, "reconstruction": recon, "method": method, "seed": s,
             "status": "complete", "SR": sr, "ITR": (itrs or [5.0] * len(srs))[s],
             "NT": 15.0, "PL": 20.0} for s, sr in enumerate(srs)]


@pytest.fixture(scope="module")
def synthetic() -> pd.DataFrame:
    rows = []
    rows += _rows("orca", "tgrf", "constvel", [0.90, 0.92, 0.91], [3.0, 3.5, 3.2])
    rows += _rows("orca", "liu", "constvel", [0.70, 0.72, 0.69], [6.0, 6.5, 6.1])  # TGRF better
    rows += _rows("orca", "tgrf", "nopred", [0.60, 0.70, 0.65], [5.0, 5.0, 5.0])
    rows += _rows("orca", "liu", "nopred", [0.66, 0.62, 0.67], [4.0, 4.1, 3.9])  # SR mixed
    rows += _rows("orca", "tgrf", "gst", [0.95, 0.96, 0.94])
    rows += _rows("orca", "liu", "gst", [0.98, 0.99, 0.975])  # [13] better: not reproduced
    rows += _rows("orca", "liu", "truth", [0.05, 0.08, 0.02])  # collapses
    rows += _rows("orca", "scan", "gst", [0.80, 0.82, 0.81], recon=True)
    rows += _rows("orca", "tgrf", "gst+sfgst", [0.10, 0.10, 0.10])  # a variant: no claim cell
    rows += _rows("orca", "liu", "gst+sfgst", [0.90, 0.90, 0.90])
    return pd.DataFrame(rows)


def _cell(cells: pd.DataFrame, claim: str, scope: str, statistic: str | None = None
          ) -> pd.Series:
    """The one cell of ``claim`` whose scope contains ``scope``, by the final-SR statistic for
    claims 1 and 2 unless ``statistic`` is given (they also have a checkpoint-series cell)."""
    if statistic is None and claim in ("1", "2"):
        statistic = C.FINAL_SR.name
    hit = cells[(cells["claim"] == claim) & cells["scope"].str.contains(scope, regex=False)]
    if statistic is not None:
        hit = hit[hit["statistic"] == statistic]
    assert len(hit) == 1, (claim, scope, list(cells["scope"]))
    return hit.iloc[0]


def test_claim_cells_verdicts(synthetic: pd.DataFrame):
    ck = pd.DataFrame([{"run": r, "update": u, "SR": sr * u / 3}
                       for r, sr in zip(synthetic["run"], synthetic["SR"], strict=True)
                       for u in (1, 2, 3)])
    cells, notes = C.claims_frame(synthetic, ck)
    assert notes == [] and set(cells["campaign"]) == {"camp"}
    assert not cells["scope"].str.contains("SF-trained", regex=False).any()
    c1 = _cell(cells, "1", "Const vel")
    assert c1["verdict"] == C.REPRODUCED and c1["n"] == 3
    assert c1["diff"] == pytest.approx(100 * (0.91 - 0.70333333), abs=1e-6)
    assert c1["poi"] == 1.0 and c1["paper_diff"] == pytest.approx(87.909 - 65.0)
    assert _cell(cells, "1", "No pred")["verdict"] == C.UNCLEAR
    assert _cell(cells, "1", "GST")["verdict"] == C.NOT_REPRODUCED
    # (4): ITR lower with TGRF for const vel, higher for no pred (signed: liu - tgrf)
    c4 = _cell(cells, "4", "Const vel")
    assert c4["verdict"] == C.REPRODUCED and c4["diff"] == pytest.approx(6.2 - 3.2333333)
    assert _cell(cells, "4", "No pred")["verdict"] == C.NOT_REPRODUCED
    # (2): GST beats const vel and no pred with TGRF
    assert _cell(cells, "2", "vs Const vel")["verdict"] == C.REPRODUCED
    assert _cell(cells, "2", "vs No pred")["verdict"] == C.REPRODUCED
    # (3): threshold 20%, mean 5%: CI of 20 - SR above 0
    c3 = _cell(cells, "3", "Truth")
    assert c3["verdict"] == C.REPRODUCED and c3["a_mean"] == pytest.approx(5.0)
    # (5): faster (checkpoint means) and higher (final) than the SCAN reconstruction
    assert _cell(cells, "5", "faster: TGRF vs SCAN")["verdict"] == C.REPRODUCED
    assert _cell(cells, "5", "higher: TGRF vs SCAN")["verdict"] == C.REPRODUCED
    assert _cell(cells, "5", "higher: TGRF vs Without")["verdict"] == C.NOT_REPRODUCED
    # (1), (2) by the paper's statistic: the checkpoint series' mean, beside the paper's Mean
    # (σ) cells; each series here is SR x (1/3, 2/3, 1) in whole percent
    s1 = _cell(cells, "1", "Const vel", C.CKPT_SR.name)
    assert s1["verdict"] == C.REPRODUCED and s1["paper_diff"] == c1["paper_diff"]
    pct = lambda sr: np.mean(np.round(100 * sr * np.array([1, 2, 3]) / 3))  # noqa: E731
    assert s1["a_mean"] == pytest.approx(np.mean([pct(x) for x in (0.90, 0.92, 0.91)]))
    assert _cell(cells, "1", "GST", C.CKPT_SR.name)["verdict"] == C.NOT_REPRODUCED
    assert _cell(cells, "2", "vs Const vel", C.CKPT_SR.name)["verdict"] == C.REPRODUCED
    v = C.claim_verdicts(cells).set_index("claim")
    assert v.loc["1", "verdict"] == C.NOT_REPRODUCED  # one method significantly the other way
    assert (v.loc["1", C.REPRODUCED], v.loc["1", C.NOT_REPRODUCED], v.loc["1", C.UNCLEAR]) \
        == (2, 2, 2)
    assert v.loc["2", "verdict"] == C.REPRODUCED and v.loc["3", "verdict"] == C.REPRODUCED
    md = C.claims_markdown(cells, notes)
    assert "**(1) TGRF gives a higher SR" in md and "**not reproduced**" in md


def test_one_seed_is_unclear_and_repeats_split_by_sweep(synthetic: pd.DataFrame):
    one = synthetic[synthetic["seed"] == 0]
    cells, _ = C.claims_frame(one)
    assert set(cells["verdict"]) == {C.UNCLEAR}
    again = synthetic.assign(sweep="u", run=synthetic["run"].str.replace("/t/", "/u/"))
    cells, notes = C.claims_frame(pd.concat([synthetic, again], ignore_index=True))
    assert len(notes) == 1 and "sweep by sweep" in notes[0]
    assert set(cells["campaign"]) == {"camp/t", "camp/u"}


def test_comparison_table_lists_every_paper_row(synthetic: pd.DataFrame):
    t = paper_table(synthetic[synthetic["humans"] == "orca"])
    cmp = comparison_frame(t, "orca")
    # 10 paper rows (5 methods x 2 reward groups) + crowdrl's SCAN and variant rows
    assert len(cmp) == 13
    gst = cmp[(cmp["reward"] == "tgrf") & (cmp["method"] == "gst")].iloc[0]
    assert gst["paper_SR_mean"] == 94.091 and gst["seed_SR_mean"] == pytest.approx(95.0)
    dsrnn = cmp[(cmp["reward"] == "tgrf") & (cmp["method"] == "dsrnn")].iloc[0]
    assert dsrnn["n_seeds"] == 0 and dsrnn["paper_ITR"] == 12.19
    shown = format_comparison(cmp)
    row = shown[(shown["Reward"] == "With TGRF (Ours)") & (shown["Method"] == "GST + HH Attn")]
    assert row.iloc[0]["Mean(σ) of SR: paper"] == "94.1 (2.8)"
    assert row.iloc[0]["SR (%): crowdrl, seed mean"].startswith("95.0 [")
    # the paper-comparable Mean(σ) (from 0.96 M env-steps) beside the whole-curve one
    assert list(shown.columns[2:5]) == [
        "Mean(σ) of SR: paper",
        "Mean(σ) of SR: crowdrl, from 0.96 M env-steps (paper-comparable)",
        "Mean(σ) of SR: crowdrl, whole learning curve"]
    compact = format_comparison(cmp, ())
    assert list(compact.columns) == list(shown.columns[:8])
    assert compact.equals(shown.iloc[:, :8])


def test_report_has_claims_and_paper_side_by_side(tmp_path: Path):
    from tests.test_report import make_run

    root = tmp_path / "results"
    for seed, (a, b) in enumerate([(0.9, 0.6), (0.85, 0.62), (0.88, 0.58)]):
        make_run(root, "gst", "tgrf", seed, a, ckpt=[a / 2, a])
        make_run(root, "gst", "liu", seed, b, ckpt=[b / 2, b])
    out = build_report(root, figures=False)
    md = (out / "report.md").read_text()
    assert "## The paper's claims" in md
    cells = pd.read_csv(out / "tables" / "claims.csv")
    c1 = cells[(cells["claim"] == 1)].iloc[0]
    assert c1["verdict"] == C.REPRODUCED and c1["n"] == 3
    assert c1["paper_diff"] == pytest.approx(94.091 - 77.1)
    verdicts = pd.read_csv(out / "tables" / "claim_verdicts.csv")
    assert set(verdicts["claim"]) == {1, 4, 5}
    side = next((out / "tables").glob("table1_orca_vs_paper.md")).read_text()
    assert "94.1 (2.8)" in side and "77.1 (5.7)" in side
    sr_only = (out / "tables" / "table1_orca_vs_paper_sr.md").read_text()
    assert "94.1 (2.8)" in sr_only and "NT (s)" not in sr_only and "NT (s)" in side
    assert "tables/table1_orca_vs_paper_sr.md" in md
    with_figures = build_report(root, tmp_path / "fig")
    assert (with_figures / "figures" / "claims.png").exists()
    assert "![claims" in (with_figures / "report.md").read_text()


def test_runs_in_another_crowd_are_not_set_beside_the_paper(tmp_path: Path):
    """The demo budget's 6-human runs get their tables, but neither the side-by-side table nor
    the claims (the paper's crowd is 20)."""
    import yaml

    from tests.test_report import make_run

    root = tmp_path / "results"
    for seed in range(3):
        for reward, sr in (("tgrf", 0.9), ("liu", 0.5)):
            d = make_run(root, "gst", reward, seed, sr - 0.01 * seed)
            cfg = yaml.safe_load((d / "config.yaml").read_text())
            cfg["env"]["num_humans"] = 6
            (d / "config.yaml").write_text(yaml.safe_dump(cfg))
    out = build_report(root, figures=False)
    md = (out / "report.md").read_text()
    assert "6 complete run(s) with a crowd of 6 humans" in md
    assert "- Crowd: 6 humans in some runs" in md
    assert not list((out / "tables").glob("*_vs_paper.*"))
    assert pd.read_csv(out / "tables" / "claims.csv").empty
    assert (out / "tables" / "table1_orca.csv").exists()


def test_claims_forest_plot_draws_every_cell(synthetic: pd.DataFrame, tmp_path: Path):
    """One row per cell: its CI segment and point in the verdict's colour, the paper's
    difference as a diamond; the report embeds it."""
    from matplotlib.colors import to_rgba

    from crowdrl.report import figures as F

    cells, _ = C.claims_frame(synthetic)
    fig = F.claims_figure(cells, "camp")
    ax = fig.axes[0]
    assert len(ax.get_yticklabels()) == len(cells)
    points = [ln for ln in ax.lines if ln.get_marker() == "o" and len(ln.get_xdata()) == 1]
    assert len(points) == cells["diff"].notna().sum()
    top = cells.iloc[0]  # drawn at the top row (y = n - 1)
    at_top = next(ln for ln in points if ln.get_ydata()[0] == len(cells) - 1)
    assert at_top.get_xdata()[0] == pytest.approx(top["diff"])
    assert to_rgba(at_top.get_color()) == to_rgba(F.VERDICT_COLORS[top["verdict"]])
    diamonds = [ln for ln in ax.lines if ln.get_marker() == "D" and len(ln.get_xdata()) == 1]
    assert len(diamonds) == cells["paper_diff"].notna().sum()


def test_claims_forest_plot_cuts_intervals_at_100_points(synthetic: pd.DataFrame):
    """A 2-seed t interval can reach past ±100 points; the axis stays at ±100 (+5), the
    segment is cut at the edge and marked there with an arrowhead."""
    from crowdrl.report import figures as F

    cells, _ = C.claims_frame(synthetic)
    cells = cells.copy()
    cells.loc[0, ["diff", "diff_lo", "diff_hi"]] = [20.0, -180.0, 220.0]
    ax = F.claims_figure(cells, "camp").axes[0]
    assert ax.get_xlim() == (-105.0, 105.0)
    top = len(cells) - 1
    segs = [ln for ln in ax.lines if len(ln.get_xdata()) == 2 and ln.get_ydata()[0] == top]
    assert [list(s.get_xdata()) for s in segs] == [[-100.0, 100.0]]
    heads = sorted((ln.get_marker(), ln.get_xdata()[0]) for ln in ax.lines
                   if ln.get_marker() in ("<", ">") and ln.get_ydata()[0] == top)
    assert heads == [("<", -100.0), (">", 100.0)]
