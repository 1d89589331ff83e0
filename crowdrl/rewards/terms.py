"""Reward terms: small pure functions over batched tensors (``[B]`` unless stated).

Names follow the TGRF paper (§II-B, §III-B): r_goal, r_col, r_timeout, r_disc, r_pot, r_pred, plus
the unicycle penalties r_spin and r_back of the reference code. None of them looks at the outcome
precedence; `crowdrl.rewards.compose.RewardFunction` decides which term is active on which step.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from crowdrl.rewards.tgrf import tgrf

DISC_SHAPES = ("linear", "tgrf", "exponential")
POT_SHAPES = ("linear", "tgrf")


def _constant_where(mask: Tensor, value: float, like: Tensor) -> Tensor:
    """``value`` where ``mask`` holds, 0 elsewhere, in the dtype / device of ``like``."""
    return torch.where(mask, like.new_full((), value), like.new_zeros(()))


def r_goal(reached: Tensor, value: float, like: Tensor) -> Tensor:
    """Arrival reward: ``value`` (+10) where the robot reached its goal."""
    return _constant_where(reached, value, like)


def r_col(collided: Tensor, value: float, like: Tensor) -> Tensor:
    """Collision penalty: ``value`` (-10 TGRF, -20 CN++) where the robot collided."""
    return _constant_where(collided, value, like)


def r_timeout(timed_out: Tensor, value: float, like: Tensor) -> Tensor:
    """Timeout reward: ``value`` (0 in every reference) where the episode timed out."""
    return _constant_where(timed_out, value, like)


def r_disc(
    d_min: Tensor,
    *,
    d_disc: float,
    shape: str,
    amplitude: float = -2.5,
    mu: float = 0.0,
    sigma: float = 0.2,
    factor: float = 10.0,
    dt: float = 0.25,
) -> Tensor:
    """Discomfort penalty inside the danger zone ``d_min < d_disc``, 0 outside.

    shapes (``d_min`` = smallest surface distance to a human, metres):
      - ``linear``: ``factor * (d_min - d_disc) * dt`` (CN++ [13] / DS-RNN [17]; -0.625 at contact
        for factor 10, d_disc 0.25, dt 0.25);
      - ``tgrf``: ``TGRF(amplitude, mu, sigma; d_min)`` (eq. 3; amplitude -2.5 in the TGRF code);
      - ``exponential``: ``amplitude * exp(-|d_min - mu| / sigma)`` (sigma is a decay length).
    """
    if shape == "linear":
        value = factor * (d_min - d_disc) * dt
    elif shape == "tgrf":
        value = tgrf(d_min, amplitude, mu, sigma)
    elif shape == "exponential":
        value = amplitude * torch.exp(-(d_min - mu).abs() / sigma)
    else:
        raise ValueError(f"disc_shape must be one of {DISC_SHAPES}, got {shape!r}")
    return torch.where(d_min < d_disc, value, torch.zeros_like(value))


def pot_weight(*, shape: str, factor: float, w: float, mu: float, sigma: float) -> float:
    """The progress factor: ``factor`` (linear) or eq. 4's ``TGRF(w, mu, sigma; x=mu)``."""
    if shape == "linear":
        return float(factor)
    if shape == "tgrf":
        # eq. 4 evaluates the TGRF at its own mean, so it equals w for any sigma (1.5 in the paper)
        return float(tgrf(mu, w, mu, sigma))
    raise ValueError(f"pot_shape must be one of {POT_SHAPES}, got {shape!r}")


def r_pot(goal_dist: Tensor, potential: Tensor, weight: float) -> Tensor:
    """Potential (progress) reward ``weight * (D_prev - D_t)``; ``potential`` holds ``D_prev``."""
    return weight * (potential - goal_dist)


def pred_penalties(k_steps: int, r_col: float, exponent_offset: int, like: Tensor) -> Tensor:
    """``[K]`` penalties ``r_col / 2^(k + offset)``, k = 1..K (offset 1: reference, 0: eq. 5)."""
    k = torch.arange(1, k_steps + 1, dtype=like.dtype, device=like.device)
    return r_col * torch.pow(2.0, -(k + exponent_offset))


