"""PPO training: one readable loop (TorchRL ``ClipPPOLoss`` + functional GAE).

Every hyperparameter is a field of :class:`TrainConfig`; the presets ``paper`` (the reference,
§6 of docs/reference), ``cpu`` (tuned for this library's batched simulator on a small CPU;
``cpu_v1`` its earlier version), ``demo`` (the README's main job) and ``smoke`` (seconds, for
tests) are in :data:`TRAIN_PRESETS`.

A run directory receives ``progress.csv`` (every ``log_every`` updates), ``curve.csv`` (learning
curve on fixed test cases every ``eval_every`` updates), ``checkpoints/last.pt`` (every
``checkpoint_every`` updates and on SIGINT) and ``model.pt`` (final weights). Training resumes
from ``checkpoints/last.pt``; on the CPU a resumed run reproduces the uninterrupted one exactly
(model, optimiser, torch RNG, simulator state and RNG counters, recurrent state, statistics).
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.envs import TransformedEnv
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value.functional import generalized_advantage_estimate

from crowdrl.experiment import (  # noqa: F401 - RunSpec and the factories, re-exported
    RunSpec,
    env_kwargs,
    make_actor_critic,
    make_env,
    predictor_options,
    with_recurrent_state,
)
from crowdrl.io import (
    append_csv,
    code_commit,
    copy_atomic,
    load_torch,
    notice,
    save_torch_atomic,
    truncate_csv,
)
from crowdrl.machine import warn_if_oversubscribed
from crowdrl.methods import get_method
from crowdrl.sim.outcome import Outcome

CHECKPOINT_VERSION = 1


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

# fields that may differ between a checkpoint and a resumed run (bookkeeping / budget only)
RESUME_FREE_FIELDS = {"total_env_steps", "checkpoint_every", "log_every", "eval_every",
                      "eval_cases", "eval_batch", "progress", "threads", "checkpoint_series",
                      "checkpoint_series_every", "checkpoint_series_at", "eval_case_offset",
                      "eval_intrusion"}


# ---------------------------------------------------------------------------------- loss
def make_loss(ac, cfg: TrainConfig) -> ClipPPOLoss:
    """ClipPPOLoss with the reference's value loss: ``value_coef * 0.5 * max(sq, sq_clipped)``."""
    from crowdrl.policies.common import LOG_PROB_KEY

    loss = ClipPPOLoss(
        actor_network=ac.actor, critic_network=ac.critic, clip_epsilon=cfg.clip,
        entropy_bonus=cfg.entropy_coef > 0, entropy_coeff=cfg.entropy_coef or None,
        critic_coeff=0.5 * cfg.value_coef, loss_critic_type="l2",
        normalize_advantage=False, clip_value=cfg.clip if cfg.clip_value else None)
    loss.set_keys(sample_log_prob=LOG_PROB_KEY, value="state_value", advantage="advantage",
                  value_target="value_target")
    return loss


# ---------------------------------------------------------------------------------- stats
STAT_FIELDS = ("return", "length", "path", "danger", "time")


