"""What a run is: `RunSpec` (its identity, as saved with its checkpoints and models), the objects
that identity resolves to (`ResolvedSpec`: the actual `SimConfig`, `RewardConfig`, method and
typed predictor options, built once per spec) and the one table of a run's config fields that
may differ between a run and its resumption or were added after runs were saved (`RUN_FIELDS`).
"""

from __future__ import annotations

import copy
import importlib
from dataclasses import asdict, dataclass, fields
from typing import Any

from crowdrl.methods import Method, get_method
from crowdrl.predict.base import predictor_options
from crowdrl.rewards import PRESETS, RewardConfig, get_preset
from crowdrl.sim.config import SimConfig


class ConfigError(ValueError):
    """A config value that cannot run; the message names the dotted key (``train.lr ...``)."""


@dataclass(frozen=True)
class ResolvedSpec:
    """A spec's parts as the library uses them: the simulator config (its ``env_overrides`` on
    the defaults, validated), the reward config, the method and its predictor's typed options
    (None when it has none; `crowdrl.predict.base.predictor_options`)."""

    sim: SimConfig
    reward: RewardConfig
    method: Method
    options: Any


@dataclass
class RunSpec:
    """What is trained: method, human model, reward preset and environment options.

    These fields are the run's identity (`identity`, saved with its checkpoints); `resolved`
    turns them into the objects once (again only when a field is given a new value: treat a
    spec as a value and change it with ``dataclasses.replace``).
    """

    method: str = "constvel"
    humans: str = "orca"
    reward: str = "tgrf"
    seed: int = 0
    device: str = "cpu"
    kinematics: str = "holonomic"
    env_overrides: dict[str, Any] | None = None  # SimConfig fields
    reward_overrides: dict[str, Any] | None = None  # RewardConfig fields (Hydra: every one)
    method_options: dict[str, Any] | None = None  # its predictor's options (None: defaults)
    plugins: list[str] | None = None  # modules registering the run's own terms / models / ...

    def __post_init__(self) -> None:
        import_plugins(self.plugins or ())  # a spec read back in another process needs them too

    def identity(self) -> dict[str, Any]:
        """The fields that define the run (all but ``device``), as plain data."""
        return {f.name: copy.deepcopy(getattr(self, f.name)) for f in fields(self)
                if f.name != "device"}

    def validate(self) -> RunSpec:
        """Raise ``ValueError`` naming the first bad field (of the method, the simulator, the
        reward or the predictor's options); return self."""
        self.resolved  # noqa: B018 - resolving checks every part
        return self

    @property
    def resolved(self) -> ResolvedSpec:
        """The spec's `ResolvedSpec` (ValueError naming the first bad field)."""
        cached = self.__dict__.get("_resolved")
        if cached is None or cached[0] != self._key():
            self.prime(resolve_spec(self))
        return self.__dict__["_resolved"][1]

    def prime(self, resolved: ResolvedSpec) -> None:
        """Take ``resolved`` as this spec's `ResolvedSpec` (a caller that has built and checked
        the parts already, e.g. `crowdrl.config.resolve`)."""
        self.__dict__["_resolved"] = (self._key(), resolved)

    def _key(self) -> str:
        """What the resolved parts depend on (their cache key)."""
        return repr([getattr(self, f.name) for f in fields(self)
                     if f.name not in ("seed", "device", "plugins")])


def resolve_spec(spec: RunSpec) -> ResolvedSpec:
    """Build `ResolvedSpec` from a spec's names and overrides."""
    method = get_method(spec.method)
    sim = SimConfig().replace(human_model=spec.humans, kinematics=spec.kinematics,
                              **(spec.env_overrides or {})).validate()
    if spec.reward in PRESETS:
        reward = get_preset(spec.reward, **(spec.reward_overrides or {}))
    else:  # a reward config of the run's own (Hydra gives every field)
        try:
            reward = RewardConfig(**(spec.reward_overrides or {})).validate()
        except TypeError as e:
            raise ValueError(f"reward {spec.reward!r} is not a preset and its fields are not "
                             f"RewardConfig's: {e}") from None
    return ResolvedSpec(sim, reward, method,
                        predictor_options(method.predictor, spec.method_options or {}))


def import_plugins(names: Any) -> None:
    """Import the modules ``names`` (a run's ``plugins``: they register its own reward terms,
    human models, predictors, methods or policies); ValueError naming the one that fails."""
    for name in names:
        try:
            importlib.import_module(name)
        except Exception as e:  # noqa: BLE001 - any failure of a user module, named in one line
            raise ValueError(f"plugins: cannot import {name!r} ({type(e).__name__}: {e}); "
                             "is its folder on PYTHONPATH?") from None


