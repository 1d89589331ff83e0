"""crowdrl.docfigures.tuning: the preset-candidate table (first hit, finals) and its figure."""

from __future__ import annotations

import math
from pathlib import Path

import pandas as pd

from crowdrl.docfigures.tuning import plot, summarize


def _run(root: Path, seed: int, val_sr: list[float], test_sr: list[float] | None) -> None:
    d = root / f"constvel-tgrf-orca-s{seed}"
    d.mkdir(parents=True)
    frames = [100 * (i + 1) for i in range(len(val_sr))]
    pd.DataFrame({"frames": frames, "SR": val_sr, "wall_s": [60.0 * f / 100 for f in frames]}
                 ).to_csv(d / "curve.csv", index=False)
    pd.DataFrame({"env_steps_per_s": [10.0, 30.0, 20.0]}).to_csv(d / "progress.csv", index=False)
    if test_sr is not None:
        pd.DataFrame({"frames": [200 * (i + 1) for i in range(len(test_sr))], "SR": test_sr}
                     ).to_csv(d / "checkpoint_evals.csv", index=False)


def test_summary_first_hit_and_finals(tmp_path: Path):
    a = tmp_path / "cand_a"
    _run(a, 0, [0.1, 0.86, 0.8, 0.9], [0.5, 0.87])
    _run(a, 1, [0.1, 0.2, 0.3, 0.4], None)
    t = summarize([a], 0.85).set_index("seed")
    assert t.loc[0, "val_steps_to_target"] == 200 and t.loc[0, "val_minutes_to_target"] == 2.0
    assert t.loc[0, "val_final_SR"] == 0.9
    assert math.isclose(t.loc[0, "val_last3_SR"], (0.86 + 0.8 + 0.9) / 3)
    assert t.loc[0, "test_steps_to_target"] == 400 and t.loc[0, "test_final_SR"] == 0.87
    assert t.loc[0, "env_steps_per_s"] == 20.0 and t.loc[0, "wall_minutes"] == 4.0
    assert math.isnan(t.loc[1, "val_steps_to_target"]) and math.isnan(t.loc[1, "test_final_SR"])
    assert plot([a], 0.85, tmp_path / "f.png").stat().st_size > 0


def test_time_to_sr_table_and_figure(tmp_path: Path) -> None:
    """docfigures.time_to_sr: one row per seed (a seed that never reached the target reads
    'never'), the benchmark's median, and a figure file."""
    from crowdrl.docfigures.time_to_sr import plot as plot_tts
    from crowdrl.docfigures.time_to_sr import table

    curve = [{"update": 50, "frames": 192000, "wall_s": 60.0, "SR": 0.5, "CR": 0.3, "TR": 0.2},
             {"update": 100, "frames": 384000, "wall_s": 150.0, "SR": 0.9, "CR": 0.1, "TR": 0.0}]
    doc = {"target_sr": 0.85, "median_minutes_to_sr": 2.5, "all_final_sr_at_target": False,
           "method": "constvel", "humans": "orca", "cpu": "X", "threads": 2, "num_cases": 500,
           "cases": "test",
           "runs": [{"seed": 0, "minutes_to_sr": 2.5, "env_steps_to_sr": 384000,
                     "final_sr": 0.9, "env_steps_per_s": 4000.0, "curve": curve},
                    {"seed": 1, "minutes_to_sr": None, "env_steps_to_sr": None,
                     "final_sr": 0.5, "env_steps_per_s": 3900.0, "curve": curve[:1]}]}
    lines = table(doc).splitlines()
    assert lines[2] == "| 0 | 2.5 | 0.38 M | 0.900 | 4,000 |"
    assert lines[3].startswith("| 1 | never | never | 0.500 |")
    assert "**2.5**" in lines[4] and "False" in lines[4]
    out = plot_tts(doc, tmp_path / "f.png")
    assert out.stat().st_size > 1000


def _arm_run(root: Path, reward: str, seed: int, val_sr: list[float]) -> None:
    d = root / f"constvel-{reward}-orca-s{seed}"
    d.mkdir(parents=True)
    frames = [100 * (i + 1) for i in range(len(val_sr))]
    pd.DataFrame({"frames": frames, "SR": val_sr}).to_csv(d / "curve.csv", index=False)
    pd.DataFrame({"env_steps_per_s": [10.0]}).to_csv(d / "progress.csv", index=False)
    (d / "COMPLETE").write_text("{}")


def test_select_applies_the_rule_per_arm(tmp_path: Path):
    from crowdrl.docfigures.tuning import select

    slow, fast = tmp_path / "lr5e-4_lin_e5", tmp_path / "lr1e-3_lin_e5"
    for s in range(3):
        # tgrf: both qualify; lr5e-4 hits 0.85 first (200 vs 300 env-steps): it wins
        _arm_run(slow, "tgrf", s, [0.5, 0.86, 0.9, 0.9, 0.9])
        _arm_run(fast, "tgrf", s, [0.5, 0.6, 0.86, 0.9, 0.9])
        # liu: neither qualifies (one seed ends below 0.85): the higher mean final SR wins
        _arm_run(slow, "liu", s, [0.5, 0.6, 0.7, 0.7, 0.7])
        _arm_run(fast, "liu", s, [0.5, 0.6, 0.9, 0.9, 0.9] if s else [0.5, 0.6, 0.8, 0.8, 0.8])
        # liu_fork: a tie on every count goes to the preset (lr1e-3)
        _arm_run(slow, "liu_fork", s, [0.9] * 5)
        _arm_run(fast, "liu_fork", s, [0.9] * 5)
    sel = select(summarize([slow, fast], 0.85), 0.85)
    best = sel[sel["best"]].set_index("arm")["candidate"].to_dict()
    assert best == {"tgrf": "lr5e-4_lin_e5", "liu": "lr1e-3_lin_e5", "liu_fork": "lr1e-3_lin_e5"}
    assert not sel.set_index(["arm", "candidate"]).loc[("liu", "lr1e-3_lin_e5"), "qualifies"]
    assert sel["complete"].all()
    (slow / "constvel-tgrf-orca-s2" / "COMPLETE").unlink()  # a run still going: no winner
    sel = select(summarize([slow, fast], 0.85), 0.85)
    assert not sel[sel["arm"] == "tgrf"]["best"].any()
    assert not sel[sel["arm"] == "tgrf"]["complete"].any()
