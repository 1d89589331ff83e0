"""Human-trajectory data for GST training, collected from crowdrl's own simulator.

    python -m crowdrl.predict.collect --humans orca --envs 32 --steps 1500 --seed 0 \
        --out data/gst_orca.pt

``B`` train-phase environments (20 humans, randomised attributes and goal changes, invisible
robot: the defaults) run ``steps`` steps with auto-resets. The robot (``dodging_action``) seeks its
goal at a speed drawn per episode from ``U(0.2, 1)`` and sidesteps visible humans closer than
1.5 m, since humans ignore it: episodes then last ~90 steps instead of ~28 (pure goal seeking
mostly ends in collisions before the crowd crosses). It only decides who is seen.
Per env and frame we record the true human positions, the robot's visibility, an episode id, a
*teleport* flag (a respawn: the human jumped > 1 m or its radius changed since the last frame) and a
*goal change* flag (the step into this frame already heads for a new random goal).

``WindowDataset`` cuts 10-frame windows (5 observed + 5 predicted, stride 1) on the fly. A window
belongs to the episode of its last two observed frames and its future; earlier frames of another
episode count as unseen, exactly like the env's history buffer cleared on reset. Observed steps
use the robot's visibility (what the env gives GST); a human's observed track starts after its
last teleport. Future targets: every human predicted (seen at t-1 and t) and not teleported
(``future="present"``, default: the robot needs predictions for humans whose future it may not
see), or additionally seen (``future="visible"``, the reference's data had detections only).
With ``goal_changes="mask"`` (default) the targets also stop at a random goal change: it cannot be
foreseen from any history, and training on it only teaches the mean to hedge (shorter, bent
predictions for everyone); ``"keep"`` trains on it as the reference's ``sj_rand`` data did.
"""

from __future__ import annotations

import argparse
import subprocess
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDictBase
from torch import Tensor
from tqdm import tqdm

from crowdrl.io import save_torch_atomic
from crowdrl.predict.base import HISTORY_STEPS, PRED_STEPS
from crowdrl.predict.gst_data import build_rel_mask, observed_displacements

DATA_FORMAT = "crowdrl.gst_data/1"
TELEPORT_M = 1.0  # > 2.6 x the fastest human's step (1.5 m/s * 0.25 s)
SPEED_RANGE = (0.2, 1.0)  # robot speed factor, drawn per episode
FUTURE_MODES = ("present", "visible")
GOAL_CHANGE_MODES = ("mask", "keep")


def git_commit() -> str | None:
    """The checkout's HEAD commit, or None outside git."""
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                             check=True, cwd=Path(__file__).parent, timeout=10)
        return out.stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        return None


def teleports(pos: Tensor, prev_pos: Tensor, radius: Tensor, prev_radius: Tensor,
              same_episode: Tensor, threshold: float = TELEPORT_M) -> Tensor:
    """[B, N] bool: the human respawned between two frames of one episode (jump or new radius)."""
    jumped = torch.linalg.vector_norm(pos - prev_pos, dim=-1) > threshold
    return (jumped | (radius != prev_radius)) & same_episode[:, None]


def dodging_action(td: TensorDictBase, speed: Tensor, v_pref: float = 1.0, gain: float = 2.0,
                   reach: float = 1.5) -> Tensor:
    """Holonomic ``[B, 2]``: goal seeking at ``speed`` [B] x v_pref, minus a repulsion from each
    visible human within ``reach`` (surface distance), weight ``gain (reach - d) / reach``."""
    from crowdrl.sim.geometry import clip_norm
    from crowdrl.sim.heuristics import goal_seeking_action

    node = td.get("robot_node")
    a = goal_seeking_action(td, v_pref) * speed[:, None].to(node.dtype)
    rel = td.get("human_pos") - node[:, None, :2]
    dist = torch.linalg.vector_norm(rel, dim=-1).clamp_min(1e-6)
    surf = dist - td.get("human_radius") - node[:, None, 2]
    w = ((reach - surf) / reach).clamp(0.0, 1.0) * td.get("visible_masks")
    return clip_norm(a - gain * (w[..., None] * rel / dist[..., None]).sum(1), v_pref)


def goal_changes(goal: Tensor, prev_goal: Tensor, same_episode: Tensor) -> tuple[Tensor, Tensor]:
    """Humans whose goal changed since the last frame's events ([B, N]), and the goals to keep.

    Events (goal changes, respawns) happen after an observation is built, so a change seen
    after frame f affects the step into frame f + 1: the caller flags it there.
    """
    changed = (goal != prev_goal).any(-1) & same_episode[:, None]
    return changed, goal.clone()


