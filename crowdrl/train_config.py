"""PPO's hyperparameters (`TrainConfig`) and their named values (`TRAIN_PRESETS`, `preset`).

The presets: ``paper`` (the reference, §6 of docs/reference), ``cpu`` (tuned for this library's
batched simulator on a small CPU; ``cpu8m`` at 4x the budget, ``cpu_v1`` its earlier version),
``demo`` (the README's main job) and ``smoke`` (seconds, for tests). Plain data: the Hydra
schema (`crowdrl.config`) and the trainer (`crowdrl.train`) read them from here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import Any


@dataclass
class TrainConfig:
    """PPO hyperparameters (defaults = the reference CrowdNav++/TGRF values, §6)."""

    total_env_steps: int = 10_000_000  # TGRF: 1e7 (CN++ 2e7)
    num_envs: int = 16  # reference: 16 processes; free here (one batched env)
    rollout_len: int = 30  # steps per env per update (= BPTT length)
    lr: float = 4e-5
    adam_eps: float = 1e-5
    lr_schedule: str = "constant"  # "constant" | "linear" (decay to 0)
    clip: float = 0.2
    clip_value: bool = True  # value clipping with the same epsilon (reference)
    value_coef: float = 0.5  # reference total = action + 0.5 * (0.5 * max(sq, sq_clipped))
    entropy_coef: float = 0.0
    max_grad_norm: float = 0.5
    gamma: float = 0.99
    gae_lambda: float = 0.95
    epochs: int = 5
    minibatches: int = 2  # split over envs: whole sequences per minibatch
    normalize_advantage: bool = True  # over the whole update batch (reference)
    timeout: str = "terminal"  # "terminal" (reference, no bootstrap) | "bootstrap"
    net_size: str = "paper"  # "paper" | "small"
    checkpoint_every: int = 200  # updates
    # kept copies checkpoints/u<update>.pt (each evaluated on the test cases after training,
    # checkpoint_evals.csv; the paper's Table statistic): N evenly spaced over the budget, or one
    # every K updates; either way the last is the final model (0 = off)
    checkpoint_series: int = 0
    checkpoint_series_every: int = 0
    # env-steps: also keep (and evaluate) the checkpoint of the first update that reaches them,
    # e.g. the 2 M point of an 8 M run beside its series (0 = none)
    checkpoint_series_at: int = 0
    log_every: int = 20  # updates
    eval_every: int = 0  # updates between learning-curve evaluations (0 = off)
    eval_cases: int = 100
    eval_batch: int = 100
    # first case of the learning-curve evaluations: 0 = the test cases; a range far above them
    # (e.g. 100000) = validation cases for choosing hyperparameters without touching the tests
    eval_case_offset: int = 0
    # the curve's intrusion metrics (ITR, SD) need each human's true 5-step future every step,
    # ~1.5x the evaluation's cost; off = SR / CR / TR / NT / PL only (e.g. time-to-SR tuning)
    eval_intrusion: bool = True
    threads: int = 0  # torch intra-op threads (0 = leave torch's default)
    progress: bool = True

    def validate(self) -> TrainConfig:
        """Raise ``ValueError`` naming the first invalid field."""
        for name in ("total_env_steps", "num_envs", "rollout_len", "epochs", "minibatches",
                     "checkpoint_every", "log_every", "eval_cases", "eval_batch"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        for name in ("lr", "adam_eps", "clip", "max_grad_norm"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        for name in ("value_coef", "entropy_coef"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        for name in ("gamma", "gae_lambda"):
            if not 0 <= getattr(self, name) <= 1:
                raise ValueError(f"{name} must be in [0, 1], got {getattr(self, name)}")
        if self.minibatches > self.num_envs:
            raise ValueError(f"minibatches={self.minibatches} > num_envs={self.num_envs}: "
                             "minibatches split the envs (whole sequences)")
        choices = {"timeout": ("terminal", "bootstrap"), "lr_schedule": ("constant", "linear"),
                   "net_size": ("paper", "small")}
        for name, allowed in choices.items():
            if getattr(self, name) not in allowed:
                raise ValueError(f"{name}={getattr(self, name)!r} is not one of {allowed}")
        for name in ("eval_every", "checkpoint_series", "checkpoint_series_every",
                     "checkpoint_series_at", "eval_case_offset"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.checkpoint_series and self.checkpoint_series_every:
            raise ValueError("set checkpoint_series (N evenly spaced) or checkpoint_series_every "
                             f"(every K updates), not both (got {self.checkpoint_series} and "
                             f"{self.checkpoint_series_every})")
        return self

    @property
    def frames_per_update(self) -> int:
        return self.num_envs * self.rollout_len

    @property
    def num_updates(self) -> int:
        return max(1, math.ceil(self.total_env_steps / self.frames_per_update))

    @property
    def series_updates(self) -> tuple[int, ...]:
        """The updates whose checkpoints are kept (sorted; the last is the final update)."""
        extra = () if not self.checkpoint_series_at else (
            min(self.num_updates, math.ceil(self.checkpoint_series_at / self.frames_per_update)),)
        return series_updates(self.num_updates, self.checkpoint_series,
                              self.checkpoint_series_every, extra)


def series_updates(num_updates: int, n: int = 0, every: int = 0,
                   extra: tuple[int, ...] = ()) -> tuple[int, ...]:
    """``n`` evenly spaced updates ending at ``num_updates`` (``round(i U / n)``, i = 1..n), or
    every ``every`` updates plus ``num_updates``, plus the ``extra`` updates; ``()`` when all
    are empty."""
    if every:
        kept = set(range(every, num_updates + 1, every)) | {num_updates}
    elif n:
        kept = {max(1, round(i * num_updates / n)) for i in range(1, n + 1)}
    else:
        kept = set()
    return tuple(sorted(kept | set(extra)))


TRAIN_PRESETS: dict[str, TrainConfig] = {
    # the reference's PPO and network; a checkpoint kept every 2000 updates (= the paper's "every
    # 2000 episodes", Fig. 8 / Table statistic: 10 + the final one over 1e7 env-steps)
    "paper": TrainConfig(checkpoint_series_every=2000),
    # The CPU profile: small net, many envs (the simulator is batched; 128 x 30 steps, 4
    # minibatches of 32 sequences: the larger matmuls make an env-step ~1.4x cheaper than with
    # 64 envs). lr 1e-3 decayed linearly to 0 over 2 M env-steps, 5 epochs: chosen over 3 seeds
    # per candidate on validation cases (docs/training.md, "The cpu preset").
    "cpu": TrainConfig(total_env_steps=2_000_000, num_envs=128, rollout_len=30, lr=1e-3,
                       lr_schedule="linear", net_size="small", epochs=5, minibatches=4,
                       checkpoint_every=50, log_every=5, eval_every=0, checkpoint_series=11),
    # The cpu preset at 4x the budget (docs/analysis-plan.md 2.1): its linear lr decay stretched
    # over 8 M env-steps, the series of 11 over the whole run plus the 2 M-step update (521).
    "cpu8m": TrainConfig(total_env_steps=8_000_000, num_envs=128, rollout_len=30, lr=1e-3,
                         lr_schedule="linear", net_size="small", epochs=5, minibatches=4,
                         checkpoint_every=50, log_every=5, eval_every=0, checkpoint_series=11,
                         checkpoint_series_at=2_000_000),
    # The cpu preset before issue #12 (named `cpu` until then): 4 M env-steps, lr 3e-4 constant,
    # 5 epochs. results/paper_cpu_v1/ and the CPU runs of docs/training.md were made with it.
    "cpu_v1": TrainConfig(total_env_steps=4_000_000, num_envs=128, rollout_len=30, lr=3e-4,
                          net_size="small", epochs=5, minibatches=4, checkpoint_every=50,
                          log_every=5, eval_every=0, checkpoint_series=11),
    # The README's main job: a policy that navigates within minutes on a 2-core CPU. train=demo
    # also selects a 6-human crowd (conf/train_env/demo.yaml); lr 1e-3 learns it ~2x faster per
    # env-step than 3e-4 (validation cases, docs/training.md).
    "demo": TrainConfig(total_env_steps=384_000, num_envs=128, rollout_len=30, lr=1e-3,
                        net_size="small", epochs=5, minibatches=4, checkpoint_every=20,
                        log_every=5, eval_every=20, eval_cases=50, eval_batch=50,
                        checkpoint_series=3),
    "smoke": TrainConfig(total_env_steps=8 * 10 * 3, num_envs=8, rollout_len=10, lr=3e-4,
                         net_size="small", epochs=2, minibatches=2, checkpoint_every=1,
                         log_every=1, eval_every=2, eval_cases=4, eval_batch=4,
                         progress=False),
}


def preset(name: str, **overrides: Any) -> TrainConfig:
    """A training preset (``paper``, ``cpu``, ``cpu_v1``, ``demo``, ``smoke``) with overrides."""
    if name not in TRAIN_PRESETS:
        raise ValueError(f"unknown training preset {name!r}; valid: {sorted(TRAIN_PRESETS)}")
    known = {f.name for f in fields(TrainConfig)}
    unknown = sorted(set(overrides) - known)
    if unknown:
        raise ValueError(f"unknown training option(s) {unknown}")
    return replace(TRAIN_PRESETS[name], **overrides)
