"""crowdrl.report.grids: runs' eval grids stacked, and the cross-evaluation of
docs/analysis-plan.md section 3 against closed forms (synthetic run folders, no training)."""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml

from crowdrl.report import grids as G
from crowdrl.report.cli import build_report

pytestmark = pytest.mark.usefixtures("paper_names")  # the paper's method keys and labels

SCENARIOS = ("circle_crossing", "parallel_traffic")
# test SR (under ORCA, under SF) per (reward, training model): the test model matters (a
# 20-point drop under SF for ORCA-trained runs), the training model's main effect is 0
TEST_MATTERS = {("tgrf", "orca"): (0.90, 0.70), ("tgrf", "sf"): (0.80, 0.80),
                ("liu", "orca"): (0.80, 0.60), ("liu", "sf"): (0.70, 0.70)}


def write_grid_run(root: Path, reward: str, humans: str, seed: int,
                   sr: dict[str, float], noise: float = 0.0) -> Path:
    """A finished run folder with a grid.csv (test humans x scenario x robot visibility)."""
    d = root / "runs" / f"constvel-{reward}-{humans}-s{seed}"
    d.mkdir(parents=True)
    cfg = {"method": {"name": "constvel", "velocity": "previous", "gst_weights": "orca"},
           "reward": {"name": reward, "is_reconstruction": False},
           "humans": {"model": humans}, "env": {"num_humans": 20},
           "train": {"total_env_steps": 3000, "num_envs": 10, "rollout_len": 30},
           "eval": {"num_cases": 50}, "seed": seed, "sweep": "runs"}
    (d / "config.yaml").write_text(yaml.safe_dump(cfg))
    (d / "eval.json").write_text(json.dumps(
        {"schema_version": 1, "num_cases": 50, "SR": sr["orca"], "CR": 0.1, "TR": 0.0,
         "NT": 12.0, "PL": 20.0, "ITR": 1.0, "metrics": {}}))
    (d / "COMPLETE").write_text(json.dumps({"run": d.name}))
    rng = np.random.default_rng(seed + 10 * len(reward) + 100 * len(humans))
    rows = []
    for test, sc, vis in itertools.product(("orca", "sf"), SCENARIOS, (False, True)):
        base = sr[test] - (0.3 if sc != "circle_crossing" else 0.0)
        rows.append({"humans": test, "scenario": sc, "env.robot_visible": vis,
                     "SR": base + noise * rng.uniform(-1, 1), "SR_lo": 0.0, "SR_hi": 1.0,
                     "CR": 0.1, "num_cases": 50,
                     "human_delay": 0.4 * vis, "human_extra_path": 0.1 * vis,
                     "human_closest": 1.0})
    pd.DataFrame(rows).to_csv(d / "grid.csv", index=False)
    return d


def _root(tmp_path: Path, table: dict, seeds=(20, 21, 22), noise: float = 0.0) -> Path:
    root = tmp_path / "cross"
    for (w, h), (so, ss) in table.items():
        for s in seeds:
            write_grid_run(root, w, h, s, {"orca": so, "sf": ss}, noise)
    return root


def _frame(root: Path) -> pd.DataFrame:
    from crowdrl.report.collect import collect_runs

    return G.grid_frame(collect_runs(root))


def test_grid_frame_is_one_row_per_run_and_cell(tmp_path: Path):
    f = _frame(_root(tmp_path, TEST_MATTERS))
    assert len(f) == 12 * 8 and f["run"].nunique() == 12
    assert list(f.columns[:7]) == ["run", "method", "reward", "humans", "seed", G.TEST_HUMANS,
                                   "scenario"]
    assert G.is_cross_design(f)
    assert not G.is_cross_design(f[f["humans"] == "orca"])


def test_effects_closed_form_and_the_verdict_on_the_primary_setting(tmp_path: Path):
    e = G.cross_effects(_frame(_root(tmp_path, TEST_MATTERS)), n_boot=500)
    assert len(e) == 4  # scenario x visibility
    p = e[e["primary"]].iloc[0]
    assert (p["scenario"], bool(p["env.robot_visible"])) == ("circle_crossing", False)
    # E_test: ORCA-trained lose 20 points under SF, SF-trained 0 -> 10; E_train 0; M: 10
    for name, want in (("E_test", 10.0), ("E_train", 0.0), ("M", 10.0), ("D", -10.0)):
        assert p[name] == pytest.approx(want)
        assert p[f"{name}_lo"] == pytest.approx(want) and p[f"{name}_hi"] == pytest.approx(want)
    assert p["verdict"] == G.TEST_MORE and not p["interim"] and p["runs"] == 12
    assert (e.loc[~e["primary"], "verdict"] == "").all()


def test_training_model_dominates_and_noise_gives_intervals(tmp_path: Path):
    train = {("tgrf", "orca"): (0.9, 0.9), ("tgrf", "sf"): (0.5, 0.5),
             ("liu", "orca"): (0.8, 0.8), ("liu", "sf"): (0.4, 0.4)}
    f = _frame(_root(tmp_path, train, noise=0.02))
    e = G.cross_effects(f, n_boot=2000)
    p = e[e["primary"]].iloc[0]
    assert p["E_train"] == pytest.approx(40.0, abs=3.0)
    assert p["E_train_lo"] < p["E_train"] < p["E_train_hi"]
    assert p["verdict"] == G.TRAIN_MORE
    again = G.cross_effects(f, n_boot=2000)  # the bootstrap's generator is seeded
    pd.testing.assert_frame_equal(e, again)


def test_a_missing_seed_is_interim_and_overlap_is_neither(tmp_path: Path):
    same = {k: (0.8, 0.8) for k in TEST_MATTERS}
    e = G.cross_effects(_frame(_root(tmp_path, same, seeds=(20, 21), noise=0.05)), n_boot=500)
    p = e[e["primary"]].iloc[0]
    assert p["interim"] and p["verdict"] == G.NEITHER
    assert p["D_lo"] < 0 < p["D_hi"]


def test_reward_differences_and_human_costs(tmp_path: Path):
    f = _frame(_root(tmp_path, TEST_MATTERS))
    d = G.reward_differences(f)
    row = d[(d["humans"] == "orca") & (d[G.TEST_HUMANS] == "sf")
            & (d["scenario"] == "circle_crossing") & ~d["env.robot_visible"]].iloc[0]
    assert row["delta"] == pytest.approx(10.0) and row["n_a"] == row["n_b"] == 3
    c = G.human_cost_table(f)
    assert len(c) == 2 * 2 * 2 * 2
    np.testing.assert_allclose(c["human_delay_mean"], 0.4)


def test_the_report_shows_the_cross_evaluation(tmp_path: Path):
    root = _root(tmp_path, TEST_MATTERS)
    out = build_report(root, figures=True)
    md = (out / "report.md").read_text()
    assert "## Evaluation grids (`eval.grid`)" in md
    assert "Trained with one crowd, tested with another" in md
    assert f"**{G.TEST_MORE}**" in md
    assert len(pd.read_csv(out / "tables" / "cross_eval.csv")) == 96
    assert (out / "figures" / "cross_eval_sr.png").exists()
    assert (out / "tables" / "grid_human_costs.csv").exists()
