"""Inference: ``crowdrl.policy.load(run_dir | "pretrained:<name>")`` -> a trained policy.

The loaded policy carries its method's predictor (through the environment it builds with
:meth:`LoadedPolicy.make_env`, which also declares the policy's recurrent state so that
``env.rollout(T, policy.step)`` carries it) and returns deterministic (mean) actions.
:meth:`LoadedPolicy.gym_actor` does the same for the gymnasium adapter. Policies trained here
ship with the package (`list_pretrained`, ``crowdrl/pretrained/<name>.pt`` + ``.json``).
"""

from __future__ import annotations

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
from crowdrl.methods import get_method, with_legacy_options


class LoadedPolicy:
    """A trained actor: ``policy(td)`` writes ``"action"`` (and the next recurrent state)."""

    def __init__(self, spec: RunSpec, train: dict[str, Any],
                 state_dict: dict[str, Any] | None = None, *, model: Any = None):
        """``train``: the run's training config as saved (``net_size`` sizes the network);
        ``state_dict`` its weights, or ``model`` the trained actor-critic itself (used as it is,
        e.g. by a run evaluating what it just trained)."""
        self.spec, self.train = spec, dict(train)
        self.method = get_method(spec.method)
        # [N humans, edge dim]: 2 without predictions, 2 (K + 1) with them
        self.edges_shape = observation_layout(spec)
        if model is None:
            if state_dict is None:
                raise ValueError("LoadedPolicy: pass the weights (state_dict) or the model")
            model = make_actor_critic(spec, self.train.get("net_size", "paper"))
            model.load_state_dict(state_dict)
        self.ac = model
        self.ac.eval()

    def _spec(self, overrides: dict[str, Any]) -> RunSpec:
        unknown = sorted(set(overrides) - set(RunSpec.__dataclass_fields__))
        if unknown:
            raise ValueError(f"unknown environment override(s) {unknown}; valid: "
                             f"{sorted(RunSpec.__dataclass_fields__)}")
        return RunSpec(**{**self.spec.__dict__, **overrides}) if overrides else self.spec

    def make_env(self, num_envs: int, *, phase: str = "test", **overrides: Any):
        """An environment with this policy's predictor, reward and simulator options, its specs
        declaring the policy's recurrent state (zeroed at reset), so that TorchRL carries it from
        step to step: ``env.rollout(T, policy.step)`` is the policy as evaluated. Overrides are
        `RunSpec` fields (e.g. ``humans="sf"``)."""
        env = make_env(self._spec(overrides), num_envs, phase=phase,
                       compute_intrusion=phase == "test")
        return _PolicyEnv(env, self.ac.make_primer())

    def make_gym_env(self, *, phase: str = "test", **overrides: Any):
        """The gymnasium adapter (`crowdrl.envs.gym_adapter.CrowdNavGymEnv`) with this policy's
        environment; drive it with :meth:`gym_actor`."""
        from crowdrl.envs.gym_adapter import CrowdNavGymEnv

        spec = self._spec(overrides)
        if spec.device != "cpu":
            raise ValueError(f"the gymnasium adapter runs on the CPU (policy on {spec.device})")
        kwargs = env_kwargs(spec, phase=phase, compute_intrusion=phase == "test")
        kwargs.pop("device")
        return CrowdNavGymEnv(**kwargs)

    def gym_actor(self) -> GymActor:
        """A callable ``obs -> action`` for the gymnasium adapter that keeps the recurrent
        state between calls (call its ``reset()`` at every ``env.reset``)."""
        return GymActor(self)

    def check_layout(self, td: TensorDictBase) -> None:
        """Raise ``ValueError`` naming both layouts if ``td``'s observation is not this policy's
        (e.g. a GST policy in an env without predictions), instead of a matmul shape error."""
        got = tuple(td.get("spatial_edges").shape[-2:])
        if got != self.edges_shape:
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
        from crowdrl.envs.gym_adapter import OBS_KEYS

        dev = self.policy.spec.device
        td = TensorDict({k: torch.as_tensor(np.asarray(obs[k]))[None] for k in OBS_KEYS},
                        batch_size=[1], device=dev)
        td.set("visible_masks", td.get("visible_masks").bool())
        td.set("detected_human_num", td.get("detected_human_num").reshape(1))
        first = self._state is None
        td.set("is_init", torch.tensor([[first]], device=dev))
        td.update(self.policy.ac.initial_state(1, device=dev) if first else self._state)
        out = self.policy.step(td)
        self._state = out.get("next").select(*self.policy.ac.recurrent_keys)
        return out.get("action")[0].cpu().numpy()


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
