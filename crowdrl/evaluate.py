"""The test protocol: run ``num_cases`` distinct test cases batched, record per-episode metrics.

``B`` environments run in lockstep; whenever one finishes an episode it is partially reset
(``_reset`` + ``case_id``) to the next unassigned test case, until every case has run once.
Envs without work left re-run their last case and their results are ignored. All per-step
bookkeeping is vectorised over the batch (:class:`_Accumulators`); the only Python work per
finished episode is gathering its row. A robot-free rollout of the same humans runs in
lockstep (:class:`_HumansAlone`) for what the robot costs them (the ``human_*`` columns). See
``docs/evaluation.md`` for the metric definitions and the ``eval.json`` schema.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.envs.utils import ExplorationType, set_exploration_type, step_mdp

from crowdrl.io import write_text_atomic
from crowdrl.metrics import (
    METRIC_DOCS,
    MOVE_EPS,
    PERSONAL_SPACE,
    heading_change,
    human_costs,
    human_episode_costs,
    summarize,
    third_difference,
    time_to_collision,
)
from crowdrl.sim.outcome import Outcome

SCHEMA_VERSION = 1
Policy = Callable[[TensorDictBase], TensorDictBase]

OUTCOME_NAMES = {int(Outcome.GOAL): "goal", int(Outcome.COLLISION): "collision",
                 int(Outcome.TIMEOUT): "timeout",
                 int(Outcome.COLLISION_OBSTACLE): "collision_obstacle"}

EPISODE_COLUMNS: dict[str, str] = {
    "case_id": "test case id",
    "outcome": "final outcome code (2 goal, 3 collision with a human, 4 timeout, 5 collision "
               "with a static obstacle)",
    "outcome_name": "goal / collision / timeout / collision_obstacle",
    "steps": "number of env steps of the episode",
    "nav_time": "info.time of the terminal step (s, assessed state's clock)",
    "path_length": "sum of robot displacements (m), terminal move included",
    "path_length_ref": "path_length with the terminal move replaced by the jump from the "
                       "pre-final position to the start of test case case_id + 1 (m; the "
                       "reference's PL, read from the auto-reset observation)",
    "start_goal_dist": "straight-line start-goal distance (m)",
    "intrusion_steps": "number of steps with info.intrusion",
    "intrusion_dist_sum": "sum of info.intrusion_dist over intrusion steps (m)",
    "intrusion_dist_mean": "mean info.intrusion_dist over intrusion steps (m), NaN if none",
    "itr": "100 * intrusion_steps / steps (%)",
    "min_dist": "smallest info.d_min (m, surface distance)",
    "personal_space": "fraction of steps with d_min >= 0.5 m",
    "min_ttc": "smallest constant-velocity time-to-collision (s), inf if never",
    "path_irregularity": "total absolute heading change / path length (rad/m)",
    "jerk": "mean norm of the third difference of the position / dt^3 (m/s^3), NaN if < 3 steps",
    "spl": "success * start_goal_dist / max(start_goal_dist, path_length)",
    "return": "sum of reward",
    "human_delay": "mean over the counted humans of the delay to the first goal, robot vs "
                   "robot-free rollout (s; a non-arrival counts as the episode's end; humans "
                   "arriving in neither excluded), NaN if none is counted",
    "human_delay_max": "largest such delay (s), NaN if none is counted",
    "human_delay_n": "number of humans counted in human_delay",
    "human_extra_path": "mean over the humans of the walked distance with the robot minus "
                        "without it over the episode (m)",
    "human_closest": "mean over the humans of each one's closest surface distance to the "
                     "robot over the assessed states (m)",
}


# ---------------------------------------------------------------------------- bookkeeping
class _Accumulators:
    """Per-env running sums of the current episode, ``[B]`` tensors (float64)."""

    def __init__(self, b: int, terms: list[str], device: torch.device) -> None:
        f = dict(dtype=torch.float64, device=device)
        self.terms = terms
        self.steps = torch.zeros(b, dtype=torch.int64, device=device)
        self.sums = {k: torch.zeros(b, **f) for k in (
            "path_length", "intrusion_steps", "intrusion_dist_sum", "ps_steps", "turn",
            "jerk_sum", "jerk_n", "return", *(f"term_{n}" for n in terms))}
        self.min_dist = torch.full((b,), math.inf, **f)
        self.min_ttc = torch.full((b,), math.inf, **f)
        self.start_goal_dist = torch.zeros(b, **f)
        self.last_dir = torch.zeros(b, 2, **f)
        self.has_dir = torch.zeros(b, dtype=torch.bool, device=device)
        self.hist = torch.zeros(b, 3, 2, **f)  # last three positions, newest last
        self.last_seg = torch.zeros(b, **f)  # the latest move and where it started (PL_ref)
        self.last_pos = torch.zeros(b, 2, **f)
        self.n_pos = torch.zeros(b, dtype=torch.int64, device=device)

    def start(self, mask: torch.Tensor, obs: TensorDictBase) -> None:
        """Zero the envs in ``mask`` and record the first observation of their episode."""
        m = mask
        self.steps = torch.where(m, 0, self.steps)
        for k, v in self.sums.items():
            self.sums[k] = torch.where(m, 0.0, v)
        self.min_dist = torch.where(m, math.inf, self.min_dist)
        self.min_ttc = torch.where(m, math.inf, self.min_ttc)
        pos = obs.get("robot_pos").double()
        dist = torch.linalg.vector_norm(obs.get("robot_goal").double() - pos, dim=-1)
        self.start_goal_dist = torch.where(m, dist, self.start_goal_dist)
        self.has_dir = self.has_dir & ~m
        self.hist = torch.where(m[:, None, None], pos[:, None].expand(-1, 3, -1), self.hist)
        self.n_pos = torch.where(m, 1, self.n_pos)

    def update(self, td: TensorDictBase, dt: float) -> None:
        """Add one step: ``td`` holds the assessed observation and its ``"next"``."""
        nxt = td.get("next")
        s = self.sums
        pos, npos = td.get("robot_pos").double(), nxt.get("robot_pos").double()
        self.steps = self.steps + 1
        disp = npos - pos
        seg = torch.linalg.vector_norm(disp, dim=-1)
        s["path_length"] = s["path_length"] + seg
        self.last_seg, self.last_pos = seg, pos
        moving = seg > MOVE_EPS
        turn = heading_change(self.last_dir, disp)
        s["turn"] = s["turn"] + torch.where(moving & self.has_dir, turn, 0.0)
        self.last_dir = torch.where(moving[:, None], disp, self.last_dir)
        self.has_dir = self.has_dir | moving
        h = self.hist
        d3 = torch.linalg.vector_norm(third_difference(h[:, 0], h[:, 1], h[:, 2], npos), dim=-1)
        ok3 = self.n_pos >= 3
        s["jerk_sum"] = s["jerk_sum"] + torch.where(ok3, d3 / dt**3, 0.0)
        s["jerk_n"] = s["jerk_n"] + ok3.double()
        self.hist = torch.cat((h[:, 1:], npos[:, None]), 1)
        self.n_pos = self.n_pos + 1
        info = nxt.get("info")
        intr = info.get("intrusion").reshape(-1)
        s["intrusion_steps"] = s["intrusion_steps"] + intr.double()
        s["intrusion_dist_sum"] = s["intrusion_dist_sum"] + torch.where(
            intr, info.get("intrusion_dist").double().reshape(-1), 0.0)
        d_min = info.get("d_min").double().reshape(-1)
        self.min_dist = torch.minimum(self.min_dist, d_min)
        s["ps_steps"] = s["ps_steps"] + (d_min >= PERSONAL_SPACE).double()
        rr = td.get("robot_node")[:, 2].double()
        ttc = time_to_collision(
            td.get("human_pos").double() - pos[:, None],
            td.get("human_vel").double() - td.get("temporal_edges").double()[:, None],
            td.get("human_radius").double() + rr[:, None])
        self.min_ttc = torch.minimum(self.min_ttc, ttc.min(-1).values)
        s["return"] = s["return"] + nxt.get("reward").double().reshape(-1)
        for n in self.terms:
            s[f"term_{n}"] = s[f"term_{n}"] + nxt.get(("reward_terms", n)).double().reshape(-1)

    def rows(self, idx: torch.Tensor, nxt: TensorDictBase) -> dict[str, torch.Tensor]:
        """Per-episode records of the finished envs ``idx`` (CPU tensors)."""
        s = self.sums
        info = nxt.get("info")
        outcome = info.get("outcome").reshape(-1)[idx]
        steps = self.steps[idx].double()
        pl = s["path_length"][idx]
        n_intr = s["intrusion_steps"][idx]
        ell = self.start_goal_dist[idx]
        success = (outcome == Outcome.GOAL).double()
        jn = s["jerk_n"][idx]
        rec = {
            "case_id": nxt.get("case_id").reshape(-1)[idx],
            "outcome": outcome,
            "steps": self.steps[idx],
            "nav_time": info.get("time").double().reshape(-1)[idx],
            "path_length": pl,
            "_last_seg": self.last_seg[idx],
            "_pre_final_x": self.last_pos[idx, 0],
            "_pre_final_y": self.last_pos[idx, 1],
            "start_goal_dist": ell,
            "intrusion_steps": n_intr.long(),
            "intrusion_dist_sum": s["intrusion_dist_sum"][idx],
            "intrusion_dist_mean": torch.where(
                n_intr > 0, s["intrusion_dist_sum"][idx] / n_intr.clamp_min(1), math.nan),
            "itr": 100.0 * n_intr / steps,
            "min_dist": self.min_dist[idx],
            "personal_space": s["ps_steps"][idx] / steps,
            "min_ttc": self.min_ttc[idx],
            "path_irregularity": torch.where(pl > 0, s["turn"][idx] / pl.clamp_min(1e-300), 0.0),
            "jerk": torch.where(jn > 0, s["jerk_sum"][idx] / jn.clamp_min(1), math.nan),
            "spl": success * ell / torch.maximum(ell, pl).clamp_min(1e-12),
            "return": s["return"][idx],
            **{f"term_{n}": s[f"term_{n}"][idx] for n in self.terms},
        }
        return {k: v.detach().cpu() for k, v in rec.items()}


class _HumansAlone:
    """The paired robot-free rollout: the env's humans stepped in lockstep with it, the robot
    removed from what they react to (``robot_visible=False``).

    Each env slot starts as a copy of the env's freshly reset state and RNG stream, so the
    humans, their goal changes and respawns are drawn from the same per-case stream; the robot
    is only carried along at the env's positions, for the clearance of goal and respawn
    placement. With an invisible robot it is therefore the env's own human rollout, bit for bit.
    The env's state and RNG are only read.
    """

    def __init__(self, env: Any) -> None:
        from crowdrl.sim import core
        from crowdrl.sim.rng import BatchRNG
        from crowdrl.sim.scenario import get_scenario

        self.env, self.core = env, core
        self.cfg = env.cfg.replace(robot_visible=False)
        keys = (*core.STATE_KEYS, *get_scenario(env.cfg.scenario).human_keys)
        self.state = {k: env.state[k].clone() for k in keys}
        self.rng = BatchRNG(env.num_envs, env.device, backend=env.rng.backend)
        self.rng.key, self.rng.counter = env.rng.key.clone(), env.rng.counter.clone()

    def start(self, mask: torch.Tensor) -> None:
        """Copy the env's state and RNG streams of the (just reset) envs in ``mask``."""
        src = self.env.state
        for k, v in self.state.items():
            self.state[k] = torch.where(mask.reshape(-1, *[1] * (v.dim() - 1)), src[k], v)
        self.rng.key = torch.where(mask, self.env.rng.key, self.rng.key)
        self.rng.counter = torch.where(mask, self.env.rng.counter, self.rng.counter)

    def step(self) -> tuple[torch.Tensor, torch.Tensor]:
        """One step of the humans alone, after the env's; returns ``(velocities, arrived)``.
        Static obstacles are the env's (its layouts do not change within an episode)."""
        c = self.core
        s = dict(self.state, **{k: self.env.state[k] for k in c.OBSTACLE_KEYS
                                if k in self.env.state})
        vel = c.human_velocities(s, self.cfg)
        zero = torch.zeros_like(s["robot_v"])
        new = c.move(s, s["robot_vel"], zero, zero, vel, self.cfg)
        new["robot_pos"] = self.env.state["robot_pos"].clone()
        arrived = c.step_humans_events(new, self.rng, self.cfg)
        self.rng.advance()
        self.state = {k: v for k, v in new.items() if k not in c.OBSTACLE_KEYS}
        return vel, arrived


