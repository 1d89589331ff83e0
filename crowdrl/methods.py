"""The paper's five navigation methods (§III-A-1), and crowdrl's lidar variant for scenes with
obstacles: which network and which predictor each uses."""

from __future__ import annotations

from dataclasses import Field, asdict, dataclass, fields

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


# method options (``method.<key>`` in the run config): the fields of the options dataclass its
# predictor registered (crowdrl.predict.base.register_predictor), the reference's value the
# default; a run with a non-default value is a variant with its own name and label (its tag)
def option_fields() -> dict[str, tuple[str, Field]]:
    """Every method option: ``{field name: (predictor, dataclass field)}`` over the registered
    predictors' options, in registration order (two predictors may not share a field name)."""
    from crowdrl.predict.base import PREDICTORS

    out: dict[str, tuple[str, Field]] = {}
    for entry in PREDICTORS.values():
        for f in fields(entry.options) if entry.options is not None else ():
            if f.name in out or f.name in ("name", "budget_factor"):
                raise ValueError(f"predictor {entry.name!r}: option {f.name!r} is already a "
                                 f"method field ({out.get(f.name, ('Method',))[0]}'s)")
            out[f.name] = (entry.name, f)
    return out


def option_tags() -> dict[tuple[str, object], tuple[str, str]]:
    """``{(option, value): (run-name tag, label)}`` of the non-default option values."""
    return {(k, v): tag for k, (_, f) in option_fields().items()
            for v, tag in f.metadata.get("tags", {}).items()}


def with_legacy_options(method: dict, humans: str) -> dict:
    """A method record written before the options existed, with what such runs used (each
    option's ``legacy`` value: the latest-displacement const vel, the GST trained on the run's
    own human model). Records that have the options are returned as they are."""
    opts = option_fields()
    if any(k in method for k in opts):
        return method
    legacy = {k: f.metadata.get("legacy") for k, (_, f) in opts.items()}
    return {**method, **{k: v(humans) if callable(v) else v for k, v in legacy.items()
                         if v is not None}}


def method_options(method: dict) -> dict[str, object]:
    """The options of a method record (``config.yaml``'s ``method``) that apply to its
    predictor, with defaults filled in (records written before the option existed have the
    default)."""
    from crowdrl.predict.base import predictor_options

    opts = predictor_options(get_method(method["name"]).predictor, method)
    return {} if opts is None else asdict(opts)


def variant_key(method: dict) -> str:
    """``name`` or ``name+tag`` for a non-default option (run names, report rows)."""
    tags = option_tags()
    found = [tags[kv][0] for kv in method_options(method).items() if kv in tags]
    return "+".join([method["name"], *found])


def variant_label(method: dict) -> str:
    """The paper's label, with the non-default options in brackets."""
    tags = option_tags()
    found = [tags[kv][1] for kv in method_options(method).items() if kv in tags]
    label = get_method(method["name"]).label
    return f"{label} ({', '.join(found)})" if found else label
