"""Composition of the reward terms per eq. 6 and the reference ``calc_reward``.

Every term, built-in or added, is a registered `crowdrl.rewards.registry.RewardTerm` reading
the TensorDict of the assessed step; `RewardFunction` applies the outcome precedence once and
sums the terms.

Precedence (reference §1.4): timeout (r_timeout = 0) > collision (r_col; with a human or, in a
scene with static obstacles, an obstacle) > goal (r_goal) > danger (r_disc) > otherwise (r_pot).
r_pred is added on every step, terminal ones included, and the unicycle penalties r_spin /
r_back on every step of a unicycle robot. With the post-move
r_pred timing (the reference's GST) the caller adds r_pred after the move with
`RewardFunction.add_post_move_pred`, which gives 0 on done steps.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from torch import Tensor

from crowdrl.rewards import terms as T
from crowdrl.rewards.config import PRED_TIMINGS, RewardConfig
from crowdrl.rewards.registry import TERM_NAMES, get_term, register_term
from crowdrl.sim.outcome import Outcome, is_collision

KINEMATICS = ("holonomic", "unicycle")


def resolve_pred_timing(timing: str, predictor_timing: str | None) -> str:
    """``"pre_move"`` or ``"post_move"``: when r_pred is computed for a method whose predictor
    declares ``predictor_timing`` (`crowdrl.predict.base.Predictor.r_pred_timing`; None: no
    predictor).

    ``"auto"`` is the predictor's own, the reference's choice per method: its GST r_pred is
    computed by the vec-env wrapper on the moved robot against fresh predictions (TGRF
    ``vec_pretext_normalize.py`` :148-183), Truth / Const vel's by the env on the pre-move robot
    (``crowd_sim_pred.py`` :141,224-236).
    """
    if timing not in PRED_TIMINGS:
        raise ValueError(
            f"RewardConfig.r_pred_timing must be one of {PRED_TIMINGS}, got {timing!r}")
    if timing != "auto":
        return timing
    return predictor_timing or "pre_move"


def done_mask(outcome: Tensor) -> Tensor:
    """Where an outcome code ends the episode (goal, collision of either kind, timeout)."""
    return (outcome == Outcome.GOAL) | is_collision(outcome) | (outcome == Outcome.TIMEOUT)


@dataclass
class RewardOutput:
    """One step's reward: ``reward`` [B], ``terms`` (each [B], summing to reward), final
    ``outcome`` [B] (DANGER added) and the updated ``potential`` [B] (D_prev for the next step)."""

    reward: Tensor
    terms: dict[str, Tensor]
    outcome: Tensor
    potential: Tensor


# ---------------------------------------------------------------- the built-in terms
def _constant(state: TensorDictBase, value: float) -> Tensor:
    return state["d_min"].new_full(state["d_min"].shape, value)


@register_term("r_goal", when="goal")
def _r_goal(state: TensorDictBase, reward: RewardFunction) -> Tensor:
    """+10 on arrival."""
    return _constant(state, reward.config.r_goal)


@register_term("r_col", when="collision")
def _r_col(state: TensorDictBase, reward: RewardFunction) -> Tensor:
    """-10 (TGRF) / -20 (CN++) on collision (with a human or a static obstacle)."""
    return _constant(state, reward.config.r_col)


@register_term("r_timeout", when="timeout")
def _r_timeout(state: TensorDictBase, reward: RewardFunction) -> Tensor:
    """0 in every reference."""
    return _constant(state, reward.config.r_timeout)


@register_term("r_disc", when="danger")
def _r_disc(state: TensorDictBase, reward: RewardFunction) -> Tensor:
    """The discomfort penalty of the config's shape on ``d_zone``."""
    cfg = reward.config
    return T.r_disc(state["d_zone"], d_disc=cfg.d_disc, shape=cfg.disc_shape,
                    amplitude=cfg.disc_peak, mu=cfg.mu_disc, sigma=cfg.sigma_disc,
                    factor=cfg.disc_factor, dt=reward.dt)