class _HumanAccumulators:
    """Per-env, per-human running records of both rollouts (``[B, N]`` tensors)."""

    def __init__(self, b: int, n: int, device: torch.device, dt: float) -> None:
        z = dict(device=device)
        self.dt = dt
        self.steps = torch.zeros(b, dtype=torch.int64, **z)
        self.first = {k: torch.zeros(b, n, dtype=torch.int64, **z) for k in ("with", "alone")}
        self.path = {k: torch.zeros(b, n, dtype=torch.float64, **z) for k in ("with", "alone")}
        self.closest = torch.full((b, n), math.inf, dtype=torch.float64, **z)

    def start(self, mask: torch.Tensor) -> None:
        """Zero the envs in ``mask``."""
        m2 = mask[:, None]
        self.steps = torch.where(mask, 0, self.steps)
        for k in ("with", "alone"):
            self.first[k] = torch.where(m2, 0, self.first[k])
            self.path[k] = torch.where(m2, 0.0, self.path[k])
        self.closest = torch.where(m2, math.inf, self.closest)

    def update(self, td: TensorDictBase, with_robot: tuple[torch.Tensor, torch.Tensor],
               alone: tuple[torch.Tensor, torch.Tensor]) -> None:
        """Add one step: ``td``'s assessed state, each rollout's ``(human velocities,
        arrived)``."""
        self.steps = self.steps + 1
        for k, (vel, arrived) in (("with", with_robot), ("alone", alone)):
            self.path[k] = self.path[k] + torch.linalg.vector_norm(vel.double(), dim=-1) * self.dt
            new = arrived & (self.first[k] == 0)
            self.first[k] = torch.where(new, self.steps[:, None], self.first[k])
        rel = td.get("human_pos").double() - td.get("robot_pos").double()[:, None]
        d = (torch.linalg.vector_norm(rel, dim=-1) - td.get("human_radius").double()
             - td.get("robot_node")[:, 2:3].double())
        self.closest = torch.minimum(self.closest, d)

    def rows(self, idx: torch.Tensor, dt: float) -> dict[str, torch.Tensor]:
        """The per-episode human columns of the finished envs ``idx`` (CPU tensors)."""
        delay, extra = human_costs(self.first["with"][idx], self.first["alone"][idx],
                                   self.steps[idx], self.path["with"][idx],
                                   self.path["alone"][idx], dt)
        rec = human_episode_costs(delay, extra, self.closest[idx])
        return {k: v.detach().cpu() for k, v in rec.items()}


