"""Held-out accuracy of the trajectory predictors: ADE / FDE of const_vel and the shipped GST.

    python -m crowdrl.predict.accuracy --humans orca --episodes 500 --json results/pred_orca.json

Test-phase episodes (``phase="test"``, reset with ``case_id`` 0..E-1: not the training stream),
the robot driven by :func:`crowdrl.predict.collect.dodging_action` at a per-case speed. At every
frame t of an episode with 5 future frames, the predictors get exactly what the env would give
them (the last 5 positions and visibilities, frames before the episode unseen, no teleport
knowledge; for the reference's const_vel rule each human's last-seen velocity before t, see
:func:`previous_velocities`). Both const_vel rules are scored: ``const_vel``
(``velocity="previous"``, the reference's rule and the default) and ``const_vel_latest``.
A human is scored if it has a valid prediction (seen at t-1 and t), did not respawn between
t-1 and t, and does not respawn in the next 5 steps; errors are against its true future
positions (metres), ADE over the 5 steps, FDE at the 5th, averaged over scored (window, human).
``steady`` repeats them on the scored humans whose next 5 steps have no random goal change (which
no predictor can foresee); ``paired`` (``paired_latest``) is GST minus ``const_vel``
(``const_vel_latest``) of the per-episode means with a 95% confidence half-width over episodes.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict
from torch import Tensor
from tqdm import tqdm

from crowdrl.predict.base import (
    HISTORY_STEPS,
    PRED_STEPS,
    ConstVelPredictor,
    seen_velocity_step,
)
from crowdrl.predict.collect import (
    SPEED_RANGE,
    WindowDataset,
    Windows,
    compact_humans,
    dodging_action,
    git_commit,
    goal_changes,
    teleports,
)
from crowdrl.predict.gst_data import build_rel_mask, observed_displacements, predict_positions
from crowdrl.predict.gst_io import load_gst, read_gst_checkpoint
from crowdrl.predict.gst_loss import gst_nll_loss
from crowdrl.predict.gst_predictor import gst_weights_path

RESULT_KEYS = ("const_vel", "const_vel_latest", "gst", "humans", "episodes", "windows")
CV_RULES = {"cv": "previous", "cvl": "latest"}  # accumulator prefix -> ConstVelPredictor velocity


def case_speed(cases: Tensor, lo: float = SPEED_RANGE[0], hi: float = SPEED_RANGE[1]) -> Tensor:
    """Deterministic per-case robot speed factor in [lo, hi) (golden-ratio sequence)."""
    return lo + (hi - lo) * torch.frac(cases.double() * 0.6180339887498949).float()


@torch.no_grad()
def record_test_episodes(humans: str, cases: Tensor, max_steps: int | None = None,
                         **env_kwargs: Any) -> dict[str, Tensor]:
    """Run test cases to their end; same layout as :func:`crowdrl.predict.collect.collect`,
    terminal frames included, frames after an env's episode marked ``episode = -1``."""
    from crowdrl.envs import CrowdNavEnv

    b = len(cases)
    env = CrowdNavEnv(b, humans=humans, predictor=None, phase="test", **env_kwargs)
    td = env.reset(TensorDict({"case_id": cases.clone()}, batch_size=[b]))
    speed = case_speed(cases)
    limit = max_steps if max_steps is not None else int(env.cfg.time_limit / env.cfg.dt) + 1
    live = torch.ones(b, dtype=torch.bool)
    pos, rad = td["human_pos"].float().clone(), td["human_radius"].clone()
    none = torch.zeros_like(td["visible_masks"])
    rec = {"pos": [pos], "visible": [td["visible_masks"].clone()], "teleport": [none],
           "goal_change": [none], "episode": [torch.zeros(b, dtype=torch.int32)],
           "vel": [td["human_vel"].float().clone()]}
    pending, goal = none, env.state["human_goal"].clone()
    for _ in range(limit):
        if not bool(live.any()):
            break
        td.set("action", dodging_action(td, speed, env.cfg.robot_v_pref))
        td = env.step(td)["next"]
        new_pos, new_rad = td["human_pos"].float().clone(), td["human_radius"].clone()
        rec["teleport"].append(teleports(new_pos, pos, new_rad, rad, live))
        rec["goal_change"].append(pending)
        pending, goal = goal_changes(env.state["human_goal"], goal, live)
        pos, rad = new_pos, new_rad
        rec["pos"].append(pos)
        rec["vel"].append(td["human_vel"].float().clone())
        rec["visible"].append(td["visible_masks"].clone())
        rec["episode"].append(torch.where(live, 0, -1).to(torch.int32))
        live = live & ~td["done"].reshape(b)
    out = {k: torch.stack(v, 1) for k, v in rec.items()}
    out["prev_vel"] = previous_velocities(out["vel"], out["visible"], out["teleport"])
    return out


