"""The pure-torch code paths end to end (what CUDA and compiler-less machines run).

On this machine the native CPU backends are built and used by default, so the torch twins of
the social force, the scenario / RNG and the GST are otherwise only tested function by function.
Here, with every native backend's default switched to torch (``CROWDRL_<NAME>_NATIVE=0``, read
at every call: no subprocess needed), the environment runs (both human models, GST predictions,
partial resets) and its specs, finiteness and determinism are checked; the same rollout on the
native backends agrees with it.
"""

from __future__ import annotations

import pytest
import torch
from torchrl.envs.utils import check_env_specs

from crowdrl._native import native_status
from crowdrl.envs import CrowdNavEnv
from crowdrl.sim.heuristics import goal_seeking_action

NAMES = ("ORCA", "SF", "SCENARIO", "GST")


def _rollout(humans: str) -> dict:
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
    return {"finite": finite, "dones": dones, "pos": s["human_pos"].clone(),
            "pred": td["pred_pos"].clone()}


@pytest.mark.parametrize("humans", ["sf", "orca"])
def test_env_runs_on_the_torch_paths(monkeypatch, humans):
    with monkeypatch.context() as mp:
        for name in NAMES:
            mp.setenv(f"CROWDRL_{name}_NATIVE", "0")
        status = native_status(build=False)
        assert all("disabled by" in str(status[n.lower()]) for n in NAMES), status
        a, b = _rollout(humans), _rollout(humans)
    assert a["finite"] and a["dones"] > 0  # partial resets happened
    assert a["dones"] == b["dones"] and torch.equal(a["pos"], b["pos"])  # deterministic
    assert torch.equal(a["pred"], b["pred"])
    native = _rollout(humans)  # the default backends: the same episodes to float rounding
    assert native["dones"] == a["dones"]
    torch.testing.assert_close(native["pos"], a["pos"], rtol=1e-4, atol=1e-4)
