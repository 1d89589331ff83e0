"""GST's r_pred on the start state of the next episode (audit 1.7, docs/rewards.md §3).

The reference's GST wrapper scores r_pred of a done step on the auto-reset start of the next
episode. This measures that r_pred on ``--batch x len(--steps)`` fresh starts: after ``s``
goal-seeking steps all envs are reset, and r_pred (r_col -10) is computed

- with the history cleared at the reset (crowdrl; the reference's tests), and
- with the reference's training history, leaked across the reset: the old episode's last 4
  frames plus the new start frame, with crowdrl's weights and (from ``tests/data``)
  the reference's CN++ ``_rand`` weights with its input-mask quirk.

    python benchmarks/gst_reset_rpred.py --clearance 0.5    # the TGRF config (0.25: CN++)
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

import torch
from tensordict import TensorDict

from crowdrl.envs import CrowdNavEnv
from crowdrl.predict.gst import GST
from crowdrl.predict.gst_io import load_npz_state_dict
from crowdrl.predict.gst_predictor import GSTPredictor, make_gst_predictor
from crowdrl.rewards import r_pred
from crowdrl.sim.heuristics import goal_seeking_action
from crowdrl.sim.sensing import visibility

REPO = Path(__file__).resolve().parents[1]
FIXTURES = Path(os.environ.get("CROWDRL_FIXTURES", REPO / "tests" / "data"))
REFERENCE_WEIGHTS = FIXTURES / "gst_weights_rand.npz"  # CN++'s original GST (tests' fixtures)


def predictors() -> dict[str, GSTPredictor]:
    """The GSTs to score the leaked history with."""
    out = {"crowdrl gst_orca": make_gst_predictor(humans="orca"),
           "crowdrl gst_orca, mask quirk": make_gst_predictor(humans="orca", mask_quirk=True)}
    if REFERENCE_WEIGHTS.exists():
        ref = GST()
        ref.load_state_dict(load_npz_state_dict(REFERENCE_WEIGHTS))
        out["reference _rand, mask quirk"] = GSTPredictor(ref.eval(), mask_quirk=True)
    return out


def closest(robot: torch.Tensor, pred: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """[B] distance of the closest valid prediction to the robot (inf without one)."""
    d = (pred - robot[:, None, None]).norm(dim=-1)
    return torch.where(mask[:, :, None], d, torch.full_like(d, float("inf"))).flatten(1).amin(1)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=100)
    parser.add_argument("--steps", type=int, nargs="+", default=[4, 10, 30, 80])
    parser.add_argument("--clearance", type=float, default=0.5)
    args = parser.parse_args()
    gsts = predictors()
    rows: dict[str, list[tuple[torch.Tensor, torch.Tensor]]] = {"history cleared": []}
    rows.update({f"history leaked, {name}": [] for name in gsts})
    for seed, steps in enumerate(args.steps):
        env = CrowdNavEnv(args.batch, predictor="gst", reward="tgrf", seed=seed,
                          spawn_clearance=args.clearance)
        td = env.reset()
        for _ in range(steps):
            td.set("action", goal_seeking_action(td))
            td = env.step(td)["next"]
        old_pos, old_vis = env.state["pos_hist"].clone(), env.state["vis_hist"].clone()
        env.reset()
        s = env.state
        rows["history cleared"].append(
            (r_pred(s["robot_pos"], s["pred_pos"], s["pred_mask"], r_col=-10.0),
             closest(s["robot_pos"], s["pred_pos"], s["pred_mask"])))
        vis = visibility(s, env.cfg)
        hist = TensorDict({
            "visible_masks": vis,
            "human_pos_history": torch.cat([old_pos[:, 1:], s["human_pos"][:, None]], 1),
            "human_visible_history": torch.cat([old_vis[:, 1:], vis[:, None]], 1),
        }, batch_size=[args.batch])
        for name, gst in gsts.items():
            out = gst(hist.clone())
            mask = out["pred_mask"] & vis
            rows[f"history leaked, {name}"].append(
                (r_pred(s["robot_pos"], out["pred_pos"], mask, r_col=-10.0),
                 closest(s["robot_pos"], out["pred_pos"], mask)))
    print(f"clearance {args.clearance} m, {args.batch * len(args.steps)} resets, hit radius 0.6 m")
    for name, parts in rows.items():
        value = torch.cat([v for v, _ in parts])
        dist = torch.cat([d for _, d in parts])
        near = dist[torch.isfinite(dist)]
        print(f"{name:46s} non-zero {(value != 0).float().mean().item():.4f}  "
              f"min {value.min().item():+.4f}  mean {value.mean().item():+.5f}  closest "
              f"{near.min().item() if near.numel() else float('inf'):.3f} m")


if __name__ == "__main__":
    main()