class EpisodeStats:
    """Per-env accumulators on the device; finished episodes are read once per update."""

    def __init__(self, num_envs: int, term_names: tuple[str, ...], device: torch.device,
                 window: int = 100) -> None:
        self.term_names = term_names
        self.acc = torch.zeros(num_envs, len(STAT_FIELDS) + len(term_names), device=device)
        self.finished: deque[dict[str, float]] = deque(maxlen=window)
        self.total_episodes = 0
        self._records: list[torch.Tensor] = []

    def update(self, before: TensorDictBase, nxt: TensorDictBase) -> None:
        """Accumulate one step (``before`` = the obs acted on, ``nxt`` = the step's result)."""
        dpos = torch.linalg.vector_norm(nxt["robot_pos"] - before["robot_pos"], dim=-1)
        outcome = nxt["info", "outcome"]
        terms = [nxt["reward_terms", k][:, 0] for k in self.term_names]
        step = torch.stack([nxt["reward"][:, 0], torch.ones_like(dpos), dpos,
                            (outcome == Outcome.DANGER).to(dpos.dtype),
                            torch.zeros_like(dpos), *terms], -1)
        self.acc += step
        self.acc[:, 4] = nxt["info", "time"]
        done = nxt["done"][:, 0]
        rec = torch.cat((self.acc, outcome[:, None].to(self.acc.dtype)), -1)
        self._records.append(torch.where(done[:, None], rec, torch.full_like(rec, float("nan"))))
        self.acc = torch.where(done[:, None], torch.zeros_like(self.acc), self.acc)

    def flush(self) -> None:
        """Move this update's finished episodes into the window (one host sync)."""
        if not self._records:
            return
        rec = torch.stack(self._records).flatten(0, 1)
        self._records = []
        rec = rec[~torch.isnan(rec[:, 0])].cpu()
        names = STAT_FIELDS + tuple(self.term_names) + ("outcome",)
        for row in rec.tolist():
            self.finished.append(dict(zip(names, row, strict=True)))
            self.total_episodes += 1

    def summary(self) -> dict[str, float]:
        """SR / CR / TR / NT / PL / ITR (danger-zone ratio) over the last finished episodes."""
        eps = list(self.finished)
        if not eps:
            keys = ["SR", "CR", "TR", "NT", "PL", "ITR", "episode_return", "episode_length"]
            return {k: float("nan") for k in keys + [f"{t}_per_step" for t in self.term_names]}
        n = len(eps)
        out = {f"{k}": sum(e["outcome"] == int(c) for e in eps) / n
               for k, c in (("SR", Outcome.GOAL), ("CR", Outcome.COLLISION),
                            ("TR", Outcome.TIMEOUT))}
        succ = [e for e in eps if e["outcome"] == Outcome.GOAL]
        out["NT"] = sum(e["time"] for e in succ) / len(succ) if succ else float("nan")
        out["PL"] = sum(e["path"] for e in eps) / n
        out["ITR"] = 100 * sum(e["danger"] / max(e["length"], 1) for e in eps) / n
        out["episode_return"] = sum(e["return"] for e in eps) / n
        out["episode_length"] = sum(e["length"] for e in eps) / n
        for k in self.term_names:
            out[f"{k}_per_step"] = sum(e[k] for e in eps) / max(sum(e["length"] for e in eps), 1)
        return out

    def state_dict(self) -> dict[str, Any]:
        return {"acc": self.acc.clone(), "finished": list(self.finished),
                "total_episodes": self.total_episodes}

    def load_state_dict(self, d: dict[str, Any]) -> None:
        self.acc = d["acc"].to(self.acc.device)
        self.finished = deque(d["finished"], maxlen=self.finished.maxlen)
        self.total_episodes = int(d["total_episodes"])


# ---------------------------------------------------------------------------------- I/O
def series_path(run_dir: Path, update: int) -> Path:
    """Where the checkpoint series keeps the copy of update ``update``."""
    return Path(run_dir) / "checkpoints" / f"u{update:06d}.pt"


def _config_record(spec: RunSpec, cfg: TrainConfig) -> dict[str, Any]:
    return {"spec": spec.identity(), "train": asdict(cfg)}


def check_resume_compatible(saved: dict[str, Any], spec: RunSpec, cfg: TrainConfig) -> None:
    """Raise ``ValueError`` naming every field where a checkpoint differs from this run."""
    from crowdrl.experiment import with_added_spec_fields

    now = _config_record(spec, cfg)
    diffs = []
    for key, value in with_added_spec_fields(saved["spec"]).items():
        if now["spec"].get(key) != value:
            diffs.append(f"{key}: checkpoint {value!r} != run {now['spec'].get(key)!r}")
    for key, value in saved["train"].items():
        if key in RESUME_FREE_FIELDS:
            continue
        if now["train"].get(key) != value:
            diffs.append(f"train.{key}: checkpoint {value!r} != run {now['train'].get(key)!r}")
    if diffs:
        raise ValueError("checkpoint was made by a different config: " + "; ".join(diffs))


