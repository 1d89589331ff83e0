"""Hydra schemas: one dataclass per config group, registered in Hydra's ConfigStore with the
options defined in Python (reward and training presets, methods; `register_configs`).

The groups mirror the code: ``method`` (crowdrl.methods, with the options of every registered
predictor), ``reward`` (crowdrl.rewards), ``humans`` and ``env`` (crowdrl.sim), ``train``
(crowdrl.train_config), ``eval`` (crowdrl.evaluate).
Hydra rejects unknown keys and wrong types with the key's name; :func:`resolve` then runs the
semantic checks (unknown method, impossible combinations, out-of-range values) before any
compute and returns the plain objects the library uses.
"""

from __future__ import annotations

import math
import typing
from dataclasses import asdict, dataclass, field, fields, make_dataclass
from pathlib import Path
from typing import Any

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, DictConfig, OmegaConf

from crowdrl.experiment.spec import (
    ConfigError,
    ResolvedSpec,
    RunSpec,
    import_plugins,
    is_added_default,
)
from crowdrl.io import notice
from crowdrl.rewards import RewardConfig
from crowdrl.sim.config import SimConfig
from crowdrl.tracking import check_logger
from crowdrl.train_config import TrainConfig


def method_conf() -> type:
    """The ``method`` group's schema: the method's ``name``, every option of the registered
    predictors (`crowdrl.methods.option_fields`; defaults are the reference's behaviour, a
    non-default option makes a variant with its own run name and report row,
    `crowdrl.methods.variant_key`) and ``budget_factor`` (x train.total_env_steps; None = the
    method's, DS-RNN 2). Built when the configs are registered, so a plugin's options are in."""
    from crowdrl.methods import option_fields

    option_fields()  # two predictors may not share an option name
    opts = []
    for entry in _predictors():
        if entry.options is not None:
            hints = typing.get_type_hints(entry.options)
            opts += [(f.name, hints[f.name], field(default=f.default))
                     for f in fields(entry.options)]
    return make_dataclass("MethodConf", [("name", str, field(default=MISSING)), *opts,
                                         ("budget_factor", float | None, field(default=None))])


def _predictors():
    from crowdrl.predict.base import PREDICTORS

    return PREDICTORS.values()


@dataclass
class RewardConf(RewardConfig):
    """A reward preset (``name``) with all its hyperparameters."""

    name: str = MISSING


@dataclass
class HumansConf:
    """The human model."""

    model: str = "orca"  # "orca" | "sf" | a registered one (crowdrl.sim.humans)


# the simulator options of the ``env`` group (a subset of crowdrl.sim.config.SimConfig, with its
# types and reference defaults; the kinematics is the env group's, the human model the humans')
ENV_FIELDS = ("scenario", "num_humans", "sensor_range", "fov", "time_limit", "timeout",
              "step_order", "robot_visible", "randomize_attributes", "random_goal_changing",
              "goal_change_chance", "start_noise", "spawn_clearance",
              # sensing in scenes with static obstacles (docs/simulator.md)
              "occlusion", "lidar_rays", "lidar_range", "lidar_humans")
_SIM_TYPES = typing.get_type_hints(SimConfig)
EnvConf = make_dataclass("EnvConf", [
    ("name", str, field(default="default")),
    *[(k, _SIM_TYPES[k], field(default=getattr(SimConfig(), k)))
      for k in ("kinematics", *ENV_FIELDS)]])
EnvConf.__doc__ = "Simulator options (SimConfig's fields and defaults) under a name."


@dataclass
class TrainConf(TrainConfig):
    """A training profile (``name``) with every PPO hyperparameter."""

    name: str = MISSING


@dataclass
class EvalConf:
    """The evaluation protocol."""

    num_cases: int = 500
    batch_size: int = 100
    # after training, also evaluate on every cell of this grid (crowdrl.evaluate_grid), e.g.
    # ["humans=orca,sf", "scenario=circle_crossing,parallel_traffic"]: grid.csv in the run folder
    grid: list[str] = field(default_factory=list)


def config_schema(method: type | None = None) -> type:
    """Top-level config of ``python -m crowdrl.run`` (``method``: its `method_conf`)."""
    method = method or method_conf()
    return make_dataclass("Config", [
        ("method", method, field(default_factory=method)),
        ("reward", RewardConf, field(default_factory=RewardConf)),
        ("humans", HumansConf, field(default_factory=HumansConf)),
        ("env", EnvConf, field(default_factory=EnvConf)),
        ("train", TrainConf, field(default_factory=TrainConf)),
        ("eval", EvalConf, field(default_factory=EvalConf)),
        ("seed", int, field(default=0)),
        ("device", str, field(default="cpu")),
        ("results_dir", str, field(default="results")),
        ("sweep", str, field(default="default")),
        ("report", bool, field(default=True)),  # single runs: rebuild the sweep's report at the end
        ("logger", str, field(default="csv")),  # also "tensorboard" | "wandb" | "mlflow"
        ("plugins", list[str], field(default_factory=list)),  # modules registering extensions
    ])


