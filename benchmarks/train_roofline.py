"""Where a PPO update's time goes, against the CPU's limit (docs/benchmarks.md, issue #28).

For a profile (``small``: the ``cpu`` preset's net and batch; ``paper``: the paper preset), runs
``--updates`` updates after a warm-up one and reports per update: wall seconds of each phase
(simulator step, predictor, rollout forward passes, PPO loss forward, backward, gradient clip
and Adam), the ATen ops each phase launches, the arithmetic (GFLOP) of the rollout forward and
of the PPO update (matrix products counted by ``torch.profiler``, the native HH-attention
kernel's counted from its n^2 score entries) and the GFLOP/s they achieve, beside this CPU's
matmul GFLOP/s measured in the same process (a large square product, and the update's largest
product shape). Prints one JSON document.

    python benchmarks/train_roofline.py --sizes small paper --threads 2 [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from collections.abc import Callable
from typing import Any

import torch
from torch.profiler import ProfilerActivity, profile

from crowdrl import train as T
from crowdrl.machine import cpu_model
from crowdrl.policies import attention

_BATCH = ("num_envs", "rollout_len", "epochs", "minibatches", "lr", "net_size")


def matmul_gflops(m: int, k: int, n: int, repeats: int = 20) -> float:
    """Best-of-``repeats`` GFLOP/s of one float32 ``[m, k] @ [k, n]`` product."""
    a, b = torch.randn(m, k), torch.randn(k, n)
    for _ in range(3):
        a @ b
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        a @ b
        best = min(best, time.perf_counter() - t)
    return 2 * m * k * n / best / 1e9


class Phases:
    """Wall seconds of wrapped calls, by phase name."""

    def __init__(self) -> None:
        self.s: dict[str, float] = {}

    def wrap(self, name: str, f: Callable) -> Callable:
        def g(*a: Any, **kw: Any) -> Any:
            t = time.perf_counter()
            out = f(*a, **kw)
            self.s[name] = self.s.get(name, 0.0) + time.perf_counter() - t
            return out
        return g


def attention_gflop(offsets: torch.Tensor, heads: int, d: int, backward: bool) -> float:
    """The ragged HH attention's arithmetic: per position and head, n^2 scores and n^2 weighted
    values of d multiply-adds (forward); the backward's four products of the same size."""
    n2 = float((offsets.diff().double() ** 2).sum())
    return 2 * n2 * heads * d * (2 + (4 if backward else 0)) / 1e9


