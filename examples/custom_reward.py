"""Add a reward term and train with it: a heading penalty on top of TGRF.

``r_heading = -heading_weight * (1 - cos a)`` on running steps, ``a`` the angle between the
robot's velocity and the direction to its goal (0 when standing). One registered function, one
config entry (``extra_terms`` + ``term_params``); the term is logged like the built-in ones
(``r_heading_per_step`` in progress.csv).

    python examples/custom_reward.py             # the cpu preset: a real run (about an hour)
    python examples/custom_reward.py --smoke     # seconds: the wiring only

The same term in a Hydra grid (this file imported as a plugin in every process); it also
registers the reward preset ``tgrf_heading`` (TGRF + this term), an option with no YAML:

    PYTHONPATH=examples python -m crowdrl.run -m plugins=[custom_reward] \\
        reward=tgrf,tgrf_heading seed=0,1,2

``examples/compare_rewards.py`` runs that grid and compares it with TGRF (``crowdrl-report
--baseline reward=tgrf``).
"""

from __future__ import annotations

import argparse
import contextlib
import tempfile
from dataclasses import replace

import torch

from crowdrl.evaluate import evaluate
from crowdrl.policy import load
from crowdrl.rewards import PRESETS, register_term
from crowdrl.train import RunSpec, preset, train


@register_term("r_heading", when="running")
def r_heading(state, reward):
    """Penalty for moving away from the goal direction (0 when standing still)."""
    to_goal = state["robot_goal"] - state["robot_pos"]
    vel = state["robot_vel"]
    norm = torch.linalg.vector_norm(to_goal, dim=-1) * torch.linalg.vector_norm(vel, dim=-1)
    cos = torch.where(norm > 0, (to_goal * vel).sum(-1) / norm.clamp_min(1e-12),
                      torch.ones_like(norm))
    return -reward.config.term_params["heading_weight"] * (1.0 - cos)


# TGRF + r_heading as a reward preset: `reward=tgrf_heading` in a grid, no YAML needed
PRESETS["tgrf_heading"] = replace(PRESETS["tgrf"], extra_terms=["r_heading"],
                                  term_params={"heading_weight": 0.05},
                                  provenance="examples/custom_reward.py: TGRF + r_heading")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--smoke", action="store_true", help="a seconds-long budget (tests)")
    ap.add_argument("--out", default=None,
                    help="run directory to keep (default: a temporary one, removed at the end)")
    ap.add_argument("--weight", type=float, default=0.05, help="heading_weight")
    args = ap.parse_args()
    cfg = preset("smoke" if args.smoke else "cpu", progress=not args.smoke)
    with contextlib.ExitStack() as stack:  # no --out: a temporary folder, removed at the end
        out = args.out or stack.enter_context(tempfile.TemporaryDirectory(prefix="heading-"))
        run(args, cfg, out)


def run(args: argparse.Namespace, cfg, out: str) -> None:
    spec = RunSpec(method="constvel", reward="tgrf", seed=0, plugins=["custom_reward"],
                   reward_overrides={"extra_terms": ["r_heading"],
                                     "term_params": {"heading_weight": args.weight}})
    train(spec, cfg, out)
    policy = load(out)  # brings the plugin back from the saved spec, in any process
    res = evaluate(policy.step, policy.make_env, num_cases=10 if args.smoke else 500,
                   batch_size=10 if args.smoke else 100, progress=False)
    terms = res.summary.get("reward_terms", {})
    print(f"tgrf + r_heading: SR {res.summary['SR']:.3f} on {res.summary['num_cases']} test "
          f"cases, r_heading per episode {terms.get('r_heading', float('nan')):.4f} (run in {out})")


if __name__ == "__main__":
    main()