# ---------------------------------------------------------------------------- result
@dataclass
class EvalResult:
    """Evaluation output: ``summary`` (the ``eval.json`` content) and one row per case."""

    summary: dict[str, Any]
    episodes: pd.DataFrame

    def write(self, out_dir: str | os.PathLike) -> Path:
        """Write ``eval.json`` and ``episodes.csv`` into ``out_dir`` (atomically); returns it."""
        out = Path(out_dir)
        write_text_atomic(out / "eval.json",
                      json.dumps(self.summary, indent=2, allow_nan=False) + "\n")
        write_text_atomic(out / "episodes.csv", self.episodes.to_csv(index=False))
        return out


def _env_info(env: Any) -> dict[str, Any]:
    """The few env settings that define what was evaluated."""
    cfg = env.cfg
    pred = getattr(env, "predictor", None)
    return {"human_model": cfg.human_model, "num_humans": int(cfg.num_humans),
            "kinematics": cfg.kinematics, "dt": float(cfg.dt),
            "time_limit": float(cfg.time_limit),
            "predictor": None if pred is None else type(pred).__name__,
            "phase": getattr(env, "phase", None),
            "compute_intrusion": bool(getattr(env, "compute_intrusion", False))}


def make_summary(episodes: pd.DataFrame, *, env_info: dict[str, Any], term_names: list[str],
                 case_offset: int) -> dict[str, Any]:
    """The ``eval.json`` object of a per-case table."""
    cols = {c: episodes[c].to_numpy() for c in episodes.columns if c != "outcome_name"}
    metrics = summarize(cols, time_limit=env_info["time_limit"], term_names=term_names)
    from crowdrl._native import native_status

    return {"schema_version": SCHEMA_VERSION, "num_cases": len(episodes),
            "case_offset": int(case_offset), **metrics, "env": env_info,
            "native": native_status(build=False),
            "metrics": dict(METRIC_DOCS), "episode_columns": dict(EPISODE_COLUMNS)}