# ------------------------------------------------------------------ the run's config fields
@dataclass(frozen=True)
class FieldRule:
    """How a field of a run's config takes part in its identity. ``free``: it may differ
    between a run and its resumption (where the run is written and reported, the budget and
    the bookkeeping cadences), so it is left out when a run folder or a checkpoint is compared
    with a config. ``added``: the field came after runs were saved; a record without it reads
    as having this value (what those runs behaved as), so a new field with a behaviour-
    preserving default does not turn finished runs into "made by a different config"."""

    free: bool = False
    added: Any = None


FREE = FieldRule(free=True)
BUDGET_FIELDS = ("total_env_steps", "checkpoint_every", "log_every", "eval_every", "eval_cases",
                 "eval_batch", "progress", "threads", "checkpoint_series",
                 "checkpoint_series_every", "checkpoint_series_at", "eval_case_offset",
                 "eval_intrusion")

# keyed by the dotted path in a run's config.yaml (`crowdrl.config.resolve`'s record); in a
# checkpoint's record (`checkpoint_record`) train.* is its "train", reward.* its spec's
# "reward_overrides"
RUN_FIELDS: dict[str, FieldRule] = {
    "results_dir": FREE, "report": FREE, "device": FREE, "logger": FREE,
    "train.name": FREE,  # a label: a renamed preset (cpu -> cpu_v1) still owns its runs
    **{f"train.{k}": FREE for k in BUDGET_FIELDS},
    "eval.grid": FieldRule(free=True, added=[]),  # what else is evaluated, not what is trained
    "plugins": FieldRule(added=[]),
    "reward.extra_terms": FieldRule(added=[]),
    "reward.term_params": FieldRule(added={}),
    # sensing in scenes with static obstacles (an env field at this value is also left out of a
    # spec's env_overrides, so the identity of the runs made before is as it was)
    "env.occlusion": FieldRule(added=False),
    "env.lidar_rays": FieldRule(added=0),
    "env.lidar_range": FieldRule(added=5.0),
    "env.lidar_humans": FieldRule(added=False),
}


def is_added_default(dotted: str, value: Any) -> bool:
    """Whether ``value`` of the field ``dotted`` is what runs saved before it was added behaved
    as (`RUN_FIELDS`), so a record or spec may leave it out."""
    rule = RUN_FIELDS.get(dotted)
    return rule is not None and rule.added is not None and value == rule.added


def _fill_added(node: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """``node`` (a record, or its part at ``prefix``) with the added fields it lacks, in place."""
    for dotted, rule in RUN_FIELDS.items():
        if rule.added is None or not dotted.startswith(prefix):
            continue
        *parents, leaf = dotted[len(prefix):].split(".")
        at = node
        for p in parents:
            at = at.setdefault(p, {})
        at.setdefault(leaf, copy.deepcopy(rule.added))
    return node


def comparable(record: dict[str, Any]) -> dict[str, Any]:
    """A run's config record (config.yaml) as compared with another: a copy with the added
    fields filled in and the free ones left out."""
    rec = _fill_added(copy.deepcopy(record))
    for dotted, rule in RUN_FIELDS.items():
        if rule.free:
            *parents, leaf = dotted.split(".")
            at = rec
            for p in parents:
                at = at.get(p) if isinstance(at, dict) else None
            if isinstance(at, dict):
                at.pop(leaf, None)
    return rec


def record_diff(a: Any, b: Any, prefix: str = "") -> list[str]:
    """``"<dotted key>: existing A != requested B"`` for every leaf where records differ."""
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for k in sorted(set(a) | set(b)):
            out += record_diff(a.get(k), b.get(k), f"{prefix}{k}.")
        return out
    return [] if a == b else [f"{prefix[:-1]}: existing {a!r} != requested {b!r}"]


def checkpoint_record(spec: RunSpec, cfg: Any) -> dict[str, Any]:
    """The config a checkpoint or model file records: the spec's identity and the training
    config (a `crowdrl.train_config.TrainConfig`)."""
    return {"spec": spec.identity(), "train": asdict(cfg)}


def check_resume_compatible(saved: dict[str, Any], spec: RunSpec, cfg: Any) -> None:
    """Raise ``ValueError`` naming every field where a checkpoint's config record ``saved``
    differs from this run's (keys the checkpoint lacks are not compared: it predates them)."""
    now = checkpoint_record(spec, cfg)
    old_spec = copy.deepcopy(saved["spec"])
    if isinstance(old_spec.get("reward_overrides"), dict):
        _fill_added(old_spec["reward_overrides"], "reward.")
    diffs = [f"{k}: checkpoint {v!r} != run {now['spec'].get(k)!r}"
             for k, v in old_spec.items() if now["spec"].get(k) != v]
    diffs += [f"train.{k}: checkpoint {v!r} != run {now['train'].get(k)!r}"
              for k, v in saved["train"].items()
              if not RUN_FIELDS.get(f"train.{k}", FieldRule()).free and now["train"].get(k) != v]
    if diffs:
        raise ValueError("checkpoint was made by a different config: " + "; ".join(diffs))
