"""Throughput of ``crowdrl.sim.orca.orca_velocities`` on random crossing-like states.

Usage: ``python benchmarks/orca_throughput.py [--backend native torch] [--threads 1 2]
[--batches 1 64 1024 4096]``. Prints one JSON object per (device, backend, threads, B) with
calls/s, env-steps/s and agent-steps/s (float32; all neighbours within 10 m, time horizon 5 s,
dt 0.25 s). Timings are the median of repeated calls; the minimum and the process CPU time per
call (all threads) are reported too, as the machine may be shared. CUDA always runs the torch
backend.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import time

import torch

from crowdrl._native import native_status
from crowdrl.machine import cpu_model
from crowdrl.sim import orca_native
from crowdrl.sim.orca import BACKENDS, orca_velocities
from crowdrl.sim.orca_native import native_available


def crossing_state(b: int, n: int, device: torch.device, seed: int = 0) -> dict[str, torch.Tensor]:
    """Random circle-crossing-like states, as the simulator sees them mid-episode.

    CrowdNav-style spawn (humans on a circle of radius 4 with noise, goal opposite, no initial
    overlaps: rejection-sampled per human), then 12 ORCA steps of 0.25 s so the humans are in the
    middle of crossing (near, far and a few overlapping pairs). Returns the ``orca_velocities``
    inputs (float32) with the preferred velocity toward the goal.
    """
    g = torch.Generator(device="cpu").manual_seed(seed)
    radius = 0.3 + 0.2 * torch.rand(b, n, generator=g)
    v_pref = 0.5 + torch.rand(b, n, generator=g)
    pos = torch.zeros(b, n, 2)
    for i in range(n):  # rejection sampling, vectorised over environments
        todo = torch.ones(b, dtype=torch.bool)
        for _ in range(100):
            angle = torch.rand(b, generator=g) * 2 * math.pi
            cand = 4.0 * torch.stack((angle.cos(), angle.sin()), dim=-1)
            cand += (torch.rand(b, 2, generator=g) - 0.5) * v_pref[:, i : i + 1]
            gap = (cand.unsqueeze(1) - pos[:, :i]).norm(dim=-1) - radius[:, :i] - radius[:, i:i + 1]
            ok = (gap > 0.2).all(dim=1) & todo
            pos[ok, i] = cand[ok]
            todo &= ~ok
            if not bool(todo.any()):
                break
        pos[todo, i] = cand[todo]
    goal = -pos
    vel = torch.zeros(b, n, 2)
    orca_radius = radius + 0.16

    def pref(p: torch.Tensor) -> torch.Tensor:
        to_goal = goal - p
        d = to_goal.norm(dim=-1, keepdim=True)
        return torch.where(d > 1.0, to_goal / d.clamp_min(1e-9), to_goal)

    for _ in range(12):
        vel = orca_velocities(
            pos, vel, pref(pos), orca_radius, v_pref,
            neighbor_dist=10.0, max_neighbors=n - 1, time_horizon=5.0, dt=0.25,
        )
        pos = pos + 0.25 * vel
    out = dict(pos=pos, vel=vel, pref_vel=pref(pos), radius=orca_radius, max_speed=v_pref)
    return {k: v.to(device=device, dtype=torch.float32) for k, v in out.items()}


def time_calls(
    state: dict[str, torch.Tensor],
    n: int,
    min_time: float = 1.0,
    min_calls: int = 5,
    backend: str = "auto",
) -> tuple[float, float, float]:
    """Median and minimum wall seconds and mean CPU seconds per ``orca_velocities`` call."""
    dev = state["pos"].device

    def call() -> torch.Tensor:
        return orca_velocities(
            **state, neighbor_dist=10.0, max_neighbors=n - 1, time_horizon=5.0, dt=0.25,
            backend=backend,
        )

    def sync() -> None:
        if dev.type == "cuda":
            torch.cuda.synchronize(dev)

    for _ in range(2):
        call()
    sync()
    times: list[float] = []
    cpu0 = time.process_time()
    while sum(times) < min_time or len(times) < min_calls:
        t0 = time.perf_counter()
        call()
        sync()
        times.append(time.perf_counter() - t0)
    cpu = (time.process_time() - cpu0) / len(times)
    return statistics.median(times), min(times), cpu


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--agents", type=int, default=20)
    parser.add_argument("--batches", type=int, nargs="+", default=[1, 64, 1024, 4096])
    parser.add_argument("--min-time", type=float, default=2.0)
    parser.add_argument("--backend", nargs="+", choices=BACKENDS, default=["native", "torch"],
                        help="orca_velocities backends to time on CPU (default: native torch)")
    args = parser.parse_args()
    if "native" in args.backend and not native_available():
        raise SystemExit(f"native backend unavailable: {orca_native.native_error}")
    runs = [(torch.device("cpu"), be, t) for be in args.backend for t in args.threads]
    if torch.cuda.is_available():
        runs.append((torch.device("cuda"), "torch", max(args.threads)))
    states = {b: crossing_state(b, args.agents, torch.device("cpu")) for b in args.batches}
    for dev, backend, threads in runs:
        torch.set_num_threads(threads)
        for b in args.batches:
            state = {k: v.to(dev) for k, v in states[b].items()}
            median, best, cpu = time_calls(state, args.agents, args.min_time, backend=backend)
            print(json.dumps({
                "B": b,
                "agents": args.agents,
                "device": str(dev) if dev.type == "cpu" else torch.cuda.get_device_name(dev),
                "backend": backend,
                "dtype": "float32",
                "threads": torch.get_num_threads(),
                "calls_per_s": round(1.0 / median, 2),
                "ms_per_call": round(1000.0 * median, 3),
                "ms_per_call_min": round(1000.0 * best, 3),
                "cpu_ms_per_call": round(1000.0 * cpu, 3),
                "env_steps_per_s": round(b / median, 1),
                "agent_steps_per_s": round(b * args.agents / median, 1),
                "torch": torch.__version__,
                "native": native_status(), "cpu": cpu_model(),
            }), flush=True)


if __name__ == "__main__":
    main()
