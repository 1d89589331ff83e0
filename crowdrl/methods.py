"""The paper's five navigation methods (§III-A-1), and crowdrl's lidar variant for scenes with
obstacles: which network and which predictor each uses."""

from __future__ import annotations

from dataclasses import dataclass

# const_vel: the reference's rule (t-2 -> t-1 velocity) first, then the latest displacement
from crowdrl.predict.base import VELOCITY_RULES
from crowdrl.registry import add, lookup


@dataclass(frozen=True)
class Method:
    """A navigation method = a policy network + a trajectory predictor."""

    name: str
    label: str  # as printed in the paper's tables
    policy: str  # "hh_attn" | "dsrnn" | "hh_attn_lidar" (crowdrl.policies.POLICIES)
    predictor: str  # "none" | "const_vel" | "truth" | "gst"
    budget_factor: float = 1.0  # x the training preset's env-steps (paper §IV-A: DS-RNN 2e7)

    @property
    def has_predictions(self) -> bool:
        return self.predictor != "none"


METHODS: dict[str, Method] = {
    m.name: m
    for m in (
        Method("dsrnn", "DS-RNN", "dsrnn", "none", budget_factor=2.0),
        Method("nopred", "No pred + HH Attn", "hh_attn", "none"),
        Method("constvel", "Const vel + HH Attn", "hh_attn", "const_vel"),
        Method("truth", "Truth + HH Attn", "hh_attn", "truth"),
        Method("gst", "GST + HH Attn", "hh_attn", "gst"),
        # beyond the paper: scenes with static obstacles (needs env.lidar_rays > 0)
        Method("constvel_lidar", "Const vel + HH Attn + lidar", "hh_attn_lidar", "const_vel"),
    )
}


def register_method(method: Method, *, replace: bool = False) -> Method:
    """Add a method (its predictor: a name of `crowdrl.predict.base.PREDICTORS`; its policy:
    one of `crowdrl.policies.POLICIES`), usable as ``RunSpec(method=method.name)``."""
    from crowdrl.policies import POLICIES
    from crowdrl.predict.base import PREDICTORS

    if method.predictor not in PREDICTORS:
        raise ValueError(f"method {method.name!r}: unknown predictor {method.predictor!r}; "
                         f"valid: {sorted(PREDICTORS)} (register_predictor adds one)")
    if method.policy not in POLICIES:
        raise ValueError(f"method {method.name!r}: unknown policy {method.policy!r}; "
                         f"valid: {sorted(POLICIES)} (register_policy adds one)")
    return add(METHODS, method.name, method, kind="method", replace=replace)


def get_method(name: str) -> Method:
    """Look a method up by name; unknown names raise ``ValueError`` listing the valid ones."""
    return lookup(METHODS, name, kind="method", adder="register_method")


# method options (``method.<key>`` in the Hydra config): allowed values, the reference's choice
# first (the default); a run with a non-default option is a variant with its own name and label
GST_WEIGHTS = ("orca", "sf")  # which shipped GST: the reference ran the ORCA-trained one everywhere
OPTION_TAGS = {("velocity", "latest"): ("latest", "latest-displacement const vel"),
               ("gst_weights", "sf"): ("sfgst", "SF-trained GST")}


def with_legacy_options(method: dict, humans: str) -> dict:
    """A method record written before the options existed, with what such runs used: the
    latest-displacement const vel and the GST trained on the run's own human model. Records
    that have the options are returned as they are."""
    if "velocity" in method or "gst_weights" in method:
        return method
    return {**method, "velocity": VELOCITY_RULES[1], "gst_weights": humans}


def method_options(method: dict) -> dict[str, str]:
    """The options of a method record (``config.yaml``'s ``method``) that apply to its predictor,
    with defaults filled in (records written before the option existed have the default)."""
    predictor = get_method(method["name"]).predictor
    out = {}
    if predictor == "const_vel":
        out["velocity"] = method.get("velocity", VELOCITY_RULES[0])
    if predictor == "gst":
        out["gst_weights"] = method.get("gst_weights", GST_WEIGHTS[0])
    return out


def variant_key(method: dict) -> str:
    """``name`` or ``name+tag`` for a non-default option (run names, report rows)."""
    tags = [OPTION_TAGS[kv][0] for kv in method_options(method).items() if kv in OPTION_TAGS]
    return "+".join([method["name"], *tags])


def variant_label(method: dict) -> str:
    """The paper's label, with the non-default options in brackets."""
    tags = [OPTION_TAGS[kv][1] for kv in method_options(method).items() if kv in OPTION_TAGS]
    label = get_method(method["name"]).label
    return f"{label} ({', '.join(tags)})" if tags else label
