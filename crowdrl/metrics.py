"""Evaluation metrics: small pure functions over per-episode records (torch or numpy).

Two kinds of function live here:

* **kernels** (``time_to_collision``, ``heading_change``, ``third_difference``): elementwise,
  batched torch functions. ``crowdrl.evaluate`` streams them over the batch of environments,
  one step at a time, so the per-episode numbers need no stored trajectory.
* **episode / aggregate metrics**: take one episode's trajectory (``[T + 1, 2]`` robot positions,
  ``[T]`` per-step flags, ...) or the per-episode records of many episodes, and return a float.
  They are the exact definitions; tests check the streaming evaluation against them.

Reference metrics (CrowdNav++ ``rl/evaluation.py``, see ``docs/evaluation.md``): SR, CR, TR, NT,
PL, ITR, SD; in scenes with static obstacles also CR_obstacle (CR stays the human collisions).
Extra metrics, after Francis et al. 2023 ("Principles and guidelines for evaluating social robot
navigation algorithms"): minimum distance to a human, personal-space compliance, minimum
time-to-collision, path irregularity, jerk, SPL.

Inputs may be torch tensors, numpy arrays or sequences; everything is computed in float64.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import torch

from crowdrl.sim.outcome import Outcome

ArrayLike = torch.Tensor | np.ndarray | Sequence[Any] | float | int

PERSONAL_SPACE = 0.5
"""Personal-space radius (m, surface distance) of the compliance metric."""
MOVE_EPS = 1e-9
"""Displacements shorter than this (m) have no heading (path irregularity skips them)."""


def _t(x: ArrayLike, dtype: torch.dtype = torch.float64) -> torch.Tensor:
    """``x`` as a torch tensor of ``dtype`` (keeps the device of a tensor)."""
    if isinstance(x, torch.Tensor):
        return x.to(dtype)
    return torch.as_tensor(np.array(x), dtype=dtype)


def _mean(x: torch.Tensor) -> float:
    """Mean of a 1-D tensor, NaN when empty."""
    return float(x.mean()) if x.numel() else math.nan


# ---------------------------------------------------------------------------- kernels
def time_to_collision(
    rel_pos: torch.Tensor, rel_vel: torch.Tensor, radius_sum: torch.Tensor | float
) -> torch.Tensor:
    """Constant-velocity time-to-collision, elementwise over ``[..., 2]`` pairs.

    ``rel_pos = p_h - p_r``, ``rel_vel = v_h - v_r``, ``radius_sum = r_r + r_h``. Returns the
    smallest ``t >= 0`` with ``|rel_pos + t rel_vel| <= radius_sum``: ``0`` when the discs
    already overlap, ``inf`` when they never touch (moving apart, parallel or missing).
    """
    a = (rel_vel * rel_vel).sum(-1)
    b = 2.0 * (rel_pos * rel_vel).sum(-1)
    c = (rel_pos * rel_pos).sum(-1) - torch.as_tensor(radius_sum, dtype=a.dtype,
                                                      device=a.device) ** 2
    disc = b * b - 4.0 * a * c
    root = (-b - disc.clamp_min(0.0).sqrt()) / (2.0 * a).clamp_min(1e-300)
    hit = (a > 0) & (disc >= 0) & (root >= 0)
    inf = torch.full_like(a, math.inf)
    return torch.where(c <= 0, torch.zeros_like(a), torch.where(hit, root, inf))


def heading_change(d_prev: torch.Tensor, d_cur: torch.Tensor) -> torch.Tensor:
    """Absolute angle (rad, in ``[0, pi]``) between consecutive motion vectors ``[..., 2]``."""
    cross = d_prev[..., 0] * d_cur[..., 1] - d_prev[..., 1] * d_cur[..., 0]
    dot = (d_prev * d_cur).sum(-1)
    return torch.atan2(cross, dot).abs()


def third_difference(
    p0: torch.Tensor, p1: torch.Tensor, p2: torch.Tensor, p3: torch.Tensor
) -> torch.Tensor:
    """Third finite difference ``p3 - 3 p2 + 3 p1 - p0`` of four consecutive positions."""
    return p3 - 3.0 * p2 + 3.0 * p1 - p0


def human_costs(
    first_with: torch.Tensor, first_alone: torch.Tensor, steps: torch.Tensor,
    path_with: torch.Tensor, path_alone: torch.Tensor, dt: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """What the robot costs each human, from the paired rollouts (``[b, N]`` each).

    ``first_*``: the step (1-based) after which the human first reached its goal, with the robot
    and without it, ``0`` if it did not within the episode's ``steps [b]``; ``path_*``: its walked
    distance (m). Returns ``(delay (s), extra path (m))``: the delay is the arrival time with the
    robot minus without it, a non-arrival counting as the episode's end ``steps * dt``, and NaN
    for a human that arrives in neither rollout.
    """
    end = steps.to(torch.float64)[:, None].expand_as(first_with)
    t_with = torch.where(first_with > 0, first_with.double(), end) * dt
    t_alone = torch.where(first_alone > 0, first_alone.double(), end) * dt
    counted = (first_with > 0) | (first_alone > 0)
    delay = torch.where(counted, t_with - t_alone, math.nan)
    return delay, path_with.double() - path_alone.double()


def human_episode_costs(delay: torch.Tensor, extra_path: torch.Tensor,
                        closest: torch.Tensor) -> dict[str, torch.Tensor]:
    """Per-episode aggregates ``[b]`` of :func:`human_costs` and of each human's closest
    approach to the robot ``closest [b, N]`` (m): means over the humans (the delay's over the
    counted ones, NaN if none; its max likewise) and the number of counted humans."""
    counted = ~torch.isnan(delay)
    n = counted.sum(-1)
    total = torch.where(counted, delay, 0.0).sum(-1)
    worst = torch.where(counted, delay, -math.inf).max(-1).values
    return {"human_delay": torch.where(n > 0, total / n.clamp_min(1), math.nan),
            "human_delay_max": torch.where(n > 0, worst, math.nan),
            "human_delay_n": n,
            "human_extra_path": extra_path.double().mean(-1),
            "human_closest": closest.double().mean(-1)}


# ---------------------------------------------------------------------------- reference metrics
def success_rate(outcome: ArrayLike) -> float:
    """SR (reference): fraction of episodes whose final outcome is ``GOAL``."""
    o = _t(outcome, torch.int64)
    return float((o == Outcome.GOAL).double().mean())


def collision_rate(outcome: ArrayLike) -> float:
    """CR (reference): fraction of episodes whose final outcome is ``COLLISION`` (with a human;
    collisions with static obstacles are :func:`obstacle_collision_rate`'s)."""
    o = _t(outcome, torch.int64)
    return float((o == Outcome.COLLISION).double().mean())


def obstacle_collision_rate(outcome: ArrayLike) -> float:
    """CR_obstacle: fraction of episodes ending in ``COLLISION_OBSTACLE`` (the robot touched a
    static obstacle); SR + CR + CR_obstacle + TR = 1."""
    o = _t(outcome, torch.int64)
    return float((o == Outcome.COLLISION_OBSTACLE).double().mean())


def timeout_rate(outcome: ArrayLike) -> float:
    """TR (reference): fraction of episodes whose final outcome is ``TIMEOUT``."""
    o = _t(outcome, torch.int64)
    return float((o == Outcome.TIMEOUT).double().mean())


def navigation_time(outcome: ArrayLike, time: ArrayLike, time_limit: float) -> float:
    """NT (reference): mean final clock (s) over successful episodes only; ``time_limit`` if none.

    ``time`` is the env's ``("info", "time")`` of the terminal step, i.e. the clock of the
    assessed (pre-move) state, as the reference reads ``global_time`` before the final step.
    """
    o, t = _t(outcome, torch.int64), _t(time)
    ok = o == Outcome.GOAL
    return float(t[ok].mean()) if bool(ok.any()) else float(time_limit)


def path_length(positions: ArrayLike) -> float:
    """PL of one episode (reference): ``sum_t ||p_{t+1} - p_t||`` over its observed positions.

    ``positions`` ``[T + 1, 2]``: the reset observation and every step's ``("next",
    "robot_pos")``, the terminal one included (the real final position, so without the
    reference's spurious jump to the next episode's start). Averaged over **all** episodes.
    """
    p = _t(positions)
    return float(torch.linalg.vector_norm(p[1:] - p[:-1], dim=-1).sum())


def episode_intrusion_ratio(intrusion: ArrayLike) -> float:
    """One episode's ITR term: ``100 * #intrusion steps / #steps`` (``[T]`` bool flags)."""
    f = _t(intrusion)
    return 100.0 * float(f.mean()) if f.numel() else 0.0


def intrusion_time_ratio(intrusion_steps: ArrayLike, steps: ArrayLike) -> float:
    """ITR (reference, %): per episode ``100 * intrusion steps / steps``, averaged over all
    episodes (collisions and timeouts included).

    An intrusion step is the env's ``("info", "intrusion")``: the robot centre within 0.6 m of
    a visible human's ground-truth 5-step future; terminal steps never count.
    """
    i, s = _t(intrusion_steps), _t(steps)
    return _mean(100.0 * i / s.clamp_min(1.0))


def social_distance(intrusion_dist_sum: ArrayLike, intrusion_steps: ArrayLike) -> float:
    """SD (reference, m): mean ``("info", "intrusion_dist")`` (smallest centre distance to a
    visible human's true future) over every intrusion step of all episodes; NaN if none.

    Takes per-episode sums of the distances and counts of intrusion steps.
    """
    total, n = float(_t(intrusion_dist_sum).sum()), float(_t(intrusion_steps).sum())
    return total / n if n > 0 else math.nan


# ---------------------------------------------------------------------------- extra metrics
def min_distance(d_min: ArrayLike) -> float:
    """Extra: smallest robot-human surface distance of one episode (``("info", "d_min")`` of
    every step; negative = overlap). Averaged over episodes."""
    return float(_t(d_min).min())


def personal_space_compliance(d_min: ArrayLike, threshold: float = PERSONAL_SPACE) -> float:
    """Extra: fraction of one episode's steps with ``d_min >= threshold`` (0.5 m)."""
    d = _t(d_min)
    return float((d >= threshold).double().mean()) if d.numel() else 1.0


def min_time_to_collision(
    robot_pos: ArrayLike, robot_vel: ArrayLike, robot_radius: ArrayLike,
    human_pos: ArrayLike, human_vel: ArrayLike, human_radius: ArrayLike,
) -> float:
    """Extra: smallest constant-velocity TTC (s) between the robot and any human over one
    episode; ``inf`` if no pair ever would collide.

    Shapes: robot ``[T, 2]``, humans ``[T, N, 2]``, ``human_radius`` ``[T, N]`` or ``[N]``,
    ``robot_radius`` scalar or ``[T]``. Every human counts (ground truth, visible or not); the
    states are the assessed (pre-action) observations of each step.
    """
    rp, rv, hp, hv = _t(robot_pos), _t(robot_vel), _t(human_pos), _t(human_vel)
    rr = _t(robot_radius)
    rr = rr[..., None] if rr.ndim else rr
    ttc = time_to_collision(hp - rp[..., None, :], hv - rv[..., None, :], _t(human_radius) + rr)
    return float(ttc.min()) if ttc.numel() else math.inf


def path_irregularity(positions: ArrayLike) -> float:
    """Extra (rad/m): total absolute heading change of the robot's motion / path length.

    Headings are those of the non-zero displacements ``p_{t+1} - p_t`` (zero moves are
    skipped); the initial heading is not counted. 0 for a path of zero length.
    """
    p = _t(positions)
    d = p[1:] - p[:-1]
    n = torch.linalg.vector_norm(d, dim=-1)
    moving = d[n > MOVE_EPS]
    length = float(n.sum())
    if moving.shape[0] < 2 or length <= 0:
        return 0.0
    return float(heading_change(moving[:-1], moving[1:]).sum()) / length


def jerk(positions: ArrayLike, dt: float) -> float:
    """Extra (m/s^3): mean norm of the third finite difference of the robot position / dt^3.

    ``positions`` ``[T + 1, 2]``; NaN for fewer than 4 positions.
    """
    p = _t(positions)
    if p.shape[0] < 4:
        return math.nan
    d3 = third_difference(p[:-3], p[1:-2], p[2:-1], p[3:])
    return float(torch.linalg.vector_norm(d3, dim=-1).mean()) / dt**3


def spl(success: ArrayLike, start_goal_dist: ArrayLike, path_len: ArrayLike) -> float:
    """Extra: success weighted by path length, ``mean(S * L / max(L, PL))`` over episodes.

    ``L`` is the straight start-goal distance, ``PL`` the path length, ``S`` 1 on success.
    """
    s, ell, pl = _t(success), _t(start_goal_dist), _t(path_len)
    return _mean(s * ell / torch.maximum(ell, pl).clamp_min(1e-12))


# ---------------------------------------------------------------------------- summary
METRIC_DOCS: dict[str, str] = {
    "SR": "reference: fraction of episodes ending in GOAL",
    "CR": "reference: fraction of episodes ending in COLLISION (with a human)",
    "CR_obstacle": "fraction of episodes ending in COLLISION_OBSTACLE (the robot touched a "
                   "static obstacle; 0 in scenes without obstacles); SR + CR + CR_obstacle + "
                   "TR = 1",
    "TR": "reference: fraction of episodes ending in TIMEOUT",
    "NT": "reference (s): mean terminal-step info.time over successful episodes; time_limit "
          "if none",
    "PL": "reference (m): mean over ALL episodes of the robot path length (sum of step "
          "displacements, terminal move included, no jump to the next episode)",
    "ITR": "reference (%): mean over all episodes of 100 * intrusion steps / steps (intrusion "
           "= robot centre within 0.6 m of a visible human's true 5-step future, terminal "
           "steps excluded)",
    "SD": "reference (m): mean info.intrusion_dist over every intrusion step of all episodes; "
          "null if none",
    "PL_ref": "reference code (m): PL with each episode's terminal move replaced by the jump "
              "to the next test case's start, as the reference's evaluation reads it from the "
              "auto-reset observation (~+6 m; what Table I's PL contains); null if not recorded",
    "PL_success": "extra (m): mean path length over successful episodes (the paper's wording "
                  "of PL); null if none",
    "min_dist": "extra (m): mean over episodes of the episode's smallest robot-human surface "
                "distance info.d_min",
    "personal_space": "extra: mean over episodes of the fraction of steps with d_min >= 0.5 m",
    "min_ttc": "extra (s): mean over episodes with a finite value of the episode's smallest "
               "constant-velocity time-to-collision with any human; null if none",
    "min_ttc_finite": "extra: fraction of episodes with a finite min_ttc",
    "path_irregularity": "extra (rad/m): mean over episodes of total absolute heading change "
                         "of the motion / path length",
    "jerk": "extra (m/s^3): mean over episodes of the mean norm of the third finite difference "
            "of the robot position / dt^3 (episodes with < 3 steps skipped)",
    "SPL": "extra: mean over episodes of success * L / max(L, PL), L = start-goal distance",
    "return": "mean undiscounted episode return (sum of reward)",
    "reward_terms": "mean over episodes of the episode sum of each reward term",
    "counts": "number of episodes per final outcome (goal, collision, collision_obstacle, "
              "timeout)",
    "humans": "what the robot costs the humans (paired robot-free rollout, docs/evaluation.md): "
              "per episode column {mean over the episodes where it is finite, Student-t 95% CI "
              "over them, their number}; delay (s) and delay_max to the first goal, extra_path "
              "(m), closest (m, mean per-human closest surface distance to the robot)",
}

HUMAN_COLUMNS = {"delay": "human_delay", "delay_max": "human_delay_max",
                 "extra_path": "human_extra_path", "closest": "human_closest"}
"""The ``humans`` summary keys and the ``episodes.csv`` columns they aggregate."""


def summarize_humans(episodes: Mapping[str, ArrayLike]) -> dict[str, dict[str, Any]]:
    """The ``humans`` summary: per :data:`HUMAN_COLUMNS` column, ``{"mean", "ci", "n"}`` over
    the episodes where it is finite (a CI over test cases; ``None`` where undefined)."""
    from crowdrl.report.stats import t_ci

    out = {}
    for key, col in HUMAN_COLUMNS.items():
        x = _t(episodes[col])
        x = x[torch.isfinite(x)]
        lo, hi = t_ci(x.numpy())
        out[key] = {"mean": _nan_to_none(_mean(x)), "ci": [_nan_to_none(lo), _nan_to_none(hi)],
                    "n": int(x.numel())}
    return out


def _nan_to_none(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def summarize(episodes: Mapping[str, ArrayLike], *, time_limit: float,
              term_names: Sequence[str] = ()) -> dict[str, Any]:
    """Aggregate per-episode records (columns of ``episodes.csv``) into the metric summary.

    Non-finite values become ``None`` (JSON null). Reward-term columns are ``term_<name>``.
    """
    e = {k: _t(v) if k != "outcome" else _t(v, torch.int64) for k, v in episodes.items()
         if k != "outcome_name"}
    o, pl = e["outcome"], e["path_length"]
    ok = o == Outcome.GOAL
    ttc = e["min_ttc"]
    finite = torch.isfinite(ttc)
    jk = e["jerk"]
    out: dict[str, Any] = {
        "counts": {"goal": int(ok.sum()), "collision": int((o == Outcome.COLLISION).sum()),
                   "collision_obstacle": int((o == Outcome.COLLISION_OBSTACLE).sum()),
                   "timeout": int((o == Outcome.TIMEOUT).sum())},
        "SR": success_rate(o), "CR": collision_rate(o),
        "CR_obstacle": obstacle_collision_rate(o), "TR": timeout_rate(o),
        "NT": navigation_time(o, e["nav_time"], time_limit),
        "PL": _mean(pl),
        "ITR": intrusion_time_ratio(e["intrusion_steps"], e["steps"]),
        "SD": social_distance(e["intrusion_dist_sum"], e["intrusion_steps"]),
        "PL_ref": _mean(e["path_length_ref"]) if "path_length_ref" in e else math.nan,
        "PL_success": _mean(pl[ok]),
        "min_dist": _mean(e["min_dist"]),
        "personal_space": _mean(e["personal_space"]),
        "min_ttc": _mean(ttc[finite]),
        "min_ttc_finite": _mean(finite.double()),
        "path_irregularity": _mean(e["path_irregularity"]),
        "jerk": _mean(jk[torch.isfinite(jk)]),
        "SPL": spl(ok.double(), e["start_goal_dist"], pl),
        "return": _mean(e["return"]),
        "reward_terms": {n: _mean(e[f"term_{n}"]) for n in term_names},
    }
    for k, v in list(out.items()):
        if isinstance(v, float):
            out[k] = _nan_to_none(v)
    out["reward_terms"] = {k: _nan_to_none(v) for k, v in out["reward_terms"].items()}
    if all(c in e for c in HUMAN_COLUMNS.values()):
        out["humans"] = summarize_humans(e)
    return out
