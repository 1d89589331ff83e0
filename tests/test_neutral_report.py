"""The neutral crowdrl-report of a researcher's own runs: group summaries, --baseline
comparisons (the analysis plan's Welch and P(improvement)), every logged reward term, and the
paper's part only for the paper's grid or --paper (synthetic run folders, no training)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml

from crowdrl.report import neutral as N
from crowdrl.report import stats as S
from crowdrl.report.cli import build_report, main

pytestmark = pytest.mark.usefixtures("paper_names")  # the paper's method keys and labels

# SR of seeds 0, 1, 2 per (method, reward): "mine" is a plugin reward
SR = {("constvel", "tgrf"): (0.80, 0.84, 0.82), ("constvel", "mine"): (0.90, 0.88, 0.86),
      ("gst", "tgrf"): (0.70, 0.72, 0.74), ("gst", "mine"): (0.70, 0.60, 0.65)}


def write_run(root: Path, sweep: str, method: str, reward: str, seed: int, sr: float) -> Path:
    """A finished run folder as crowdrl.run writes it (the files the report reads)."""
    d = root / sweep / f"{method}-{reward}-orca-s{seed}"
    d.mkdir(parents=True)
    cfg = {"method": {"name": method, "velocity": "previous", "gst_weights": "orca"},
           "reward": {"name": reward, "is_reconstruction": False},
           "humans": {"model": "orca"}, "env": {"num_humans": 20},
           "train": {"total_env_steps": 3000, "num_envs": 10, "rollout_len": 30},
           "eval": {"num_cases": 50}, "seed": seed, "sweep": sweep}
    (d / "config.yaml").write_text(yaml.safe_dump(cfg))
    (d / "eval.json").write_text(json.dumps(
        {"schema_version": 1, "num_cases": 50, "SR": sr, "CR": 1 - sr, "TR": 0.0,
         "NT": 12.0 + seed, "PL": 20.0, "ITR": 5.0 * (1 - sr), "metrics": {}}))
    upd = np.array([5, 10])
    pd.DataFrame({"update": upd, "frames": upd * 300, "cases": 50, "SR": [sr / 2, sr],
                  "CR": 0.1, "TR": 0.0, "NT": 12.0, "PL": 20.0, "PL_ref": 24.0, "ITR": 1.0,
                  "SD": 0.4}).to_csv(d / "checkpoint_evals.csv", index=False)
    prog = {"update": upd, "frames": upd * 300, "episodes": upd, "r_disc_per_step": -0.01,
            "r_pot_per_step": 0.05, "r_pred_per_step": 0.0}
    if reward == "mine":
        prog["r_mine_per_step"] = -0.03
    pd.DataFrame(prog).to_csv(d / "progress.csv", index=False)
    (d / "COMPLETE").write_text(json.dumps({"run": d.name}))
    return d


@pytest.fixture(scope="module")
def own(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("own") / "results"
    for (method, reward), srs in SR.items():
        for seed, sr in enumerate(srs):
            write_run(root, "mine_vs_tgrf", method, reward, seed, sr)
    return root


@pytest.fixture(scope="module")
def own_report(own: Path) -> Path:
    return build_report(own, figures=False, baseline="reward=tgrf")


def test_own_runs_get_a_neutral_report(own_report: Path):
    md = (own_report / "report.md").read_text()
    assert "## Summary per group" in md and "## Comparison against the baseline" in md
    for paper in ("Table I", "The paper's claims", "With TGRF (Ours)", "Fig. 8",
                  "P(TGRF"):
        assert paper not in md, paper
    table = pd.read_csv(own_report / "tables" / "summary.csv")
    row = table[(table["method"] == "constvel") & (table["reward"] == "mine")].iloc[0]
    assert row["n_seeds"] == 3 and row["seeds"] == "0 1 2"
    sr = 100 * np.array(SR[("constvel", "mine")])
    assert row["SR_mean"] == pytest.approx(sr.mean())
    assert (row["SR_lo"], row["SR_hi"]) == pytest.approx(S.t_ci(sr))
    assert row["SR_iqm"] == pytest.approx(S.iqm(sr))
    assert (own_report / "figures" / "curves_sr.csv").exists()


def test_baseline_comparison_is_the_plans_welch_and_poi(own_report: Path):
    cmp = pd.read_csv(own_report / "tables" / "comparison.csv")
    sr = cmp[cmp["metric"] == "SR"].set_index("method")
    assert set(sr["reward"]) == {"mine"}  # the baseline is never compared with itself
    a, b = (100 * np.array(SR[("constvel", r)]) for r in ("mine", "tgrf"))
    w = S.stratified_welch([(a, b)])
    one = sr.loc["constvel"]
    assert one["diff"] == pytest.approx(a.mean() - b.mean())
    assert (one["lo"], one["hi"], one["p"]) == pytest.approx((w["lo"], w["hi"], w["p"]))
    assert one["poi"] == pytest.approx(S.probability_of_improvement(a, b)) and one["poi"] > 0.9
    # the pooled row: method-stratified Welch over both methods
    pooled = sr.loc["all"]
    g = [(100 * np.array(SR[(m, "mine")]), 100 * np.array(SR[(m, "tgrf")]))
         for m in ("constvel", "gst")]
    assert pooled["stratum"] == "all 2"
    assert pooled["diff"] == pytest.approx(S.stratified_welch(g)["estimate"])
    # lower is better for CR: P(better) is signed
    cr = cmp[(cmp["metric"] == "CR") & (cmp["method"] == "constvel")].iloc[0]
    assert cr["diff"] < 0 and cr["poi"] > 0.9


def test_paper_part_only_for_the_paper_grid_or_paper_flag(own: Path, tmp_path: Path):
    forced = build_report(own, tmp_path / "forced", figures=False, paper=True)
    md = (forced / "report.md").read_text()
    assert "# The paper's tables, claims and Fig. 8" in md and "Table I" in md
    root = tmp_path / "grid"
    for seed in (0, 1):
        write_run(root, "table1", "constvel", "tgrf", seed, 0.8)
    auto = (build_report(root, figures=False) / "report.md").read_text()
    assert "# The paper's tables, claims and Fig. 8" in auto
    off = (build_report(root, tmp_path / "off", figures=False, paper=False) / "report.md")
    assert "The paper's tables" not in off.read_text()


def test_every_logged_reward_term_is_in_the_balance(own_report: Path, own: Path):
    bal = pd.read_csv(own_report / "tables" / "reward_balance.csv")
    assert {"r_disc_per_step", "r_pot_per_step", "r_mine_per_step"} <= set(bal.columns)
    mine = bal[bal["reward"] == "mine"]
    assert mine["r_mine_per_step"].tolist() == pytest.approx([-0.03, -0.03])
    from crowdrl.report.collect import collect_runs, progress_frame

    fig = N.balance_figure(progress_frame(collect_runs(own)), "t")
    labels = {line.get_label() for ax in fig.axes for line in ax.get_lines()}
    assert {"r_disc", "r_pot", "r_mine"} <= labels


def test_cli_baseline_and_bad_input(own: Path, tmp_path: Path,
                                    capsys: pytest.CaptureFixture[str]):
    out = tmp_path / "out"
    assert main([str(own), "--out", str(out), "--no-figures", "--baseline", "reward=tgrf"]) == 0
    printed = capsys.readouterr().out
    assert "Against the baseline reward = tgrf" in printed and "Δ SR %" in printed
    with pytest.raises(SystemExit, match="unknown key 'rewrd'; valid: sweep, humans"):
        main([str(own), "--out", str(out), "--baseline", "rewrd=tgrf"])
    with pytest.raises(SystemExit, match=r"no complete run has it; found \{'reward': "):
        main([str(own), "--out", str(out), "--baseline", "reward=liu"])


def test_empty_or_wrong_folder_exits_non_zero(tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]):
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main([str(empty), "--no-figures"]) == 1
    err = capsys.readouterr().err
    assert "nothing to report" in err and "it is empty" in err
    wrong = tmp_path / "wrong"
    (wrong / "src").mkdir(parents=True)
    (wrong / "notes.txt").write_text("x")
    assert main([str(wrong), "--no-figures"]) == 1
    assert "it holds notes.txt, src" in capsys.readouterr().err
    partial = tmp_path / "partial"
    (write_run(partial, "s", "constvel", "tgrf", 0, 0.5) / "COMPLETE").unlink()
    assert main([str(partial), "--no-figures"]) == 1
    assert "1 run folder(s), none complete (1 partial" in capsys.readouterr().err
