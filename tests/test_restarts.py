"""crowdrl.report.restarts: the early check that emulates restarting poor runs."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from crowdrl.report import restarts as R

# the method keys, labels and order below are the paper's (crowdrl.experiment.report)
pytestmark = pytest.mark.usefixtures("paper_names")


def _progress(run: str, returns: np.ndarray) -> pd.DataFrame:
    """A progress.csv of 100 updates of 1000 env-steps (budget 1e5) with the given returns."""
    return pd.DataFrame({"run": run, "frames": 1000 * np.arange(1, 101),
                         "episode_return": returns})


def test_early_return_averages_the_check_window():
    p = _progress("r", np.arange(1, 101, dtype=float))  # return = frames / 1000
    lo, hi = R.CHECK_FRACTION - R.WINDOW, R.CHECK_FRACTION  # (0.238, 0.288] of the budget
    inside = [u for u in range(1, 101) if lo < u / 100 <= hi]
    assert inside == [24, 25, 26, 27, 28]
    assert R.early_return(p) == pytest.approx(26.0)
    assert math.isnan(R.early_return(p.drop(columns="episode_return")))
    assert math.isnan(R.early_return(p[p["frames"] > 50000]))  # nothing logged in the window


def test_kept_seed_is_the_best_early_score_lowest_seed_on_ties():
    assert R.kept_seed({0: 1.0, 1: 3.0, 2: 2.0}) == 1
    assert R.kept_seed({2: 3.0, 0: 3.0, 1: math.nan}) == 0
    assert R.kept_seed({0: math.nan}) is None


def _summary(method: str, srs: list[float]) -> pd.DataFrame:
    return pd.DataFrame({"run": [f"{method}-s{s}" for s in range(len(srs))], "sweep": "t",
                         "humans": "orca", "reward": "tgrf", "reconstruction": False,
                         "method": method, "seed": range(len(srs)), "SR": srs})


def test_restart_frame_keeps_the_early_leader_beside_the_all_seed_means():
    summary = pd.concat([_summary("gst", [0.90, 0.60, 0.75]), _summary("constvel", [0.8])])
    early = {"gst-s0": 2.0, "gst-s1": 5.0, "gst-s2": 1.0, "constvel-s0": 9.0}
    progress = pd.concat([_progress(run, np.full(100, v)) for run, v in early.items()])
    ckpts = pd.DataFrame({"run": "gst-s1", "update": [10, 20, 30], "SR": [0.2, 0.5, 0.6],
                          "NT": 15.0, "PL": 20.0, "PL_ref": 26.0, "ITR": 5.0})
    rs = R.restart_frame(summary, progress, ckpts)
    assert len(rs) == 1  # Const vel has one seed: no choice to emulate
    row = rs.iloc[0]
    assert row["kept_seed"] == 1 and row["early_returns"] == "s0 2.00, s1 5.00, s2 1.00"
    assert row["kept_final_SR"] == pytest.approx(60.0)
    assert row["all_final_SR"] == pytest.approx(75.0)
    assert not row["kept_is_best_final"]
    assert row["kept_series_mean_SR"] == pytest.approx(np.mean([20, 50, 60]))
    assert row["kept_best_ckpt_SR"] == pytest.approx(60.0)
    assert (row["paper_SR_mean"], row["paper_SR"]) == (94.091, 97.0)  # Table I, TGRF, GST
    md = R.restart_markdown(rs)
    assert "| ORCA | With TGRF (Ours) | GST + HH Attn | s0 2.00, s1 5.00, s2 1.00 | s1 | " \
           "60.0 / 75.0 | no | 43.3 / 43.3 | 60.0 | 94.1 / 97 |" in md
    assert "best-final seed in 0 of 1 rows" in md and "by -15.0 points" in md


def test_concordance_counts_seed_pairs_the_early_score_orders_as_the_final_sr():
    summary = pd.concat([_summary("gst", [0.90, 0.60, 0.75]), _summary("truth", [0.5, 0.7]),
                         _summary("constvel", [0.8])])
    early = {"gst-s0": 3.0, "gst-s1": 1.0, "gst-s2": 2.0, "truth-s0": 1.0, "truth-s1": 1.0}
    progress = pd.concat([_progress(run, np.full(100, v)) for run, v in early.items()])
    seeds = R.seed_frame(summary, progress)
    assert list(seeds["run"]) == ["gst-s0", "gst-s1", "gst-s2", "truth-s0", "truth-s1"]
    assert list(seeds["final_SR"]) == pytest.approx([90, 60, 75, 50, 70])
    # GST: early 3 > 2 > 1 and final 90 > 75 > 60, all 3 pairs agree; Truth's tie is no pair
    assert R.concordance(seeds) == (3, 3)
    seeds.loc[seeds["run"] == "gst-s1", "early_return"] = 5.0  # now s1 leads early, ends last
    assert R.concordance(seeds) == (1, 3)
    rs = R.restart_frame(summary, progress, pd.DataFrame())
    assert "orders 3 of 3 seed pairs" in R.restart_markdown(rs, R.seed_frame(summary, progress))


def test_restarts_figure_has_a_point_per_seed_and_rings_the_kept_ones():
    from crowdrl.report.figures import restarts_figure

    summary = pd.concat([_summary("gst", [0.90, 0.60]), _summary("truth", [0.5, 0.7])])
    summary.loc[summary["method"] == "truth", "humans"] = "sf"
    early = {"gst-s0": 3.0, "gst-s1": 1.0, "truth-s0": 1.0, "truth-s1": 4.0}
    progress = pd.concat([_progress(run, np.full(100, v)) for run, v in early.items()])
    seeds = R.seed_frame(summary, progress)
    fig = restarts_figure(seeds, R.restart_frame(summary, progress, pd.DataFrame()))
    orca, sf = fig.axes[:2]
    assert [ax.get_title() for ax in (orca, sf)] == ["humans ORCA", "humans SF"]
    points = [c.get_offsets() for c in orca.collections]
    assert np.allclose(points[0], [[3.0, 90.0], [1.0, 60.0]])  # both seeds
    assert np.allclose(points[1], [[3.0, 90.0]])  # the kept one, ringed
    assert np.allclose(sf.collections[1].get_offsets(), [[4.0, 70.0]])
