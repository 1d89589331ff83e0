"""PPO training: one readable loop (TorchRL ``ClipPPOLoss``'s objective + functional GAE).

`PPOTrainer` is PPO over a handed-in environment and actor-critic: `PPOTrainer.step` is one
update (a rollout of ``rollout_len`` steps per env, GAE, ``epochs`` x ``minibatches`` of whole
sequences) and `PPOTrainer.run` loops over updates, calling the hooks registered with
`PPOTrainer.register_op` after each (TorchRL's trainer hooks): the CSV / tracker log, the
learning-curve evaluation, the checkpoint and the progress bar are such hooks.

`train` is a run of it from a `crowdrl.experiment.RunSpec` into a run directory: ``progress.csv``
(every ``log_every`` updates), ``curve.csv`` (learning curve on fixed test cases every
``eval_every`` updates), ``checkpoints/last.pt`` (every ``checkpoint_every`` updates and on
SIGINT; the kept series ``checkpoints/u<update>.pt``) and ``model.pt`` (final weights). Training
resumes from ``checkpoints/last.pt``; on the CPU a resumed run reproduces the uninterrupted one
exactly (model, optimiser, torch RNG, simulator state and RNG counters, recurrent state,
statistics). Hyperparameters and presets: `crowdrl.train_config`.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.envs import TransformedEnv
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value.functional import generalized_advantage_estimate

from crowdrl.experiment import (  # noqa: F401 - RunSpec and the factories, re-exported
    RunSpec,
    learning_curve_point,
    make_actor_critic,
    make_env,
    with_recurrent_state,
)
from crowdrl.experiment.spec import check_resume_compatible, checkpoint_record
from crowdrl.io import append_csv, copy_atomic, load_torch, notice, save_torch_atomic, truncate_csv
from crowdrl.machine import warn_if_oversubscribed
from crowdrl.provenance import process_commit, training_parts  # noqa: F401 - re-exported
from crowdrl.sim.outcome import Outcome
from crowdrl.tracking import close_tracker, log_row, make_tracker
from crowdrl.train_config import (  # noqa: F401 - re-exported (the presets' old home)
    TRAIN_PRESETS,
    TrainConfig,
    preset,
    series_updates,
)

CHECKPOINT_VERSION = 1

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



# ---------------------------------------------------------------------------------- trainer
@dataclass
class UpdateInfo:
    """What one update leaves for the hooks: its mean losses and statistics, and its phase
    times (``rollout_s``, ``sim_s``, ``predict_s``, ``update_s``, ``update_forward_s``,
    ``update_backward_s``) and total seconds."""

    losses: dict[str, float]
    times: dict[str, float]
    seconds: float


Hook = Callable[["PPOTrainer", UpdateInfo], None]


class PPOTrainer:
    """PPO over ``env`` (a `crowdrl.envs.CrowdNavEnv`, bare or carrying the recurrent state:
    `crowdrl.experiment.build.with_recurrent_state`) and ``ac`` (a
    `crowdrl.policies.ActorCritic`) with ``cfg`` (a `TrainConfig`): the optimiser, the episode
    statistics and the loop state (``update``, ``frames``, the next root TensorDict ``td``).

    Hooks ``op(trainer, info)`` registered with `register_op("post_update", op)` run after
    every update, in registration order; each decides its own cadence from ``trainer.update``.
    """

    HOOKS = ("post_update",)

    def __init__(self, env: Any, ac: Any, cfg: TrainConfig) -> None:
        self.env, self.ac, self.cfg = env, ac, cfg
        self.sim = getattr(env, "base_env", env)  # the CrowdNavEnv
        self.params = list(ac.parameters())
        self.optim = make_optimizer(self.params, cfg)
        self.stats = EpisodeStats(cfg.num_envs, self.sim.reward_fn.term_names, self.sim.device)
        self.update = self.frames = 0
        self.td: TensorDictBase | None = None
        self.last: dict[str, float] = {}  # the last logged progress row
        self.hooks: dict[str, list[Hook]] = {k: [] for k in self.HOOKS}
        self._wall0, self._t_run = 0.0, time.perf_counter()

    def register_op(self, dest: str, op: Hook) -> None:
        """Run ``op(trainer, info)`` at ``dest`` (`HOOKS`)."""
        if dest not in self.hooks:
            raise ValueError(f"unknown hook destination {dest!r}; valid: {self.HOOKS}")
        self.hooks[dest].append(op)

    @property
    def wall_s(self) -> float:
        """Training wall time: earlier processes' (a resumed run) and this `run`'s so far."""
        return self._wall0 + time.perf_counter() - self._t_run

    def reset(self, seed: int) -> None:
        """Start from the first episodes of the train stream of ``seed``."""
        self.sim.set_seed(seed)
        self.td = self.env.reset()

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue exactly here (model, optimiser, env, statistics, torch
        RNG, next observation, counters and wall time)."""
        return {"model": self.ac.state_dict(), "optim": self.optim.state_dict(),
                "env": self.sim.get_state(), "stats": self.stats.state_dict(),
                "torch_rng": torch.get_rng_state(), "td": self.td.detach().cpu().to_dict(),
                "update": self.update, "frames": self.frames, "wall_s": self.wall_s}

    def load_state_dict(self, saved: dict[str, Any]) -> None:
        """Continue from `state_dict`'s output (a checkpoint)."""
        self.ac.load_state_dict(saved["model"])
        self.optim.load_state_dict(saved["optim"])
        self.sim.set_state(saved["env"])
        self.stats.load_state_dict(saved["stats"])
        torch.set_rng_state(saved["torch_rng"])
        self.td = TensorDict(saved["td"], batch_size=[self.cfg.num_envs]).to(self.sim.device)
        self.update, self.frames, self._wall0 = saved["update"], saved["frames"], saved["wall_s"]

    def step(self) -> UpdateInfo:
        """One update: rollout, GAE, PPO epochs; then the finished episodes' statistics."""
        cfg, t0 = self.cfg, time.perf_counter()
        if cfg.lr_schedule == "linear":
            for g in self.optim.param_groups:
                g["lr"] = cfg.lr * (1 - self.update / cfg.num_updates)
        p0 = self.sim.predict_seconds
        batch, self.td, t_sim = rollout(self.env, self.ac, self.td, cfg, self.stats)
        t_pred = self.sim.predict_seconds - p0
        t1 = time.perf_counter()
        losses, t_update = ppo_update(batch, self.ac, self.optim, self.params, cfg)
        self.update += 1
        self.frames += cfg.frames_per_update
        self.stats.flush()
        t2 = time.perf_counter()
        times = {"rollout_s": t1 - t0, "sim_s": t_sim, "predict_s": t_pred, "update_s": t2 - t1,
                 **t_update}
        return UpdateInfo(losses, times, t2 - t0)

    def row(self, info: UpdateInfo) -> dict[str, float]:
        """The ``progress.csv`` row of an update."""
        return {"update": self.update, "frames": self.frames,
                "episodes": self.stats.total_episodes,
                "env_steps_per_s": self.cfg.frames_per_update / info.seconds, **info.times,
                "lr": self.optim.param_groups[0]["lr"], **info.losses, **self.stats.summary()}

    def run(self) -> None:
        """Updates until ``cfg.num_updates``, the hooks after each."""
        self._t_run = time.perf_counter()
        while self.update < self.cfg.num_updates:
            info = self.step()
            for op in self.hooks["post_update"]:
                op(self, info)