# ---------------------------------------------------------------------------------- training
@dataclass
class TrainResult:
    run_dir: Path
    updates: int
    frames: int
    episodes: int
    wall_s: float
    interrupted: bool
    last: dict[str, float]
    model: Any = None  # the trained ActorCritic (the weights of model.pt); None if interrupted
    parts: list[dict[str, Any]] = field(default_factory=list)  # see `training_parts`


def training_parts(saved: dict[str, Any] | None, update: int, commit: str | None
                   ) -> list[dict[str, Any]]:
    """The processes that trained a run, as ``{"from_update", "commit", "cpu"}`` records: the
    saved checkpoint's (one part of unknown commit, None, if it predates these records), then
    this process's, which starts at ``update``, runs ``commit`` on this CPU
    (`crowdrl.machine.cpu_model`, with its vector ISA). A resumed run may span code versions
    and machines; its parts say which updates which code trained where (CPUs with other vector
    units round differently, so a run resumed on another one follows another trajectory)."""
    from crowdrl.machine import cpu_model

    if saved is None:
        earlier: list[dict[str, Any]] = []
    else:
        earlier = [dict(p) for p in saved.get("parts", [{"from_update": 0, "commit": None}])]
    return [*earlier, {"from_update": int(update), "commit": commit, "cpu": cpu_model()}]


def _td_to_cpu_dict(td: TensorDictBase) -> dict[str, Any]:
    return td.detach().cpu().to_dict()


LOGGERS = ("csv", "tensorboard", "wandb", "mlflow")
_LOGGER_PACKAGES = {"tensorboard": "tensorboard", "wandb": "wandb", "mlflow": "mlflow"}


def check_logger(kind: str) -> None:
    """Raise ``ValueError`` if ``kind`` is unknown or its package is not installed."""
    if kind not in LOGGERS:
        raise ValueError(f"logger={kind!r} is not one of {LOGGERS}")
    if kind in _LOGGER_PACKAGES:
        import importlib.util

        if importlib.util.find_spec(_LOGGER_PACKAGES[kind]) is None:
            raise ValueError(f"logger={kind} needs the {_LOGGER_PACKAGES[kind]} package "
                             f"(pip install {_LOGGER_PACKAGES[kind]})")


def make_tracker(kind: str, run_dir: Path):
    """A torchrl logger writing into ``run_dir/<kind>/`` (None for ``csv``: the CSV files are
    always written and stay the report's source). Scalars are stepped by env-steps."""
    check_logger(kind)
    if kind == "csv":
        return None
    from torchrl.record.loggers import get_logger

    return get_logger(kind, logger_name=str(Path(run_dir) / kind),
                      experiment_name=Path(run_dir).name)


def close_tracker(tracker) -> None:
    """Flush and close a tracker from `make_tracker` (None: nothing to do)."""
    close = getattr(getattr(tracker, "experiment", None), "close", None)
    if callable(close):
        close()


def _log_row(tracker, prefix: str, row: dict[str, Any]) -> None:
    if tracker is None:
        return
    for k, v in row.items():
        if k not in ("update", "frames") and isinstance(v, int | float) and math.isfinite(v):
            tracker.log_scalar(f"{prefix}/{k}", float(v), step=int(row["frames"]))


EvalHook = Callable[[RunSpec, "TrainConfig", Any, int, int, int], dict[str, Any]]


