"""Static obstacles' cost: env-steps/s with vs without obstacles and a lidar (issue #30 item 7).

B envs (1,024), 20 humans, goal-seeking robot, ORCA and social-force humans; each env step is
one ``CrowdNavEnv.step_and_reset`` (the training loop's step, auto-resets included). The two
settings run the same people (circle crossing's robot and humans, test phase):

* ``plain``: ``scenario="circle_crossing"``, no obstacles, no lidar (today's env);
* ``obstacles``: ``circular_crossing_obstacles`` with exactly 6 boxes per case and a 32-ray
  lidar (``lidar_rays=32``, rays against the obstacles and the humans, ``lidar_humans=True``);
* ``occlusion``: the same plus ``occlusion=True`` (the line of sight to every human).

All are built once and measured side by side in one process, in interleaved rounds (plain,
obstacles, occlusion, plain, ...), so that a machine whose load drifts slows them alike; the
median rate of the rounds is reported with the ratios to plain. Prints one JSON document.

    python benchmarks/obstacle_throughput.py [--batch 1024] [--rounds 5] [--steps 10]
        [--threads 1] [--note "..."]
"""

from __future__ import annotations

import argparse
import functools
import json
import platform
import statistics
import time

import torch

from crowdrl._native import native_status
from crowdrl.envs import CrowdNavEnv
from crowdrl.machine import cpu_model
from crowdrl.sim import scenario as S
from crowdrl.sim.heuristics import goal_seeking_action
from crowdrl.sim.scenarios import circular_crossing_obstacles as ccso

BENCH_SCENARIO = "bench_six_boxes"


def register_six_boxes() -> str:
    """circular_crossing_obstacles with exactly 6 boxes per case (registered once)."""
    if BENCH_SCENARIO not in S.SCENARIOS:
        base = S.get_scenario("circular_crossing_obstacles")
        S.register_scenario(S.Scenario(
            BENCH_SCENARIO, base.robot, base.spawn, base.arrive, base.extent,
            goal_changes=False, obstacles=functools.partial(ccso.obstacles, boxes=(6, 6))))
    return BENCH_SCENARIO


SETTINGS = ("plain", "obstacles", "occlusion")


def make(setting: str, batch: int, humans: str) -> CrowdNavEnv:
    kw = dict(humans=humans, num_humans=20, phase="test", reward="tgrf", check_nan=False)
    if setting == "plain":
        return CrowdNavEnv(batch, scenario="circle_crossing", **kw)
    return CrowdNavEnv(batch, scenario=register_six_boxes(), lidar_rays=32, lidar_humans=True,
                       occlusion=setting == "occlusion", **kw)


def run_steps(env: CrowdNavEnv, td, steps: int):
    """``steps`` env steps; returns (seconds, the next root)."""
    t0 = time.perf_counter()
    for _ in range(steps):
        td.set("action", goal_seeking_action(td))
        _, td = env.step_and_reset(td)
    return time.perf_counter() - t0, td


def measure(batch: int, humans: str, rounds: int, steps: int, warmup: int = 3) -> dict:
    envs = {k: make(k, batch, humans) for k in SETTINGS}
    tds = {k: env.reset() for k, env in envs.items()}
    for k, env in envs.items():
        _, tds[k] = run_steps(env, tds[k], warmup)
    rates: dict[str, list[float]] = {k: [] for k in envs}
    for _ in range(rounds):
        for k, env in envs.items():
            dt, tds[k] = run_steps(env, tds[k], steps)
            rates[k].append(batch * steps / dt)
    med = {k: statistics.median(v) for k, v in rates.items()}
    return {"humans": humans, "batch": batch, "steps_per_round": steps, "rounds": rounds,
            "env_steps_per_s": med, "rounds_env_steps_per_s": rates,
            "ms_per_step": {k: batch / v * 1e3 for k, v in med.items()},
            "ratio_to_plain": {k: med[k] / med["plain"] for k in SETTINGS[1:]}}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--batch", type=int, default=1024)
    ap.add_argument("--humans", nargs="+", default=["orca", "sf"])
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--steps", type=int, default=10, help="env steps per setting and round")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--note", default="", help="recorded in the JSON (e.g. the machine's load)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    results = [measure(args.batch, h, args.rounds, args.steps) for h in args.humans]
    print(json.dumps({
        "benchmark": "obstacle_throughput", "num_humans": 20, "obstacles": "6 boxes",
        "lidar_rays": 32, "settings": list(SETTINGS), "results": results, "note": args.note,
        "threads": torch.get_num_threads(), "cpu": cpu_model(), "torch": torch.__version__,
        "python": platform.python_version(), "native": native_status(),
    }, indent=2))


if __name__ == "__main__":
    main()
