"""Add a trajectory predictor and train a method that uses it, from a script of your own.

A predictor is a `crowdrl.predict.base.Predictor` (a TensorDict module) that reads what the env
keeps for it (``human_pos_history`` [B, M, N, 2], ``human_visible_history`` [B, M, N], ...)
and writes ``pred_pos`` [B, N, K, 2] and ``pred_mask`` [B, N]. One registry line makes it a
predictor name, one more a method (policy + predictor) that `crowdrl.train` can train.

    python examples/custom_predictor.py            # the cpu preset: a real run (about an hour)
    python examples/custom_predictor.py --smoke    # seconds: the wiring only
"""

from __future__ import annotations

import argparse
import contextlib
import tempfile

import torch
from tensordict import TensorDictBase

from crowdrl.evaluate import evaluate
from crowdrl.methods import Method, register_method
from crowdrl.policy import load
from crowdrl.predict.base import (
    Predictor,
    extrapolate,
    latest_displacement,
    register_predictor,
)
from crowdrl.train import RunSpec, preset, train


class DampedVelocity(Predictor):
    """Constant velocity whose displacement shrinks by ``decay`` every predicted step."""

    name = "damped_vel"
    needs_history = True

    def __init__(self, decay: float = 0.8) -> None:
        super().__init__()
        self.decay = decay
        self.in_keys = ["human_pos_history", "human_visible_history"]

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        hist, vis = td.get("human_pos_history"), td.get("human_visible_history")
        disp = latest_displacement(hist, vis)  # p_t - p_{t-1}, 0 unless seen at both
        k = torch.arange(self.horizon, dtype=hist.dtype, device=hist.device)
        # cumulative damped steps: sum_{j<=k} decay^j, as multiples of the displacement
        steps = torch.cumsum(self.decay ** k, 0) / torch.arange(1, self.horizon + 1,
                                                                 device=hist.device)
        pred = extrapolate(hist[:, -1], disp, self.horizon)  # p_t + k disp
        pred = hist[:, -1, :, None] + (pred - hist[:, -1, :, None]) * steps[None, None, :, None]
        td.set("pred_pos", pred)
        td.set("pred_mask", vis[:, -1].clone())
        return td


register_predictor("damped_vel", lambda **_: DampedVelocity())
register_method(Method("dampedvel", "Damped vel + HH Attn", "hh_attn", "damped_vel"))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--smoke", action="store_true", help="a seconds-long budget (tests)")
    ap.add_argument("--out", default=None,
                    help="run directory to keep (default: a temporary one, removed at the end)")
    args = ap.parse_args()
    cfg = preset("smoke" if args.smoke else "cpu", progress=not args.smoke)
    with contextlib.ExitStack() as stack:  # no --out: a temporary folder, removed at the end
        out = args.out or stack.enter_context(tempfile.TemporaryDirectory(prefix="dampedvel-"))
        run(args, cfg, out)


def run(args: argparse.Namespace, cfg, out: str) -> None:
    train(RunSpec(method="dampedvel", reward="tgrf", seed=0), cfg, out)
    policy = load(out)
    res = evaluate(policy.step, policy.make_env, num_cases=10 if args.smoke else 500,
                   batch_size=10 if args.smoke else 100, progress=False)
    print(f"dampedvel: SR {res.summary['SR']:.3f} on {res.summary['num_cases']} test cases "
          f"(run in {out}{'' if args.out else ', removed'})")


if __name__ == "__main__":
    main()