def r_pred(
    robot_pos: Tensor,
    pred_pos: Tensor,
    pred_mask: Tensor | None,
    *,
    r_col: float,
    radius: float = 0.6,
    exponent_offset: int = 1,
) -> Tensor:
    """Prediction penalty of eq. 5 with the reference indexing.

    A hit at predicted step k = 1..K of human i is a centre distance
    ``||robot_pos - pred_pos[:, i, k-1]|| < radius`` (0.6 = 0.3 + 0.3 config radii) for a human with
    ``pred_mask`` True. The penalty of a hit is ``r_col / 2^(k + exponent_offset)`` (-5, -2.5, ...,
    -0.3125 for r_col -20) and r_pred is the minimum over all hits (one worst hit, not a sum), 0
    without a hit. ``robot_pos`` [B, 2], ``pred_pos`` [B, N, K, 2], ``pred_mask`` [B, N] or None.
    """
    batch, _, k_steps, _ = pred_pos.shape
    dist = torch.linalg.vector_norm(pred_pos - robot_pos[:, None, None, :], dim=-1)  # [B, N, K]
    hit = dist < radius
    if pred_mask is not None:
        hit = hit & pred_mask[:, :, None]
    penalty = pred_penalties(k_steps, r_col, exponent_offset, dist)
    values = torch.where(hit, penalty, torch.zeros_like(dist)).reshape(batch, -1)
    zero = robot_pos.new_zeros(batch, 1)
    return torch.cat([values, zero], dim=1).amin(dim=1)


def r_spin(dtheta: Tensor, factor: float) -> Tensor:
    """Unicycle rotation penalty ``-factor * dtheta^2`` (4.5 in CN++ / TGRF, 2 in DS-RNN)."""
    return -factor * dtheta**2


def r_back(v: Tensor, factor: float) -> Tensor:
    """Unicycle reversing penalty ``-factor * |v|`` where the commanded velocity ``v < 0``."""
    return torch.where(v < 0, -factor * v.abs(), torch.zeros_like(v))


def warning_zone_distance(
    robot_pos: Tensor,
    human_pos: Tensor,
    human_vel: Tensor,
    human_radius: Tensor,
    *,
    robot_radius: float,
    d_disc: float,
    speed_gain: float,
    sector: bool,
) -> Tensor:
    """Effective danger distance for speed-dependent warning zones (the ``camrl`` reconstruction).

    Human i's zone reaches ``R_i = d_disc + speed_gain * |v_i|`` beyond its surface and, with
    ``sector``, only covers the sector of full angle ``11 pi/6 * exp(-1.4 |v_i|) + pi/6`` around
    its heading (a full circle when standing, narrowing with speed; after Samsani & Muhammad [30]).
    Returns ``d_disc - max_i(R_i - d_i)`` over the humans whose zone contains the robot
    (``d_i`` = surface distance), ``+inf`` where none does, so ``< d_disc`` means "in a zone" and
    for static humans it reduces to ``d_min``: `r_disc` can then be applied unchanged.
    """
    rel = robot_pos[:, None, :] - human_pos  # human -> robot, [B, N, 2]
    centre = torch.linalg.vector_norm(rel, dim=-1)
    surface = centre - human_radius - robot_radius
    speed = torch.linalg.vector_norm(human_vel, dim=-1)
    reach = d_disc + speed_gain * speed
    inside = surface < reach
    if sector:
        half_angle = 0.5 * (11.0 * math.pi / 6.0 * torch.exp(-1.4 * speed) + math.pi / 6.0)
        cos_angle = (rel * human_vel).sum(-1) / (centre * speed).clamp_min(1e-9)
        inside = inside & (cos_angle >= torch.cos(half_angle))  # a standing human: cos 0 >= -1
    depth = torch.where(inside, reach - surface, torch.full_like(surface, -math.inf))
    best = torch.cat([depth, depth.new_full((depth.shape[0], 1), -math.inf)], dim=1).amax(dim=1)
    return d_disc - best


def r_obst(d_obst: Tensor, *, height: float, sigma: float, reach: float) -> Tensor:
    """Obstacle discomfort: ``TGRF(height, 0, sigma; d_obst)`` where the robot's surface
    distance to the nearest static obstacle ``d_obst < reach``, 0 elsewhere: r_disc's
    Gaussian (eq. 3) applied to the obstacles (``height`` the value at contact)."""
    value = tgrf(d_obst, height, 0.0, sigma)
    return torch.where(d_obst < reach, value, torch.zeros_like(value))
