"""``python -m crowdrl.render --out episode.gif``: one episode as an animated ``.gif`` (Pillow)
or ``.mp4`` (ffmpeg), with a goal-seeking robot by default, or a trained run with ``--run DIR``.
The drawing itself is `crowdrl.viz` (re-exported here).
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from crowdrl.viz import (  # noqa: F401 - the drawing's old home
    HumanViewer,
    draw,
    draw_lidar,
    draw_obstacles,
    frame_rgb,
    record_episode,
    save_episode,
    snapshot,
)

OUT_FORMATS = (".gif", ".mp4")  # what save_episode writes (Pillow / ffmpeg)


def render_run_episode(policy: Any, out: str | Path, *, case_id: int = 0,
                       fps: int = 8) -> tuple[Path, int, int]:
    """Render test case ``case_id`` driven by ``policy`` (a `crowdrl.policy.LoadedPolicy`) to
    ``out``; returns ``(path, frames, outcome code)``."""
    env = policy.make_env(1, phase="test")
    snaps, outcome = record_episode(env, policy, case_id=case_id)
    return save_episode(snaps, env.cfg, out, fps=fps), len(snaps), outcome


def main(argv: list[str] | None = None) -> None:
    from crowdrl.envs import CrowdNavEnv
    from crowdrl.predict.base import PREDICTORS
    from crowdrl.sim.outcome import Outcome

    ap = argparse.ArgumentParser(description="Render one simulated crowd-navigation episode.")
    ap.add_argument("--out", default="results/episode.gif",
                    help="an animation: .gif (Pillow) or .mp4 (needs ffmpeg)")
    ap.add_argument("--humans", default=None,
                    help="orca | sf (default: the run's, else orca)")
    ap.add_argument("--predictor", default="const_vel", choices=tuple(PREDICTORS),
                    help="without --run (default: const_vel)")
    ap.add_argument("--case", type=int, default=0, help="test case id")
    ap.add_argument("--run", default=None,
                    help="a trained run dir, model / checkpoint file, or pretrained:<name>")
    ap.add_argument("--fps", type=int, default=8)
    args = ap.parse_args(argv)
    if Path(args.out).suffix not in OUT_FORMATS:
        ap.error(f"--out {args.out}: the format is given by the suffix, one of "
                 f"{', '.join(OUT_FORMATS)}")
    policy = None
    if args.run:
        from crowdrl.policy import load

        policy = load(args.run)
        env = policy.make_env(1, phase="test", humans=args.humans or policy.spec.humans)
    else:
        env = CrowdNavEnv(1, humans=args.humans or "orca", phase="test",
                          predictor=args.predictor)
    snaps, outcome = record_episode(env, policy, case_id=args.case)
    path = save_episode(snaps, env.cfg, args.out, fps=args.fps)
    print(f"wrote {path} ({len(snaps)} frames, outcome {Outcome(outcome).name})")


if __name__ == "__main__":
    main()
