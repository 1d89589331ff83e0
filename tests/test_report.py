"""crowdrl-report on a synthetic results tree (no training)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml

from crowdrl.methods import variant_label
from crowdrl.report.cli import build_report, main
from crowdrl.report.collect import collect_runs, method_label, method_order
from crowdrl.report.naming import PLAIN, MethodNaming, current_naming, using_naming
from crowdrl.report.tables import (
    aggregates_frame,
    format_paper_table,
    late_statistic,
    markdown_table,
    paper_table,
    run_paper_statistic,
    seed_spread,
)

# the method keys, labels and order below are the paper's (crowdrl.experiment.report)
pytestmark = pytest.mark.usefixtures("paper_names")

SWEEP = "table1"  # a sweep of the paper's grid: the report adds its tables, claims, Fig. 8
# test SR (fraction) of seed 0 / seed 1 of each reward x method
SR = {("liu", "constvel"): (0.60, 0.70), ("liu", "gst"): (0.75, 0.80),
      ("tgrf", "constvel"): (0.85, 0.80), ("tgrf", "gst"): (0.95, 0.90)}
N_CASES = 20


def _metrics(sr: float, seed: int) -> dict[str, float]:
    return {"NT": 15.0 + seed, "PL": 20.0 + sr, "ITR": 10.0 * (1 - sr) + seed}


def ckpt_rows(srs: list[float], seed: int = 0, pl_ref: bool = True) -> pd.DataFrame:
    """A checkpoint_evals.csv: one row per checkpoint (every 200 updates, 480 env-steps each)."""
    sr = np.asarray(srs, dtype=float)
    update = 200 * np.arange(1, len(sr) + 1)
    df = pd.DataFrame({"update": update, "frames": 480 * update, "cases": 500, "SR": sr,
                       "CR": 1 - sr, "TR": 0.0, "NT": 20.0 - update / 1000 + seed,
                       "PL": 18.0 + update / 1000, "ITR": 9.0 - update / 1000, "SD": 0.4})
    if pl_ref:
        df.insert(9, "PL_ref", df["PL"] + 6.0)
    return df


def make_run(root: Path, method: str, reward: str, seed: int, sr: float, *, humans: str = "orca",
             complete: bool = True, eval_text: str | None = None,
             reconstruction: bool = False, ckpt: list[float] | None = None,
             method_cfg: dict | None = None, name: str | None = None) -> Path:
    """Write one run folder as crowdrl.run does; returns it.

    ``ckpt``: SRs of a checkpoint_evals.csv (none written if None); ``method_cfg``: the config's
    ``method`` record (default ``{"name": method}``).
    """
    d = root / SWEEP / (name or f"{method}-{reward}-{humans}-s{seed}")
    d.mkdir(parents=True)
    cfg = {"method": method_cfg or {"name": method, "velocity": "previous", "gst_weights": "orca"},
           "reward": {"name": reward, "is_reconstruction": reconstruction,
                      "provenance": "test", "w_disc": 0.25},
           "humans": {"model": humans}, "env": {"kinematics": "holonomic"},
           "train": {"total_env_steps": 30000, "num_envs": 16, "rollout_len": 30,
                     "eval_cases": 100},
           "eval": {"num_cases": N_CASES, "batch_size": 10},
           "seed": seed, "device": "cpu", "results_dir": str(root), "sweep": SWEEP}
    (d / "config.yaml").write_text(yaml.safe_dump(cfg, sort_keys=False))
    updates = np.array([10, 20, 30])
    curve = pd.DataFrame({"update": updates, "frames": updates * 1000,
                          "episodes": updates * 5 + seed, "SR": sr * updates / 30,
                          "CR": 1 - sr * updates / 30, "TR": 0.0, "NT": 20.0 - updates / 10,
                          "PL": 21.0, "ITR": 8.0 - updates / 10, "SD": 0.4})
    curve.to_csv(d / "curve.csv", index=False)
    if ckpt is not None:
        ckpt_rows(ckpt, seed).to_csv(d / "checkpoint_evals.csv", index=False)
    pd.DataFrame({"update": updates, "frames": updates * 1000, "episodes": updates * 5,
                  "r_disc_per_step": -0.01, "r_pred_per_step": -0.09 if reward == "liu" else -0.02,
                  "r_pot_per_step": 0.05}).to_csv(d / "progress.csv", index=False)
    goals = round(sr * N_CASES)
    outcome = np.array([2] * goals + [3] * (N_CASES - goals))
    rng = np.random.default_rng(seed)
    pd.DataFrame({"case_id": np.arange(N_CASES), "outcome": outcome,
                  "outcome_name": np.where(outcome == 2, "goal", "collision"),
                  "steps": 100, "nav_time": rng.uniform(10, 20, N_CASES),
                  "path_length": rng.uniform(15, 25, N_CASES),
                  "itr": rng.uniform(0, 10, N_CASES), "min_dist": rng.uniform(-0.1, 1, N_CASES),
                  "min_ttc": np.where(np.arange(N_CASES) % 2, np.inf, 1.5)}
                 ).to_csv(d / "episodes.csv", index=False)
    if eval_text is None:
        summary = {"schema_version": 1, "num_cases": N_CASES, "SR": sr, "CR": 1 - sr, "TR": 0.0,
                   **_metrics(sr, seed), "SD": 0.4, "PL_success": 19.0, "metrics": {}}
        eval_text = json.dumps(summary)
    (d / "eval.json").write_text(eval_text)
    if complete:
        (d / "COMPLETE").write_text(json.dumps({"run": d.name}))
    return d


def md_rows(md: str) -> tuple[list[str], list[list[str]]]:
    """(header, body rows) of the first Markdown table in ``md``, cells stripped."""
    lines = [ln for ln in md.splitlines() if ln.startswith("|")]
    cells = [[c.strip() for c in ln.strip("|").split("|")] for ln in lines]
    return cells[0], cells[2:]


# checkpoint SRs of the TGRF runs (seed 0, seed 1); the liu runs have no checkpoint_evals.csv
CKPT = {("tgrf", "constvel"): ([0.4, 0.7, 0.85], [0.5, 0.8, 0.8]),
        ("tgrf", "gst"): ([0.5, 0.8, 0.95], [0.6, 0.9, 0.9])}
LIU = "Without TGRF ([13], CN++ constants)"


@pytest.fixture(scope="module")
def results(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """2 methods x 2 rewards x 2 seeds (orca), one corrupted run, one partial run."""
    root = tmp_path_factory.mktemp("tree") / "results"
    for (reward, method), srs in SR.items():
        for seed, sr in enumerate(srs):
            ck = CKPT.get((reward, method))
            make_run(root, method, reward, seed, sr, ckpt=None if ck is None else ck[seed])
    make_run(root, "gst", "tgrf", 2, 0.99, eval_text='{"SR": 0.99, "NT": ')  # corrupted
    make_run(root, "gst", "liu", 2, 0.5, complete=False)  # partial
    return root


def test_collect_statuses(results: Path):
    runs = {r.rel: r for r in collect_runs(results)}
    assert len(runs) == 10
    assert runs[f"{SWEEP}/gst-tgrf-orca-s2"].status == "corrupted"
    assert "unparseable JSON" in runs[f"{SWEEP}/gst-tgrf-orca-s2"].reasons[0]
    assert runs[f"{SWEEP}/gst-liu-orca-s2"].status == "partial"
    assert sum(r.status == "complete" for r in runs.values()) == 8
    assert runs[f"{SWEEP}/gst-tgrf-orca-s0"].checkpoints["update"].tolist() == [200, 400, 600]
    assert runs[f"{SWEEP}/gst-liu-orca-s0"].checkpoints is None


@pytest.fixture(scope="module")
def report(results: Path) -> Path:
    out = build_report(results)
    assert out == results / "report"
    return out


def test_table_one(report: Path):
    out = report
    t = pd.read_csv(out / "tables" / "table1_orca.csv")
    assert list(zip(t["reward"], t["method"], strict=True)) == [
        ("liu", "constvel"), ("liu", "gst"), ("tgrf", "constvel"), ("tgrf", "gst")]
    assert list(t["reward_label"].unique()) == [LIU, "With TGRF (Ours)"]
    assert (t["n_seeds"] == 2).all()  # the corrupted and the partial seed are not counted
    for row in t.itertuples():
        srs = SR[(row.reward, row.method)]
        assert row.seed_SR_mean == pytest.approx(np.mean(srs))
        assert row.seed_SR_std == pytest.approx(np.std(srs, ddof=1))
        assert row.seed_spread == "range"  # two seeds: a range, not a CI
        assert (row.seed_SR_lo, row.seed_SR_hi) == pytest.approx((min(srs), max(srs)))
        assert row.seed_NT_mean == pytest.approx(np.mean([_metrics(v, i)["NT"]
                                                          for i, v in enumerate(srs)]))
        if row.reward == "liu":  # no checkpoint_evals.csv: no paper statistic
            assert row.paper_n_runs == 0 and math.isnan(row.paper_SR_mean_pct)
            assert row.runs_without_checkpoints.split() == [
                f"{SWEEP}/{row.method}-liu-orca-s0", f"{SWEEP}/{row.method}-liu-orca-s1"]
        else:
            assert row.paper_n_runs == 2 and row.paper_n_ckpt_max == 3
            assert row.paper_cases == 500  # test cases per checkpoint evaluation
    gst = t[(t["reward"] == "tgrf") & (t["method"] == "gst")].iloc[0]
    # whole-percent series [50, 80, 95] and [60, 90, 90]: means 75 and 80, ddof-0 stds
    assert gst["paper_SR_mean_pct"] == pytest.approx(77.5)
    assert gst["paper_SR_std_pct"] == pytest.approx((np.sqrt(350) + np.sqrt(200)) / 2)
    # best: seed 0 at update 600 (0.95), seed 1 at update 400 (0.9 ties 0.9 at 600: earliest)
    assert gst["paper_best_updates"] == "600 400"
    assert gst["paper_best_SR"] == pytest.approx(0.925)
    assert gst["paper_best_NT"] == pytest.approx(((20 - 0.6) + (20 - 0.4 + 1)) / 2)
    assert gst["paper_best_PL_ref"] == pytest.approx(gst["paper_best_PL"] + 6.0)

    md = (out / "tables" / "table1_orca.md").read_text()
    header, rows = md_rows(md)
    whole = "Mean(σ) of SR (%), whole learning curve, n=3 ckpts × 2 seeds"
    assert header[:5] == ["Reward", "Method", whole,
                          "Mean(σ) of SR (%) from 0.96 M env-steps (paper-comparable), "
                          "n=0 ckpts", "SR (%), paper stat. (best ckpt)"]
    assert "PL_ref (m), best ckpt" in header and "ckpts × seeds" in header
    assert "SR (%), seed mean [range], n=2" in header
    cells = dict(zip(header, rows[3], strict=True))  # With TGRF, GST
    assert cells["Method"] == "GST + HH Attn" and cells["Reward"] == ""
    assert cells[whole] == \
        f"77.500 ({(np.sqrt(350) + np.sqrt(200)) / 2:.3f})"
    assert cells["SR (%), paper stat. (best ckpt)"] == "92.5"
    assert cells["ckpts × seeds"] == "3 × 2"
    assert cells["SR (%), seed mean [range], n=2"] == "92.5 [range 90.0–95.0]"
    liu = dict(zip(header, rows[0], strict=True))
    assert liu[whole] == "–"
    assert liu["ckpts × seeds"] == "–" and liu["SR (%), seed mean [range], n=2"] == \
        "65.0 [range 60.0–70.0]"
    assert "no usable checkpoint_evals.csv in" in md and "paper stat. cells '–'" in md
    assert "population std" in md and "18/18" in md and "PL_ref also counts the jump" in md
    assert "as the reference code computes it" not in md
    tex = (out / "tables" / "table1_orca.tex").read_text()
    assert r"\toprule" in tex and r"\bottomrule" in tex and "With TGRF (Ours)" in tex
    assert not (out / "tables" / "table2_sf.md").exists()


def test_figures(report: Path):
    figs = report / "figures"
    for stem in ("fig8_orca_gst_frames", "fig8_orca_gst_paper_updates",
                 "fig8_orca_constvel_paper_updates"):
        for ext in ("png", "pdf"):
            assert (figs / f"{stem}.{ext}").stat().st_size > 0
    assert not (figs / "fig8_orca_gst_episodes.png").exists()
    for name in ("episodes_orca_gst.png", "episodes_orca_gst_all.png", "balance_orca_gst.png"):
        assert (figs / name).stat().st_size > 0
    curve = pd.read_csv(figs / "fig8_orca_gst.csv")
    liu_sr = curve[(curve["reward"] == "liu") & (curve["metric"] == "SR")]
    assert (liu_sr["source"] == "curve.csv").all() and (liu_sr["cases"] == 100).all()
    assert (liu_sr["n"] == 3).all()  # the partial run's curve is used
    assert liu_sr["mean"].iloc[-1] == pytest.approx(100 * np.mean([0.75, 0.8, 0.5]))
    tg_all = curve[(curve["reward"] == "tgrf") & (curve["metric"] == "SR")]
    # the corrupted TGRF run has only a curve.csv: its own line, not mixed into the checkpoints
    assert (tg_all[tg_all["source"] == "curve.csv"]["n"] == 1).all()
    tg = tg_all[tg_all["source"] == "checkpoint_evals.csv"]
    assert (tg["cases"] == 500).all() and (tg["n"] == 2).all()
    assert tg["update"].tolist() == [200, 400, 600]
    # the paper's "episodes" are PPO updates of 480 env-steps: x = env-steps / 480
    np.testing.assert_allclose(tg["paper_updates"], tg["frames"] / 480)
    np.testing.assert_allclose(tg["frames"], [96000, 192000, 288000])
    assert tg["mean"].tolist() == pytest.approx([55.0, 85.0, 92.5])
    assert (tg["band"] == "range").all()  # 2 seeds: the band is their range, not a CI
    assert (tg["hi"] - tg["lo"] >= 0).all()
    assert (liu_sr["band"] == "t").all()
    md = (report / "report.md").read_text()
    assert "With TGRF (Ours): checkpoint_evals.csv (500 test cases, n=2 seeds)" in md
    assert f"{LIU}: curve.csv (100 test cases, n=3 seeds)" in md
    assert "paper updates (env-steps / 480)" in md


def test_aggregates_and_balance(report: Path):
    out = report
    agg = pd.read_csv(out / "tables" / "aggregates.csv")
    poi = agg[(agg["kind"] == "poi") & (agg["method"] == "gst")]
    assert poi["estimate"].tolist() == [1.0]  # TGRF's seeds beat every liu seed
    assert set(agg["kind"]) == {"iqm", "iqm_pooled", "poi", "poi_mean"}
    bal = pd.read_csv(out / "tables" / "reward_balance.csv")
    liu_gst = bal[(bal["reward"] == "liu") & (bal["method"] == "gst")]
    assert liu_gst["pred_over_disc"].iloc[0] == pytest.approx(9.0)


def test_report_md_lists_bad_runs(report: Path):
    out = report
    report = (out / "report.md").read_text()
    assert f"`{SWEEP}/gst-tgrf-orca-s2`: eval.json: unparseable JSON" in report
    assert f"`{SWEEP}/gst-liu-orca-s2`: no COMPLETE marker" in report
    assert "tables/table1_orca.md" in report and "figures/fig8_orca_gst_paper_updates.png" in report
    assert "**Table II** (SF)" not in report  # an ORCA-only tree has no empty SF table
    assert "### Convergence" in report and "enough late checkpoints" in report  # 3-point series
    assert "restarting poor runs, emulated" in report and "in the check window" in report
    assert not list(out.rglob("*.tmp"))
    runs = pd.read_csv(out / "runs.csv")
    assert len(runs) == 10 and (runs["status"] == "complete").sum() == 8


def test_reconstruction_label(tmp_path: Path):
    root = tmp_path / "r"
    for seed in (0, 1):
        make_run(root, "gst", "tgrf", seed, 0.9)
        make_run(root, "gst", "scan", seed, 0.8, reconstruction=True)
    out = build_report(root, tmp_path / "out", figures=False)
    t = pd.read_csv(out / "tables" / "table1_orca.csv")
    assert t["reward_label"].tolist() == ["With TGRF (Ours)", "SCAN [16] (reconstruction)"]
    assert "SCAN [16] (reconstruction)" in (out / "tables" / "aggregates.md").read_text()
    assert "SCAN [16] (reconstruction)" in (out / "tables" / "table1_orca.tex").read_text()


def test_bad_runs_never_crash(tmp_path: Path):
    root = tmp_path / "r"
    make_run(root, "gst", "tgrf", 0, 0.9)
    bad_cfg = make_run(root, "gst", "tgrf", 1, 0.9)
    (bad_cfg / "config.yaml").write_text("method: [unclosed")
    no_key = make_run(root, "gst", "liu", 0, 0.8)
    (no_key / "config.yaml").write_text(yaml.safe_dump({"method": {"name": "gst"}}))
    bad_sr = make_run(root, "gst", "liu", 1, 0.8)
    (bad_sr / "eval.json").write_text(json.dumps({"SR": 80.0, "NT": 1, "PL": 1, "ITR": 1}))
    bad_csv = make_run(root, "gst", "tgrf", 3, 0.9)
    (bad_csv / "curve.csv").write_text("")
    out = build_report(root, figures=False)
    report = (out / "report.md").read_text()
    assert "unparseable YAML" in report
    assert "missing key 'reward.name'" in report
    assert "SR = 80.0 is not a fraction" in report
    assert "curve.csv: empty" in report
    t = pd.read_csv(out / "tables" / "table1_orca.csv")
    assert t["n_seeds"].tolist() == [2]  # tgrf seeds 0 and 3


def test_cli(tmp_path: Path, capsys: pytest.CaptureFixture[str]):
    root, out = tmp_path / "results", tmp_path / "out"
    make_run(root, "gst", "tgrf", 0, 0.9)
    make_run(root, "gst", "liu", 0, 0.7)
    assert main([str(root), "--out", str(out), "--no-figures"]) == 0
    printed = capsys.readouterr().out
    assert "Table I" in printed and "GST + HH Attn" in printed and "90.0 [–]" in printed
    assert (out / "report.md").exists() and (out / "tables" / "table1_orca.tex").exists()
    assert (out / "figures" / "fig8_orca_gst.csv").exists()  # plotted data, no drawing
    assert not list(out.rglob("*.png"))
    assert not (root / "report").exists()
    assert main([str(root), "--out", str(out), "-q", "--no-figures"]) == 0  # rebuild in place
    assert "Table I" not in capsys.readouterr().out


def test_cli_missing_dir(tmp_path: Path):
    with pytest.raises(SystemExit) as e:
        main([str(tmp_path / "nope")])
    assert "does not exist" in str(e.value)


def test_empty_results(tmp_path: Path):
    out = build_report(tmp_path)
    assert "No readable runs" in (out / "report.md").read_text()


def test_run_paper_statistic_hand_computed():
    ck = ckpt_rows([0.604, 0.80, 0.846, 0.846, 0.75], seed=1)
    p = run_paper_statistic(ck)
    # whole percents 60, 80, 85, 85, 75: mean 77; squared deviations 289+9+64+64+4 = 430
    assert p["SR_mean_pct"] == pytest.approx(77.0)
    assert p["SR_std_pct"] == pytest.approx(np.sqrt(430 / 5))  # population std, ddof 0
    assert p["n_ckpt"] == 5
    assert p["best_update"] == 600  # 0.846 at 600 and 800: the earliest
    assert p["best_SR"] == pytest.approx(0.846)
    assert p["best_NT"] == pytest.approx(20 - 0.6 + 1)
    assert p["best_PL_ref"] == pytest.approx(18.6 + 6.0)
    # the near-plateau window: checkpoints from 0.96 M env-steps on (here updates 2000+, i.e.
    # 0.96 M and 1.056 M: the 10th and 11th of 11)
    late = late_statistic(ckpt_rows([0.1] * 9 + [0.604, 0.80]))
    assert late["late_n_ckpt"] == 2 and late["late_SR_mean_pct"] == pytest.approx(70.0)
    assert late["late_SR_std_pct"] == pytest.approx(10.0)
    assert math.isnan(late_statistic(ck)["late_SR_mean_pct"])  # none that late
    no_ref = run_paper_statistic(ckpt_rows([0.5, 0.6], pl_ref=False))
    assert math.isnan(no_ref["best_PL_ref"]) and no_ref["best_update"] == 400


def test_seed_spread_cases():
    kind, lo, hi, n = seed_spread([0.90, 0.92, 0.97])
    half = 4.302653 * np.std([0.90, 0.92, 0.97], ddof=1) / np.sqrt(3)  # t(0.975, 2)
    assert (kind, n) == ("ci", 3)
    assert (lo, hi) == pytest.approx((0.93 - half, 0.93 + half), abs=1e-6)
    assert seed_spread([0.8, 0.9]) == ("range", 0.8, 0.9, 2)
    kind, lo, hi, n = seed_spread([0.7, math.nan])
    assert (kind, n) == ("none", 1) and math.isnan(lo) and math.isnan(hi)


@pytest.fixture(scope="module")
def mixed_seeds(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """tgrf: gst 3 seeds, constvel 2 seeds, truth 1 seed; liu: truth 1 seed; no checkpoints."""
    root = tmp_path_factory.mktemp("mixed") / "results"
    for method, srs in (("gst", (0.90, 0.92, 0.97)), ("constvel", (0.8, 0.9)), ("truth", (0.7,))):
        for seed, sr in enumerate(srs):
            make_run(root, method, "tgrf", seed, sr, ckpt=[sr - 0.1, sr])
    make_run(root, "truth", "liu", 0, 0.5)
    return build_report(root, figures=False)


def test_seed_statistic_n3_n2_n1(mixed_seeds: Path):
    t = pd.read_csv(mixed_seeds / "tables" / "table1_orca.csv").set_index(["reward", "method"])
    assert t.loc[("tgrf", "gst"), "seed_spread"] == "ci"
    assert t.loc[("tgrf", "constvel"), "seed_spread"] == "range"
    assert t.loc[("tgrf", "truth"), "seed_spread"] == "none"
    lo, hi = t.loc[("tgrf", "gst"), ["seed_SR_lo", "seed_SR_hi"]]
    half = 4.302653 * np.std([0.90, 0.92, 0.97], ddof=1) / np.sqrt(3)
    assert 0.93 + half > 1.0  # the t interval is clipped to SR's [0, 1]
    assert (lo, hi) == pytest.approx((0.93 - half, 1.0), abs=1e-6)
    header, rows = md_rows((mixed_seeds / "tables" / "table1_orca.md").read_text())
    col = "SR (%), seed mean [95% CI; range if n=2; – if n=1], n=1–3"
    assert col in header
    assert [r[1] for r in rows] == ["Truth + HH Attn", "Const vel + HH Attn",
                                    "Truth + HH Attn", "GST + HH Attn"]
    cells = {("tgrf", r[1]): dict(zip(header, r, strict=True)) for r in rows[1:]}
    assert cells[("tgrf", "GST + HH Attn")][col] == \
        f"93.0 [{100 * (0.93 - half):.1f}, 100.0]"
    assert cells[("tgrf", "Const vel + HH Attn")][col] == "85.0 [range 80.0–90.0]"
    assert cells[("tgrf", "Truth + HH Attn")][col] == "70.0 [–]"
    assert cells[("tgrf", "Truth + HH Attn")]["ckpts × seeds"] == "2 × 1"
    assert "NT (s), seed mean, n=1–3" in header
    assert "Mean(σ) of SR (%), whole learning curve, n=2 ckpts × 1–3 seeds" in header
    assert "PL_ref (m), best ckpt" in header  # the checkpoints have PL_ref
    agg = pd.read_csv(mixed_seeds / "tables" / "aggregates.csv")
    one = agg[(agg["method"] == "truth")]
    assert set(one["kind"]) == {"iqm", "poi"} and one["ci_lo"].isna().all()
    assert agg[(agg["kind"] == "iqm") & (agg["method"] == "gst")]["ci_lo"].notna().all()
    md = (mixed_seeds / "tables" / "aggregates.md").read_text()
    truth = [ln for ln in md.splitlines() if "Truth + HH Attn" in ln]
    assert truth and all(ln.rstrip(" |").endswith("–") for ln in truth)


def test_single_seed_table_without_checkpoints(tmp_path: Path):
    root = tmp_path / "r"
    make_run(root, "gst", "tgrf", 0, 0.9)
    make_run(root, "gst", "liu", 0, 0.7)
    out = build_report(root, figures=False)
    header, rows = md_rows((out / "tables" / "table1_orca.md").read_text())
    assert "SR (%), seed mean [–: one seed], n=1" in header
    assert "Mean(σ) of SR (%), whole learning curve, no ckpts" in header
    assert not any("PL_ref" in c for c in header)  # no run has PL_ref
    assert [r[header.index("ckpts × seeds")] for r in rows] == ["–", "–"]
    assert [r[header.index("SR (%), paper stat. (best ckpt)")] for r in rows] == ["–", "–"]
    assert (out / "figures" / "fig8_orca_gst.csv").exists()  # Fig. 8 from curve.csv


def test_variants_and_liu_fork_rows(tmp_path: Path):
    root = tmp_path / "r"
    sf_gst, latest = {"name": "gst", "gst_weights": "sf"}, {"name": "constvel",
                                                            "velocity": "latest"}
    make_run(root, "gst", "tgrf", 0, 0.9, name="gst-tgrf-orca-s0")
    make_run(root, "gst", "tgrf", 0, 0.8, method_cfg=sf_gst, name="gst+sfgst-tgrf-orca-s0")
    make_run(root, "constvel", "tgrf", 0, 0.85, method_cfg=latest,
             name="constvel+latest-tgrf-orca-s0")
    make_run(root, "gst", "liu_fork", 0, 0.75)
    make_run(root, "gst", "liu", 0, 0.7)
    out = build_report(root, figures=False)
    t = pd.read_csv(out / "tables" / "table1_orca.csv")
    assert list(zip(t["reward"], t["method"], strict=True)) == [
        ("liu", "gst"), ("liu_fork", "gst"), ("tgrf", "constvel+latest"), ("tgrf", "gst"),
        ("tgrf", "gst+sfgst")]
    assert t["reward_label"].tolist()[:2] == [LIU, "Without TGRF ([13], TGRF-fork constants)"]
    assert t["method_label"].tolist()[2:] == [variant_label(latest), "GST + HH Attn",
                                              variant_label(sf_gst)]
    assert variant_label(sf_gst) != "GST + HH Attn"  # the variant is labelled
    assert (t["n_seeds"] == 1).all()  # a variant is not a duplicate of its base method
    md = (out / "tables" / "table1_orca.md").read_text()
    assert variant_label(sf_gst) in md and "TGRF-fork constants" in md
    assert (out / "figures" / "fig8_orca_gst_sfgst.csv").exists()
    agg = pd.read_csv(out / "tables" / "aggregates.csv")
    assert set(agg[agg["kind"] == "poi"]["other"]) == {"liu", "liu_fork"}


def test_checkpoint_file_checks(tmp_path: Path):
    root = tmp_path / "r"
    d = make_run(root, "gst", "tgrf", 0, 0.9)
    ckpt_rows([0.5, 0.9]).drop(columns=["frames", "cases"]).iloc[::-1].to_csv(
        d / "checkpoint_evals.csv", index=False)
    bad = make_run(root, "gst", "tgrf", 1, 0.9)
    ckpt_rows([50.0, 90.0]).to_csv(bad / "checkpoint_evals.csv", index=False)
    runs = {r.seed: r for r in collect_runs(root)}
    ck = runs[0].checkpoints
    assert ck["update"].tolist() == [200, 400]  # sorted by update
    assert ck["frames"].tolist() == [200 * 480, 400 * 480]  # from num_envs x rollout_len
    assert (ck["cases"] == N_CASES).all()  # from eval.num_cases
    assert runs[1].checkpoints is None and runs[1].status == "complete"
    assert "checkpoint_evals.csv: SR is not a fraction" in runs[1].warnings[0]


def test_format_paper_table_direct():
    summary = pd.DataFrame({"run": ["a", "b"], "humans": "orca", "reward": "tgrf",
                            "reconstruction": False, "method": "gst", "seed": [0, 1],
                            "SR": [0.9, 0.8], "NT": 15.0, "PL": 20.0, "PL_ref": [26.0, 27.0],
                            "ITR": 5.0, "PL_success": 19.0})
    t = paper_table(summary, ckpt_rows([0.7, 0.9]).assign(run="a"))  # run b has none
    assert t["paper_n_runs"].tolist() == [1] and t["runs_without_checkpoints"].tolist() == ["b"]
    shown = format_paper_table(t)
    assert shown["PL_ref (m), seed mean, n=2"].tolist() == ["26.50"]
    assert "| With TGRF (Ours) | GST + HH Attn |" in markdown_table(shown, "Reward")
    assert aggregates_frame(summary)["ci_lo"].notna().all()


def test_runs_from_before_the_method_options_keep_what_they_ran():
    """A config without method.velocity / gst_weights was made when const vel used the latest
    displacement and GST its own human model's weights: labelled so, not as the new default."""
    from crowdrl.report.collect import parse_config

    def key(method, humans):
        cfg = {"method": {"name": method}, "reward": {"name": "tgrf"},
               "humans": {"model": humans}, "seed": 0}
        return parse_config(cfg)["method"]

    assert key("constvel", "orca") == "constvel+latest"
    assert key("gst", "orca") == "gst" and key("gst", "sf") == "gst+sfgst"
    assert key("truth", "orca") == "truth"


