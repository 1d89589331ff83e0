"""HH Attn's human-human attention on the CPU: `SmallAttention` vs torch's fused kernel.

Times, for each implementation (``small``, ``sdpa``) in the same process, (a) the attention alone
(forward, and forward + backward) at the shapes of a PPO minibatch and of a rollout step, and
(b) one whole PPO minibatch step (ClipPPOLoss forward, backward, Adam) of HH Attn with the
``cpu`` preset's batch, the attention switched by `masked_attention`'s ``impl``. Prints JSON.

    python benchmarks/attention.py [--threads 2] [--repeats 10]
"""

from __future__ import annotations

import argparse
import functools
import json
import time

import torch

import crowdrl.policies.hh_attn as hh_attn
from crowdrl.machine import machine_info
from crowdrl.policies.attention import masked_attention

# (name, rows P, heads, humans N, head width d, with grad)
SHAPES = [("small net, PPO minibatch (32 envs x 30 steps)", 960, 4, 20, 16, True),
          ("small net, rollout step (128 envs)", 128, 4, 20, 16, False),
          ("paper net, PPO minibatch (8 envs x 30 steps)", 240, 8, 20, 64, True)]


def _time(fn, repeats: int) -> float:
    for _ in range(3):
        fn()
    t = time.perf_counter()
    for _ in range(repeats):
        fn()
    return (time.perf_counter() - t) / repeats


def _attend(q, k, v, valid, impl: str, grad: bool) -> torch.Tensor:
    with torch.set_grad_enabled(grad):
        return masked_attention(q, k, v, valid, impl=impl)


def attention_alone(repeats: int) -> list[dict]:
    out = []
    g = torch.Generator().manual_seed(0)
    for name, P, h, N, d, grad in SHAPES:
        q, k, v = (torch.randn(P, h, N, d, generator=g, requires_grad=grad) for _ in range(3))
        valid = torch.arange(N) < torch.randint(1, N + 1, (P, 1), generator=g)
        row = {"shape": name, "P": P, "heads": h, "N": N, "d": d}
        for impl in ("small", "sdpa"):
            fwd = functools.partial(_attend, q, k, v, valid, impl, grad)
            row[f"{impl}_forward_ms"] = 1e3 * _time(fwd, repeats)
            if grad:
                row[f"{impl}_forward_backward_ms"] = 1e3 * _time(
                    lambda f=fwd: f().sum().backward(), repeats)
        key = "forward_backward_ms" if grad else "forward_ms"
        row["speedup"] = row[f"sdpa_{key}"] / row[f"small_{key}"]
        out.append(row)
    return out


def ppo_minibatch(repeats: int) -> dict:
    from crowdrl.train import (
        EpisodeStats,
        RunSpec,
        make_actor_critic,
        make_env,
        make_loss,
        preset,
        rollout,
        with_recurrent_state,
    )

    torch.manual_seed(0)
    cfg = preset("cpu")
    spec = RunSpec(method="constvel")
    env = make_env(spec, cfg.num_envs)
    ac = make_actor_critic(spec, cfg.net_size)
    cenv = with_recurrent_state(env, ac)
    loss_module = make_loss(ac, cfg)
    stats = EpisodeStats(cfg.num_envs, env.reward_fn.term_names, torch.device("cpu"))
    env.set_seed(0)
    batch, _, _ = rollout(cenv, ac, cenv.reset(), cfg, stats)
    mb = batch[torch.arange(cfg.num_envs // cfg.minibatches)]
    params = list(ac.parameters())
    optim = torch.optim.Adam(params, lr=0.0, foreach=True)  # lr 0: every repeat is the same step

    def step() -> None:
        out = loss_module(mb)
        optim.zero_grad(set_to_none=True)
        (out["loss_objective"] + out["loss_critic"]).backward()
        torch.nn.utils.clip_grad_norm_(params, cfg.max_grad_norm)
        optim.step()

    row = {"rows": mb.numel(), "envs": mb.shape[0], "steps": mb.shape[1]}
    original = hh_attn.masked_attention
    try:
        for impl in ("small", "sdpa"):
            hh_attn.masked_attention = functools.partial(original, impl=impl)
            row[f"{impl}_step_ms"] = 1e3 * _time(step, repeats)
    finally:
        hh_attn.masked_attention = original
    row["speedup"] = row["sdpa_step_ms"] / row["small_step_ms"]
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--repeats", type=int, default=10)
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    print(json.dumps({"benchmark": "attention", "attention": attention_alone(args.repeats),
                      "ppo_minibatch_step": ppo_minibatch(args.repeats), **machine_info()},
                     indent=2))


if __name__ == "__main__":
    main()
