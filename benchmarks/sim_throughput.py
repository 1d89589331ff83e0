"""Simulator throughput: env-steps/s of ``CrowdNavEnv`` for B in {1, 64, 1024, 4096} x {orca, sf}.

Each env step is one ``step_and_maybe_reset`` call of TorchRL (auto-resets included) with a
goal-seeking robot, 20 humans, no predictor. Prints one JSON document.

    python benchmarks/sim_throughput.py [--batch 1 64 1024 4096] [--steps 50] [--device cuda]
        [--memory 4096]

``--memory B`` also measures, in a fresh process per human model, how much the peak resident
memory grows over the interpreter with torch / torchrl / crowdrl imported when a B-env simulator
is built, reset and stepped (``peak_rss_increase_mb``; CUDA: peak allocated device memory).
"""

from __future__ import annotations

import argparse
import json
import platform
import resource
import subprocess
import sys
import time

import tensordict
import torch
import torchrl

from crowdrl._native import native_status
from crowdrl.envs import CrowdNavEnv
from crowdrl.machine import cpu_model
from crowdrl.sim.heuristics import goal_seeking_action


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize()


def measure(batch: int, humans: str, device: str, steps: int, warmup: int = 5) -> dict:
    dev = torch.device(device)
    if dev.type == "cuda":
        torch.cuda.reset_peak_memory_stats()
    env = CrowdNavEnv(batch, humans=humans, device=dev, reward="liu", check_nan=False)
    td = env.reset()
    n = max(steps if batch > 1 else steps * 4, 1)
    for i in range(warmup + n):
        if i == warmup:
            _sync(dev)
            t0 = time.perf_counter()
        td.set("action", goal_seeking_action(td))
        _, td = env.step_and_maybe_reset(td)
    _sync(dev)
    dt = time.perf_counter() - t0
    out = {"humans": humans, "batch": batch, "device": str(dev), "steps": n,
           "env_steps_per_s": batch * n / dt, "ms_per_step": dt / n * 1e3}
    if dev.type == "cuda":
        out["peak_cuda_mb"] = torch.cuda.max_memory_allocated() / 2**20
    return out


def _rss_mb() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS"):
                return int(line.split()[1]) / 1024
    return float("nan")


def memory_child(batch: int, humans: str, device: str, steps: int) -> None:
    """Run in a fresh process: print the peak RSS growth caused by a ``batch``-env simulator."""
    torch.set_num_threads(1)
    base = _rss_mb()
    out = measure(batch, humans, device, steps)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    out.update(baseline_rss_mb=base, peak_rss_mb=peak, peak_rss_increase_mb=peak - base,
               final_rss_increase_mb=_rss_mb() - base)
    print(json.dumps(out))


def measure_memory(batch: int, humans: str, device: str, steps: int) -> dict:
    cmd = [sys.executable, __file__, "--_memory-child", str(batch), humans, device, str(steps)]
    res = subprocess.run(cmd, capture_output=True, text=True, check=True)
    return json.loads(res.stdout.strip().splitlines()[-1])


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] == "--_memory-child":
        b, h, d, n = sys.argv[2:6]
        memory_child(int(b), h, d, int(n))
        return
    ap = argparse.ArgumentParser()
    ap.add_argument("--batch", type=int, nargs="+", default=[1, 64, 1024, 4096])
    ap.add_argument("--humans", nargs="+", default=["orca", "sf"])
    ap.add_argument("--steps", type=int, default=30)
    ap.add_argument("--device", nargs="+", default=None)
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--memory", type=int, nargs="*", default=[],
                    help="batch sizes whose peak memory is measured in a fresh process")
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    devices = args.device or (["cpu", "cuda"] if torch.cuda.is_available() else ["cpu"])
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    results = [measure(b, h, d, args.steps) for d in devices for h in args.humans
               for b in args.batch]
    memory = [measure_memory(b, h, d, args.steps) for d in devices for h in args.humans
              for b in args.memory]
    print(json.dumps({
        "benchmark": "sim_throughput",
        "num_humans": 20,
        "results": results,
        "memory": memory,
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "baseline_rss_mb": rss0 / 1024,
        "torch": torch.__version__, "torchrl": torchrl.__version__, "native": native_status(),
        "tensordict": tensordict.__version__, "python": platform.python_version(),
        "threads": torch.get_num_threads(), "cpu": cpu_model(),
        "cuda": torch.cuda.get_device_name() if torch.cuda.is_available() else None,
    }, indent=2))


if __name__ == "__main__":
    main()