def every(n: int, t: PPOTrainer) -> bool:
    """The hooks' cadence: every ``n`` updates and at the last one."""
    return t.update % n == 0 or t.update == t.cfg.num_updates


def log_hook(path: Path, tracker: Any) -> Hook:
    """Append the update's row to ``path`` (``progress.csv``) and the tracker every
    ``log_every`` updates."""
    def op(t: PPOTrainer, info: UpdateInfo) -> None:
        if every(t.cfg.log_every, t):
            t.last = t.row(info)
            append_csv(path, t.last)
            log_row(tracker, "train", t.last)
    return op


EvalHook = Callable[[RunSpec, TrainConfig, Any, int, int, int], dict[str, Any]]


def curve_hook(spec: RunSpec, evaluate: EvalHook, path: Path, tracker: Any) -> Hook:
    """``evaluate(spec, cfg, ac, update, frames, episodes) -> row`` every ``eval_every``
    updates, with the training wall time so far (evaluations included), into ``path``
    (``curve.csv``) and the tracker."""
    def op(t: PPOTrainer, info: UpdateInfo) -> None:
        if t.cfg.eval_every and every(t.cfg.eval_every, t):
            row = evaluate(spec, t.cfg, t.ac, t.update, t.frames, t.stats.total_episodes)
            row["wall_s"] = t.wall_s
            append_csv(path, row)
            log_row(tracker, "eval", row)
    return op


def checkpoint_hook(save: Callable[[], Path], run_dir: Path) -> Hook:
    """``save()`` (``checkpoints/last.pt``) every ``checkpoint_every`` updates, at the end and
    at the kept series' updates, which it copies to ``checkpoints/u<update>.pt``."""
    kept: set[int] | None = None

    def op(t: PPOTrainer, info: UpdateInfo) -> None:
        nonlocal kept
        kept = set(t.cfg.series_updates) if kept is None else kept
        if every(t.cfg.checkpoint_every, t) or t.update in kept:
            path = save()
            if t.update in kept:
                copy_atomic(path, series_path(run_dir, t.update))
    return op