def draw_speed(gen: torch.Generator, n: int, lo: float, hi: float) -> Tensor:
    """Per-env robot speed factors ``U(lo, hi)``."""
    return lo + (hi - lo) * torch.rand(n, generator=gen)


def collect(humans: str, envs: int, steps: int, seed: int = 0, *,
            speed_range: tuple[float, float] = SPEED_RANGE, progress: bool = True,
            **env_kwargs: Any) -> dict[str, Any]:
    """Run the simulator and return the dataset dict (see module doc; ``T = steps + 1``).

    Keys: ``pos`` [E, T, N, 2] float32, ``visible`` [E, T, N] bool, ``teleport`` [E, T, N] bool
    (the displacement into this frame crosses a respawn), ``goal_change`` [E, T, N] bool (it
    follows a goal drawn since the previous frame; read from the simulator state), ``episode``
    [E, T] int32 (per-env counter), ``meta`` (plain data). The terminal frame of each episode is
    not recorded (the auto-reset replaces it), so every frame is one the policy acted on.
    """
    from crowdrl.envs import CrowdNavEnv

    t0 = time.perf_counter()
    env = CrowdNavEnv(envs, humans=humans, predictor=None, phase="train", seed=seed,
                      **env_kwargs)
    gen = torch.Generator().manual_seed(seed)
    speed = draw_speed(gen, envs, *speed_range)
    td = env.reset()
    episode = torch.zeros(envs, dtype=torch.int32)
    pos, rad = td["human_pos"].float().clone(), td["human_radius"].clone()
    none = torch.zeros_like(td["visible_masks"])
    rec_pos, rec_vis, rec_tel, rec_gc = [pos], [td["visible_masks"].clone()], [none], [none]
    rec_ep = [episode.clone()]
    pending, goal = none, env.state["human_goal"].clone()  # goal changes flagged one frame on
    for _ in tqdm(range(steps), desc=f"collect {humans}", disable=not progress, leave=False):
        td.set("action", dodging_action(td, speed, env.cfg.robot_v_pref))
        _, td = env.step_and_maybe_reset(td)
        init = td["is_init"].reshape(envs)
        episode = episode + init.to(torch.int32)
        speed = torch.where(init, draw_speed(gen, envs, *speed_range), speed)
        new_pos, new_rad = td["human_pos"].float().clone(), td["human_radius"].clone()
        rec_tel.append(teleports(new_pos, pos, new_rad, rad, ~init))
        rec_gc.append(pending & ~init[:, None])
        pending, goal = goal_changes(env.state["human_goal"], goal, ~init)
        pos, rad = new_pos, new_rad
        rec_pos.append(pos)
        rec_vis.append(td["visible_masks"].clone())
        rec_ep.append(episode.clone())
    meta = {
        "format": DATA_FORMAT, "humans": humans, "seed": int(seed), "envs": int(envs),
        "steps": int(steps), "frames": int(steps) + 1, "num_humans": int(env.cfg.num_humans),
        "dt": float(env.cfg.dt), "episodes": int(episode.sum() + envs),
        "policy": f"dodging_action, speed U{tuple(speed_range)} per episode",
        "visible_fraction": float(torch.stack(rec_vis).float().mean()),
        "seconds": round(time.perf_counter() - t0, 1),
        "teleport_threshold_m": TELEPORT_M, "env_kwargs": {k: str(v) for k, v in
                                                          env_kwargs.items()},
        "torch": str(torch.__version__), "commit": git_commit(),
    }
    return {"pos": torch.stack(rec_pos, 1), "visible": torch.stack(rec_vis, 1),
            "teleport": torch.stack(rec_tel, 1), "goal_change": torch.stack(rec_gc, 1),
            "episode": torch.stack(rec_ep, 1), "meta": meta}


def save_data(data: dict[str, Any], path: str | Path) -> Path:
    """``torch.save`` the dataset (atomically: temporary file, then rename)."""
    return save_torch_atomic(data, path)