def measure(size: str, updates: int, method: str) -> dict:
    base = T.preset("cpu" if size == "small" else "paper")
    cfg = T.preset("paper", **{k: getattr(base, k) for k in _BATCH}, progress=False)
    spec = T.RunSpec(method=method, humans="orca", reward="tgrf")
    torch.manual_seed(0)
    env = T.make_env(spec, cfg.num_envs)
    ac = T.make_actor_critic(spec, cfg.net_size)
    wrapped = T.with_recurrent_state(env, ac)
    params = list(ac.parameters())
    optim = T.make_optimizer(params, cfg)
    stats = T.EpisodeStats(cfg.num_envs, env.reward_fn.term_names, torch.device("cpu"))
    env.set_seed(0)
    td = wrapped.reset()
    ph = Phases()
    # the phases, by wrapping what the loop calls (the loop itself is unchanged)
    env.step_and_reset = ph.wrap("sim", env.step_and_reset)
    ac.step = ph.wrap("rollout_forward", ac.step)
    originals = {"ppo_loss": T.ppo_loss, "optimizer_step": T.optimizer_step}
    clip = torch.nn.utils.clip_grad_norm_
    T.ppo_loss = ph.wrap("ppo_forward", T.ppo_loss)
    T.optimizer_step = ph.wrap("adam", T.optimizer_step)
    torch.nn.utils.clip_grad_norm_ = ph.wrap("grad_clip", clip)
    offsets: list[torch.Tensor] = []
    ragged = attention.RaggedAttention.forward

    def spy(ctx, qkv, offs, scale):
        offsets.append(offs)
        return ragged(ctx, qkv, offs, scale)

    try:
        batch, td, _ = T.rollout(wrapped, ac, td, cfg, stats)  # warm-up
        T.ppo_update(batch, ac, optim, params, cfg)
        stats.flush()
        ph.s.clear()
        t_roll = t_upd = pred = 0.0
        for _ in range(updates):
            p0, t0 = env.predict_seconds, time.perf_counter()
            batch, td, _ = T.rollout(wrapped, ac, td, cfg, stats)
            t1 = time.perf_counter()
            T.ppo_update(batch, ac, optim, params, cfg)
            stats.flush()
            t_roll, t_upd = t_roll + t1 - t0, t_upd + time.perf_counter() - t1
            pred += env.predict_seconds - p0
        per = {k: v / updates for k, v in ph.s.items()}
        # ops and FLOPs: one more rollout and update under the profiler (not timed)
        with profile(activities=[ProfilerActivity.CPU], with_flops=True) as prof_roll:
            batch, td, _ = T.rollout(wrapped, ac, td, cfg, stats)
        attention.RaggedAttention.forward = staticmethod(spy)
        with profile(activities=[ProfilerActivity.CPU], with_flops=True) as prof_upd:
            T.ppo_update(batch, ac, optim, params, cfg)
    finally:
        attention.RaggedAttention.forward = staticmethod(ragged)
        T.ppo_loss, T.optimizer_step = originals["ppo_loss"], originals["optimizer_step"]
        torch.nn.utils.clip_grad_norm_ = clip
    sim = per.get("sim", 0.0) - pred / updates
    fwd_roll = per.get("rollout_forward", 0.0)
    upd = t_upd / updates
    bwd = upd - per["ppo_forward"] - per["adam"] - per["grad_clip"]
    sizes = getattr(ac.trunk.base, "sizes", None)  # HH Attn's widths (None: DS-RNN)
    att = 0.0 if sizes is None else sum(
        attention_gflop(o, sizes.attn_heads, sizes.attn_size // sizes.attn_heads, True)
        for o in offsets)
    mm_upd = sum(e.flops for e in prof_upd.key_averages() if e.flops) / 1e9
    mm_roll = sum(e.flops for e in prof_roll.key_averages() if e.flops) / 1e9
    ops_roll = sum(e.count for e in prof_roll.key_averages() if e.key.startswith("aten::"))
    ops_upd = sum(e.count for e in prof_upd.key_averages() if e.key.startswith("aten::"))
    gflop_upd = mm_upd + att
    frames = cfg.frames_per_update
    return {
        "size": size, "method": method, "num_envs": cfg.num_envs,
        "rollout_len": cfg.rollout_len, "epochs": cfg.epochs, "minibatches": cfg.minibatches,
        "updates_timed": updates, "env_steps_per_s": frames / (t_roll + t_upd) * updates,
        "seconds_per_update": {
            "sim": sim, "predictor": pred / updates,
            "rollout_forward": fwd_roll,
            "rollout_other": t_roll / updates - per.get("sim", 0.0) - fwd_roll,
            "ppo_forward": per["ppo_forward"], "ppo_backward": bwd,
            "grad_clip": per["grad_clip"], "adam": per["adam"], "ppo_update_total": upd},
        "aten_ops": {"rollout_per_step": ops_roll / cfg.rollout_len,
                     "update_per_minibatch": ops_upd / (cfg.epochs * cfg.minibatches)},
        "gflop": {"rollout_forward": mm_roll, "ppo_update": gflop_upd,
                  "ppo_update_attention_kernel": att},
        "gflops_achieved": {"rollout_forward": mm_roll / fwd_roll,
                            "ppo_update": gflop_upd / upd,
                            "ppo_forward_backward": gflop_upd / (per["ppo_forward"] + bwd)},
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", nargs="+", default=["small", "paper"])
    ap.add_argument("--updates", type=int, default=4)
    ap.add_argument("--method", default="constvel")
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--note", default="")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    res = [measure(s, args.updates, args.method) for s in args.sizes]
    peak = {"square_1024": matmul_gflops(1024, 1024, 1024),
            # the largest products of the updates: the packed rows through q/k/v (fused)
            "small_rows_5800x64x192": matmul_gflops(5800, 64, 192),
            "paper_rows_1200x512x1536": matmul_gflops(1200, 512, 1536)}
    doc = {"benchmark": "train_roofline", "results": res, "matmul_gflops": peak,
           "cpu": cpu_model(), "threads": torch.get_num_threads(), "torch": torch.__version__,
           "python": platform.python_version(), "note": args.note}
    text = json.dumps(doc, indent=2)
    print(text)
    if args.json:
        with open(args.json, "w") as f:
            f.write(text + "\n")


if __name__ == "__main__":
    main()
