"""``CrowdNavEnv``: a batch of crowd-navigation episodes in one TorchRL ``EnvBase``.

All ``num_envs`` episodes are advanced by one vectorised call per step (no Python loop over
environments); partial resets act on the masked envs only. Step order follows the reference
(``step_order="reference"``): the reward and termination are assessed on the pre-move state,
then everyone moves, the observation is built, then goal changes and respawns happen.
"""

from __future__ import annotations

import time
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Binary, Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from crowdrl.predict.base import (
    HISTORY_STEPS,
    PRED_STEPS,
    Predictor,
    make_predictor,
    seen_velocity_step,
)
from crowdrl.sim import core
from crowdrl.sim.config import SimConfig
from crowdrl.sim.core import Outcome
from crowdrl.sim.rng import BatchRNG, derive_key
from crowdrl.sim.scenario import (
    check_clear,
    get_scenario,
    neighbor_dist_draw,
    sample_obstacles,
    sample_robot,
    spawn_humans,
)
from crowdrl.sim.sensing import lidar, robot_node, spatial_edges, visibility

PHASES = {"train": 2, "test": 1, "val": 0}
TEST_CASE_SEED = 1000  # test cases do not depend on the training seed
INTRUSION_RADIUS = 0.6  # reference: robot.radius + humans.radius (config values)
# the simulator state keys the reward terms see (crowdrl.rewards.registry.STEP_KEYS)
STEP_STATE_KEYS = ("robot_pos", "robot_vel", "robot_goal", "robot_theta", "human_pos",
                   "human_vel", "human_goal", "human_radius")
TELEPORT_DIST = 1.0  # m per step; humans move at most v_pref 1.5 m/s x 0.25 s = 0.375 m