def load_data(path: str | Path) -> dict[str, Any]:
    """Read a :func:`collect` file with ``weights_only=True`` and check its layout."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"GST data file not found: {path} "
                                "(make it with python -m crowdrl.predict.collect)")
    data = torch.load(path, map_location="cpu", weights_only=True)
    missing = {"pos", "visible", "teleport", "episode", "meta"} - set(data)
    if missing:
        raise ValueError(f"{path}: not a crowdrl GST data file (missing {sorted(missing)})")
    e, t, n, _ = data["pos"].shape
    for key, shape in (("visible", (e, t, n)), ("teleport", (e, t, n)), ("episode", (e, t))):
        if tuple(data[key].shape) != shape:
            raise ValueError(f"{path}: {key} has shape {tuple(data[key].shape)}, expected {shape}")
    return data


def split_envs(num_envs: int, val_frac: float = 0.2) -> tuple[Tensor, Tensor]:
    """Env indices (train, val): the last ``val_frac`` of the envs validate (no window leaks)."""
    if num_envs < 2:
        raise ValueError(f"need at least 2 envs for a train/val split, got {num_envs}")
    n_val = min(num_envs - 1, max(1, round(val_frac * num_envs)))
    idx = torch.arange(num_envs)
    return idx[:num_envs - n_val], idx[num_envs - n_val:]


# --------------------------------------------------------------------------------------------
# windows
# --------------------------------------------------------------------------------------------
@dataclass
class Windows:
    """A batch of raw windows: ``pos`` [W, L, N, 2]; ``visible`` / ``teleport`` / ``goal_change``
    [W, L, N] (``visible`` is False on frames of another episode)."""

    pos: Tensor
    visible: Tensor
    teleport: Tensor
    goal_change: Tensor


@dataclass
class TrainBatch:
    """GST training tensors: ``disp`` [W, M, N, 2], ``rel`` [W, M, N], ``target`` [W, N, K, 2]
    (future per-step displacements), ``loss_mask`` [W, N, K]."""

    disp: Tensor
    rel: Tensor
    target: Tensor
    loss_mask: Tensor


def observed_track(visible: Tensor, teleport: Tensor) -> Tensor:
    """[W, M, N]: seen at each observed frame *and* not before a teleport later in the history."""
    tel = teleport.to(torch.int32)
    later = tel.flip(1).cumsum(1).flip(1)  # teleports at frames j..M-1
    later = torch.cat((later[:, 1:], torch.zeros_like(later[:, :1])), 1) > 0
    return visible & ~later


def future_present(stop: Tensor) -> Tensor:
    """[W, K, N]: no stop event (teleport, masked goal change) up to and including future step k."""
    return stop.to(torch.int32).cumsum(1) == 0


def train_tensors(w: Windows, obs_len: int = HISTORY_STEPS, future: str = "present",
                  goal_changes: str = "mask") -> TrainBatch:
    """Windows -> masked GST inputs and targets (see the module doc for the masks)."""
    if future not in FUTURE_MODES:
        raise ValueError(f"future={future!r}; valid: {FUTURE_MODES}")
    if goal_changes not in GOAL_CHANGE_MODES:
        raise ValueError(f"goal_changes={goal_changes!r}; valid: {GOAL_CHANGE_MODES}")
    m = obs_len
    rel = build_rel_mask(observed_track(w.visible[:, :m], w.teleport[:, :m]))
    disp = observed_displacements(w.pos[:, :m], rel)
    target = w.pos[:, m:] - w.pos[:, m - 1:-1]  # [W, K, N, 2]
    stop = w.teleport[:, m:] | (w.goal_change[:, m:] if goal_changes == "mask" else False)
    ok = future_present(stop) & rel[:, -1:]
    if future == "visible":
        ok = ok & w.visible[:, m:] & w.visible[:, m - 1:-1]
    return TrainBatch(disp, rel, target.transpose(1, 2), ok.transpose(1, 2))


def compact_humans(keep: Tensor, *tensors: Tensor, dims: Sequence[int]) -> list[Tensor]:
    """Drop humans that take no part in any window of the batch (exact for GST: an unseen human
    is masked out of every attention row and column and of the loss), reordering the humans of
    each window so the kept ones come first. ``keep`` [W, N]; ``dims[i]``: the N axis of
    ``tensors[i]``."""
    n_keep = max(int(keep.sum(1).max()), 1)
    order = torch.argsort((~keep).to(torch.int8), dim=1, stable=True)[:, :n_keep]
    out = []
    for x, d in zip(tensors, dims, strict=True):
        shape = [1] * x.dim()
        shape[0], shape[d] = order.shape[0], n_keep
        idx = order.reshape(shape).expand(*[n_keep if i == d else s for i, s in
                                            enumerate(x.shape)])
        out.append(torch.gather(x, d, idx))
    return out


def compact_batch(b: TrainBatch) -> TrainBatch:
    """:func:`compact_humans` for a training batch (keep humans with any valid displacement)."""
    disp, rel, target, mask = compact_humans(b.rel.any(1), b.disp, b.rel, b.target,
                                             b.loss_mask, dims=(2, 2, 1, 1))
    return TrainBatch(disp, rel, target, mask)


class WindowDataset:
    """Stride-1 windows of ``obs_len + pred_len`` frames over the envs ``env_idx`` of a dataset.

    The data are left-padded with ``obs_len - 2`` unseen frames so a window can end its
    observation at an episode's second frame (as the env predicts at its second step).
    A window is kept if some human has a training target (``future`` mode, see module doc), or
    where ``keep(windows) -> [W] bool`` says so.
    """

    def __init__(self, data: dict[str, Any], env_idx: Tensor | None = None, *,
                 obs_len: int = HISTORY_STEPS, pred_len: int = PRED_STEPS,
                 future: str = "present", goal_changes: str = "mask",
                 keep: Callable[[Windows], Tensor] | None = None, chunk: int = 4096) -> None:
        idx = torch.arange(data["pos"].shape[0]) if env_idx is None else env_idx
        pad = obs_len - 2
        self.obs_len, self.pred_len, self.future = obs_len, pred_len, future
        self.goal_changes = goal_changes
        self.length = obs_len + pred_len

        def padded(x: Tensor, fill: float | int | bool) -> Tensor:
            x = x[idx]
            p = torch.full((x.shape[0], pad, *x.shape[2:]), fill, dtype=x.dtype)
            return torch.cat((p, x), 1)

        self.pos = padded(data["pos"].float(), 0.0)
        self.visible = padded(data["visible"], False)
        self.teleport = padded(data["teleport"], False)
        gc = data.get("goal_change")
        self.goal_change = padded(gc if gc is not None else torch.zeros_like(data["teleport"]),
                                  False)
        self.episode = padded(data["episode"].to(torch.int64), -1)
        e, t = self.episode.shape
        starts = torch.arange(max(t - self.length + 1, 0))
        env = torch.arange(e).repeat_interleave(len(starts))
        start = starts.repeat(e)
        # the last two observed frames and the whole future lie in one episode
        ep = self.episode
        same = ep[env, start + obs_len - 2] == ep[env, start + self.length - 1]
        same &= ep[env, start + obs_len - 2] >= 0
        env, start = env[same], start[same]
        keep_fn = keep or (lambda w: train_tensors(w, obs_len, future, goal_changes)
                           .loss_mask.flatten(1).any(1))
        ok = torch.zeros(len(env), dtype=torch.bool)
        count = torch.zeros(len(env), dtype=torch.int64)
        for i in range(0, len(env), chunk):
            w = self.windows(env[i:i + chunk], start[i:i + chunk])
            ok[i:i + chunk] = keep_fn(w)
            count[i:i + chunk] = w.visible[:, :obs_len].any(1).sum(1)
        self.env, self.start = env[ok], start[ok]
        self.humans_seen = count[ok]  # humans seen in the history, for size-bucketed batches

    def __len__(self) -> int:
        return len(self.env)

    def windows(self, env: Tensor, start: Tensor) -> Windows:
        """Gather windows; frames of an episode other than the window's are marked unseen."""
        frames = start[:, None] + torch.arange(self.length)
        e = env[:, None]
        ep = self.episode[e, frames]
        own = ep == ep[:, self.obs_len - 1:self.obs_len]
        own = own[..., None]
        return Windows(self.pos[e, frames], self.visible[e, frames] & own,
                       self.teleport[e, frames] & own, self.goal_change[e, frames] & own)

    def batch(self, index: Tensor) -> TrainBatch:
        """Training tensors of windows ``index`` (humans compacted)."""
        w = self.windows(self.env[index], self.start[index])
        return compact_batch(train_tensors(w, self.obs_len, self.future, self.goal_changes))


