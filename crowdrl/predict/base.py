"""Trajectory predictors as TensorDict modules: none, constant velocity, ground truth.

Every predictor reads what the environment keeps for it and writes ``pred_pos [B, N, K, 2]``
(absolute predicted positions at t+1..t+K, by human ID) and ``pred_mask [B, N]`` (which humans
have a valid prediction). The environment keeps the history buffers (``human_pos_history
[B, M, N, 2]``, ``human_visible_history [B, M, N]``, oldest first, cleared on that env's reset),
for predictors with ``needs_velocity`` each human's last observed velocity *before* this
observation (``human_prev_velocity [B, N, 2]``, see :func:`seen_velocity_step`) and, for
``truth``, the simulator's side-effect-free rollout ``human_future [B, N, K, 2]``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from crowdrl.registry import add, lookup

PRED_STEPS = 5  # K: 1.25 s at dt 0.25 (reference sim.predict_steps)
HISTORY_STEPS = 5  # M: observed steps including now (GST obs_seq_len)


class Predictor(TensorDictModuleBase):
    """Base class: ``horizon`` K, ``history`` M, and what the env must provide."""

    name: str = "base"
    needs_history: bool = False
    needs_future: bool = False
    needs_velocity: bool = False  # reads human_prev_velocity

    def __init__(self, horizon: int = PRED_STEPS, history: int = HISTORY_STEPS) -> None:
        super().__init__()
        if horizon < 1:
            raise ValueError(f"prediction horizon must be >= 1, got {horizon}")
        self.horizon, self.history = horizon, history
        self.out_keys = ["pred_pos", "pred_mask"]

    def check_history(self, hist: torch.Tensor) -> None:
        if hist.shape[1] != self.history:
            raise ValueError(
                f"{self.name}: history of length {hist.shape[1]}, expected {self.history} "
                f"(human_pos_history must be [B, {self.history}, N, 2])")


VELOCITY_RULES = ("previous", "latest")  # const_vel: the reference's rule first (the default)


def check_velocity_rule(velocity: str) -> str:
    """``velocity`` if it is one of :data:`VELOCITY_RULES`, else a one-line ``ValueError``."""
    if velocity not in VELOCITY_RULES:
        raise ValueError(f"const_vel: velocity={velocity!r} is not one of {VELOCITY_RULES}")
    return velocity


def seen_velocity_step(seen: torch.Tensor, vel: torch.Tensor, visible: torch.Tensor,
                       forget: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """One observation of the last-seen velocity buffer ``seen [B, N, 2]``.

    Returns ``(prev, new)``: ``prev`` is what a ``velocity="previous"`` predictor reads now (the
    buffer as the last observation left it, zero where ``forget [B, N]``: a respawn); ``new``
    takes the true velocity ``vel`` (that of the last move) of the humans ``visible [B, N]``
    now and keeps the others' last-seen one. This is the reference's ``last_human_states``
    velocity column copied before the update (``prev_human_pos``).
    """
    prev = torch.where(forget[..., None], torch.zeros_like(seen), seen)
    return prev, torch.where(visible[..., None], vel, prev)


def latest_displacement(hist: torch.Tensor, vis: torch.Tensor) -> torch.Tensor:
    """``p_t - p_{t-1}`` [B, N, 2] from the history; zero unless seen at t-1 and t."""
    both = (vis[:, -1] & vis[:, -2])[..., None]
    return torch.where(both, hist[:, -1] - hist[:, -2], torch.zeros_like(hist[:, -1]))


def extrapolate(p_now: torch.Tensor, disp: torch.Tensor, horizon: int) -> torch.Tensor:
    """``p_t + k disp`` for k = 1..K: [B, N, 2] -> [B, N, K, 2]."""
    k = torch.arange(1, horizon + 1, dtype=p_now.dtype, device=p_now.device)
    return p_now[:, :, None] + k[None, None, :, None] * disp[:, :, None]


class ConstVelPredictor(Predictor):
    """Constant velocity, ``p_t + k dt v``, valid for every human visible now (as the reference).

    ``velocity="previous"`` (the reference's rule, default): v is the human's true velocity at
    the previous observation (its move t-2 -> t-1) if it was seen then, else its last-seen
    velocity, zero if never seen since the reset (``human_prev_velocity``, kept by the env).
    ``velocity="latest"``: ``v = (p_t - p_{t-1}) / dt`` from the history (one step fresher);
    a human seen now but not at t-1 is predicted standing still.
    """

    name = "const_vel"
    needs_history = True

    def __init__(self, dt: float = 0.25, horizon: int = PRED_STEPS,
                 history: int = HISTORY_STEPS, velocity: str = "previous") -> None:
        super().__init__(horizon, history)
        self.dt, self.velocity = dt, check_velocity_rule(velocity)
        self.needs_velocity = velocity == "previous"
        self.in_keys = ["human_pos_history", "human_visible_history"]
        if self.needs_velocity:
            self.in_keys.append("human_prev_velocity")

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        hist, vis = td.get("human_pos_history"), td.get("human_visible_history")
        self.check_history(hist)
        if self.needs_velocity:
            disp = td.get("human_prev_velocity").to(hist.dtype) * self.dt
        else:
            disp = latest_displacement(hist, vis)
        td.set("pred_pos", extrapolate(hist[:, -1], disp, self.horizon))
        td.set("pred_mask", vis[:, -1].clone())
        return td


class TruthPredictor(Predictor):
    """Ground truth: the simulator's own K-step rollout, only for humans the robot sees."""

    name = "truth"
    needs_future = True

    def __init__(self, horizon: int = PRED_STEPS, history: int = HISTORY_STEPS) -> None:
        super().__init__(horizon, history)
        self.in_keys = ["human_future", "visible_masks"]

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        fut = td.get("human_future")
        if fut.shape[2] != self.horizon:
            raise ValueError(f"truth: human_future has {fut.shape[2]} steps, expected "
                             f"{self.horizon}")
        td.set("pred_pos", fut)
        td.set("pred_mask", td.get("visible_masks").clone())
        return td




def _gst(*, humans: str, weights: str | None, device: str | torch.device, mask_quirk: bool,
         **_: Any) -> Predictor:
    from crowdrl.predict.gst_predictor import make_gst_predictor

    return make_gst_predictor(humans=humans, weights=weights, device=device,
                              mask_quirk=mask_quirk)


# name -> factory(**options) (options: dt, humans, weights, device, mask_quirk, velocity; a
# factory takes what it needs and ignores the rest). To add a predictor: subclass `Predictor`
# in a file of your own and call `register_predictor("name", factory)`; a method using it is
# `crowdrl.methods.register_method(Method(..., predictor="name"))`. examples/custom_predictor.py
PREDICTORS: dict[str, Callable[..., Predictor | None]] = {
    "none": lambda **_: None,
    "const_vel": lambda *, dt, velocity, **_: ConstVelPredictor(dt=dt, velocity=velocity),
    "truth": lambda **_: TruthPredictor(),
    "gst": _gst,
}
PREDICTOR_HORIZONS: dict[str, int] = {"none": 0, "const_vel": PRED_STEPS, "truth": PRED_STEPS,
                                      "gst": PRED_STEPS}


def register_predictor(name: str, factory: Callable[..., Predictor | None], *,
                       horizon: int = PRED_STEPS, replace: bool = False) -> None:
    """Make ``name`` a predictor of `make_predictor` (and so of ``CrowdNavEnv(predictor=...)``);
    ``horizon`` is the K of the predictors it builds (the observation's layout: a policy is
    sized from it without building one)."""
    add(PREDICTORS, name, factory, kind="predictor", replace=replace)
    PREDICTOR_HORIZONS[name] = int(horizon)


def predictor_horizon(name: str) -> int:
    """K of the registered predictor ``name`` (0 for ``none``)."""
    lookup(PREDICTORS, name, kind="predictor", adder="register_predictor")
    return PREDICTOR_HORIZONS[name]


def make_predictor(name: str, *, dt: float = 0.25, humans: str = "orca",
                   weights: str | None = None, device: str | torch.device = "cpu",
                   mask_quirk: bool = False, velocity: str = "previous") -> Predictor | None:
    """Build a registered predictor by name (``none`` returns None: 2-d edges, no predictions).

    ``velocity`` is ``const_vel``'s rule (:data:`VELOCITY_RULES`); checked for every name.
    """
    check_velocity_rule(velocity)
    factory = lookup(PREDICTORS, name, kind="predictor", adder="register_predictor")
    return factory(dt=dt, humans=humans, weights=weights, device=device, mask_quirk=mask_quirk,
                   velocity=velocity)
