"""Per-action latency of a trained (or freshly initialised) policy at B = 1, predictor included.

Measures one control step as a robot would run it: predictor update on the observation
history (inside the env's observation), then the policy's deterministic action. Prints JSON.

    python benchmarks/inference_latency.py [--run RUN_DIR] [--method gst] [--size paper]
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time

import torch

from crowdrl._native import native_status
from crowdrl.machine import cpu_model
from crowdrl.train import RunSpec, make_actor_critic, make_env, with_recurrent_state


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--run", default=None, help="a run dir (else a fresh network)")
    ap.add_argument("--method", default="gst")
    ap.add_argument("--size", default="paper", choices=("paper", "small"))
    ap.add_argument("--humans", default="orca")
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    if args.run:
        from crowdrl.policy import load

        pol = load(args.run)
        env, act, ac = pol.make_env(1), pol.step, pol.ac
    else:
        spec = RunSpec(method=args.method, humans=args.humans)
        env = make_env(spec, 1, phase="test")
        ac = make_actor_critic(spec, args.size).eval()

        def act(td):
            with torch.no_grad():
                return ac.act(td, deterministic=True)
    predictor = env.predictor
    env = with_recurrent_state(env, ac)  # carries the GRU state between steps
    td = env.reset()
    policy_ms, predictor_ms = [], []
    for _ in range(args.steps):
        t0 = time.perf_counter()
        td = act(td)
        policy_ms.append((time.perf_counter() - t0) * 1e3)
        if predictor is not None and predictor.needs_history:
            t1 = time.perf_counter()
            with torch.no_grad():
                predictor(td.select("human_pos_history", "human_visible_history",
                                    "visible_masks").clone())
            predictor_ms.append((time.perf_counter() - t1) * 1e3)
        _, td = env.step_and_maybe_reset(td)
    med = statistics.median
    out = {"benchmark": "inference_latency", "method": args.method, "size": args.size,
           "run": args.run, "batch": 1, "policy_ms_median": med(policy_ms[10:]),
           "predictor_ms_median": med(predictor_ms[10:]) if predictor_ms else 0.0,
           "torch": torch.__version__, "python": platform.python_version(),
           "native": native_status(), "cpu": cpu_model(),
           "threads": torch.get_num_threads()}
    out["per_action_ms"] = out["policy_ms_median"] + out["predictor_ms_median"]
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