def train(spec: RunSpec, cfg: TrainConfig, run_dir: str | Path, *,
          resume: bool = True, logger: str = "csv",
          eval_hook: EvalHook | None = None, commit: str | None = None) -> TrainResult:
    """Train ``spec.method`` with PPO into ``run_dir`` (resuming from its last checkpoint).

    ``logger`` also sends the ``progress.csv`` and ``curve.csv`` rows to TensorBoard / W&B /
    MLflow (torchrl's loggers, in ``run_dir/<logger>/``). ``eval_hook(spec, cfg, ac, update,
    frames, episodes) -> row`` makes the learning-curve point every ``eval_every`` updates
    (default: `crowdrl.experiment.learning_curve_point`, the test protocol on ``eval_cases``);
    this module is PPO only. ``commit`` names the running code in the run's `training_parts`
    (default: `crowdrl.io.code_commit`)."""
    cfg.validate()
    get_method(spec.method)  # an unknown method fails here, before anything is written
    if eval_hook is None:
        from crowdrl.experiment import learning_curve_point as eval_hook
    run_dir = Path(run_dir)
    ckpt_path = run_dir / "checkpoints" / "last.pt"
    saved = None
    if resume and ckpt_path.exists():
        saved = load_torch(ckpt_path, fix="delete it to start this run over (or restore a copy "
                           "from checkpoints/u*.pt)")
        check_resume_compatible(saved["config"], spec, cfg)
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    warn_if_oversubscribed()
    torch.manual_seed(spec.seed)
    device = torch.device(spec.device)

    env = make_env(spec, cfg.num_envs)
    ac = make_actor_critic(spec, cfg.net_size)
    collect_env = with_recurrent_state(env, ac)
    params = list(ac.parameters())
    optim = make_optimizer(params, cfg)
    stats = EpisodeStats(cfg.num_envs, env.reward_fn.term_names, device)
    if env.reward_fn.pred_zeroed:
        notice(f"method {spec.method!r} has no predictions: r_pred of reward "
               f"{spec.reward!r} is zeroed")

    update, frames, wall0 = 0, 0, 0.0
    if saved is not None:
        ac.load_state_dict(saved["model"])
        optim.load_state_dict(saved["optim"])
        env.set_state(saved["env"])
        stats.load_state_dict(saved["stats"])
        torch.set_rng_state(saved["torch_rng"])
        td = TensorDict(saved["td"], batch_size=[cfg.num_envs]).to(device)
        update, frames, wall0 = saved["update"], saved["frames"], saved["wall_s"]
        print(f"[crowdrl] {run_dir}: resuming from update {update} of {cfg.num_updates} "
              f"({frames:,} env-steps, {ckpt_path.name})", flush=True)
        truncate_csv(run_dir / "progress.csv", update)
        truncate_csv(run_dir / "curve.csv", update)
    else:
        run_dir.mkdir(parents=True, exist_ok=True)
        # rows of an attempt that was cut before its first checkpoint: this one starts over
        truncate_csv(run_dir / "progress.csv", 0)
        truncate_csv(run_dir / "curve.csv", 0)
        env.set_seed(spec.seed)
        td = collect_env.reset()

    parts = training_parts(saved, update, code_commit() if commit is None else commit)

    def checkpoint() -> None:
        save_torch_atomic({
            "version": CHECKPOINT_VERSION, "config": _config_record(spec, cfg),
            "model": ac.state_dict(), "optim": optim.state_dict(), "env": env.get_state(),
            "stats": stats.state_dict(), "torch_rng": torch.get_rng_state(),
            "td": _td_to_cpu_dict(td), "update": update, "frames": frames,
            "wall_s": wall0 + time.perf_counter() - t_start, "parts": parts,
        }, ckpt_path)

    series = set(cfg.series_updates)
    tracker = make_tracker(logger, run_dir)
    pbar = None
    if cfg.progress:  # a tqdm bar on a terminal, else a line every ~5% (crowdrl.progress)
        from crowdrl.progress import Progress

        pbar = Progress(cfg.num_updates, initial=update, desc=f"{spec.method}-{spec.reward}",
                        unit="upd")
    t_start = time.perf_counter()
    interrupted = False
    last: dict[str, float] = {}
    try:
        while update < cfg.num_updates:
            t0 = time.perf_counter()
            if cfg.lr_schedule == "linear":
                for g in optim.param_groups:
                    g["lr"] = cfg.lr * (1 - update / cfg.num_updates)
            p0 = env.predict_seconds
            batch, td, t_sim = rollout(collect_env, ac, td, cfg, stats)
            t_pred = env.predict_seconds - p0
            t1 = time.perf_counter()
            losses, t_update = ppo_update(batch, ac, optim, params, cfg)
            update += 1
            frames += cfg.frames_per_update
            stats.flush()
            t2 = time.perf_counter()
            if update % cfg.log_every == 0 or update == cfg.num_updates:
                last = {"update": update, "frames": frames, "episodes": stats.total_episodes,
                        "env_steps_per_s": cfg.frames_per_update / (t2 - t0),
                        "rollout_s": t1 - t0, "sim_s": t_sim, "predict_s": t_pred,
                        "update_s": t2 - t1, **t_update,
                        "lr": optim.param_groups[0]["lr"], **losses, **stats.summary()}
                append_csv(run_dir / "progress.csv", last)
                _log_row(tracker, "train", last)
            if cfg.eval_every and (update % cfg.eval_every == 0 or update == cfg.num_updates):
                row = eval_hook(spec, cfg, ac, update, frames, stats.total_episodes)
                # training wall time so far, this and earlier evaluations included
                row["wall_s"] = wall0 + time.perf_counter() - t_start
                append_csv(run_dir / "curve.csv", row)
                _log_row(tracker, "eval", row)
            if (update % cfg.checkpoint_every == 0 or update == cfg.num_updates
                    or update in series):
                checkpoint()
            if update in series:
                copy_atomic(ckpt_path, series_path(run_dir, update))
            if pbar is not None:
                s = stats.summary()
                pbar.update(1, fps=f"{cfg.frames_per_update / (t2 - t0):.0f}",
                            SR=f"{s.get('SR', float('nan')):.2f}",
                            ret=f"{s.get('episode_return', float('nan')):.1f}")
    except KeyboardInterrupt:
        interrupted = True
        checkpoint()
        print(f"\n[crowdrl] interrupted: checkpoint saved at update {update} in {ckpt_path}")
    finally:
        if pbar is not None:
            pbar.close()
        close_tracker(tracker)
    if not interrupted:
        save_torch_atomic({"model": ac.state_dict(), "config": _config_record(spec, cfg)},
                          run_dir / "model.pt")
    return TrainResult(run_dir, update, frames, stats.total_episodes,
                       wall0 + time.perf_counter() - t_start, interrupted, last,
                       None if interrupted else ac,
                       [p for p in parts if p["from_update"] < update])


