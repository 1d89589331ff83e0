"""Composition of the reward terms per eq. 6 and the reference ``calc_reward``.

Precedence (reference §1.4): timeout (r_timeout = 0) > collision (r_col) > goal (r_goal) >
danger (r_disc) > otherwise (r_pot). r_pred is added on every step, terminal ones included, and
the unicycle penalties r_spin / r_back on every step of a unicycle robot. With the post-move
r_pred timing (the reference's GST) the caller adds r_pred after the move with
`RewardFunction.add_post_move_pred`, which gives 0 on done steps.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from crowdrl.rewards import terms as T
from crowdrl.rewards.config import PRED_TIMINGS, RewardConfig
from crowdrl.sim.outcome import Outcome

KINEMATICS = ("holonomic", "unicycle")
TERM_NAMES = ("r_goal", "r_col", "r_timeout", "r_disc", "r_pot", "r_pred", "r_spin", "r_back")


def resolve_pred_timing(timing: str, predictor_name: str | None) -> str:
    """``"pre_move"`` or ``"post_move"``: when r_pred is computed for a method predicting with
    ``predictor_name`` (None: no predictor).

    ``"auto"`` is the reference's choice per method: its GST r_pred is computed by the vec-env
    wrapper on the moved robot against fresh predictions (TGRF ``vec_pretext_normalize.py``
    :148-183), Truth / Const vel's by the env on the pre-move robot (``crowd_sim_pred.py``
    :141,224-236).
    """
    if timing not in PRED_TIMINGS:
        raise ValueError(
            f"RewardConfig.r_pred_timing must be one of {PRED_TIMINGS}, got {timing!r}")
    if timing != "auto":
        return timing
    return "post_move" if predictor_name == "gst" else "pre_move"


def done_mask(outcome: Tensor) -> Tensor:
    """Where an outcome code ends the episode (goal, collision, timeout)."""
    return (outcome == Outcome.GOAL) | (outcome == Outcome.COLLISION) | (outcome == Outcome.TIMEOUT)


@dataclass
class RewardOutput:
    """One step's reward: ``reward`` [B], ``terms`` (each [B], summing to reward), final
    ``outcome`` [B] (DANGER added) and the updated ``potential`` [B] (D_prev for the next step)."""

    reward: Tensor
    terms: dict[str, Tensor]
    outcome: Tensor
    potential: Tensor


class RewardFunction:
    """Batched reward of one env step, configured by a `RewardConfig`.

    ``has_predictions``: whether the method feeds predicted human positions. A config with
    ``use_pred`` on a method without predictions (No pred, DS-RNN) gets r_pred zeroed and
    ``pred_zeroed`` True. ``kinematics``: "holonomic" | "unicycle". ``dt``: step length (s), used
    by the linear r_disc.
    """

    term_names = TERM_NAMES

    def __init__(
        self, config: RewardConfig, *, has_predictions: bool, kinematics: str, dt: float
    ) -> None:
        self.config = config.validate()
        if kinematics not in KINEMATICS:
            raise ValueError(f"kinematics must be one of {KINEMATICS}, got {kinematics!r}")
        if not dt > 0:
            raise ValueError(f"dt must be > 0, got {dt}")
        self.kinematics = kinematics
        self.dt = float(dt)
        self.use_pred = config.use_pred and has_predictions
        self.pred_zeroed = config.use_pred and not has_predictions
        self.pot_weight = T.pot_weight(
            shape=config.pot_shape,
            factor=config.pot_factor_unicycle if kinematics == "unicycle" else config.pot_factor,
            w=config.w_pot,
            mu=config.mu_pot,
            sigma=config.sigma_pot,
        )

    def __call__(
        self,
        *,
        outcome: Tensor,
        d_min: Tensor,
        goal_dist: Tensor,
        potential: Tensor,
        robot_pos: Tensor | None = None,
        pred_pos: Tensor | None = None,
        pred_mask: Tensor | None = None,
        unicycle_dtheta: Tensor | None = None,
        unicycle_v: Tensor | None = None,
        human_pos: Tensor | None = None,
        human_vel: Tensor | None = None,
        human_radius: Tensor | None = None,
        with_pred: bool = True,
    ) -> RewardOutput:
        """Reward of one step from the simulator's outcome (NOTHING / GOAL / COLLISION / TIMEOUT,
        precedence applied) and the pre-move geometry: ``d_min`` (surface distance to the closest
        human), ``goal_dist`` (D_t), ``potential`` (D_prev). ``robot_pos`` [B, 2] and ``pred_pos``
        [B, N, K, 2] / ``pred_mask`` [B, N] feed r_pred; ``human_pos`` / ``human_vel`` [B, N, 2]
        and ``human_radius`` [B, N] feed the "warning" danger zone; ``unicycle_dtheta`` and
        ``unicycle_v`` (commanded velocity after accumulation) the unicycle penalties.
        ``with_pred=False`` leaves r_pred at 0 (and needs no ``pred_pos``), for the post-move
        timing: `add_post_move_pred` adds it once the fresh predictions exist."""
        cfg = self.config
        timeout = outcome == Outcome.TIMEOUT
        collision = (outcome == Outcome.COLLISION) & ~timeout
        goal = (outcome == Outcome.GOAL) & ~timeout & ~collision
        running = ~(timeout | collision | goal)

        d_zone = self._danger_distance(d_min, robot_pos, human_pos, human_vel, human_radius)
        danger = running & (d_zone < cfg.d_disc)
        nothing = running & ~danger
        zero = torch.zeros_like(d_min)

        disc = T.r_disc(
            d_zone,
            d_disc=cfg.d_disc,
            shape=cfg.disc_shape,
            amplitude=cfg.disc_peak,
            mu=cfg.mu_disc,
            sigma=cfg.sigma_disc,
            factor=cfg.disc_factor,
            dt=self.dt,
        )
        pot = T.r_pot(goal_dist, potential, self.pot_weight)
        terms = {
            "r_goal": T.r_goal(goal, cfg.r_goal, d_min),
            "r_col": T.r_col(collision, cfg.r_col, d_min),
            "r_timeout": T.r_timeout(timeout, cfg.r_timeout, d_min),
            "r_disc": torch.where(danger, disc, zero),
            "r_pot": torch.where(nothing, pot, zero),
            "r_pred": self._r_pred(robot_pos, pred_pos, pred_mask, zero) if with_pred else zero,
            "r_spin": zero,
            "r_back": zero,
        }
        if self.kinematics == "unicycle":
            if unicycle_dtheta is None or unicycle_v is None:
                raise ValueError("unicycle kinematics: pass unicycle_dtheta and unicycle_v")
            terms["r_spin"] = T.r_spin(unicycle_dtheta, cfg.spin_factor)
            terms["r_back"] = T.r_back(unicycle_v, cfg.back_factor)

        updated = nothing if cfg.freeze_potential_in_danger else running
        return RewardOutput(
            reward=sum(terms.values()),
            terms=terms,
            outcome=torch.where(danger, torch.full_like(outcome, Outcome.DANGER), outcome),
            potential=torch.where(updated, goal_dist, potential),
        )

    def add_post_move_pred(
        self, out: RewardOutput, *, robot_pos: Tensor, pred_pos: Tensor | None,
        pred_mask: Tensor | None,
    ) -> RewardOutput:
        """``out`` with r_pred replaced by its post-move value: the moved robot ``robot_pos``
        against the predictions made from the new observation, 0 on done steps.

        This is the reference's GST timing: its wrapper scores the observation the step returns.
        On a done step that observation is the auto-reset start of the next episode, not the
        terminal state, so its r_pred is 0 in practice: with a cleared history (crowdrl, the
        reference's tests) no human has the two consecutive sightings GST needs to be predicted,
        and with the reference's training history (leaked across the reset) a prediction came
        within 0.6 m of the new robot start in 0 of 400 resets at the TGRF clearance 0.5 and in
        1 of 400 (a k = 5 hit) at CN++'s 0.25 (docs/rewards.md).
        """
        zero = torch.zeros_like(out.reward)
        pred = self._r_pred(robot_pos, pred_pos, pred_mask, zero)
        terms = {**out.terms, "r_pred": torch.where(done_mask(out.outcome), zero, pred)}
        return RewardOutput(reward=sum(terms.values()), terms=terms, outcome=out.outcome,
                            potential=out.potential)

    def _danger_distance(
        self,
        d_min: Tensor,
        robot_pos: Tensor | None,
        human_pos: Tensor | None,
        human_vel: Tensor | None,
        human_radius: Tensor | None,
    ) -> Tensor:
        """The distance compared with d_disc: d_min, or the warning-zone effective distance."""
        cfg = self.config
        if cfg.danger_zone == "circle":
            return d_min
        if robot_pos is None or human_pos is None or human_vel is None or human_radius is None:
            raise ValueError(
                'danger_zone="warning" needs robot_pos, human_pos, human_vel and human_radius'
            )
        return T.warning_zone_distance(
            robot_pos,
            human_pos,
            human_vel,
            human_radius,
            robot_radius=cfg.robot_radius,
            d_disc=cfg.d_disc,
            speed_gain=cfg.zone_speed_gain,
            sector=cfg.zone_sector,
        )

    def _r_pred(
        self,
        robot_pos: Tensor | None,
        pred_pos: Tensor | None,
        pred_mask: Tensor | None,
        zero: Tensor,
    ) -> Tensor:
        """r_pred when the config and the method use predictions, zeros otherwise."""
        if not self.use_pred:
            return zero
        if pred_pos is None or robot_pos is None:
            raise ValueError(
                "RewardFunction(has_predictions=True) with use_pred: pass robot_pos and pred_pos "
                "(and pred_mask) at every call, or build it with has_predictions=False"
            )
        return T.r_pred(
            robot_pos,
            pred_pos,
            pred_mask,
            r_col=self.config.r_col,
            radius=self.config.pred_radius,
            exponent_offset=self.config.pred_exponent_offset,
        )
