"""Every script in examples/ runs (at a smoke budget where it trains)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from crowdrl.policy import list_pretrained

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"


def _run(cmd: list[str], **env: str) -> str:
    out = subprocess.run(cmd, cwd=ROOT, env={**os.environ, **env}, capture_output=True,
                         text=True, timeout=900)
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-3000:]
    return out.stdout


def test_every_example_has_a_test():
    tested = {"compare_rewards.py", "custom_predictor.py", "custom_reward.py",
              "gym_pretrained.py", "slurm_grid.sh"}
    assert {p.name for p in EXAMPLES.iterdir() if p.suffix in (".py", ".sh")} == tested


def test_custom_predictor(tmp_path):
    out = _run([sys.executable, str(EXAMPLES / "custom_predictor.py"), "--smoke",
                "--out", str(tmp_path / "run")])
    assert "dampedvel: SR" in out and (tmp_path / "run" / "model.pt").exists()


def test_custom_reward(tmp_path):
    run = tmp_path / "run"
    out = _run([sys.executable, str(EXAMPLES / "custom_reward.py"), "--smoke", "--out", str(run)])
    assert "tgrf + r_heading: SR" in out and (run / "model.pt").exists()
    assert "r_heading_per_step" in (run / "progress.csv").read_text().splitlines()[0]
    # another process: the saved spec's plugins bring the term back
    check = ("import sys; from crowdrl.policy import load; "
             "print(load(sys.argv[1]).make_env(2).base_env.reward_fn.term_names[-1])")
    assert _run([sys.executable, "-c", check, str(run)],
                PYTHONPATH=str(EXAMPLES)).strip() == "r_heading"


def test_custom_reward_term_closed_form():
    import importlib.util

    import torch

    from crowdrl.rewards import RewardConfig, RewardFunction, step_state

    spec = importlib.util.spec_from_file_location("custom_reward", EXAMPLES / "custom_reward.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules["custom_reward"] = mod
    spec.loader.exec_module(mod)
    cfg = RewardConfig(extra_terms=["r_heading"], term_params={"heading_weight": 0.05})
    fn = RewardFunction(cfg, has_predictions=False, kinematics="holonomic", dt=0.25)
    vel = torch.tensor([[1.0, 0.0], [0.0, -1.0], [0.0, 0.0], [0.0, 2.0], [0.0, -1.0]])
    n = len(vel)
    out = fn(step_state(outcome=torch.tensor([0, 0, 0, 0, 2]), d_min=torch.ones(n),
                        goal_dist=torch.ones(n), potential=torch.ones(n),
                        robot_pos=torch.zeros(n, 2), robot_vel=vel,
                        robot_goal=torch.tensor([[0.0, 1.0]]).expand(n, 2)))
    # 90 degrees off: -w; backwards: -2w; standing or straight at the goal: 0; goal step: 0
    torch.testing.assert_close(out.terms["r_heading"], torch.tensor([-0.05, -0.1, 0, 0, 0]))


def test_gym_pretrained():
    name = list_pretrained()[0]
    out = _run([sys.executable, str(EXAMPLES / "gym_pretrained.py"), "--policy", name,
                "--cases", "2"])
    assert out.count("case ") == 2 and f"{name}: " in out


def test_slurm_grid_locally(tmp_path):
    _run(["bash", str(EXAMPLES / "slurm_grid.sh"), "hydra.launcher.timeout_min=10",
          "method=constvel", "reward=tgrf", "seed=0", "train=smoke", "eval.num_cases=4",
          "eval.batch_size=4", "train.threads=1", f"results_dir={tmp_path}"],
         LAUNCHER="submitit_local")
    run = tmp_path / "table1" / "constvel-tgrf-orca-s0"
    assert (run / "COMPLETE").exists() and (run / "eval.json").exists()


def test_compare_rewards_grid_and_baseline_report(tmp_path):
    """The researcher's workflow: own reward term in a grid (no YAML), --baseline report."""
    import pandas as pd

    out = _run([sys.executable, str(EXAMPLES / "compare_rewards.py"), "--smoke",
                "--out", str(tmp_path / "res")])
    assert "Δ SR % [95% CI]" in out and "tgrf_heading" in out
    tables = tmp_path / "res" / "compare" / "report" / "tables"
    cmp = pd.read_csv(tables / "comparison.csv")
    sr = cmp[cmp["metric"] == "SR"]
    assert sr["reward"].tolist() == ["tgrf_heading"] and sr["n"].tolist() == [2]
    assert "r_heading_per_step" in pd.read_csv(tables / "reward_balance.csv").columns
    md = (tmp_path / "res" / "compare" / "report" / "report.md").read_text()
    assert "Table I" not in md and "The paper's claims" not in md
    assert "Const vel + HH Attn" in md  # crowdrl-report's paper names (experiment.report)


def test_examples_leave_no_temporary_folder(tmp_path):
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    out = _run([sys.executable, str(EXAMPLES / "custom_predictor.py"), "--smoke"],
               TMPDIR=str(tmp))
    assert "removed" in out and not list(tmp.glob("dampedvel-*"))