def rollout(env: TransformedEnv, ac, td: TensorDictBase, cfg: TrainConfig,
            stats: EpisodeStats) -> tuple[TensorDictBase, TensorDictBase, float]:
    """Collect ``rollout_len`` steps from every env of ``env`` (see `with_recurrent_state`);
    returns the ``[B, T]`` batch of what the update reads (`UPDATE_KEYS`, ``advantage`` and
    ``value_target``), the next root TensorDict and the simulator time.

    Each step is ``ac.step`` (the actor's sample and the value in one trunk pass) and
    `CrowdNavEnv.step_and_reset` (TorchRL's ``step_and_maybe_reset`` without its generic
    machinery; the same TensorDicts bit for bit) where `fast_stepper` finds it applies.
    """
    fast = fast_stepper(env, ac)
    keys = (*UPDATE_KEYS, *ac.trunk.in_keys)
    records: dict[Any, list[torch.Tensor]] = {k: [] for k in (*keys, *_NEXT_KEYS)}
    boot = []
    t_sim = 0.0
    with torch.no_grad():
        for _ in range(cfg.rollout_len):
            td = ac.step(td)
            ts = time.perf_counter()
            stepped, nxt = (fast[0].step_and_reset(td, fast[1]) if fast is not None
                            else env.step_and_maybe_reset(td))
            t_sim += time.perf_counter() - ts
            stats.update(stepped, stepped["next"])
            if cfg.timeout == "bootstrap":
                boot.append(ac.critic(stepped["next"].clone())["state_value"])
            for k, v in records.items():
                v.append(stepped.get(k))
            td = nxt
        last_value = ac.heads(td.copy())[1]  # a shallow copy: td keeps no trunk outputs
        batch = TensorDict({}, batch_size=[cfg.num_envs, cfg.rollout_len], device=td.device)
        for k, v in records.items():
            batch.set(k, torch.stack(v, 1))
        value = batch["state_value"]
        next_value = torch.cat((value[:, 1:], last_value[:, None]), 1)
        done = batch["next", "done"]
        if cfg.timeout == "bootstrap":
            trunc = batch["next", "truncated"]
            next_value = torch.where(trunc, torch.stack(boot, 1), next_value)
            terminated = batch["next", "terminated"]
        else:
            terminated = done
        adv, target = generalized_advantage_estimate(
            cfg.gamma, cfg.gae_lambda, value, next_value, batch["next", "reward"], done=done,
            terminated=terminated, time_dim=-2)
        if cfg.normalize_advantage:
            adv = (adv - adv.mean()) / (adv.std() + 1e-5)
        batch.set("advantage", adv)
        batch.set("value_target", target)
    return batch, td, t_sim