def previous_velocities(vel: Tensor, visible: Tensor, teleport: Tensor) -> Tensor:
    """[E, T, N, 2]: what the env hands a ``velocity="previous"`` const_vel at each frame of
    one episode per env (``human_prev_velocity``): the last-seen true velocity before frame t,
    zero at the first frame, for humans never seen and after a respawn (``teleport``)."""
    seen = torch.zeros_like(vel[:, 0])
    prev = []
    for t in range(vel.shape[1]):
        p, seen = seen_velocity_step(seen, vel[:, t], visible[:, t], teleport[:, t])
        prev.append(p)
    return torch.stack(prev, 1)


def scored_humans(w: Windows, obs_len: int = HISTORY_STEPS) -> Tensor:
    """[W, N]: seen at t-1 and t, no respawn into t, none in the future frames."""
    m = obs_len
    return (w.visible[:, m - 2] & w.visible[:, m - 1] & ~w.teleport[:, m - 1]
            & ~w.teleport[:, m:].any(1))


def _errors(pred: Tensor, future: Tensor, valid: Tensor) -> tuple[Tensor, Tensor]:
    """Per-window summed ADE, FDE [W] over valid humans: pred/future [W, N, K, 2], valid [W, N]."""
    err = torch.linalg.vector_norm(pred - future, dim=-1).double()
    v = valid.double()
    return (err.mean(-1) * v).sum(1), (err[..., -1] * v).sum(1)


def paired_difference(gst: Tensor, cv: Tensor, count: Tensor) -> dict[str, float]:
    """GST minus const_vel of per-episode mean errors (episodes weigh equally): mean, 95% CI
    half-width (normal approximation) and the share of episodes where GST is better."""
    ok = count > 0
    d = (gst[ok] - cv[ok]) / count[ok]
    half = 1.96 * float(d.std()) / max(len(d), 1) ** 0.5 if len(d) > 1 else float("nan")
    return {"mean": float(d.mean()), "ci95": half, "gst_better": float((d < 0).double().mean())}