def bucketed_batches(perm: Tensor, sizes: Tensor, batch_size: int, gen: torch.Generator,
                     pool: int = 50) -> list[Tensor]:
    """Split a random order into batches of windows with similar crowd sizes (sorted within
    pools of ``pool`` batches), in random batch order: compaction then drops more padding."""
    batches: list[Tensor] = []
    for chunk in perm.split(batch_size * pool):
        batches += list(chunk[torch.argsort(sizes[chunk], stable=True)].split(batch_size))
    return [batches[i] for i in torch.randperm(len(batches), generator=gen).tolist()]


def default_data_path(humans: str) -> Path:
    return Path("data") / f"gst_{humans}.pt"


def main(argv: list[str] | None = None) -> Path:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--humans", choices=("orca", "sf"), default="orca")
    p.add_argument("--envs", type=int, default=32)
    p.add_argument("--steps", type=int, default=1500)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--out", type=Path, default=None, help="default data/gst_<humans>.pt")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    data = collect(args.humans, args.envs, args.steps, args.seed)
    out = save_data(data, args.out or default_data_path(args.humans))
    ds = WindowDataset(data)
    print(f"{out}: {args.envs} envs x {args.steps + 1} frames, {data['meta']['episodes']} "
          f"episodes, {len(ds)} windows, visible fraction {data['visible'].float().mean():.3f}")
    return out


if __name__ == "__main__":
    main()
