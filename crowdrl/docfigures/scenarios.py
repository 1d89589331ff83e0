"""The scenarios figure and the ORCA-robot baseline table of docs/simulator.md.

    python -m crowdrl.docfigures.scenarios figure [--out docs/figures/scenarios.png]
    python -m crowdrl.docfigures.scenarios obstacles [--out docs/figures/obstacles_lidar.png]
    python -m crowdrl.docfigures.scenarios baseline [--cases 500] [--out FILE.md]

``figure``: one panel per registered scenario, test case 0 with 20 humans after a few steps
of the ORCA robot (robot yellow, its goal a red star, humans blue / red when undetected, a grey
line from each human to its goal; waiting humans of delayed circular crossing hollow; static
obstacles grey; a panel shows at most 12 m around the origin, so the traffic streams continue
beyond the right edge). ``obstacles``: one scene with static obstacles and its 32-ray lidar
scan, drawn and as the ``"lidar"`` observation. ``baseline``: the non-learning ORCA robot
(`crowdrl.baselines.OrcaRobotPolicy`) on the test cases of every scenario (20 ORCA humans,
holonomic robot, TGRF's spawn clearance 0.5, the other options at their defaults), through
`crowdrl.evaluate.evaluate`: SR, CR, CR_obstacle, NT and the wall time.
"""

from __future__ import annotations

import argparse
import platform
import time
from pathlib import Path

import matplotlib
import torch

from crowdrl.docfigures import save
from crowdrl.machine import cpu_model

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402  (after selecting the Agg backend)

VIEW = 11.0  # m: largest half-width a panel shows (a traffic stream continues beyond it)


def _env(scenario: str, num_envs: int, **kw):
    from crowdrl.envs import CrowdNavEnv

    return CrowdNavEnv(num_envs, scenario=scenario, phase="test", num_humans=20, **kw)


def figure(out: Path, steps: int = 6) -> Path:
    """One frame per scenario (test case 0 after ``steps`` ORCA-robot steps)."""
    from tensordict import TensorDict

    from crowdrl.baselines import OrcaRobotPolicy
    from crowdrl.sim.scenario import get_scenario, scenario_names
    from crowdrl.viz import draw, snapshot

    names = scenario_names()
    cols = 4
    rows = -(-len(names) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.0 * cols, 3.1 * rows))
    for ax, name in zip(axes.flat, names, strict=False):
        env = _env(name, 1)
        td = env.reset(TensorDict({"case_id": torch.zeros(1, dtype=torch.int64)}, batch_size=[1]))
        policy = OrcaRobotPolicy(env.cfg)
        for _ in range(steps):
            _, td = env.step_and_reset(policy(td))
        snap = snapshot(env)
        draw(ax, snap, env.cfg, title=f"{name} (t = {snap['time']:.2f} s)")
        for p, g in zip(snap["human_pos"], snap["human_goal"], strict=True):
            ax.plot([p[0], g[0]], [p[1], g[1]], color="grey", lw=0.4, alpha=0.6)
        if "human_start_time" in env.state:
            wait = (env.state["human_start_time"][0] > env.state["time"][0]).numpy()
            for p, r in zip(snap["human_pos"][wait], snap["human_radius"][wait], strict=True):
                ax.add_patch(plt.Circle(p, r, fill=True, color="white", zorder=5))
                ax.add_patch(plt.Circle(p, r, fill=False, color="C0", zorder=6))
        lim = min(get_scenario(name).extent(env.cfg), VIEW) + 1.0  # traffic streams: cut off
        ax.set_xlim(-lim, lim)
        ax.set_ylim(-lim, lim)
        for text in ax.texts:  # labels of humans beyond the view stay out of the layout
            text.set_clip_on(True)
        ax.title.set_fontsize(8)
        ax.tick_params(labelsize=6)
    for ax in list(axes.flat)[len(names):]:
        ax.axis("off")
    return save(fig, out)