@torch.no_grad()
def evaluate(humans: str = "orca", episodes: int = 100, *, weights: str | Path | None = None,
             first_case: int = 0, max_steps: int | None = None, chunk_envs: int = 64,
             batch: int = 512, progress: bool = True) -> dict[str, Any]:
    """ADE / FDE of both const_vel rules and GST on test episodes
    ``first_case .. first_case + E - 1``."""
    path = Path(weights) if weights is not None else gst_weights_path(humans)
    model = load_gst(path)
    meta = read_gst_checkpoint(path).meta
    cvs = {name: ConstVelPredictor(velocity=rule) for name, rule in CV_RULES.items()}
    m = HISTORY_STEPS
    keys = [f"{p}_{e}{s}" for p in (*cvs, "gst") for e in ("ade", "fde") for s in ("", "_s")]
    acc = {k: torch.zeros(episodes, dtype=torch.float64) for k in (*keys, "n", "n_s")}
    nll_sum, n_windows = 0.0, 0
    starts = range(first_case, first_case + episodes, chunk_envs)
    for c0 in tqdm(starts, desc=f"evaluate {humans}", disable=not progress, file=sys.stderr):
        cases = torch.arange(c0, min(c0 + chunk_envs, first_case + episodes))
        data = record_test_episodes(humans, cases, max_steps)
        ds = WindowDataset(data, obs_len=m, pred_len=PRED_STEPS,
                           keep=lambda w: scored_humans(w, m).any(1))
        for i in range(0, len(ds), batch):
            idx = torch.arange(i, min(i + batch, len(ds)))
            w = ds.windows(ds.env[idx], ds.start[idx])
            pos, vis = w.pos[:, :m], w.visible[:, :m]
            prev_vel = data["prev_vel"][ds.env[idx], ds.start[idx] + 1]  # "now" (padded m - 2)
            valid = scored_humans(w, m)
            steady = valid & ~w.goal_change[:, m:].any(1)
            rel = build_rel_mask(vis)
            # drop humans absent from the whole history: exact for both predictors
            pos, vis, fut, valid, steady, rel, prev_vel = compact_humans(
                rel.any(1), pos, vis, w.pos[:, m:], valid, steady, rel, prev_vel,
                dims=(2, 2, 2, 1, 1, 2, 1))
            future = fut.transpose(1, 2)  # [W, N, K, 2]
            inputs = TensorDict({"human_pos_history": pos, "human_visible_history": vis,
                                 "human_prev_velocity": prev_vel}, batch_size=[len(idx)])
            preds = {name: cv(inputs.clone())["pred_pos"] for name, cv in cvs.items()}
            preds["gst"], _, _ = predict_positions(model, pos, vis)
            ep = ds.env[idx] + (c0 - first_case)  # episode index of each window
            for name, pred in preds.items():
                for suffix, which in (("", valid), ("_s", steady)):
                    a, f = _errors(pred, future, which)
                    acc[f"{name}_ade{suffix}"].index_add_(0, ep, a)
                    acc[f"{name}_fde{suffix}"].index_add_(0, ep, f)
            acc["n"].index_add_(0, ep, valid.sum(1).double())
            acc["n_s"].index_add_(0, ep, steady.sum(1).double())
            params, _ = model(observed_displacements(pos, rel), rel)
            steps = torch.cat((pos[:, -1:].transpose(1, 2), future), 2).diff(dim=2)
            mask = valid[:, :, None].expand(-1, -1, PRED_STEPS)
            nll_sum += float(gst_nll_loss(params, steps, mask)) * len(idx)
            n_windows += len(idx)
    tot = {k: float(v.sum()) for k, v in acc.items()}
    h, hs = max(tot["n"], 1.0), max(tot["n_s"], 1.0)

    def scores(p: str, suffix: str, n: float) -> dict[str, float]:
        return {"ade": tot[f"{p}_ade{suffix}"] / n, "fde": tot[f"{p}_fde{suffix}"] / n}

    def paired(cv: str) -> dict[str, dict[str, float]]:
        return {e: paired_difference(acc[f"gst_{e}"], acc[f"{cv}_{e}"], acc["n"])
                for e in ("ade", "fde")}

    return {
        "const_vel": {**scores("cv", "", h), "velocity": CV_RULES["cv"]},
        "const_vel_latest": {**scores("cvl", "", h), "velocity": CV_RULES["cvl"]},
        "gst": {**scores("gst", "", h), "val_nll": meta.get("results", {}).get("best_val_nll"),
                "test_nll": nll_sum / max(n_windows, 1)},
        "steady": {"const_vel": scores("cv", "_s", hs),
                   "const_vel_latest": scores("cvl", "_s", hs),
                   "gst": scores("gst", "_s", hs), "scored": int(tot["n_s"])},
        "paired": paired("cv"), "paired_latest": paired("cvl"),
        "humans": humans, "episodes": episodes, "windows": n_windows, "scored": int(tot["n"]),
        "first_case": first_case, "max_steps": max_steps, "weights": str(path),
        "commit": git_commit(),
    }


def main(argv: list[str] | None = None) -> dict[str, Any]:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--humans", choices=("orca", "sf"), default="orca")
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--first-case", type=int, default=0)
    p.add_argument("--max-steps", type=int, default=None, help="cut episodes (quick checks)")
    p.add_argument("--weights", type=Path, default=None, help="default: the shipped weights")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--json", type=Path, default=None, help="also write the result here")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    res = evaluate(args.humans, args.episodes, weights=args.weights, first_case=args.first_case,
                   max_steps=args.max_steps)
    text = json.dumps(res, indent=2)
    print(text)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(text + "\n")
    return res


if __name__ == "__main__":
    main()