def register_configs() -> None:
    """The schema and the config groups defined in Python, each from its one source: ``reward``
    options = `crowdrl.rewards.PRESETS`, ``train`` = `crowdrl.train_config.TRAIN_PRESETS`,
    ``method`` = `crowdrl.methods.METHODS` (at the time of the call, with the options of the
    registered predictors). ``humans``, ``env`` and ``eval`` are
    YAML files in conf/ (their values are the schema's defaults plus a name). A config dir of
    the user's (``--config-dir``) may add options to any group, e.g. ``reward/mine.yaml`` with
    ``defaults: [tgrf, _self_]`` and the fields that differ."""
    from crowdrl.methods import METHODS
    from crowdrl.rewards import PRESETS
    from crowdrl.train_config import TRAIN_PRESETS

    cs = ConfigStore.instance()
    method = method_conf()
    cs.store(name="config_schema", node=config_schema(method))
    for name, reward in PRESETS.items():
        cs.store(group="reward", name=name, node=RewardConf(name=name, **asdict(reward)))
    for name, train in TRAIN_PRESETS.items():
        cs.store(group="train", name=name, node=TrainConf(name=name, **asdict(train)))
    for name in METHODS:
        cs.store(group="method", name=name, node=method(name=name))
    if not OmegaConf.has_resolver("crowdrl_run_name"):
        OmegaConf.register_new_resolver("crowdrl_run_name", _run_name_resolver)


def run_name(cfg: DictConfig | dict) -> str:
    """``<method>[+<variant>]-<reward>-<humans>-s<seed>`` (the run directory's name)."""
    from crowdrl.methods import variant_key

    import_plugins(cfg.get("plugins") or ())  # a plugin's method names the run too
    method = variant_key(dict(cfg["method"]))
    reward, humans = cfg["reward"]["name"], cfg["humans"]["model"]
    return f"{method}-{reward}-{humans}-s{cfg['seed']}"


def _run_name_resolver(*, _root_: DictConfig) -> str:
    """``${crowdrl_run_name:}`` in conf/config.yaml (Hydra's sweep subdir = the run's name)."""
    return run_name(_root_)


def check_method_options(method: dict[str, Any]) -> Any:
    """The typed options of the method's predictor from a method record; raise ``ValueError``
    naming ``method.<key>`` for a bad one (an option of another predictor is checked too, and
    ignored with a note when not at its default, so one override can serve a grid of methods)."""
    from crowdrl.methods import get_method, option_fields
    from crowdrl.predict.base import predictor_options

    m = get_method(method["name"])
    for entry in _predictors():
        if entry.options is not None and entry.name != m.predictor:
            predictor_options(entry.name, method)  # a bad value fails whoever owns it
    for key, (owner, f) in option_fields().items():
        if owner != m.predictor and method.get(key, f.default) != f.default:
            notice(f"method.{key}={method[key]!r} applies to {owner} methods only: "
                   f"ignored for method {m.name}")
    bf = method.get("budget_factor")
    if bf is not None and not bf > 0:
        raise ValueError(f"method.budget_factor must be > 0, got {bf}")
    return predictor_options(m.predictor, method)


@dataclass
class ResolvedRun:
    """Everything a run needs, validated."""

    spec: RunSpec
    train: TrainConfig
    eval_cases: int
    eval_batch: int
    run_dir: Path
    record: dict[str, Any]  # the resolved config as plain data (written to config.yaml)
    logger: str = "csv"
    eval_grid: dict[str, list[Any]] | None = None  # eval.grid parsed (crowdrl.evaluate_grid)


def _in_group(group: str, check: Any) -> Any:
    """Run ``check()``; re-raise its ``ValueError`` as a `ConfigError` whose message starts with
    the group's dotted key (``lr must be > 0`` -> ``train.lr must be > 0``)."""
    try:
        return check()
    except ConfigError:
        raise
    except ValueError as e:
        msg = str(e)
        for prefix in ("RewardConfig.", "TrainConfig.", "SimConfig.", f"{group}."):
            msg = msg.removeprefix(prefix)
        raise ConfigError(f"{group}.{msg}") from e


DEVICE_PREFIXES = ("cpu", "cuda", "mps")
MAX_FOV = 2.0 * math.pi