def case_starts(env: Any, case_ids: torch.Tensor) -> torch.Tensor:
    """Robot start positions ``[n, 2]`` of the given cases of ``env``'s phase, without touching
    ``env`` (the first draws of each case's counter stream, as ``CrowdNavEnv._reset_envs``)."""
    from crowdrl.envs.crowdnav import PHASES, TEST_CASE_SEED
    from crowdrl.sim.rng import BatchRNG, derive_key
    from crowdrl.sim.scenario import sample_robot

    dev = env.device
    ids = case_ids.to(dev, torch.int64)
    seed = TEST_CASE_SEED if env.phase == "test" else env._seed
    rng = BatchRNG(ids.numel(), dev)
    idx = torch.arange(ids.numel(), device=dev)
    rng.seed(idx, derive_key(seed, PHASES[env.phase], ids, device=dev))
    return sample_robot(rng, idx, env.cfg, env.dtype)[0]


def reference_path_length(df: pd.DataFrame, next_starts: torch.Tensor) -> pd.Series:
    """The reference's per-episode PL: the terminal move is replaced by the jump from the
    pre-final position to the next episode's start (its auto-reset observation, evaluation.py)."""
    pre = torch.tensor(df[["_pre_final_x", "_pre_final_y"]].to_numpy())
    jump = torch.linalg.vector_norm(next_starts.double().cpu() - pre, dim=-1).numpy()
    return df["path_length"] - df["_last_seg"] + jump