# what the PPO update reads of a rollout besides the trunk's inputs (ac.trunk.in_keys)
UPDATE_KEYS = ("action", "action_log_prob", "state_value")
_NEXT_KEYS = (("next", "reward"), ("next", "done"), ("next", "terminated"),
              ("next", "truncated"))


def fast_stepper(env: TransformedEnv, ac) -> tuple[Any, tuple] | None:
    """``(CrowdNavEnv, carried keys)`` when ``env`` is a `CrowdNavEnv`, bare or with the
    zero-filling recurrent-state primer of `with_recurrent_state`, so that
    `CrowdNavEnv.step_and_reset` computes what ``env.step_and_maybe_reset`` does; else None
    (the generic TorchRL path)."""
    from torchrl.envs import TensorDictPrimer

    from crowdrl.envs import CrowdNavEnv

    if isinstance(env, CrowdNavEnv):
        return env, ()
    base = getattr(env, "base_env", None)
    t = getattr(env, "transform", None)
    if not isinstance(base, CrowdNavEnv) or not isinstance(t, TensorDictPrimer) or t.random:
        return None
    keys = set(t.primers.keys(include_nested=True, leaves_only=True))
    defaults = t.default_value if isinstance(t.default_value, dict) else {}
    if keys != set(ac.recurrent_keys) or any(defaults.get(k, None) != 0 for k in keys):
        return None
    return base, tuple(ac.recurrent_keys)


def ppo_loss(ac, mb: TensorDictBase, cfg: TrainConfig) -> dict[str, torch.Tensor]:
    """`make_loss`'s ClipPPOLoss terms on a ``[M, T]`` minibatch, computed directly: one trunk
    pass for both heads, then plain tensor ops, without the loss module's TensorDict and
    functional-parameter machinery. The same function, op for op (tests/test_train.py compares
    it with ClipPPOLoss): with ``w = log pi(a) - log pi_old(a)`` clamped to
    ``[log(1 - clip), log(1 + clip)]`` for the clipped ratio,

    * ``loss_objective = -mean(min(exp(w) A, exp(w_clip) A))``;
    * ``loss_critic = mean(0.5 value_coef max((R - v)^2, (R - v_clip)^2))``, ``v_clip = v_old +
      clamp(v - v_old, -clip, clip)`` (without value clipping the first square only);
    * ``loss_entropy = mean(-entropy_coef H)`` (if ``entropy_coef > 0``);

    and the logged ``kl_approx``, ``clip_fraction`` and ``entropy``."""
    dist, value = ac.heads(mb)
    log_prob = dist.log_prob(mb.get("action"))
    old_log_prob = mb.get("action_log_prob")
    adv = mb.get("advantage")
    eps = torch.tensor(cfg.clip, device=adv.device)  # ClipPPOLoss's buffer: float32 bounds
    log_weight = (log_prob - old_log_prob).unsqueeze(-1)
    clipped = log_weight.clamp((-eps).log1p(), eps.log1p())
    gain = torch.stack([log_weight.exp() * adv, clipped.exp() * adv], -1).min(dim=-1).values
    out = {"loss_objective": (-gain).mean(),
           "clip_fraction": (clipped != log_weight).to(log_weight.dtype).mean(),
           "kl_approx": (old_log_prob - log_prob).unsqueeze(-1).detach().mean()}
    target = mb.get("value_target")
    loss_value = torch.nn.functional.mse_loss(target, value, reduction="none")
    if cfg.clip_value:
        old_value = mb.get("state_value")
        delta = (value - old_value).clamp(-eps, eps)
        loss_value = torch.maximum(loss_value, torch.nn.functional.mse_loss(
            target, old_value + delta, reduction="none"))
    coef = torch.tensor(0.5 * cfg.value_coef, device=adv.device)
    out["loss_critic"] = (coef * loss_value).mean()
    if cfg.entropy_coef > 0:
        entropy = dist.entropy().unsqueeze(-1)
        out["entropy"] = entropy.detach().mean()
        coef = torch.tensor(cfg.entropy_coef, device=adv.device)
        out["loss_entropy"] = (-coef * entropy).mean()
    return out


