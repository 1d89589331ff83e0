"""Inference: ``crowdrl.policy.load(run_dir | "pretrained:<name>")`` -> a trained policy.

The loaded policy carries its method's predictor (through the environment it builds with
:meth:`LoadedPolicy.make_env`, which also declares the policy's recurrent state so that
``env.rollout(T, policy.step)`` carries it) and returns deterministic (mean) actions.
:meth:`LoadedPolicy.gym_actor` does the same for the gymnasium adapter, and
:meth:`LoadedPolicy.predict` is Stable-Baselines3's ``predict(obs, state, episode_start,
deterministic) -> (action, state)`` on gymnasium observations, single or from a
``gymnasium.vector`` env (:meth:`LoadedPolicy.make_gym_vector_env`). Policies trained here
ship with the package (`list_pretrained`, ``crowdrl/pretrained/<name>.pt`` + ``.json``).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.envs import TransformedEnv

from crowdrl.experiment import (
    RunSpec,
    env_kwargs,
    make_actor_critic,
    make_env,
    observation_layout,
)
from crowdrl.io import load_torch
from crowdrl.methods import with_legacy_options
from crowdrl.policies.common import reads_layout


class LoadedPolicy:
    """A trained actor: ``policy(td)`` writes ``"action"`` (and the next recurrent state)."""

    def __init__(self, spec: RunSpec, train: dict[str, Any],
                 state_dict: dict[str, Any] | None = None, *, model: Any = None):
        """``train``: the run's training config as saved (``net_size`` sizes the network);
        ``state_dict`` its weights, or ``model`` the trained actor-critic itself (used as it is,
        e.g. by a run evaluating what it just trained)."""
        self.spec, self.train = spec, dict(train)
        self.method = spec.resolved.method
        # [N humans, edge dim]: 2 without predictions, 2 (K + 1) with them
        self.edges_shape = observation_layout(spec)
        if model is None:
            if state_dict is None:
                raise ValueError("LoadedPolicy: pass the weights (state_dict) or the model")
            model = make_actor_critic(spec, self.train.get("net_size", "paper"))
            model.load_state_dict(state_dict)
        self.ac = model
        self.ac.eval()
        # the net runs on another crowd size than it was trained with (HH Attn; not DS-RNN)
        self.any_crowd_size = bool(getattr(model.trunk.base, "any_crowd_size", False))

    def _spec(self, overrides: dict[str, Any]) -> RunSpec:
        valid = sorted(f.name for f in dataclasses.fields(RunSpec))
        unknown = sorted(set(overrides) - set(valid))
        if unknown:
            raise ValueError(f"unknown environment override(s) {unknown}; valid: {valid}")
        return dataclasses.replace(self.spec, **overrides) if overrides else self.spec

    def make_env(self, num_envs: int, *, phase: str = "test", **overrides: Any):
        """An environment with this policy's predictor, reward and simulator options, its specs
        declaring the policy's recurrent state (zeroed at reset), so that TorchRL carries it from
        step to step: ``env.rollout(T, policy.step)`` is the policy as evaluated. Overrides are
        `RunSpec` fields (e.g. ``humans="sf"``)."""
        env = make_env(self._spec(overrides), num_envs, phase=phase,
                       compute_intrusion=phase == "test")
        return _PolicyEnv(env, self.ac.make_primer())

    def make_gym_env(self, render_mode: str | None = None, *, phase: str = "test",
                     case_offset: int = 0, case_stride: int = 1, **overrides: Any):
        """This policy's environment as ``gymnasium.make("crowdrl/CrowdNav-v0", ...)`` makes
        it (the adapter `crowdrl.envs.gym_adapter.CrowdNavGymEnv` inside gymnasium's
        TimeLimit, order and checker wrappers; ``render_mode`` "rgb_array" or "human"; in the
        test phase successive resets run cases ``case_offset``, ``+ case_stride``, ...).
        Drive it with :meth:`predict` or :meth:`gym_actor`; overrides are `RunSpec` fields."""
        import gymnasium as gym

        import crowdrl

        spec = self._spec(overrides)
        if spec.device != "cpu":
            raise ValueError(f"the gymnasium adapter runs on the CPU (policy on {spec.device})")
        kwargs = env_kwargs(spec, phase=phase, compute_intrusion=phase == "test")
        kwargs.pop("device")
        crowdrl._register_gym()
        return gym.make("crowdrl/CrowdNav-v0", render_mode=render_mode, case_offset=case_offset,
                        case_stride=case_stride, **kwargs)

    def make_gym_vector_env(self, num_envs: int, *, vectorization_mode: str = "sync",
                            render_mode: str | None = None, phase: str = "test",
                            **overrides: Any):
        """``num_envs`` of :meth:`make_gym_env` as a ``gymnasium.vector`` env ("sync" or
        "async") that resets a finished sub-env in the same step (SB3's convention: the
        returned observation starts the next episode, the last one is in
        ``info["final_obs"]``); in the test phase sub-env ``i`` runs cases ``i, i + num_envs,
        ...``, so together they run each test case once. Drive it with :meth:`predict`."""
        import functools

        import gymnasium as gym
        from gymnasium.vector import AutoresetMode

        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        fns = [functools.partial(self.make_gym_env, render_mode, phase=phase, case_offset=i,
                                 case_stride=num_envs, **overrides) for i in range(num_envs)]
        same = AutoresetMode.SAME_STEP
        if vectorization_mode == "sync":
            return gym.vector.SyncVectorEnv(fns, autoreset_mode=same)
        if vectorization_mode == "async":
            return gym.vector.AsyncVectorEnv(fns, autoreset_mode=same)
        raise ValueError(f"vectorization_mode={vectorization_mode!r} is not one of sync, async")

    @torch.no_grad()
    def predict(self, obs: dict[str, np.ndarray], state: dict[str, np.ndarray] | None = None,
                episode_start: np.ndarray | None = None, deterministic: bool = True
                ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """Stable-Baselines3's ``predict``: the action for a gymnasium observation (one env's,
        or a ``gymnasium.vector`` env's batch) and the next recurrent state.

        ``state``: what the previous call returned (None: a new episode in every env);
        ``episode_start``: per env, True where an episode has just begun (SB3 passes the last
        step's ``dones``); those envs start from the zero state. ``deterministic``: the mean
        action, else a sample. Returns ``(action [2] or [n, 2], state)``; ``state`` is a dict of
        arrays with the envs as leading dimension."""
        td, single = gym_obs_td(obs, self.spec.device)
        n = td.batch_size[0]
        if state is None:
            starts = np.ones(n, dtype=bool)
        elif episode_start is None:
            starts = np.zeros(n, dtype=bool)
        else:
            starts = np.asarray(episode_start, dtype=bool).reshape(n)
        dev = self.spec.device
        rec = self.ac.initial_state(n, device=dev)
        if state is not None:
            fresh = torch.as_tensor(starts, device=dev)
            for k in self.ac.recurrent_keys:
                old = torch.as_tensor(np.asarray(state[k]), device=dev).to(rec.get(k).dtype)
                keep = (~fresh).reshape(n, *([1] * (old.dim() - 1)))
                rec.set(k, torch.where(keep, old, rec.get(k)))
        td.set("is_init", torch.as_tensor(starts, device=dev).reshape(n, 1))
        td.update(rec)
        self.check_layout(td)
        out = self.ac.act(td, deterministic=deterministic)
        nxt = out.get("next")
        new_state = {k: nxt.get(k).cpu().numpy() for k in self.ac.recurrent_keys}
        action = out.get("action").cpu().numpy()
        return (action[0] if single else action), new_state

    def gym_actor(self) -> GymActor:
        """A callable ``obs -> action`` for the gymnasium adapter that keeps the recurrent
        state between calls (call its ``reset()`` at every ``env.reset``)."""
        return GymActor(self)

    def check_layout(self, td: TensorDictBase) -> None:
        """Raise ``ValueError`` naming both layouts if ``td``'s observation is not this policy's
        (e.g. a GST policy in an env without predictions), instead of a matmul shape error."""
        got = tuple(td.get("spatial_edges").shape[-2:])
        if not reads_layout(self.edges_shape, got, self.any_crowd_size):
            want, m = self.edges_shape, self.method
            raise ValueError(
                f"observation spatial_edges is [{got[0]} humans, {got[1]}] but this policy "
                f"({m.label}, predictor {m.predictor}) was trained on [{want[0]} humans, "
                f"{want[1]}] (2 = positions only, 12 = positions + 5 predicted steps); build the "
                "env with policy.make_env(n)")

    @torch.no_grad()
    def __call__(self, td: TensorDictBase) -> torch.Tensor:
        return self.step(td)["action"]

    @torch.no_grad()
    def step(self, td: TensorDictBase) -> TensorDictBase:
        """Like ``__call__`` but returns the TensorDict (action and next recurrent state)."""
        self.check_layout(td)
        return self.ac.act(td, deterministic=True)


class _PolicyEnv(TransformedEnv):
    """``TransformedEnv(env, primer)`` that still hands the env the reset input ``case_id``
    (TorchRL's passes only spec'd keys to the wrapped env's reset, which would start every
    episode at the env's own next case instead of the requested one)."""

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs: Any) -> TensorDictBase:
        if tensordict is not None and "case_id" in tensordict.keys():
            kwargs.setdefault("case_id", tensordict.get("case_id"))
        return super()._reset(tensordict, **kwargs)


class GymActor:
    """``actor(obs) -> action`` (numpy) for `crowdrl.envs.gym_adapter.CrowdNavGymEnv`, carrying
    the policy's recurrent state from call to call; ``reset()`` starts a new episode."""

    def __init__(self, policy: LoadedPolicy) -> None:
        self.policy = policy
        self.reset()

    def reset(self) -> None:
        self._state: TensorDictBase | None = None

    @torch.no_grad()
    def __call__(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        dev = self.policy.spec.device
        td, _ = gym_obs_td(obs, dev)
        first = self._state is None
        td.set("is_init", torch.tensor([[first]], device=dev))
        td.update(self.policy.ac.initial_state(1, device=dev) if first else self._state)
        out = self.policy.step(td)
        self._state = out.get("next").select(*self.policy.ac.recurrent_keys)
        return out.get("action")[0].cpu().numpy()


def gym_obs_td(obs: dict[str, np.ndarray], device: str = "cpu") -> tuple[TensorDictBase, bool]:
    """A gymnasium observation (one env's, or a vector env's with the envs first) as the
    policy's ``[n]`` TensorDict; and whether it was a single env's."""
    from crowdrl.envs.gym_adapter import OBS_KEYS

    single = np.asarray(obs["robot_node"]).ndim == 1
    arrays = {k: torch.as_tensor(np.asarray(obs[k])) for k in OBS_KEYS}
    if single:
        arrays = {k: v[None] for k, v in arrays.items()}
    n = arrays["robot_node"].shape[0]
    td = TensorDict(arrays, batch_size=[n], device=device)
    td.set("visible_masks", td.get("visible_masks").bool())
    td.set("detected_human_num", td.get("detected_human_num").reshape(n))
    return td, single


def _spec_from(record: dict[str, Any], device: str | None) -> RunSpec:
    spec_d = dict(record["spec"])
    if "method_options" not in spec_d:  # saved before the options existed: what ran then
        legacy = with_legacy_options({"name": spec_d["method"]}, spec_d["humans"])
        spec_d["method_options"] = {k: v for k, v in legacy.items() if k != "name"}
    return RunSpec(**spec_d, device=device or "cpu")


def list_pretrained() -> list[str]:
    """Names of the policies shipped with the package (``load("pretrained:<name>")``)."""
    from crowdrl.pretrained import list_pretrained as names

    return names()


def load(run_dir: str | Path, *, device: str | None = None) -> LoadedPolicy:
    """Load ``run_dir/model.pt`` (or the last checkpoint of an unfinished run), a model /
    checkpoint file itself (e.g. ``checkpoints/u000500.pt``), or ``"pretrained:<name>"``
    (`list_pretrained`)."""
    from crowdrl.pretrained import PREFIX, pretrained_path

    if isinstance(run_dir, str) and run_dir.startswith(PREFIX):
        run_dir = pretrained_path(run_dir)
    run_dir = Path(run_dir)
    if run_dir.is_file():
        path = run_dir
    else:
        path = run_dir / "model.pt"
        if not path.exists():
            path = run_dir / "checkpoints" / "last.pt"
        if not path.exists():
            raise FileNotFoundError(f"no model.pt or checkpoints/last.pt in {run_dir}")
    if device is not None and str(device).startswith("cuda") and not torch.cuda.is_available():
        raise ValueError(f"device={device} but CUDA is not available on this machine")
    saved = load_torch(path, map_location=device or "cpu",
                       fix="not a crowdrl model or checkpoint, or a damaged one")
    if not isinstance(saved, dict) or "config" not in saved or "model" not in saved:
        raise ValueError(f"{path} is not a crowdrl model or checkpoint (no 'config' / 'model')")
    return LoadedPolicy(_spec_from(saved["config"], device), saved["config"]["train"],
                        saved["model"])