# ---------------------------------------------------------------------------- protocol
class _EtaEstimate:
    """Time left of an evaluation from its env-steps: the expected total is ``num_cases`` x
    the mean length of the finished episodes (before any: the time limit's steps, an upper
    bound), the rate is the env-steps per second so far. Unlike a rate of finished episodes it
    is there from the first steps, when a batch of envs has finished none."""

    def __init__(self, num_cases: int, max_steps: int,
                 clock: Callable[[], float] = time.perf_counter) -> None:
        self.num_cases, self.max_steps = num_cases, max(1, max_steps)
        self.clock = clock
        self.t0 = clock()
        self.steps = 0  # batch steps
        self.env_steps = 0  # env-steps on live cases
        self.lengths: list[float] = []

    def step(self, n_active: int) -> None:
        self.steps += 1
        self.env_steps += n_active

    def finished(self, rows: dict[str, torch.Tensor]) -> None:
        steps = rows.get("steps")
        if steps is not None:
            self.lengths += [float(v) for v in steps.reshape(-1).tolist()]

    def seconds(self) -> float:
        elapsed = self.clock() - self.t0
        if not self.env_steps or elapsed <= 0:
            return math.nan
        mean_len = sum(self.lengths) / len(self.lengths) if self.lengths else self.max_steps
        total = max(self.env_steps, self.num_cases * mean_len)
        return elapsed * (total - self.env_steps) / self.env_steps


def _progress_bar(num_cases: int):
    """A bar on a terminal, else a line now and then; with an ETA (`crowdrl.progress`)."""
    from crowdrl.progress import Progress

    return Progress(num_cases, desc="evaluate", unit="ep")


def _hand_out_cases(nxt: TensorDictBase, done: torch.Tensor, active: torch.Tensor,
                    next_case: int, end: int, case_offset: int) -> tuple[torch.Tensor, int]:
    """Give the done envs the next cases, in env order (``active`` updated in place: False
    where none is left); returns every env's case id for the reset and the next free case."""
    done_idx = done.nonzero().squeeze(-1)
    new = next_case + torch.arange(done_idx.numel(), device=done.device)
    has_work = new < end
    next_case += int(has_work.sum())
    active[done_idx] = has_work
    cases = nxt.get("case_id").reshape(-1).clone()
    cases[done_idx] = torch.where(has_work, new + case_offset, cases[done_idx])
    return cases, next_case


def _episode_table(records: list[dict[str, torch.Tensor]], env: Any, case_offset: int,
                   num_cases: int) -> pd.DataFrame:
    """The finished episodes' rows as ``episodes.csv``'s table, by case id, with the
    reference's path length (which needs each next case's start)."""
    cols = {k: torch.cat([r[k] for r in records]).numpy() for k in records[0]}
    df = pd.DataFrame(cols)
    df.insert(2, "outcome_name", df["outcome"].map(OUTCOME_NAMES).fillna("other"))
    df = df.sort_values("case_id", kind="stable").reset_index(drop=True)
    expected = list(range(case_offset, case_offset + num_cases))
    if df["case_id"].tolist() != expected:
        raise RuntimeError("evaluation bookkeeping error: case ids are not each run once")
    nxt_starts = case_starts(env, torch.as_tensor(df["case_id"].to_numpy() + 1))
    df.insert(df.columns.get_loc("path_length") + 1, "path_length_ref",
              reference_path_length(df, nxt_starts))
    return df.drop(columns=["_last_seg", "_pre_final_x", "_pre_final_y"])


