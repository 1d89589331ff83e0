"""Single-environment gymnasium adapter: ``gymnasium.make("crowdrl/CrowdNav-v0")``.

Wraps a ``CrowdNavEnv`` with ``num_envs=1`` on the CPU and exposes numpy dict observations
(the reference observation layout). Seeding through ``reset(seed=...)`` restarts the train
stream of that seed, so the same seed gives the same episodes. ``reset(options={"case_id": k})``
starts case ``k`` of the env's phase: with ``gymnasium.make("crowdrl/CrowdNav-v0", phase="test")``
that is test case ``k`` of the 500-case protocol, the same episode ``crowdrl.evaluate`` runs.

Without ``case_id``, a test-phase env runs cases ``case_offset``, ``case_offset + case_stride``,
... on successive resets (`crowdrl.policy.LoadedPolicy.make_gym_vector_env` gives sub-env ``i``
of ``n`` offset ``i`` and stride ``n``, so together they run the protocol's cases once each);
a train-phase env follows its seed's stream.

``gymnasium.make("crowdrl/CrowdNav-v0", render_mode=..., phase=..., **CrowdNavEnv options)``:
``render_mode`` ``"rgb_array"`` (``render()`` returns an ``[H, W, 3]`` frame; what
``gymnasium.wrappers.RecordVideo`` records) or ``"human"`` (a matplotlib window, redrawn at
every reset and step); ``phase`` ``"train"`` (default) or ``"test"``; ``case_offset`` /
``case_stride`` as above; every other keyword is a `CrowdNavEnv` option (``num_humans``,
``humans``, ``predictor``, ``reward``, ...). ``info``: ``outcome`` (the step's outcome by name:
"nothing", "danger", "goal", "collision", "timeout"), ``outcome_code`` (its
`crowdrl.sim.outcome.Outcome` value), ``d_min``, ``time`` and ``case_id``.

Actions: ``Box(-v_pref, v_pref, (2,))``, the robot's (vx, vy) in m/s. Like the reference, the env
rescales an action longer than ``v_pref`` to that length (the disc inside the box), so a policy
may also send unbounded values. Episodes end by themselves (the reference's timeout: at most 197
steps of 0.25 s); the registration adds gymnasium's ``TimeLimit`` at
``crowdrl.GYM_MAX_EPISODE_STEPS`` (200) as a safety net.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces

from crowdrl.envs import register  # noqa: F401 - its old home
from crowdrl.envs.crowdnav import CrowdNavEnv
from crowdrl.sim.outcome import Outcome

OBS_KEYS = ("robot_node", "temporal_edges", "spatial_edges", "visible_masks",
            "detected_human_num")


class CrowdNavGymEnv(gym.Env):
    """Gymnasium view of one crowd-navigation episode stream."""

    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 4}  # 0.25 s steps

    def __init__(self, render_mode: str | None = None, *, case_offset: int = 0,
                 case_stride: int = 1, **env_kwargs: Any) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode={render_mode!r} is not one of "
                             f"{self.metadata['render_modes']} (or None)")
        if case_offset < 0 or case_stride < 1:
            raise ValueError(f"case_offset must be >= 0 and case_stride >= 1, got "
                             f"{case_offset} and {case_stride}")
        env_kwargs.setdefault("check_nan", True)
        self.env = CrowdNavEnv(1, device="cpu", **env_kwargs)
        self.render_mode = render_mode
        self._next_case, self._case_stride = int(case_offset), int(case_stride)
        self._viewer: Any = None
        n, e = self.env.cfg.num_humans, self.env.edge_dim
        inf = np.float32(np.inf)
        self.observation_space = spaces.Dict({
            "robot_node": spaces.Box(-inf, inf, (7,), np.float32),
            "temporal_edges": spaces.Box(-inf, inf, (2,), np.float32),
            "spatial_edges": spaces.Box(-inf, inf, (n, e), np.float32),
            "visible_masks": spaces.MultiBinary(n),
            "detected_human_num": spaces.Box(1, n, (1,), np.int64),
        })
        v = np.float32(self.env.cfg.robot_v_pref)
        self.action_space = spaces.Box(-v, v, (2,), np.float32)
        self._td = None

    def _obs(self, td) -> dict[str, np.ndarray]:
        out = {}
        for k in OBS_KEYS:
            v = td.get(k)[0].cpu().numpy()
            if k == "visible_masks":
                v = v.astype(np.int8)
            elif k == "detected_human_num":
                v = v.reshape(1).astype(np.int64)
            else:
                v = v.astype(np.float32)
            out[k] = v
        return out

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self.env.set_seed(seed)
        options = dict(options or {})
        case_id = options.pop("case_id", None)
        if options:
            raise ValueError(f"unknown reset option(s) {sorted(options)}; valid: ['case_id']")
        if case_id is None and self.env.phase == "test":
            case_id, self._next_case = self._next_case, self._next_case + self._case_stride
        if case_id is None:
            self._td = self.env.reset()
        else:
            if int(case_id) < 0:
                raise ValueError(f"case_id must be >= 0, got {case_id}")
            from tensordict import TensorDict

            ids = torch.tensor([int(case_id)], dtype=torch.int64)
            self._td = self.env.reset(TensorDict({"case_id": ids}, batch_size=[1]))
        self._render_human()
        return self._obs(self._td), self._info(self._td)

    def _info(self, td) -> dict[str, Any]:
        info = td.get("info")
        code = int(info["outcome"][0])
        return {"outcome": Outcome(code).name.lower(), "outcome_code": code,
                "d_min": float(info["d_min"][0]), "time": float(info["time"][0]),
                "case_id": int(td.get("case_id")[0])}

    def step(self, action):
        a = torch.as_tensor(np.asarray(action, dtype=np.float32).reshape(1, 2))
        self._td.set("action", a)
        nxt = self.env.step(self._td)["next"]
        self._td = nxt
        reward = float(nxt["reward"][0, 0])
        self._render_human()
        return (self._obs(nxt), reward, bool(nxt["terminated"][0, 0]),
                bool(nxt["truncated"][0, 0]), self._info(nxt))

    def render(self) -> np.ndarray | None:
        """``rgb_array``: the current frame (``[H, W, 3]`` uint8); ``human``: redraw the window
        (reset and step already do); None without a render mode."""
        if self.render_mode == "rgb_array":
            from crowdrl.viz import frame_rgb

            return frame_rgb(self.env, 0)
        if self.render_mode == "human":
            self._render_human()
        return None

    def _render_human(self) -> None:
        if self.render_mode != "human":
            return
        from crowdrl.viz import HumanViewer

        if self._viewer is None:
            self._viewer = HumanViewer(fps=self.metadata["render_fps"])
        self._viewer.show(self.env)

    def close(self) -> None:
        if self._viewer is not None:
            self._viewer.close()
            self._viewer = None
        super().close()