@register_term("r_pot", when="nothing")
def _r_pot(state: TensorDictBase, reward: RewardFunction) -> Tensor:
    """Progress ``weight * (D_prev - D_t)``."""
    return T.r_pot(state["goal_dist"], state["potential"], reward.pot_weight)


@register_term("r_pred", when="always")
def _r_pred(state: TensorDictBase, reward: RewardFunction) -> Tensor:
    """The prediction penalty (eq. 5), 0 unless the config and the method use predictions."""
    if not reward.use_pred:
        return torch.zeros_like(state["d_min"])
    if "pred_pos" not in state.keys():
        raise ValueError(
            "RewardFunction(has_predictions=True) with use_pred: the step's state needs "
            "pred_pos (and pred_mask), or build it with has_predictions=False")
    cfg = reward.config
    mask = state["pred_mask"] if "pred_mask" in state.keys() else None
    return T.r_pred(state["robot_pos"], state["pred_pos"], mask, r_col=cfg.r_col,
                    radius=cfg.pred_radius, exponent_offset=cfg.pred_exponent_offset)


def _unicycle(state: TensorDictBase, reward: RewardFunction, term, key: str,
              factor: float) -> Tensor:
    """``term(state[key], factor)`` for a unicycle robot, 0 for a holonomic one."""
    if reward.kinematics != "unicycle":
        return torch.zeros_like(state["d_min"])
    if "cmd_dtheta" not in state.keys() or "cmd_v" not in state.keys():
        raise ValueError("unicycle kinematics: the step's state needs cmd_dtheta and cmd_v")
    return term(state[key], factor)


@register_term("r_spin", when="always")
def _r_spin(state: TensorDictBase, reward: RewardFunction) -> Tensor:
    """Unicycle rotation penalty (0 for a holonomic robot)."""
    return _unicycle(state, reward, T.r_spin, "cmd_dtheta", reward.config.spin_factor)


@register_term("r_back", when="always")
def _r_back(state: TensorDictBase, reward: RewardFunction) -> Tensor:
    """Unicycle reversing penalty (0 for a holonomic robot)."""
    return _unicycle(state, reward, T.r_back, "cmd_v", reward.config.back_factor)


def step_state(**tensors: Tensor | None) -> TensorDict:
    """The assessed-step TensorDict from keyword tensors (None values left out); batch = the
    first dimension of ``d_min``. Keys: `crowdrl.rewards.registry.STEP_KEYS`."""
    items = {k: v for k, v in tensors.items() if v is not None}
    return TensorDict(items, batch_size=items["d_min"].shape[:1], device=items["d_min"].device)