class CrowdNavEnv(EnvBase):
    """Batched CrowdNav++-style environment.

    Args:
        num_envs: batch size ``B``.
        humans: ``"orca"`` or ``"sf"`` human model.
        kinematics: ``"holonomic"`` or ``"unicycle"`` robot.
        device: torch device of every tensor.
        seed: training seed (episode ``j`` of env ``b`` is case ``b + j * B`` of the train phase).
        predictor: a registered predictor's name (``None``/``"none"``, ``"const_vel"``,
            ``"truth"``, ``"gst"``, ...; `crowdrl.predict.base.PREDICTORS`) or a
            :class:`~crowdrl.predict.base.Predictor`.
        predictor_options: extra keyword arguments of
            :func:`~crowdrl.predict.base.make_predictor` for a predictor given by name, e.g.
            ``{"velocity": "latest"}`` for ``const_vel``.
        reward: a reward preset name, a ``RewardConfig`` or a ``RewardFunction``.
        phase: ``"train"`` or ``"test"`` (seeding stream; reset also takes ``case_id``).
        compute_intrusion: compute the reference's test-phase intrusion (ITR) per step.
        dtype: float dtype of the state.
        check_nan: raise on a non-finite state instead of propagating it.
        **overrides: any :class:`~crowdrl.sim.config.SimConfig` field.
    """

    batch_locked = True

    def __init__(
        self,
        num_envs: int = 1,
        *,
        humans: str = "orca",
        kinematics: str = "holonomic",
        device: str | torch.device = "cpu",
        seed: int = 0,
        predictor: str | Predictor | None = None,
        predictor_options: dict[str, Any] | None = None,
        reward: Any = "tgrf",
        phase: str = "train",
        compute_intrusion: bool = False,
        dtype: torch.dtype = torch.float32,
        check_nan: bool = True,
        config: SimConfig | None = None,
        **overrides: Any,
    ) -> None:
        if int(num_envs) < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        if phase not in PHASES:
            raise ValueError(f"phase={phase!r} is not one of {tuple(PHASES)}")
        base = config if config is not None else SimConfig()
        cfg = base.replace(human_model=humans, kinematics=kinematics, **overrides).validate()
        super().__init__(device=device, batch_size=torch.Size([int(num_envs)]))
        self.cfg, self.num_envs, self.phase, self.dtype = cfg, int(num_envs), phase, dtype
        self.compute_intrusion, self.check_nan = compute_intrusion, check_nan
        self.predict_seconds = 0.0  # wall time spent in the predictor (host-side on CUDA)
        if predictor_options and not isinstance(predictor, str):
            raise ValueError("predictor_options apply only to a predictor given by name")
        if isinstance(predictor, str):
            predictor = make_predictor(predictor, dt=cfg.dt, humans=humans, device=device,
                                       **(predictor_options or {}))
        self.predictor: Predictor | None = predictor
        if self.predictor is not None:
            self.predictor = self.predictor.to(self.device)
        self.K = self.predictor.horizon if self.predictor is not None else 0
        self.M = self.predictor.history if self.predictor is not None else HISTORY_STEPS
        self.reward_fn = self._make_reward(reward)
        self.rng = BatchRNG(self.num_envs, self.device)
        self._seed = int(seed)
        # (P, V) of the scenario's obstacle layouts (None: no obstacles); checks case 0's scene
        self.obstacle_shape = self._probe_obstacles()
        self.episode_count = torch.zeros(self.num_envs, dtype=torch.int64, device=self.device)
        self.case_id = torch.zeros(self.num_envs, dtype=torch.int64, device=self.device)
        self.state: dict[str, torch.Tensor] = self._empty_state()
        # the last step's human velocities [B, N, 2] (before respawns) and goal arrivals [B, N]
        # (crowdrl.evaluate's human-side metrics; references only, nothing computed per step)
        self.last_human_step: tuple[torch.Tensor, torch.Tensor] | None = None
        self._make_specs()

    # ------------------------------------------------------------------ construction
    def _make_reward(self, reward: Any):
        """The env's ``RewardFunction``. Also settles what follows from the reward: the r_pred
        timing (``self.pred_timing``) and a spawn clearance "from the reward" (its d_disc, as the
        reference's ``reward.discomfort_dist``)."""
        from crowdrl.rewards import RewardConfig, RewardFunction, get_preset, resolve_pred_timing

        if isinstance(reward, RewardFunction):
            fn = reward
        else:
            rcfg = get_preset(reward) if isinstance(reward, str) else reward
            if not isinstance(rcfg, RewardConfig):
                raise ValueError(f"reward must be a preset name, RewardConfig or RewardFunction, "
                                 f"got {type(reward).__name__}")
            fn = RewardFunction(rcfg, has_predictions=self.predictor is not None,
                                kinematics=self.cfg.kinematics, dt=self.cfg.dt)
        auto = self.predictor.r_pred_timing if self.predictor is not None else None
        self.pred_timing = resolve_pred_timing(fn.config.r_pred_timing, auto)
        self.cfg = self.cfg.with_reward_clearance(fn.config.d_disc)
        return fn

    def _probe_obstacles(self) -> tuple[int, int] | None:
        """The padded shape ``(P, V)`` of the scenario's obstacle layouts, from test case 0's
        (drawn on a scratch generator; the layouts of a config keep one shape), which also
        checks that its robot start and goal are clear of them: a scene that cannot be placed
        fails here, at construction, with a one-line ValueError. None without obstacles."""
        if get_scenario(self.cfg.scenario).obstacles is None:
            return None
        rng = BatchRNG(1, self.device)
        idx = torch.zeros(1, dtype=torch.int64, device=self.device)
        rng.seed(idx, derive_key(TEST_CASE_SEED, PHASES["test"], idx, device=self.device))
        layout = sample_obstacles(rng, idx, self.cfg, self.dtype)
        self._check_robot(layout, *sample_robot(rng, idx, self.cfg, self.dtype)[:2], idx)
        return int(layout[0].shape[1]), int(layout[0].shape[2])

    def _check_robot(self, layout: tuple[torch.Tensor, torch.Tensor], pos: torch.Tensor,
                     goal: torch.Tensor, cases: torch.Tensor) -> None:
        for field, p in (("robot start (robot_pos)", pos), ("robot_goal", goal)):
            check_clear(self.cfg, layout, field, p[:, None], self.cfg.robot_radius, cases)

    def _empty_state(self) -> dict[str, torch.Tensor]:
        b, n, dev, dt = self.num_envs, self.cfg.num_humans, self.device, self.dtype
        z2 = torch.zeros(b, 2, dtype=dt, device=dev)
        zn2 = torch.zeros(b, n, 2, dtype=dt, device=dev)
        s = {
            "robot_pos": z2.clone(), "robot_vel": z2.clone(), "robot_goal": z2.clone(),
            "robot_theta": torch.zeros(b, dtype=dt, device=dev),
            "robot_v": torch.zeros(b, dtype=dt, device=dev),
            "human_pos": zn2.clone(), "human_vel": zn2.clone(), "human_goal": zn2.clone(),
            "human_radius": torch.full((b, n), self.cfg.human_radius, dtype=dt, device=dev),
            "human_v_pref": torch.full((b, n), self.cfg.human_v_pref, dtype=dt, device=dev),
            "neighbor_dist": torch.full((b,), 10.0, dtype=dt, device=dev),
            "time": torch.zeros(b, dtype=dt, device=dev),
            "step_count": torch.zeros(b, dtype=torch.int64, device=dev),
            "potential": torch.zeros(b, dtype=dt, device=dev),
            "pos_hist": torch.zeros(b, self.M, n, 2, dtype=dt, device=dev),
            "vis_hist": torch.zeros(b, self.M, n, dtype=torch.bool, device=dev),
        }
        for k in get_scenario(self.cfg.scenario).human_keys:  # e.g. human_start_time
            s[k] = torch.zeros(b, n, dtype=dt, device=dev)
        if self.predictor is not None and self.predictor.needs_velocity:
            s["seen_vel"] = zn2.clone()  # each human's last observed velocity (0: never seen)
        if self.K:
            s["pred_pos"] = torch.zeros(b, n, self.K, 2, dtype=dt, device=dev)
            s["pred_mask"] = torch.zeros(b, n, dtype=torch.bool, device=dev)
        if self.obstacle_shape is not None:  # empty layouts until the first reset
            p, v = self.obstacle_shape
            s["obstacles"] = torch.zeros(b, p, v, 2, dtype=dt, device=dev)
            s["obstacle_vertices"] = torch.zeros(b, p, dtype=torch.int64, device=dev)
            s["orca_obstacles"] = self._process(s["obstacles"], s["obstacle_vertices"])
        return s

    def _process(self, obstacles: torch.Tensor, counts: torch.Tensor):
        """The layouts processed for ORCA (RVO2's ``processObstacles``, host-side), in the
        state's dtype (the ORCA computation dtype)."""
        from crowdrl.sim.orca_obstacles import process_obstacles

        return process_obstacles(obstacles, counts, dtype=self.dtype)

    @property
    def edge_dim(self) -> int:
        return 2 * (self.K + 1)

    def _make_specs(self) -> None:
        b, n, dev, dt = self.num_envs, self.cfg.num_humans, self.device, self.dtype
        B = (b,)

        def unb(*shape: int, dtype: torch.dtype = dt) -> Unbounded:
            return Unbounded(shape=(*B, *shape), dtype=dtype, device=dev)

        obs = {
            "robot_node": unb(7), "temporal_edges": unb(2), "spatial_edges": unb(n, self.edge_dim),
            "visible_masks": Binary(n=n, shape=(*B, n), dtype=torch.bool, device=dev),
            "detected_human_num": Bounded(low=1, high=n, shape=B, dtype=torch.int64, device=dev),
            "human_pos": unb(n, 2), "human_vel": unb(n, 2), "human_radius": unb(n),
            "robot_pos": unb(2), "robot_goal": unb(2),
            "is_init": Binary(n=1, shape=(*B, 1), dtype=torch.bool, device=dev),
            "case_id": Unbounded(shape=B, dtype=torch.int64, device=dev),
            "info": Composite(
                outcome=Bounded(low=0, high=max(Outcome), shape=B, dtype=torch.int64,
                                device=dev),
                d_min=unb(), goal_dist=unb(), time=unb(),
                intrusion=Categorical(2, shape=B, dtype=torch.bool, device=dev),
                intrusion_dist=unb(), shape=B, device=dev),
            "reward_terms": Composite(
                {name: unb(1) for name in self.reward_fn.term_names}, shape=B, device=dev),
        }
        if self.K:
            obs["pred_pos"] = unb(n, self.K, 2)
            obs["pred_mask"] = Binary(n=n, shape=(*B, n), dtype=torch.bool, device=dev)
        if self.predictor is not None and self.predictor.needs_history:
            obs["human_pos_history"] = unb(self.M, n, 2)
            obs["human_visible_history"] = Binary(n=n, shape=(*B, self.M, n), dtype=torch.bool,
                                                  device=dev)
        if self.predictor is not None and self.predictor.needs_velocity:
            obs["human_prev_velocity"] = unb(n, 2)
        if self.obstacle_shape is not None:  # the static map (baselines read it)
            p, v = self.obstacle_shape
            obs["obstacles"] = unb(p, v, 2)
            obs["obstacle_vertices"] = Bounded(low=0, high=v, shape=(*B, p), dtype=torch.int64,
                                               device=dev)
        if self.cfg.lidar_rays:
            obs["lidar"] = Bounded(low=0.0, high=1.0, shape=(*B, self.cfg.lidar_rays), dtype=dt,
                                   device=dev)
        self.observation_spec = Composite(obs, shape=B, device=dev)
        self.action_spec = Unbounded(shape=(*B, 2), dtype=dt, device=dev)
        self.reward_spec = Unbounded(shape=(*B, 1), dtype=dt, device=dev)
        self.done_spec = Composite(
            done=Categorical(2, shape=(*B, 1), dtype=torch.bool, device=dev),
            terminated=Categorical(2, shape=(*B, 1), dtype=torch.bool, device=dev),
            truncated=Categorical(2, shape=(*B, 1), dtype=torch.bool, device=dev),
            shape=B, device=dev)

    # ------------------------------------------------------------------ checkpointing
    def get_state(self) -> dict[str, Any]:
        """Everything needed to continue exactly where this env is (for training resume); the
        processed ORCA obstacles are derived from the layout and remade by `set_state`."""
        return {"state": {k: v.clone() for k, v in self.state.items() if k != "orca_obstacles"},
                "rng_key": self.rng.key.clone(), "rng_counter": self.rng.counter.clone(),
                "episode_count": self.episode_count.clone(), "case_id": self.case_id.clone(),
                "seed": self._seed}

    def set_state(self, saved: dict[str, Any]) -> None:
        """Restore :meth:`get_state`'s output (tensors are moved to this env's device)."""
        mine = set(self.state) - {"orca_obstacles"}
        if set(saved["state"]) != mine:
            raise ValueError("saved env state has keys "
                             f"{sorted(saved['state'])}, this env has {sorted(mine)}")
        for k, v in saved["state"].items():
            if v.shape != self.state[k].shape:
                raise ValueError(f"saved env state {k!r} has shape {tuple(v.shape)}, "
                                 f"expected {tuple(self.state[k].shape)}")
            self.state[k] = v.to(self.device)
        if "orca_obstacles" in self.state:
            self.state["orca_obstacles"] = self._process(self.state["obstacles"],
                                                         self.state["obstacle_vertices"])
        self.rng.key = saved["rng_key"].to(self.device)
        self.rng.counter = saved["rng_counter"].to(self.device)
        self.episode_count = saved["episode_count"].to(self.device)
        self.case_id = saved["case_id"].to(self.device)
        self._seed = int(saved["seed"])

    # ------------------------------------------------------------------ seeding / reset
    def _set_seed(self, seed: int | None) -> int | None:
        self._seed = 0 if seed is None else int(seed)
        self.episode_count.zero_()
        return seed

    def _episode_keys(self, idx: torch.Tensor, case_ids: torch.Tensor | None) -> torch.Tensor:
        if self.phase == "test" or case_ids is not None:
            cases = case_ids if case_ids is not None else self.case_id[idx] + 0
            seed = TEST_CASE_SEED if self.phase == "test" else self._seed
            self.case_id[idx] = cases
            return derive_key(seed, PHASES[self.phase], cases, device=self.device)
        cases = idx + self.episode_count[idx] * self.num_envs
        self.case_id[idx] = cases
        return derive_key(self._seed, PHASES[self.phase], cases, device=self.device)

    def _reset(self, tensordict: TensorDictBase | None = None, *,
               case_id: torch.Tensor | None = None, **kwargs: Any) -> TensorDictBase:
        """Reset the envs flagged by ``_reset`` (all if absent) to the cases ``case_id`` of the
        input tensordict, or of the ``case_id`` keyword (how a wrapper that filters the
        tensordict to spec'd keys passes them), else to each env's next case."""
        mask = None
        case_ids = case_id
        if tensordict is not None:
            mask = tensordict.get("_reset", None)
            if case_ids is None and "case_id" in tensordict.keys():
                case_ids = tensordict.get("case_id")
        if mask is None:
            mask = torch.ones(self.num_envs, dtype=torch.bool, device=self.device)
        mask = mask.reshape(self.num_envs)
        idx = torch.nonzero(mask).squeeze(-1)
        cases = None if case_ids is None else case_ids.reshape(self.num_envs)[idx]
        self._reset_envs(idx, cases)
        if idx.numel() == self.num_envs:
            return self._observe(is_init=mask)
        # partial reset: TorchRL keeps the other envs' entries of the caller's tensordict
        # (``_update_during_reset``), so only the reset envs are observed; the rest are zeros
        sub = self._observe(is_init=torch.ones_like(idx, dtype=torch.bool), envs=idx)
        out = sub.apply(lambda v: v.new_zeros((self.num_envs, *v.shape[1:])),
                        batch_size=[self.num_envs])
        out[idx] = sub
        return out

    def step_and_reset(self, td: TensorDictBase, carry: tuple = ()
                       ) -> tuple[TensorDictBase, TensorDictBase]:
        """TorchRL's ``step_and_maybe_reset`` for this env, without its generic machinery (spec
        checks, ``step_mdp``, a ``where`` over every key at a partial reset): the same
        ``(stepped, next root)`` pair, key for key and bit for bit (tests/test_env.py).

        ``carry``: nested keys the caller's ``("next", *key)`` entries hold (a policy's
        recurrent state); they move to the root and are zeroed where an episode restarts, as a
        zero-valued ``TensorDictPrimer`` does. Envs whose episode ended start their next case
        (``case_id`` is not read from ``td``) and only they are observed.
        """
        nxt = self._step(td)
        for key in carry:
            nxt.set(key, td.get(("next", *key)))
        td.set("next", nxt)
        # the next root: the step's entries (in TensorDicts of its own, so that writing the
        # resets into it leaves ``td["next"]`` as it is), then the rest of ``td`` (action, ...)
        root = nxt.exclude("reward").clone(recurse=False)
        for key in td.keys():
            if key != "next" and key not in root.keys():
                root.set(key, td.get(key))
        done = nxt.get("done").reshape(self.num_envs)
        if not bool(done.any()):  # one host sync per step, as step_and_maybe_reset
            return td, root
        idx = torch.nonzero(done).squeeze(-1)
        self._reset_envs(idx, None)
        sub = self._observe(is_init=torch.ones_like(idx, dtype=torch.bool), envs=idx)
        # the reset envs' entries, as TorchRL's merge leaves them: their new observation, zeros
        # for the carried state and the done flags, and zeros for the rest (the policy's
        # outputs) unless every env restarted; out of place, so that the step's tensors stay
        # as they were in ``td["next"]``
        observed = set(sub.keys(include_nested=True, leaves_only=True))
        zeroed = {*carry, "done", "terminated", "truncated"}
        every = idx.numel() == self.num_envs
        for key in list(root.keys(include_nested=True, leaves_only=True)):
            if key in observed:
                root.set(key, root.get(key).index_put((idx,), sub.get(key)))
            elif key in zeroed or not every:
                root.set(key, root.get(key).index_fill(0, idx, 0))
        return td, root

    def _reset_envs(self, idx: torch.Tensor, case_ids: torch.Tensor | None) -> None:
        """Start new episodes in envs ``idx`` (vectorised over them)."""
        cfg, s = self.cfg, self.state
        self.rng.seed(idx, self._episode_keys(idx, case_ids))
        if case_ids is None and self.phase == "train":
            self.episode_count[idx] += 1
        layout = sample_obstacles(self.rng, idx, cfg, self.dtype)
        pos, goal, theta = sample_robot(self.rng, idx, cfg, self.dtype)
        if layout is not None:
            cases = self.case_id[idx]
            self._check_robot(layout, pos, goal, cases)
            humans = spawn_humans(self.rng, idx, cfg, pos, goal, self.dtype, layout=layout)
            check_clear(cfg, layout, "human_pos", humans["human_pos"], humans["human_radius"],
                        cases)
            s["obstacles"][idx], s["obstacle_vertices"][idx] = layout
            s["orca_obstacles"] = s["orca_obstacles"].put(idx, self._process(*layout))
        else:
            humans = spawn_humans(self.rng, idx, cfg, pos, goal, self.dtype)
        s["robot_pos"][idx], s["robot_goal"][idx], s["robot_theta"][idx] = pos, goal, theta
        s["robot_vel"][idx] = 0.0
        s["robot_v"][idx] = 0.0
        for k, v in humans.items():
            s[k][idx] = v
        s["neighbor_dist"][idx] = neighbor_dist_draw(self.rng, idx, cfg, self.dtype)
        s["time"][idx] = 0.0
        s["step_count"][idx] = 0
        s["potential"][idx] = torch.linalg.vector_norm(pos - goal, dim=-1)
        # history buffers are cleared on reset (the reference leaks them across episodes)
        s["pos_hist"][idx] = 0.0
        s["vis_hist"][idx] = False
        if "seen_vel" in s:
            s["seen_vel"][idx] = 0.0
        if self.K:
            s["pred_mask"][idx] = False
        self.rng.advance(idx)

    # ------------------------------------------------------------------ observation
    def _advance_history(self, s: dict[str, torch.Tensor],
                         vis: torch.Tensor) -> torch.Tensor | None:
        """Append this observation to the predictor's history buffers of ``s`` (in place);
        returns the last-seen velocities *before* it (``needs_velocity`` predictors) or None.

        A respawned human teleports: its history is forgotten so that no displacement crosses
        the jump (the reference keeps it; its GST then reads one huge displacement).
        """
        jump = torch.linalg.vector_norm(s["human_pos"] - s["pos_hist"][:, -1], dim=-1)
        old_v = s["vis_hist"] & ~(jump > TELEPORT_DIST)[:, None]
        prev_vel = None
        if "seen_vel" in s:  # the predictor reads the previous observation's value
            prev_vel, s["seen_vel"] = seen_velocity_step(s["seen_vel"], s["human_vel"], vis,
                                                         jump > TELEPORT_DIST)
        s["pos_hist"] = torch.cat((s["pos_hist"][:, 1:], s["human_pos"][:, None]), 1)
        s["vis_hist"] = torch.cat((old_v[:, 1:], vis[:, None]), 1)
        return prev_vel

    def _predict(self, s: dict[str, torch.Tensor], vis: torch.Tensor,
                 prev_vel: torch.Tensor | None, out: dict[str, Any]) -> None:
        """Run the predictor on what it needs; write ``pred_pos`` / ``pred_mask`` into ``s``
        and, with the predictor's inputs, into the observation ``out``."""
        b = vis.shape[0]
        ptd = _td({"visible_masks": vis}, b, self.device)
        if self.predictor.needs_history:
            ptd.set("human_pos_history", s["pos_hist"])
            ptd.set("human_visible_history", s["vis_hist"])
            out["human_pos_history"] = s["pos_hist"].clone()
            out["human_visible_history"] = s["vis_hist"].clone()
        if self.predictor.needs_velocity:
            ptd.set("human_prev_velocity", prev_vel)
            out["human_prev_velocity"] = prev_vel.clone()
        if self.predictor.needs_future:
            ptd.set("human_future", core.human_future(s, self.cfg, self.K))
        t0 = time.perf_counter()
        ptd = self.predictor(ptd)
        self.predict_seconds += time.perf_counter() - t0
        s["pred_pos"], s["pred_mask"] = ptd.get("pred_pos"), ptd.get("pred_mask") & vis
        out["pred_pos"], out["pred_mask"] = s["pred_pos"].clone(), s["pred_mask"].clone()

    def _observation(self, s: dict[str, torch.Tensor], vis: torch.Tensor, is_init: torch.Tensor,
                     envs: torch.Tensor | None) -> dict[str, Any]:
        """The robot's and the humans' observation keys of state ``s`` (no predictions)."""
        b = vis.shape[0]
        out = {
            "robot_node": robot_node(s, self.cfg), "temporal_edges": s["robot_vel"].clone(),
            "visible_masks": vis,
            "detected_human_num": vis.sum(-1).clamp_min(1),
            "human_pos": s["human_pos"].clone(), "human_vel": s["human_vel"].clone(),
            "human_radius": s["human_radius"].clone(), "robot_pos": s["robot_pos"].clone(),
            "robot_goal": s["robot_goal"].clone(), "is_init": is_init.reshape(b, 1).clone(),
            "case_id": self.case_id.clone() if envs is None else self.case_id[envs],
        }
        if "obstacles" in s:
            out["obstacles"] = s["obstacles"].clone()
            out["obstacle_vertices"] = s["obstacle_vertices"].clone()
        if self.cfg.lidar_rays:
            out["lidar"] = lidar(s, self.cfg)
        return out

    def _observe(
        self, *, is_init: torch.Tensor, info: dict[str, torch.Tensor] | None = None,
        terms: dict[str, torch.Tensor] | None = None, envs: torch.Tensor | None = None,
    ) -> TensorDictBase:
        """The TensorDict of the current state: history advanced, predictions made, the
        observation, ``info`` and ``reward_terms`` (zeros at a reset).

        ``envs`` (an index tensor) limits the work to those envs: the result then has batch size
        ``len(envs)`` and only their history and predictions advance (a partial reset).
        """
        full, cfg = self.state, self.cfg
        s = full if envs is None else {
            k: v.take(envs) if k == "orca_obstacles" else v[envs] for k, v in full.items()}
        b = s["robot_pos"].shape[0]
        vis = visibility(s, cfg)
        prev_vel = self._advance_history(s, vis)
        out = self._observation(s, vis, is_init, envs)
        if self.predictor is not None:
            self._predict(s, vis, prev_vel, out)
            out["spatial_edges"] = spatial_edges(s["robot_pos"], s["human_pos"], vis, cfg,
                                                 s["pred_pos"], s["pred_mask"])
        else:
            out["spatial_edges"] = spatial_edges(s["robot_pos"], s["human_pos"], vis, cfg)
        if envs is not None:  # write the advanced buffers back
            for k in ("pos_hist", "vis_hist", "seen_vel", "pred_pos", "pred_mask"):
                if k in s:
                    full[k][envs] = s[k]
        zeros = torch.zeros(b, dtype=self.dtype, device=self.device)
        if info is None:
            info = {"outcome": torch.zeros(b, dtype=torch.int64, device=self.device),
                    "d_min": zeros, "goal_dist": s["potential"].clone(), "time": s["time"].clone(),
                    "intrusion": torch.zeros(b, dtype=torch.bool, device=self.device),
                    "intrusion_dist": zeros}
        out["info"] = _td(info, b, self.device)
        if terms is None:
            terms = {k: zeros for k in self.reward_fn.term_names}
        out["reward_terms"] = _td({k: v.reshape(b, 1) for k, v in terms.items()}, b,
                                  self.device)
        return _td(out, b, self.device)

    # ------------------------------------------------------------------ step
    def _intrusion(self, s: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """Reference test-phase intrusion: robot centre within 0.6 m of a visible human's true
        5-step future; returns ``(flag [B], min centre distance [B])``."""
        fut = core.human_future(s, self.cfg, PRED_STEPS)
        vis = visibility(s, self.cfg)
        d = torch.linalg.vector_norm(fut - s["robot_pos"][:, None, None], dim=-1)
        d = torch.where(vis[:, :, None], d, torch.full_like(d, float("inf")))
        dmin = d.flatten(1).min(-1).values
        return dmin < INTRUSION_RADIUS, torch.where(dmin < INTRUSION_RADIUS, dmin,
                                                    torch.zeros_like(dmin))

    def _step_state(self, assessed: dict[str, torch.Tensor], outcome: torch.Tensor,
                    d_min: torch.Tensor, goal_dist: torch.Tensor, cmd_v: torch.Tensor,
                    cmd_dtheta: torch.Tensor, d_obst: torch.Tensor | None) -> TensorDict:
        """The TensorDict reward terms read (crowdrl.rewards.registry.STEP_KEYS): the assessed
        state, its outcome and distances, D_prev, the command and the previous predictions
        (and ``d_obst`` in a scene with obstacles)."""
        s = self.state
        items = {k: assessed[k] for k in STEP_STATE_KEYS}
        items.update(outcome=outcome, d_min=d_min, goal_dist=goal_dist, potential=s["potential"],
                     cmd_v=cmd_v, cmd_dtheta=cmd_dtheta)
        if d_obst is not None:
            items["d_obst"] = d_obst
        if self.K and s.get("pred_pos") is not None:
            items.update(pred_pos=s["pred_pos"], pred_mask=s["pred_mask"])
        return _td(items, self.num_envs, self.device)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        cfg, s = self.cfg, self.state
        action = tensordict.get("action").to(self.dtype)
        robot_vel, robot_v, dtheta = core.robot_command(s, action, cfg)
        human_vel = core.human_velocities(s, cfg)
        if self.compute_intrusion:
            intrusion, intrusion_dist = self._intrusion(s)
        moved = core.move(s, robot_vel, robot_v, dtheta, human_vel, cfg)
        assessed = s if cfg.step_order == "reference" else moved
        d_obst = core.obstacle_distance(assessed, cfg)
        outcome, d_min, goal_dist = core.assess(assessed, cfg, d_obst)
        post_pred = bool(self.K) and self.pred_timing == "post_move"  # r_pred added after _observe
        r = self.reward_fn(self._step_state(assessed, outcome, d_min, goal_dist, robot_v,
                                            dtheta, d_obst), with_pred=not post_pred)
        moved["potential"] = r.potential
        self.state = s = moved
        if self.check_nan:
            core.check_finite(s)
        terminal = (r.outcome == Outcome.GOAL) | (r.outcome == Outcome.COLLISION)
        if d_obst is not None:
            terminal = terminal | (r.outcome == Outcome.COLLISION_OBSTACLE)
        truncated = r.outcome == Outcome.TIMEOUT
        done = terminal | truncated
        # "time" is the clock of the assessed state (reference NT reads it before the final move)
        info = {"outcome": r.outcome, "d_min": d_min, "goal_dist": goal_dist,
                "time": assessed["time"].clone()}
        if self.compute_intrusion:
            # terminal steps never count as intrusions (reference)
            intrusion = intrusion & ~done
            info["intrusion"] = intrusion
            info["intrusion_dist"] = torch.where(intrusion, intrusion_dist,
                                                 torch.zeros_like(intrusion_dist))
        else:
            info["intrusion"] = torch.zeros_like(done)
            info["intrusion_dist"] = torch.zeros_like(d_min)
        not_init = torch.zeros(self.num_envs, dtype=torch.bool, device=self.device)
        out = self._observe(is_init=not_init, info=info, terms=r.terms)
        if post_pred:  # the reference's GST: the moved robot against the fresh predictions
            r = self.reward_fn.add_post_move_pred(
                r, robot_pos=self.state["robot_pos"], pred_pos=self.state["pred_pos"],
                pred_mask=self.state["pred_mask"])
            out.set(("reward_terms", "r_pred"), r.terms["r_pred"].reshape(-1, 1))
        self.last_human_step = (human_vel, core.step_humans_events(s, self.rng, cfg))
        self.rng.advance()
        out.set("reward", r.reward.reshape(-1, 1).to(self.dtype))
        out.set("done", done.reshape(-1, 1))
        out.set("terminated", terminal.reshape(-1, 1))
        out.set("truncated", truncated.reshape(-1, 1))
        return out


def _td(items: dict[str, Any], b: int, device: torch.device) -> TensorDict:
    """A ``[b]`` TensorDict of ``items`` (tensors, or dicts of them, already of batch ``b`` on
    ``device``: the env builds them so) without the constructor's per-key checks, ~8x cheaper;
    the step builds ~9 per call."""
    return TensorDict._new_unsafe(items, batch_size=torch.Size([b]), device=device)
