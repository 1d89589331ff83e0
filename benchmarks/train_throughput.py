"""End-to-end PPO throughput (collection + updates) for the ``paper`` and ``small`` nets.

``paper``: the paper preset (paper net, 16 envs x 30 steps); ``small``: the ``cpu`` preset (small
net and its batch).

Runs a few PPO updates of ``crowdrl.train`` and reports env-steps/s with the time per update
split into simulation (env.step without the predictor), the predictor, rollout forward passes
(actor + critic), and the PPO update's loss forward passes and backward + optimiser steps (over
``epochs`` x ``minibatches``). Prints one JSON document.

    python benchmarks/train_throughput.py [--sizes paper small] [--updates 3] [--method constvel]
    python benchmarks/train_throughput.py --sizes small --kernels native torch --rounds 2

``--kernels``: the policies' CPU kernels (HH attention, GRU recurrence; `crowdrl.policies`) as
native or torch, interleaved in one process over ``--rounds`` (same function, float rounding
apart; the simulator and GST kernels stay as they are).
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import json
import os
import platform
import sys
import tempfile
from pathlib import Path
from unittest import mock

import torch
import torchrl

from crowdrl._native import native_status
from crowdrl.machine import cpu_model
from crowdrl.train import RunSpec, preset, train

_BATCH = ("num_envs", "rollout_len", "epochs", "minibatches", "lr", "net_size")
CONFIGS = {
    # the reference's batch (16 envs x 30 steps, 5 epochs, 2 minibatches)
    "paper": {k: getattr(preset("paper"), k) for k in _BATCH},
    # the CPU profile (train=cpu), whose batch and net this follows
    "small": {k: getattr(preset("cpu"), k) for k in _BATCH},
}


def measure(size: str, method: str, humans: str, updates: int, device: str) -> dict:
    cfg = preset("paper", **CONFIGS[size], log_every=1, checkpoint_every=10_000,
                 eval_every=0, progress=False)
    cfg.total_env_steps = cfg.frames_per_update * (updates + 1)
    with tempfile.TemporaryDirectory() as d:
        with contextlib.redirect_stdout(sys.stderr):  # stdout carries only the JSON
            train(RunSpec(method=method, humans=humans, reward="tgrf", device=device), cfg, d)
        rows = list(csv.DictReader((Path(d) / "progress.csv").open()))[1:]  # skip warm-up
    f = lambda k: sum(float(r[k]) for r in rows) / len(rows)  # noqa: E731
    frames = cfg.frames_per_update
    total = f("rollout_s") + f("update_s")
    return {"size": size, "method": method, "humans": humans, "device": device,
            "num_envs": cfg.num_envs, "rollout_len": cfg.rollout_len, "epochs": cfg.epochs,
            "minibatches": cfg.minibatches, "updates_timed": len(rows),
            "env_steps_per_s": frames / total,
            "seconds_per_update": {"sim": f("sim_s") - f("predict_s"),
                                   "predictor": f("predict_s"),
                                   "rollout_forward": f("rollout_s") - f("sim_s"),
                                   "ppo_forward": f("update_forward_s"),
                                   "ppo_backward": f("update_backward_s"),
                                   "ppo_update_total": f("update_s")}}


KERNEL_SWITCHES = ("CROWDRL_ATTN_NATIVE", "CROWDRL_GRU_NATIVE")  # read at every call


def measure_kernels(kernels: str, *args) -> dict:
    """`measure` with the policy kernels ``native`` or ``torch``."""
    flag = "1" if kernels == "native" else "0"
    with mock.patch.dict(os.environ, dict.fromkeys(KERNEL_SWITCHES, flag)):
        return {"kernels": kernels, **measure(*args)}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", nargs="+", default=["paper", "small"])
    ap.add_argument("--method", default="constvel")
    ap.add_argument("--humans", default="orca")
    ap.add_argument("--updates", type=int, default=3)
    ap.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--kernels", nargs="+", choices=["native", "torch"], default=None,
                    help="A/B the policy kernels (default: the process default only)")
    ap.add_argument("--rounds", type=int, default=1, help="repeats of the --kernels sequence")
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    run = (args.method, args.humans, args.updates, args.device)
    if args.kernels:
        res = [measure_kernels(k, s, *run) for _ in range(args.rounds) for s in args.sizes
               for k in args.kernels]
    else:
        res = [measure(s, *run) for s in args.sizes]
    print(json.dumps({"benchmark": "train_throughput", "results": res,
                      "torch": torch.__version__, "torchrl": torchrl.__version__,
                      "native": native_status(), "cpu": cpu_model(),
                      "python": platform.python_version(), "threads": torch.get_num_threads()},
                     indent=2))


if __name__ == "__main__":
    main()