def make_optimizer(params: list[torch.nn.Parameter], cfg: TrainConfig) -> torch.optim.Adam:
    """Adam with its fused kernel: one pass over each parameter instead of ~10 (the foreach
    form on the CPU runs one kernel per tensor and op: ~10x slower for the paper net). The
    fused kernel rounds differently (~1e-7 relative) and does not bump the parameters' version
    counters, which the policies' weight caches read: `optimizer_step` bumps them."""
    return torch.optim.Adam(params, lr=cfg.lr, eps=cfg.adam_eps, fused=True)


def optimizer_step(optim: torch.optim.Optimizer, params: list[torch.nn.Parameter]) -> None:
    """``optim.step()``, then the parameters' version counters bumped as an unfused step does
    (the HH Attn composed-weight cache and the trunk's feature reuse key on them)."""
    optim.step()
    torch.autograd.graph.increment_version(params)


LOGGED_LOSSES = ("loss_objective", "loss_critic", "loss_entropy", "entropy", "kl_approx",
                 "clip_fraction")


def ppo_update(batch: TensorDictBase, ac, optim, params, cfg: TrainConfig
               ) -> tuple[dict[str, float], dict[str, float]]:
    """``epochs`` passes over ``minibatches`` groups of whole env sequences (`ppo_loss`).

    Returns the mean losses / statistics and the seconds spent in the loss forward passes and in
    backward + optimiser steps (``update_forward_s``, ``update_backward_s``; host time on CUDA).
    The logged values stay on the device until the end (one host sync per update).
    """
    logged: dict[str, list[torch.Tensor]] = {}
    t_fwd = t_bwd = 0.0
    b = batch.shape[0]
    for _ in range(cfg.epochs):
        perm = torch.randperm(b)
        for idx in perm.chunk(cfg.minibatches):
            mb = batch[idx.to(batch.device)]
            ta = time.perf_counter()
            out = ppo_loss(ac, mb, cfg)
            loss = out["loss_objective"] + out["loss_critic"]
            if "loss_entropy" in out:
                loss = loss + out["loss_entropy"]
            tb = time.perf_counter()
            optim.zero_grad(set_to_none=True)
            loss.backward()
            gn = torch.nn.utils.clip_grad_norm_(params, cfg.max_grad_norm)
            optimizer_step(optim, params)
            t_fwd, t_bwd = t_fwd + tb - ta, t_bwd + time.perf_counter() - tb
            for k in LOGGED_LOSSES:
                if k in out:
                    logged.setdefault(k, []).append(out[k].detach())
            logged.setdefault("grad_norm", []).append(gn.detach())
    means = {}
    for k, v in logged.items():  # summed in Python doubles in minibatch order, as logged before
        values = torch.stack(v).tolist()
        means[k] = sum(values) / len(values)
    return means, {"update_forward_s": t_fwd, "update_backward_s": t_bwd}


def preset(name: str, **overrides: Any) -> TrainConfig:
    """A training preset (``paper``, ``cpu``, ``cpu_v1``, ``demo``, ``smoke``) with overrides."""
    if name not in TRAIN_PRESETS:
        raise ValueError(f"unknown training preset {name!r}; valid: {sorted(TRAIN_PRESETS)}")
    known = {f.name for f in fields(TrainConfig)}
    unknown = sorted(set(overrides) - known)
    if unknown:
        raise ValueError(f"unknown training option(s) {unknown}")
    return replace(TRAIN_PRESETS[name], **overrides)
