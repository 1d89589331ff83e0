"""Hydra schemas: one dataclass per config group, registered in Hydra's ConfigStore with the
options defined in Python (reward and training presets, methods; `register_configs`).

The groups mirror the code: ``method`` (crowdrl.methods), ``reward`` (crowdrl.rewards),
``humans`` and ``env`` (crowdrl.sim), ``train`` (crowdrl.train), ``eval`` (crowdrl.evaluate).
Hydra rejects unknown keys and wrong types with the key's name; :func:`resolve` then runs the
semantic checks (unknown method, impossible combinations, out-of-range values) before any
compute and returns the plain objects the library uses.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, DictConfig, OmegaConf

from crowdrl.io import notice
from crowdrl.rewards import RewardConfig
from crowdrl.train import TrainConfig


@dataclass
class MethodConf:
    """A navigation method (see crowdrl.methods.METHODS) and its predictor's options.

    Defaults are the reference's behaviour; a non-default option makes a variant with its own
    run name and report row (crowdrl.methods.variant_key).
    """

    name: str = MISSING
    velocity: str = "previous"  # const_vel: "previous" (reference, t-2 -> t-1) | "latest"
    gst_weights: str = "orca"  # gst: "orca" (the reference's, for every human model) | "sf"
    budget_factor: float | None = None  # x train.total_env_steps; None = the method's (DS-RNN 2)


@dataclass
class RewardConf(RewardConfig):
    """A reward preset (``name``) with all its hyperparameters."""

    name: str = MISSING


@dataclass
class HumansConf:
    """The human model."""

    model: str = "orca"  # "orca" | "sf" | a registered one (crowdrl.sim.humans)


@dataclass
class EnvConf:
    """Simulator options (a subset of crowdrl.sim.config.SimConfig, reference defaults)."""

    name: str = "default"
    kinematics: str = "holonomic"
    scenario: str = "circle_crossing"
    num_humans: int = 20
    sensor_range: float = 5.0
    fov: float = 2.0 * math.pi
    time_limit: float = 50.0
    timeout: str = "reference"
    step_order: str = "reference"
    robot_visible: bool = False
    randomize_attributes: bool = True
    random_goal_changing: bool = True
    goal_change_chance: float = 0.5
    start_noise: str = "reference"
    spawn_clearance: float = -1.0  # < 0: the reward's d_disc (reference discomfort_dist), or m
    # sensing in scenes with static obstacles (crowdrl.sim.config.SimConfig; docs/simulator.md)
    occlusion: bool = False
    lidar_rays: int = 0
    lidar_range: float = 5.0
    lidar_humans: bool = False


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


@dataclass
class Config:
    """Top-level config of ``python -m crowdrl.run``."""

    method: MethodConf = field(default_factory=MethodConf)
    reward: RewardConf = field(default_factory=RewardConf)
    humans: HumansConf = field(default_factory=HumansConf)
    env: EnvConf = field(default_factory=EnvConf)
    train: TrainConf = field(default_factory=TrainConf)
    eval: EvalConf = field(default_factory=EvalConf)
    seed: int = 0
    device: str = "cpu"
    results_dir: str = "results"
    sweep: str = "default"
    report: bool = True  # single runs: rebuild the sweep's report at the end
    logger: str = "csv"  # also log to "tensorboard" | "wandb" | "mlflow" (CSV files always)
    plugins: list[str] = field(default_factory=list)  # modules registering extensions (imported)


def register_configs() -> None:
    """The schema and the config groups defined in Python, each from its one source: ``reward``
    options = `crowdrl.rewards.PRESETS`, ``train`` = `crowdrl.train.TRAIN_PRESETS`, ``method`` =
    `crowdrl.methods.METHODS` (at the time of the call). ``humans``, ``env`` and ``eval`` are
    YAML files in conf/ (their values are the schema's defaults plus a name). A config dir of
    the user's (``--config-dir``) may add options to any group, e.g. ``reward/mine.yaml`` with
    ``defaults: [tgrf, _self_]`` and the fields that differ."""
    from crowdrl.methods import METHODS
    from crowdrl.rewards import PRESETS
    from crowdrl.train import TRAIN_PRESETS

    cs = ConfigStore.instance()
    cs.store(name="config_schema", node=Config)
    for name, reward in PRESETS.items():
        cs.store(group="reward", name=name, node=RewardConf(name=name, **asdict(reward)))
    for name, train in TRAIN_PRESETS.items():
        cs.store(group="train", name=name, node=TrainConf(name=name, **asdict(train)))
    for name in METHODS:
        cs.store(group="method", name=name, node=MethodConf(name=name))
    if not OmegaConf.has_resolver("crowdrl_run_name"):
        OmegaConf.register_new_resolver("crowdrl_run_name", _run_name_resolver)


ENV_FIELDS = tuple(f.name for f in fields(EnvConf) if f.name not in ("name", "kinematics"))
# env fields added after runs were made, with the value those runs behaved as: left out of a
# run's env_overrides at that value, so its spec (a checkpoint's identity) is as before
ADDED_ENV_FIELDS: dict[str, Any] = {"occlusion": False, "lidar_rays": 0, "lidar_range": 5.0,
                                    "lidar_humans": False}


def run_name(cfg: DictConfig | dict) -> str:
    """``<method>[+<variant>]-<reward>-<humans>-s<seed>`` (the run directory's name)."""
    from crowdrl.experiment import import_plugins
    from crowdrl.methods import variant_key

    import_plugins(cfg.get("plugins") or ())  # a plugin's method names the run too
    method = variant_key(dict(cfg["method"]))
    reward, humans = cfg["reward"]["name"], cfg["humans"]["model"]
    return f"{method}-{reward}-{humans}-s{cfg['seed']}"


def _run_name_resolver(*, _root_: DictConfig) -> str:
    """``${crowdrl_run_name:}`` in conf/config.yaml (Hydra's sweep subdir = the run's name)."""
    return run_name(_root_)


def check_method_options(method: dict[str, Any]) -> None:
    """Raise ``ValueError`` naming ``method.<key>`` for a bad option (an option of another
    predictor is ignored with a note, so one override can serve a grid of methods)."""
    from crowdrl.methods import GST_WEIGHTS, VELOCITY_RULES, get_method

    m = get_method(method["name"])
    for key, allowed, predictor in (("velocity", VELOCITY_RULES, "const_vel"),
                                    ("gst_weights", GST_WEIGHTS, "gst")):
        value = method.get(key, allowed[0])
        if value not in allowed:
            raise ValueError(f"method.{key}={value!r} is not one of {allowed}")
        if value != allowed[0] and m.predictor != predictor:  # e.g. one override for a grid
            notice(f"method.{key}={value!r} applies to {predictor} methods only: "
                   f"ignored for method {m.name}")
    bf = method.get("budget_factor")
    if bf is not None and not bf > 0:
        raise ValueError(f"method.budget_factor must be > 0, got {bf}")


@dataclass
class ResolvedRun:
    """Everything a run needs, validated."""

    spec: Any  # crowdrl.train.RunSpec
    train: TrainConfig
    eval_cases: int
    eval_batch: int
    run_dir: Path
    record: dict[str, Any]  # the resolved config as plain data (written to config.yaml)
    logger: str = "csv"
    eval_grid: dict[str, list[Any]] | None = None  # eval.grid parsed (crowdrl.evaluate_grid)


class ConfigError(ValueError):
    """A config value that cannot run; the message names the dotted key (``train.lr ...``)."""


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
    from crowdrl.experiment import import_plugins

    try:
        import_plugins(data.get("plugins") or ())
    except ValueError as e:
        raise ConfigError(str(e)) from None
    if int(data["seed"]) < 0:
        raise ConfigError(f"seed must be >= 0, got {data['seed']}")
    dev = str(data["device"])
    if dev.split(":")[0] not in DEVICE_PREFIXES or (":" in dev and not dev.split(":")[1].isdigit()):
        raise ConfigError(f"device={dev!r} is not one of cpu, cuda, cuda:<index>, mps")
    from crowdrl.train import check_logger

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
    `ConfigError` (a ``ValueError``) whose message names the dotted key."""
    from crowdrl.methods import get_method
    from crowdrl.predict.base import PREDICTORS
    from crowdrl.sim.config import SimConfig
    from crowdrl.train import RunSpec

    data = OmegaConf.to_container(cfg, resolve=True)
    check_run_fields(data)
    method = _in_group("method", lambda: get_method(data["method"]["name"]))
    _in_group("method", lambda: check_method_options(data["method"]))
    if data["method"].get("budget_factor") is None:
        data["method"]["budget_factor"] = method.budget_factor
    if method.predictor not in PREDICTORS:
        raise ValueError(f"method {method.name} uses unknown predictor {method.predictor}")
    humans = data["humans"]["model"]
    env_over = {k: data["env"][k] for k in ENV_FIELDS
                if k not in ADDED_ENV_FIELDS or data["env"][k] != ADDED_ENV_FIELDS[k]}
    from crowdrl.sim.humans import HUMAN_MODELS

    if humans not in HUMAN_MODELS:
        raise ConfigError(f"humans.model={humans!r} is not one of {tuple(HUMAN_MODELS)} "
                          "(a plugin's register_human_model adds one)")
    _in_group("env", lambda: SimConfig().replace(
        human_model=humans, kinematics=data["env"]["kinematics"], **env_over).validate())
    reward = {k: v for k, v in data["reward"].items() if k != "name"}
    _in_group("reward", lambda: RewardConfig(**reward).validate())
    train = _in_group("train", lambda: TrainConfig(
        **{k: v for k, v in data["train"].items() if k != "name"}).validate())
    # the method's budget (paper §IV-A: DS-RNN 2e7, the others 1e7); the checkpoint series
    # spacing, and its extra point, follow the scaled budget
    factor = data["method"]["budget_factor"]
    train.total_env_steps = round(train.total_env_steps * factor)
    train.checkpoint_series_at = round(train.checkpoint_series_at * factor)
    # (a method without predictions zeroes r_pred: crowdrl.train says so once, on stderr)
    if method.predictor == "gst":
        from crowdrl.predict.gst_predictor import gst_weights_path

        path = gst_weights_path(data["method"]["gst_weights"])
        if not path.exists():
            raise ConfigError(f"method.gst_weights={data['method']['gst_weights']}: {path} is "
                             "missing (train them with python -m crowdrl.predict.train_gst)")
    if data["device"].startswith("cuda"):
        import torch

        if not torch.cuda.is_available():
            raise ConfigError(f"device={data['device']} but CUDA is not available")
    from crowdrl.methods import method_options

    spec = RunSpec(method=method.name, humans=humans, reward=data["reward"]["name"],
                   seed=int(data["seed"]), device=data["device"],
                   kinematics=data["env"]["kinematics"], env_overrides=env_over,
                   reward_overrides=reward, method_options=method_options(data["method"]),
                   plugins=list(data.get("plugins") or []) or None)
    grid = None
    if data["eval"].get("grid"):
        from crowdrl.evaluate_grid import check_grid_layout, parse_grid
        from crowdrl.experiment import make_actor_critic

        grid = parse_grid(data["eval"]["grid"])
        # an untrained net of the run's size answers whether it runs on other crowd sizes
        any_n = make_actor_critic(spec, train.net_size, device="cpu").trunk.base.any_crowd_size
        _in_group("eval", lambda: check_grid_layout(spec, grid, any_crowd_size=any_n))
    run_dir = Path(data["results_dir"]) / data["sweep"] / run_name(data)
    return ResolvedRun(spec, train, int(data["eval"]["num_cases"]),
                       int(data["eval"]["batch_size"]), run_dir, data, data["logger"], grid)