def _summary(df: pd.DataFrame, env: Any, terms: list[str], case_offset: int,
             num_cases: int) -> dict[str, Any]:
    """``eval.json``'s summary of the episodes (checked: every case has one outcome)."""
    summary = make_summary(df, env_info=_env_info(env), term_names=terms,
                           case_offset=case_offset)
    counts = summary["counts"]
    if sum(counts.values()) != num_cases:
        raise RuntimeError(f"outcome counts {counts} do not sum to {num_cases}")
    return summary


def evaluate(
    policy: Policy,
    make_env: Callable[[int], Any],
    *,
    num_cases: int = 500,
    batch_size: int = 100,
    case_offset: int = 0,
    device: str | torch.device = "cpu",
    progress: bool = True,
    out_dir: str | os.PathLike | None = None,
) -> EvalResult:
    """Run test cases ``case_offset .. case_offset + num_cases - 1`` once each.

    Args:
        policy: ``td -> td`` writing ``"action"`` (deterministic); it may read/write
            ``("next", "recurrent_state", ...)``, which is carried to the next step (and zeroed
            on reset, where ``is_init`` is True).
        make_env: ``num_envs -> CrowdNavEnv`` built with ``phase="test"`` and
            ``compute_intrusion=True`` (called once with ``min(batch_size, num_cases)``).
        device: where the policy runs (env outputs are moved there and back if needed).
        out_dir: if given, ``write`` the result there.
    """
    if num_cases < 1 or batch_size < 1:
        raise ValueError(f"num_cases and batch_size must be >= 1, got {num_cases}, {batch_size}")
    b = min(int(batch_size), int(num_cases))
    env = make_env(b)
    env_dev, dev = env.device, torch.device(device)
    dt = float(env.cfg.dt)
    terms = list(env.reward_fn.term_names)
    acc = _Accumulators(b, terms, env_dev)
    first = torch.arange(b, device=env_dev, dtype=torch.int64)
    td = env.reset(TensorDict({"case_id": first + case_offset}, batch_size=[b], device=env_dev))
    active = torch.ones(b, dtype=torch.bool, device=env_dev)
    acc.start(active, td)
    sim = getattr(env, "base_env", env)  # the CrowdNavEnv under a policy's TransformedEnv
    alone = _HumansAlone(sim)
    hum = _HumanAccumulators(b, int(env.cfg.num_humans), env_dev, float(env.cfg.dt))
    next_case, end = b, int(num_cases)
    records: list[dict[str, torch.Tensor]] = []
    bar = _progress_bar(num_cases) if progress else None
    eta = _EtaEstimate(int(num_cases), max_steps=round(float(env.cfg.time_limit) / dt))
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        n_active = b
        while n_active > 0:
            td = policy(td) if dev == env_dev else policy(td.to(dev)).to(env_dev)
            td = env.step(td)
            acc.update(td, dt)
            hum.update(td, sim.last_human_step, alone.step())
            eta.step(n_active)
            if bar is not None and eta.steps % 10 == 0:
                bar.refresh(eta=eta.seconds())
            nxt = td.get("next")
            done = nxt.get("done").reshape(-1)
            if not bool(done.any()):
                td = step_mdp(td, keep_other=True, exclude_action=False)
                continue
            finished = (done & active).nonzero().squeeze(-1)
            if finished.numel():
                records.append({**acc.rows(finished, nxt), **hum.rows(finished, dt)})
                eta.finished(records[-1])
                if bar is not None:
                    bar.update(int(finished.numel()), eta=eta.seconds())
            cases, next_case = _hand_out_cases(nxt, done, active, next_case, end, case_offset)
            n_active = int(active.sum())
            if n_active == 0:
                break
            td = step_mdp(td, keep_other=True, exclude_action=False)
            td = env.reset(td.set("case_id", cases).set("_reset", done.reshape(b, 1)))
            acc.start(done, td)
            alone.start(done)
            hum.start(done)
    if bar is not None:
        bar.close()
    df = _episode_table(records, env, case_offset, num_cases)
    result = EvalResult(summary=_summary(df, env, terms, case_offset, num_cases), episodes=df)
    if out_dir is not None:
        result.write(out_dir)
    return result


if __name__ == "__main__":  # python -m crowdrl.evaluate: the command line's own module
    from crowdrl.evaluate_cli import main

    main()
