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

from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, field, fields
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
    # when r_pred_timing="auto" scores r_pred: "pre_move" (the pre-move robot against the last
    # observation's predictions, the reference env's Truth / Const vel) or "post_move" (the
    # moved robot against fresh predictions, the reference's GST wrapper)
    r_pred_timing: str = "pre_move"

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


def check_choice(name: str, value: Any, allowed: tuple) -> Any:
    """``value`` if it is one of ``allowed``, else a one-line ``ValueError`` naming ``name``."""
    if value not in allowed:
        raise ValueError(f"{name}={value!r} is not one of {allowed}")
    return value


def check_velocity_rule(velocity: str) -> str:
    """``velocity`` if it is one of :data:`VELOCITY_RULES`, else a one-line ``ValueError``."""
    try:
        return check_choice("velocity", velocity, VELOCITY_RULES)
    except ValueError as e:
        raise ValueError(f"const_vel: {e}") from None


def option(default: Any, *, tags: Mapping[Any, tuple[str, str]] | None = None,
           legacy: Any = None, doc: str = "") -> Any:
    """A field of a predictor's options dataclass (`register_predictor`): its default (the
    reference's behaviour), ``tags`` ``{value: (run-name tag, label)}`` naming the runs of a
    non-default value (``constvel+latest``; `crowdrl.methods.variant_key`), and ``legacy``, the
    value runs saved before the option existed used (a value, or ``fn(humans)``)."""
    return field(default=default, metadata={"tags": dict(tags or {}), "legacy": legacy,
                                            "doc": doc})


@dataclass(frozen=True)
class ConstVelOptions:
    """``const_vel``'s option: which velocity it extrapolates (`ConstVelPredictor`)."""

    velocity: str = option("previous", tags={"latest": ("latest", "latest-displacement const vel")},
                           legacy="latest", doc='"previous" (reference, t-2 -> t-1) | "latest"')

    def __post_init__(self) -> None:
        check_choice("velocity", self.velocity, VELOCITY_RULES)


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


# ------------------------------------------------------------------ the registry
PredictorFactory = Callable[..., Predictor | None]


@dataclass(frozen=True)
class PredictorEntry:
    """A registered predictor: ``fn(*, dt, humans, device, **options) -> Predictor | None``
    (it takes what it needs and ignores the rest), the horizon K of what it builds (the
    observation's layout: a policy is sized from it without building one) and ``options``, the
    frozen dataclass of its own options (None: it has none). The options' fields are
    ``method.<field>`` of the run config; a non-default value names a variant of the method."""

    name: str
    fn: PredictorFactory
    horizon: int = PRED_STEPS
    options: type | None = None


PREDICTORS: dict[str, PredictorEntry] = {}


def register_predictor(name: str, factory: PredictorFactory, *, horizon: int = PRED_STEPS,
                       options: type | None = None, replace: bool = False) -> PredictorEntry:
    """Make ``name`` a predictor of `make_predictor` (and so of ``CrowdNavEnv(predictor=...)``
    and of a method, `crowdrl.methods.register_method`).

    ``horizon`` is K of the predictors ``factory`` builds; ``options`` a frozen dataclass of
    the predictor's own options, each made with `option` (default, run-name tags, legacy value)
    and checked in ``__post_init__`` (a one-line ``ValueError`` naming the field). To add a
    predictor: subclass `Predictor` in a file of your own and call this; a method using it is
    `crowdrl.methods.register_method(Method(..., predictor=name))` (examples/custom_predictor.py).
    """
    if options is not None and not _frozen_dataclass(options):
        raise ValueError(f"register_predictor({name!r}): options must be a frozen dataclass")
    entry = PredictorEntry(name, factory, int(horizon), options)
    return add(PREDICTORS, name, entry, kind="predictor", replace=replace)


def _frozen_dataclass(cls: type) -> bool:
    """Whether ``cls`` is a frozen dataclass."""
    params = getattr(cls, "__dataclass_params__", None)
    return bool(params is not None and params.frozen)


def predictor_entry(name: str) -> PredictorEntry:
    """The registered predictor ``name`` (ValueError naming the registered ones)."""
    return lookup(PREDICTORS, name, kind="predictor", adder="register_predictor")


def predictor_horizon(name: str) -> int:
    """K of the registered predictor ``name`` (0 for ``none``)."""
    return predictor_entry(name).horizon


def predictor_options(name: str, values: Mapping[str, Any] | None = None) -> Any:
    """The typed options of predictor ``name`` (None if it has none) from ``values``: the keys
    that are fields of its options (a method record may hold other predictors' too), the
    defaults for the rest. A bad value raises ``ValueError`` naming the field."""
    cls = predictor_entry(name).options
    if cls is None:
        return None
    own = {f.name for f in fields(cls)}
    return cls(**{k: v for k, v in (values or {}).items() if k in own})


def make_predictor(name: str, *, dt: float = 0.25, humans: str = "orca",
                   device: str | torch.device = "cpu", options: Any = None,
                   **kwargs: Any) -> Predictor | None:
    """Build a registered predictor by name (``none`` returns None: 2-d edges, no predictions).

    ``options``: its typed options (`predictor_options`); ``kwargs``: more keyword arguments
    of its factory, its options' fields among them (e.g. ``velocity="latest"`` for
    ``const_vel``, ``weights=path`` for ``gst``), checked against its options first.
    """
    entry = predictor_entry(name)
    kw = {**(asdict(options) if options is not None else {}), **kwargs}
    if entry.options is not None:
        try:
            predictor_options(name, kw)
        except ValueError as e:
            raise ValueError(f"{name}: {e}") from None
    predictor = entry.fn(dt=dt, humans=humans, device=device, **kw)
    k = predictor.horizon if predictor is not None else 0
    if k != entry.horizon:
        raise ValueError(f"predictor {name!r} predicts {k} steps but was registered with "
                         f"horizon={entry.horizon} (register_predictor)")
    return predictor


register_predictor("none", lambda **_: None, horizon=0)
register_predictor("const_vel", lambda *, dt, velocity="previous", **_: ConstVelPredictor(
    dt=dt, velocity=velocity), options=ConstVelOptions)
register_predictor("truth", lambda **_: TruthPredictor())
# "gst" registers in crowdrl.predict.gst_predictor (imported with the package)