def obstacles_figure(out: Path, scenario: str = "doorway", case: int = 0, steps: int = 14,
                     rays: int = 32) -> Path:
    """One obstacle scene (test case ``case`` after ``steps`` ORCA-robot steps) with its lidar:
    the rays drawn over the scene (left) and the ``"lidar"`` observation per ray (right)."""
    from tensordict import TensorDict

    from crowdrl.baselines import OrcaRobotPolicy
    from crowdrl.render import draw, snapshot

    env = _env(scenario, 1, lidar_rays=rays, lidar_humans=True, occlusion=True)
    td = env.reset(TensorDict({"case_id": torch.tensor([case])}, batch_size=[1]))
    policy = OrcaRobotPolicy(env.cfg)
    for _ in range(steps):
        _, td = env.step_and_reset(policy(td))
    snap = snapshot(env)
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(9.0, 4.0),
                                 gridspec_kw={"width_ratios": [1.0, 1.1]})
    draw(ax, snap, env.cfg, title=f"{scenario}, case {case} (t = {snap['time']:.2f} s)")
    lim = env.cfg.lidar_range + 2.0  # around the midpoint of the robot and the origin
    x, y = snap["robot_pos"] / 2
    ax.set_xlim(x - lim, x + lim)
    ax.set_ylim(y - lim, y + lim)
    ax.title.set_fontsize(8)
    ax.tick_params(labelsize=6)
    scan = td["lidar"][0].numpy()
    bx.bar(range(rays), scan, color="tab:green", width=0.8)
    bx.set_xlabel("ray i (angle heading + 2πi / R)", fontsize=8)
    bx.set_ylabel('"lidar" = hit distance / lidar_range', fontsize=8)
    bx.set_ylim(0, 1.05)
    bx.set_title(f"lidar_rays={rays}, lidar_range={env.cfg.lidar_range:g} m, "
                 "lidar_humans=True", fontsize=8)
    bx.tick_params(labelsize=6)
    return save(fig, out)


def baseline(cases: int, out: Path, batch_size: int = 100) -> Path:
    """The ORCA robot's SR / CR / CR_obstacle / NT on ``cases`` test cases of every scenario,
    as Markdown."""
    from crowdrl.baselines import OrcaRobotPolicy
    from crowdrl.evaluate import evaluate
    from crowdrl.sim.scenario import scenario_names

    rows = []
    for name in scenario_names():
        t0 = time.perf_counter()
        policy = OrcaRobotPolicy(_env(name, 1).cfg)
        res = evaluate(policy, lambda b, name=name: _env(name, b), num_cases=cases,
                       batch_size=batch_size, progress=False)
        m = res.summary
        rows.append(f"| {name} | {m['SR']:.3f} | {m['CR']:.3f} | {m['CR_obstacle']:.3f} | "
                    f"{m['NT']:.2f} | {time.perf_counter() - t0:.0f} |")
        print(rows[-1], flush=True)
    text = "\n".join([
        "# ORCA-robot baseline on every scenario",
        "",
        f"Non-learning ORCA robot (`crowdrl.baselines.OrcaRobotPolicy`), {cases} test cases per "
        "scenario (cases 0..{}), 20 ORCA humans, holonomic robot, TGRF's spawn clearance 0.5, "
        "other options at their defaults. SR / CR / CR_obstacle: success rate, collision rate "
        "with a human, with a static obstacle (SR + CR + CR_obstacle + timeouts = 1); NT: mean "
        "time (s) of the successful episodes.".format(cases - 1),
        "",
        f"CPU: {cpu_model()} ({platform.machine()}), 2 cores shared with other jobs, `nice -n 10`.",
        f"Command: `nice -n 10 python -m crowdrl.docfigures.scenarios baseline --cases {cases}`",
        "",
        "| scenario | SR | CR | CR_obstacle | NT (s) | wall (s) |",
        "|---|---|---|---|---|---|",
        *rows, ""])
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    return out


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="what", required=True)
    f = sub.add_parser("figure")
    f.add_argument("--out", type=Path, default=Path("docs/figures/scenarios.png"))
    o = sub.add_parser("obstacles")
    o.add_argument("--out", type=Path, default=Path("docs/figures/obstacles_lidar.png"))
    b = sub.add_parser("baseline")
    b.add_argument("--cases", type=int, default=500)
    b.add_argument("--out", type=Path, default=Path("docs/results/scenarios_baseline.md"))
    args = ap.parse_args(argv)
    if args.what == "figure":
        print(figure(args.out))
    elif args.what == "obstacles":
        print(obstacles_figure(args.out))
    else:
        print(baseline(args.cases, args.out))


if __name__ == "__main__":
    main()