SF_GST = {"name": "gst", "gst_weights": "sf"}  # a variant: the SF-trained GST
PLAIN_KEYS = ["gst[gst_weights=orca,velocity=previous]", "gst[gst_weights=sf]"]  # the two


def test_the_report_builds_without_the_methods(tmp_path: Path):
    """`crowdrl.report` imports nothing of crowdrl's methods, predictors or torch: a process
    that builds a report never loads them, and keys the methods by their records."""
    root = tmp_path / "r"
    make_run(root, "gst", "tgrf", 0, 0.9)
    make_run(root, "gst", "tgrf", 1, 0.8, method_cfg=SF_GST)
    code = ("import sys; from crowdrl.report.cli import build_report; "
            f"build_report({str(root)!r}, figures=False); print(sorted(m for m in "
            "('crowdrl.methods', 'crowdrl.predict.base', 'torch') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip().splitlines()[-1] == "[]"
    t = pd.read_csv(root / "report" / "tables" / "table1_orca.csv")
    # the whole record is the plain key: the variant keeps its own row
    assert t["method"].tolist() == t["method_label"].tolist() == PLAIN_KEYS


def test_the_experiment_report_has_the_papers_names_the_plain_one_keys(tmp_path: Path):
    from crowdrl.experiment import report as paper
    from crowdrl.report import cli

    root = tmp_path / "r"
    make_run(root, "gst", "tgrf", 0, 0.9)
    make_run(root, "gst", "tgrf", 1, 0.8, method_cfg=SF_GST, name="gst+sfgst-tgrf-orca-s1")
    with using_naming(PLAIN):  # not this module's paper naming: each entry's own
        named = paper.build_report(root, tmp_path / "paper", figures=False)
        plain = cli.build_report(root, tmp_path / "plain", figures=False)
    t = pd.read_csv(named / "tables" / "table1_orca.csv")
    assert t["method"].tolist() == ["gst", "gst+sfgst"]
    assert t["method_label"].tolist() == ["GST + HH Attn", "GST + HH Attn (SF-trained GST)"]
    t = pd.read_csv(plain / "tables" / "table1_orca.csv")
    assert t["method"].tolist() == t["method_label"].tolist() == PLAIN_KEYS
    assert t["n_seeds"].tolist() == [1, 1]
    assert "GST + HH Attn" in (named / "report.md").read_text()
    assert "GST + HH Attn" not in (plain / "report.md").read_text()


def test_using_naming_restores_the_previous_naming_also_after_an_error():
    before = current_naming()
    shouting = MethodNaming(label=str.upper, order=("truth", "gst"))
    with pytest.raises(RuntimeError, match="inside"), using_naming(shouting):
        assert current_naming() is shouting and method_label("gst") == "GST"
        assert sorted(["gst", "gst+x", "dsrnn", "truth"], key=method_order) == [
            "truth", "gst", "gst+x", "dsrnn"]
        raise RuntimeError("inside")
    assert current_naming() is before
    assert method_label("gst") == "GST + HH Attn"  # this module's paper naming is back


def test_paper_style_and_latex_alignment(results: Path, report: Path, tmp_path: Path):
    """--style paper: single-column figures (narrower than the default ones, 200 dpi, same
    files); LaTeX tables right-align their number columns, captions without file names."""
    from PIL import Image

    out = build_report(results, tmp_path / "paper", style="paper")
    default_png = sorted((report / SWEEP / "figures").glob("fig8_*_frames.png")
                         if (report / SWEEP).exists() else report.glob("figures/fig8_*_frames.png"))
    paper_png = sorted(out.rglob("fig8_*_frames.png"))
    assert default_png and len(paper_png) == len(default_png)
    wd, wp = Image.open(default_png[0]).size[0], Image.open(paper_png[0]).size[0]
    assert wp < 0.6 * wd and wp <= 1000  # ~3.5 in at 200 dpi, plus the legend's overhang
    tex = next(out.rglob("table1_orca.tex")).read_text()
    spec = tex.split(r"\begin{tabular}{@{}")[1].split("@{}}")[0]
    assert spec.startswith("ll") and set(spec[2:]) == {"r"}
    caption = tex.split(r"\caption{")[1].split(r"}\label")[0]
    assert "csv" not in caption and "eval.json" not in caption
    with pytest.raises(ValueError, match="unknown figure style"):
        build_report(results, tmp_path / "x", style="poster")


def _marker(name: str, train_s: float, series_s: float, wall_s: float, *, threads: int = 1,
            native: dict | None = None, cuda: str | None = None) -> str:
    return json.dumps({"run": name, "train_wall_s": train_s, "series_eval_wall_s": series_s,
                       "wall_s": wall_s, "commit": "0123456789abcdef+dirty",
                       "native": native or {"orca": True, "gst": "not used (not loaded)"},
                       "machine": {"cpu": "Test CPU", "threads": threads, "cuda": cuda}})


def test_compute_table_sums_cpu_hours(tmp_path: Path):
    """The Compute section: a run's total is its whole call, or training + series evaluations
    when it was resumed (its wall_s covers only the last part); CPU-hours = total x threads;
    runs on other native backends or another machine (here: thread count) get their own row;
    the last row sums the tree."""
    root = tmp_path / "r"
    a = make_run(root, "constvel", "tgrf", 0, 0.9)
    (a / "COMPLETE").write_text(_marker(a.name, 600.0, 60.0, 700.0))  # 700 s, 1 thread
    b = make_run(root, "constvel", "liu", 0, 0.8)
    (b / "COMPLETE").write_text(_marker(b.name, 1200.0, 60.0, 100.0, threads=2))  # resumed
    c = make_run(root, "constvel", "tgrf", 1, 0.9)
    (c / "COMPLETE").write_text(_marker(c.name, 900.0, 90.0, 1000.0,
                                        native={"orca": True, "attn": True}))
    make_run(root, "constvel", "tgrf", 0, 0.9, humans="sf", complete=False)
    out = build_report(root, tmp_path / "out", figures=False)
    t = pd.read_csv(out / "tables" / "compute.csv")
    assert t["native"].tolist() == ["attn,orca", "orca", "orca", "all"]
    assert t["machines"].tolist()[:3] == ["Test CPU x 1 thr", "Test CPU x 1 thr",
                                          "Test CPU x 2 thr"]
    assert t["runs"].tolist() == [1, 1, 1, 3]
    assert t["cpu_hours"].tolist() == pytest.approx([1000 / 3600, 700 / 3600, 1260 * 2 / 3600,
                                                     (700 + 2520 + 1000) / 3600])
    assert t["train_min_min"].iloc[3] == pytest.approx(10.0)
    assert t["train_min_max"].iloc[3] == pytest.approx(20.0)
    per_run = pd.read_csv(out / "tables" / "compute_runs.csv")
    assert set(per_run["commit"]) == {"0123456+dirty"}
    assert per_run.set_index("run")["total_min"].to_dict() == pytest.approx(
        {f"{SWEEP}/{a.name}": 700 / 60, f"{SWEEP}/{b.name}": 21.0, f"{SWEEP}/{c.name}": 1000 / 60})
    md = (out / "report.md").read_text()
    assert "## Compute" in md and "| all | all runs |  | 3 | 15.0 [10.0–20.0] |" in md
    assert "Test CPU x 1 thr; Test CPU x 2 thr" in md
    # SF runs exist but none is complete: the empty table is named
    assert "**Table II** (SF): no complete runs with humans = sf" in md


def test_compute_of_a_cuda_run_and_of_an_old_marker():
    from crowdrl.report.compute import native_label, run_compute

    rec = run_compute(json.loads(_marker("x", 3000.0, 600.0, 3700.0, cuda="H100")), "cuda:0")
    assert rec["device"] == "H100" and math.isnan(rec["cpu_hours"])
    assert rec["gpu_hours"] == pytest.approx(3700 / 3600)
    old = run_compute({"run": "x"})  # a COMPLETE from before the timing fields
    assert math.isnan(old["total_min"]) and old["native"] == "?" and old["commit"] == "?"
    assert old["training_parts"] == "?"
    parts = [{"from_update": 0, "commit": None}, {"from_update": 67, "commit": "6e0abce8428+dirty"}]
    assert run_compute({"training_parts": parts})["training_parts"] == "0:? 67:6e0abce+dirty"
    assert native_label({"gst": "not used", "orca": False}) == "none"


def test_seed_band_closed_forms():
    from crowdrl.report.figures import seed_band

    # 3 seeds: mean 80, s = 10, t(0.975, 2) = 4.302653 -> half-width 4.302653 * 10 / sqrt(3)
    lo, hi, kind = seed_band(np.array([70.0, 80.0, 90.0]), upper=100.0)
    half = 4.302653 * 10.0 / math.sqrt(3)
    assert kind == "t" and lo == pytest.approx(80 - half, abs=1e-4)
    assert hi == 100.0  # 80 + 24.8 clipped to the metric's bound
    assert seed_band(np.array([1.0, 2.0, 9.0]))[0] == 0.0  # non-negative metrics: clipped at 0
    assert seed_band(np.array([60.0, 75.0])) == (60.0, 75.0, "range")
    lo1, hi1, kind1 = seed_band(np.array([50.0]))
    assert math.isnan(lo1) and math.isnan(hi1) and kind1 == ""


def test_primary_verdicts_come_first(report: Path):
    """The pre-registered verdicts open the report (table + CSV + figure); the per-cell claims
    are its appendix."""
    md = (report / "report.md").read_text()
    heads = [ln for ln in md.splitlines() if ln.startswith("## ")]
    # the paper's grid: its pre-registered verdicts open the report, the cells close it
    assert heads[1] == "## The paper's claims: pre-registered verdicts"
    assert heads[-1] == "## Appendix: the paper's claims cell by cell"
    rows = pd.read_csv(report / "tables" / "claims_primary.csv")
    # 2 seeds a side of Const vel and GST (ORCA): 1a over those two strata, interim
    a = rows.set_index("id").loc["1a"]
    assert a["strata"].count("2/2") == 2 and not a["complete"]
    assert a["verdict"] in ("reproduced", "not reproduced", "equivalent", "unclear")
    assert {"estimate", "lo", "hi", "p", "p_holm", "margin", "verdict"} <= set(rows.columns)
    assert (report / "figures" / "claims_primary.png").stat().st_size > 0
    assert "**Interim**" in md