class RewardFunction:
    """Batched reward of one env step, configured by a `RewardConfig`.

    ``has_predictions``: whether the method feeds predicted human positions. A config with
    ``use_pred`` on a method without predictions (No pred, DS-RNN) gets r_pred zeroed and
    ``pred_zeroed`` True. ``kinematics``: "holonomic" | "unicycle". ``dt``: step length (s), used
    by the linear r_disc. The terms are the built-in `TERM_NAMES` and the config's
    ``extra_terms``, each looked up in the term registry.
    """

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
        self.terms = tuple(get_term(n) for n in (*TERM_NAMES, *config.extra_terms))
        self.term_names = tuple(t.name for t in self.terms)

    def __call__(self, state: TensorDictBase | None = None, *, with_pred: bool = True,
                 **tensors: Tensor | None) -> RewardOutput:
        """Reward of one step from the assessed-step TensorDict ``state`` (or its tensors as
        keywords, see `step_state`): the simulator's ``outcome`` (NOTHING / GOAL / COLLISION /
        TIMEOUT, precedence applied), ``d_min``, ``goal_dist`` (D_t), ``potential`` (D_prev), the
        robot and human states (``robot_pos``, ``human_pos`` / ``human_vel`` / ``human_radius``
        for the "warning" danger zone), ``pred_pos`` / ``pred_mask`` for r_pred and ``cmd_v`` /
        ``cmd_dtheta`` for the unicycle penalties. ``with_pred=False`` leaves r_pred at 0 (and
        needs no ``pred_pos``), for the post-move timing: `add_post_move_pred` adds it once the
        fresh predictions exist."""
        if state is None:
            state = step_state(**tensors)
        elif tensors:
            raise TypeError("RewardFunction: pass a state TensorDict or keyword tensors, not both")
        cfg = self.config
        outcome, d_min = state["outcome"], state["d_min"]
        timeout = outcome == Outcome.TIMEOUT
        collision = is_collision(outcome) & ~timeout
        goal = (outcome == Outcome.GOAL) & ~timeout & ~collision
        running = ~(timeout | collision | goal)
        state = state.clone(False).set("d_zone", self._danger_distance(state))
        danger = running & (state["d_zone"] < cfg.d_disc)
        nothing = running & ~danger
        masks = {"timeout": timeout, "collision": collision, "goal": goal, "danger": danger,
                 "nothing": nothing, "running": running}
        zero = torch.zeros_like(d_min)
        terms = {}
        for term in self.terms:
            if term.name == "r_pred" and not with_pred:
                terms[term.name] = zero
                continue
            value = term.fn(state, self)
            terms[term.name] = value if term.when == "always" else torch.where(
                masks[term.when], value, zero)
        updated = nothing if cfg.freeze_potential_in_danger else running
        return RewardOutput(
            reward=sum(terms.values()),
            terms=terms,
            outcome=torch.where(danger, torch.full_like(outcome, Outcome.DANGER), outcome),
            potential=torch.where(updated, state["goal_dist"], state["potential"]),
        )

    def add_post_move_pred(
        self, out: RewardOutput, state: TensorDictBase | None = None, **tensors: Tensor | None,
    ) -> RewardOutput:
        """``out`` with r_pred replaced by its post-move value: the moved robot (``robot_pos``
        of ``state``, or keyword tensors) against the predictions made from the new observation
        (``pred_pos`` / ``pred_mask``), 0 on done steps.

        This is the reference's GST timing: its wrapper scores the observation the step returns.
        On a done step that observation is the auto-reset start of the next episode, not the
        terminal state, so its r_pred is 0 in practice: with a cleared history (crowdrl, the
        reference's tests) no human has the two consecutive sightings GST needs to be predicted,
        and with the reference's training history (leaked across the reset) a prediction came
        within 0.6 m of the new robot start in 0 of 400 resets at the TGRF clearance 0.5 and in
        1 of 400 (a k = 5 hit) at CN++'s 0.25 (docs/rewards.md).
        """
        zero = torch.zeros_like(out.reward)
        if state is None:
            state = step_state(d_min=zero, **tensors)
        elif "d_min" not in state.keys():
            state = state.clone(False).set("d_min", zero)
        pred = _r_pred(state, self)
        terms = {**out.terms, "r_pred": torch.where(done_mask(out.outcome), zero, pred)}
        return RewardOutput(reward=sum(terms.values()), terms=terms, outcome=out.outcome,
                            potential=out.potential)

    def _danger_distance(self, state: TensorDictBase) -> Tensor:
        """The distance compared with d_disc: d_min, or the warning-zone effective distance."""
        cfg = self.config
        if cfg.danger_zone == "circle":
            return state["d_min"]
        missing = [k for k in ("robot_pos", "human_pos", "human_vel", "human_radius")
                   if k not in state.keys()]
        if missing:
            raise ValueError(f'danger_zone="warning" needs robot_pos, human_pos, human_vel and '
                             f"human_radius in the step's state (missing {missing})")
        return T.warning_zone_distance(
            state["robot_pos"],
            state["human_pos"],
            state["human_vel"],
            state["human_radius"],
            robot_radius=cfg.robot_radius,
            d_disc=cfg.d_disc,
            speed_gain=cfg.zone_speed_gain,
            sector=cfg.zone_sector,
        )