def check_run_fields(data: dict[str, Any]) -> None:
    """The top-level fields and the checks the group schemas cannot express (``ConfigError``)."""
    try:
        import_plugins(data.get("plugins") or ())
    except ValueError as e:
        raise ConfigError(str(e)) from None
    if int(data["seed"]) < 0:
        raise ConfigError(f"seed must be >= 0, got {data['seed']}")
    dev = str(data["device"])
    if dev.split(":")[0] not in DEVICE_PREFIXES or (":" in dev and not dev.split(":")[1].isdigit()):
        raise ConfigError(f"device={dev!r} is not one of cpu, cuda, cuda:<index>, mps")
    try:
        check_logger(data["logger"])
    except ValueError as e:
        raise ConfigError(str(e)) from None
    fov = data["env"]["fov"]
    if not 0 < fov <= MAX_FOV + 1e-9:
        raise ConfigError(f"env.fov is in radians, in (0, 2*pi]; got {fov}"
                          + (" (degrees? use e.g. env.fov=1.745 for 100 degrees)"
                             if fov > MAX_FOV else ""))
    for key in ("num_cases", "batch_size"):
        if int(data["eval"][key]) < 1:
            raise ConfigError(f"eval.{key} must be >= 1, got {data['eval'][key]}")
    if data["eval"].get("grid"):
        from crowdrl.evaluate_grid import parse_grid

        try:
            parse_grid(data["eval"]["grid"])
        except ValueError as e:
            raise ConfigError(f"eval.grid: {e}") from None


def resolve(cfg: DictConfig) -> ResolvedRun:
    """Semantic validation of a composed config, before anything is written or computed; raises
    `ConfigError` (a ``ValueError``) whose message names the dotted key. The run's spec comes
    resolved: its simulator and reward configs, method and options are the ones checked here."""
    from crowdrl.methods import get_method, method_options
    from crowdrl.sim.humans import HUMAN_MODELS

    data = OmegaConf.to_container(cfg, resolve=True)
    check_run_fields(data)
    method = _in_group("method", lambda: get_method(data["method"]["name"]))
    options = _in_group("method", lambda: check_method_options(data["method"]))
    if data["method"].get("budget_factor") is None:
        data["method"]["budget_factor"] = method.budget_factor
    humans = data["humans"]["model"]
    # an env field added after runs were made is left out at the value those runs behaved as,
    # so their spec (a checkpoint's identity) is as before
    env_over = {k: data["env"][k] for k in ENV_FIELDS
                if not is_added_default(f"env.{k}", data["env"][k])}
    if humans not in HUMAN_MODELS:
        raise ConfigError(f"humans.model={humans!r} is not one of {tuple(HUMAN_MODELS)} "
                          "(a plugin's register_human_model adds one)")
    sim = _in_group("env", lambda: SimConfig().replace(
        human_model=humans, kinematics=data["env"]["kinematics"], **env_over).validate())
    reward_over = {k: v for k, v in data["reward"].items() if k != "name"}
    reward = _in_group("reward", lambda: RewardConfig(**reward_over).validate())
    train = _in_group("train", lambda: TrainConfig(
        **{k: v for k, v in data["train"].items() if k != "name"}).validate())
    # the method's budget (paper §IV-A: DS-RNN 2e7, the others 1e7); the checkpoint series
    # spacing, and its extra point, follow the scaled budget
    factor = data["method"]["budget_factor"]
    train.total_env_steps = round(train.total_env_steps * factor)
    train.checkpoint_series_at = round(train.checkpoint_series_at * factor)
    # (a method without predictions zeroes r_pred: crowdrl.train says so once, on stderr)
    if data["device"].startswith("cuda"):
        import torch

        if not torch.cuda.is_available():
            raise ConfigError(f"device={data['device']} but CUDA is not available")
    spec = RunSpec(method=method.name, humans=humans, reward=data["reward"]["name"],
                   seed=int(data["seed"]), device=data["device"],
                   kinematics=data["env"]["kinematics"], env_overrides=env_over,
                   reward_overrides=reward_over, method_options=method_options(data["method"]),
                   plugins=list(data.get("plugins") or []) or None)
    spec.prime(ResolvedSpec(sim, reward, method, options))
    grid = None
    if data["eval"].get("grid"):
        from crowdrl.evaluate_grid import check_grid_layout, parse_grid
        from crowdrl.experiment.build import make_actor_critic
        from crowdrl.policies import policy_any_crowd_size

        grid = parse_grid(data["eval"]["grid"])
        any_n = policy_any_crowd_size(
            method.policy, lambda: make_actor_critic(spec, train.net_size, device="cpu"))
        _in_group("eval", lambda: check_grid_layout(spec, grid, any_crowd_size=any_n))
    run_dir = Path(data["results_dir"]) / data["sweep"] / run_name(data)
    return ResolvedRun(spec, train, int(data["eval"]["num_cases"]),
                       int(data["eval"]["batch_size"]), run_dir, data, data["logger"], grid)
