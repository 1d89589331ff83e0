"""The pure-torch code paths end to end (what CUDA and compiler-less machines run).

On this machine the native CPU backends are built and used by default, so the torch twins of
the social force, the scenario / RNG and the GST are otherwise only tested function by function.
Here a fresh interpreter with every native backend switched off runs the environment (both human
models, GST predictions, partial resets) and checks specs, finiteness and determinism.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

SCRIPT = r"""
import json, torch
from torchrl.envs.utils import check_env_specs
from crowdrl._native import native_status
from crowdrl.envs import CrowdNavEnv
from crowdrl.sim.heuristics import goal_seeking_action

def rollout(humans):
    env = CrowdNavEnv(6, humans=humans, predictor="gst", reward="tgrf", seed=3)
    check_env_specs(env)
    td = env.reset()
    dones = 0
    for _ in range(60):
        td.set("action", goal_seeking_action(td))
        out, td = env.step_and_maybe_reset(td)
        dones += int(out["next", "done"].sum())
    s = env.state
    finite = all(bool(torch.isfinite(s[k]).all()) for k in ("human_pos", "human_vel", "robot_pos"))
    return {"finite": finite, "dones": dones, "pos": s["human_pos"].sum().item(),
            "pred": td["pred_pos"].sum().item()}

print(json.dumps({"status": native_status(),
                  "runs": {h: [rollout(h), rollout(h)] for h in ("sf", "orca")}}))
"""


def test_env_runs_on_the_torch_paths():
    env = dict(os.environ)
    for name in ("ORCA", "SF", "SCENARIO", "GST"):
        env[f"CROWDRL_{name}_NATIVE"] = "0"
    out = subprocess.run([sys.executable, "-c", SCRIPT], env=env, capture_output=True,
                         text=True, timeout=600, check=True)
    res = json.loads(out.stdout.strip().splitlines()[-1])
    assert all("disabled by" in str(v) for v in res["status"].values()), res["status"]
    for humans, (a, b) in res["runs"].items():
        assert a["finite"], humans
        assert a["dones"] > 0, humans  # partial resets happened
        assert a == b, humans  # deterministic