def progress_hook(desc: str, initial: int, num_updates: int) -> tuple[Hook, Any]:
    """A tqdm bar on a terminal, else a line every ~5% (`crowdrl.progress`): the hook that
    advances it and the bar (to close)."""
    from crowdrl.progress import Progress

    bar = Progress(num_updates, initial=initial, desc=desc, unit="upd")

    def op(t: PPOTrainer, info: UpdateInfo) -> None:
        s = t.stats.summary()
        bar.update(1, fps=f"{t.cfg.frames_per_update / info.seconds:.0f}",
                   SR=f"{s.get('SR', float('nan')):.2f}",
                   ret=f"{s.get('episode_return', float('nan')):.1f}")
    return op, bar


# ---------------------------------------------------------------------------------- a run
def series_path(run_dir: Path, update: int) -> Path:
    """Where the checkpoint series keeps the copy of update ``update``."""
    return Path(run_dir) / "checkpoints" / f"u{update:06d}.pt"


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


def _resume(run_dir: Path, spec: RunSpec, cfg: TrainConfig, resume: bool
            ) -> dict[str, Any] | None:
    """The run's last checkpoint, checked against this config (None: start over)."""
    path = run_dir / "checkpoints" / "last.pt"
    if not (resume and path.exists()):
        return None
    saved = load_torch(path, fix="delete it to start this run over (or restore a copy from "
                       "checkpoints/u*.pt)")
    check_resume_compatible(saved["config"], spec, cfg)
    return saved


def train(spec: RunSpec, cfg: TrainConfig, run_dir: str | Path, *,
          resume: bool = True, logger: str = "csv",
          eval_hook: EvalHook | None = None, commit: str | None = None) -> TrainResult:
    """Train ``spec.method`` with PPO into ``run_dir`` (resuming from its last checkpoint).

    ``logger`` also sends the ``progress.csv`` and ``curve.csv`` rows to TensorBoard / W&B /
    MLflow (`crowdrl.tracking`, in ``run_dir/<logger>/``). ``eval_hook(spec, cfg, ac, update,
    frames, episodes) -> row`` makes the learning-curve point every ``eval_every`` updates
    (default: `crowdrl.experiment.learning_curve_point`, the test protocol on ``eval_cases``).
    ``commit`` names the running code in the run's `training_parts` (default: this process's,
    `crowdrl.provenance.process_commit`)."""
    cfg.validate()
    spec.validate()  # an unknown method or a bad option fails here, before anything is written
    run_dir = Path(run_dir)
    saved = _resume(run_dir, spec, cfg, resume)
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    warn_if_oversubscribed()
    torch.manual_seed(spec.seed)
    env = make_env(spec, cfg.num_envs)
    ac = make_actor_critic(spec, cfg.net_size)
    t = PPOTrainer(with_recurrent_state(env, ac), ac, cfg)
    if env.reward_fn.pred_zeroed:
        notice(f"method {spec.method!r} has no predictions: r_pred of reward "
               f"{spec.reward!r} is zeroed")
    if saved is not None:
        t.load_state_dict(saved)
        print(f"[crowdrl] {run_dir}: resuming from update {t.update} of {cfg.num_updates} "
              f"({t.frames:,} env-steps, last.pt)", flush=True)
    else:
        run_dir.mkdir(parents=True, exist_ok=True)
        t.reset(spec.seed)
    for log in ("progress.csv", "curve.csv"):  # back to the checkpoint's update (an attempt
        truncate_csv(run_dir / log, t.update)  # cut before its first one: to no rows)
    parts = training_parts(saved, t.update, process_commit() if commit is None else commit)
    ckpt = run_dir / "checkpoints" / "last.pt"

    def checkpoint() -> Path:
        return save_torch_atomic({"version": CHECKPOINT_VERSION,
                                  "config": checkpoint_record(spec, cfg),
                                  **t.state_dict(), "parts": parts}, ckpt)

    tracker = make_tracker(logger, run_dir)
    t.register_op("post_update", log_hook(run_dir / "progress.csv", tracker))
    t.register_op("post_update", curve_hook(spec, eval_hook or learning_curve_point,
                                            run_dir / "curve.csv", tracker))
    t.register_op("post_update", checkpoint_hook(checkpoint, run_dir))
    bar = None
    if cfg.progress:
        hook, bar = progress_hook(f"{spec.method}-{spec.reward}", t.update, cfg.num_updates)
        t.register_op("post_update", hook)
    interrupted = False
    try:
        t.run()
    except KeyboardInterrupt:
        interrupted = True
        checkpoint()
        print(f"\n[crowdrl] interrupted: checkpoint saved at update {t.update} in {ckpt}")
    finally:
        if bar is not None:
            bar.close()
        close_tracker(tracker)
    if not interrupted:
        save_torch_atomic({"model": ac.state_dict(), "config": checkpoint_record(spec, cfg)},
                          run_dir / "model.pt")
    return TrainResult(run_dir, t.update, t.frames, t.stats.total_episodes, t.wall_s,
                       interrupted, t.last, None if interrupted else ac,
                       [p for p in parts if p["from_update"] < t.update])


# ---------------------------------------------------------------------------------- PPO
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


