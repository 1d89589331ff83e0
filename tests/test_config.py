"""Hydra config groups: composition, schema type checks, semantic validation, preset agreement."""

from dataclasses import asdict
from pathlib import Path

import pytest
import yaml
from hydra import compose, initialize_config_dir
from hydra.errors import ConfigCompositionException
from omegaconf import OmegaConf
from omegaconf.errors import ValidationError

from crowdrl.config import register_configs, resolve, run_name
from crowdrl.methods import METHODS
from crowdrl.rewards import PRESETS
from crowdrl.train_config import TRAIN_PRESETS

CONF = Path(__file__).resolve().parents[1] / "conf"
register_configs()


def _compose(*overrides):
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        return compose(config_name="config", overrides=list(overrides))


def _options(group):
    """A group's options: Python's for method / reward / train, conf/'s YAML files otherwise."""
    python = {"method": METHODS, "reward": PRESETS, "train": TRAIN_PRESETS}
    if group in python:
        return sorted(python[group])
    return sorted(p.stem for p in (CONF / group).glob("*.yaml"))


@pytest.mark.parametrize("group", ["method", "reward", "humans", "env", "train", "eval"])
def test_every_group_option_composes(group):
    for option in _options(group):
        cfg = _compose(f"{group}={option}")
        assert cfg[group] is not None
        if group in ("method", "reward", "train"):
            assert cfg[group].name == option


def test_one_source_per_group():
    """method / reward / train have no YAML copy; humans has one file per built-in model."""
    for group in ("method", "reward", "train"):
        assert not (CONF / group).exists(), group
    assert set(_options("humans")) == {"orca", "sf"}


def test_composed_values_equal_the_presets():
    for name, preset in PRESETS.items():
        cfg = OmegaConf.to_container(_compose(f"reward={name}").reward)
        cfg.pop("name")
        assert cfg == asdict(preset), name
    for name, preset in TRAIN_PRESETS.items():
        cfg = OmegaConf.to_container(_compose(f"train={name}").train)
        cfg.pop("name")
        assert cfg == asdict(preset), name


def test_the_demo_budget_brings_its_small_crowd_and_only_it():
    """train=demo (the default) selects train_env/demo.yaml: 6 humans; every other budget keeps
    the paper's 20, and a command-line env.num_humans wins over the demo's."""
    assert _compose().env.num_humans == 6 and _compose("train=demo").env.num_humans == 6
    for name in TRAIN_PRESETS:
        if name != "demo":
            assert _compose(f"train={name}").env.num_humans == 20, name
    assert _compose("env.num_humans=9").env.num_humans == 9
    assert _compose("env=unicycle").env.num_humans == 6
    assert sorted(p.stem for p in (CONF / "train_env").glob("*.yaml")) == ["demo"]


def test_a_users_config_dir_extends_a_python_preset(tmp_path):
    """reward/mine.yaml with ``defaults: [liu, _self_]`` = the liu preset with its changes."""
    (tmp_path / "reward").mkdir()
    (tmp_path / "reward" / "mine.yaml").write_text(
        "defaults:\n  - liu\n  - _self_\n\nname: mine\nr_col: -15.0\n")
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose(config_name="config",
                      overrides=["reward=mine", f"hydra.searchpath=[file://{tmp_path}]"])
    got = OmegaConf.to_container(cfg.reward)
    want = {**asdict(PRESETS["liu"]), "r_col": -15.0, "name": "mine"}
    assert got == want


def _composition_error(*overrides) -> str:
    with pytest.raises((ConfigCompositionException, ValidationError)) as e:
        _compose(*overrides)
    return f"{e.value} {e.value.__cause__}"


def test_schema_rejects_wrong_types_and_unknown_keys():
    msg = _composition_error("train.lr=abc")
    assert "train.lr" in msg and "Float" in msg
    assert "no_such_key" in _composition_error("train.no_such_key=1")
    assert "seed" in _composition_error("seed=one")
    assert "method/foo" in _composition_error("method=foo")


def test_semantic_checks_before_compute():
    with pytest.raises(ValueError, match="sigma_disc"):
        resolve(_compose("reward.sigma_disc=-1"))
    with pytest.raises(ValueError, match="d_disc"):
        resolve(_compose("reward.d_disc=-0.5"))
    with pytest.raises(ValueError, match="rollout_len"):
        resolve(_compose("train.rollout_len=0"))
    with pytest.raises(ValueError, match="sensor_range"):
        resolve(_compose("env.sensor_range=-1"))
    with pytest.raises(ValueError, match="humans.model"):
        resolve(_compose("humans.model=rvo"))


@pytest.mark.parametrize("override,message", [
    ("train.lr=-1", "train.lr must be > 0, got -1.0"),
    ("reward.sigma_disc=-1", "reward.sigma_disc must be > 0"),
    ("env.sensor_range=-1", "env.sensor_range must be >= 0"),
    ("seed=-1", "seed must be >= 0, got -1"),
    ("device=tpu", "device='tpu' is not one of"),
    ("env.fov=100", "env.fov is in radians"),
    ("eval.num_cases=0", "eval.num_cases must be >= 1"),
    ("method.velocity=x", "method.velocity='x' is not one of"),
])
def test_config_errors_name_the_dotted_key(override, message):
    from crowdrl.config import ConfigError

    with pytest.raises(ConfigError) as e:
        resolve(_compose(override))
    assert str(e.value).startswith(message), str(e.value)


def test_cli_config_error_is_one_line_and_writes_nothing(tmp_path):
    import subprocess
    import sys

    root = Path(__file__).resolve().parents[1]
    env = {k: v for k, v in __import__("os").environ.items()
           if k not in ("HYDRA_FULL_ERROR", "CROWDRL_DEBUG")}
    out = subprocess.run([sys.executable, "-m", "crowdrl.run", "train.lr=-1",
                          f"results_dir={tmp_path}"], capture_output=True, text=True, cwd=root,
                         env=env, timeout=120)
    assert out.returncode == 2
    assert out.stderr.strip() == "crowdrl.run: error: train.lr must be > 0, got -1.0"
    assert list(tmp_path.iterdir()) == []


def test_resolve_builds_run_spec_and_dir(tmp_path):
    cfg = _compose("method=nopred", "reward=liu", "humans=sf", "seed=4",
                   f"results_dir={tmp_path}", "sweep=t1")
    run = resolve(cfg)
    assert run.spec.method == "nopred" and run.spec.humans == "sf" and run.spec.seed == 4
    assert run.spec.reward_overrides["r_col"] == -20.0
    assert run.run_dir == tmp_path / "t1" / "nopred-liu-sf-s4"
    assert run_name(run.record) == "nopred-liu-sf-s4"


@pytest.mark.parametrize("grid,runs,sweep", [
    ("table1", 30, "table1"), ("table1_fork", 6, "table1"), ("table2", 24, "table2"),
    ("table2_sfgst", 6, "table2"), ("table1_fork_truth", 3, "table1"), ("fig8", 6, "table1"),
    ("table1_cpu", 12, "table1_cpu"),
    ("smoke", 4, "smoke")])
def test_sweep_grids_compose(grid, runs, sweep):
    """Every ready grid in sweeps/ composes with the package's config (schema-checked) and
    spans the documented number of runs."""
    import math
    import subprocess
    import sys

    root = Path(__file__).resolve().parents[1]
    cmd = [sys.executable, "-m", "crowdrl.run", "--config-dir", str(root / "sweeps"),
           "--config-name", grid, "--cfg", "all"]
    out = subprocess.run(cmd, capture_output=True, text=True, cwd=root, timeout=120)
    assert out.returncode == 0, out.stderr
    cfg = yaml.safe_load(out.stdout)
    params = cfg["hydra"]["sweeper"]["params"]
    assert math.prod(len(str(v).split(",")) for v in params.values()) == runs
    assert cfg["sweep"] == sweep and cfg["train"]["name"] in ("cpu", "smoke")


def test_method_options_variants_and_budget(tmp_path):
    from crowdrl.methods import variant_label

    base = (f"results_dir={tmp_path}", "sweep=v")
    run = resolve(_compose("method=constvel", *base))
    assert run.spec.method_options == {"velocity": "previous"}  # the reference rule
    assert run.run_dir.name == "constvel-tgrf-orca-s0"
    run = resolve(_compose("method=constvel", "method.velocity=latest", *base))
    assert run.run_dir.name == "constvel+latest-tgrf-orca-s0"
    assert "latest" in variant_label(run.record["method"])
    run = resolve(_compose("method=gst", "humans=sf", *base))
    assert run.spec.method_options == {"gst_weights": "orca"}  # the reference's GST everywhere
    assert run.run_dir.name == "gst-tgrf-sf-s0"
    run = resolve(_compose("method=gst", "humans=sf", "method.gst_weights=sf", *base))
    assert run.run_dir.name == "gst+sfgst-tgrf-sf-s0"
    # an option of another predictor is ignored (one override serves a grid of methods)
    run = resolve(_compose("method=truth", "method.velocity=latest", *base))
    assert run.run_dir.name == "truth-tgrf-orca-s0" and run.spec.method_options == {}
    with pytest.raises(ValueError, match="method.velocity"):
        resolve(_compose("method=constvel", "method.velocity=fast", *base))
    with pytest.raises(ValueError, match="method.gst_weights"):
        resolve(_compose("method=gst", "method.gst_weights=eth", *base))
    # DS-RNN trains twice the preset's budget (paper: 2e7 vs 1e7)
    steps = resolve(_compose("method=nopred", "train=cpu", *base)).train.total_env_steps
    ds = resolve(_compose("method=dsrnn", "train=cpu", *base))
    assert steps == 2_000_000 and ds.train.total_env_steps == 4_000_000
    assert ds.record["method"]["budget_factor"] == 2.0
    one = resolve(_compose("method=dsrnn", "train=cpu", "method.budget_factor=1", *base))
    assert one.train.total_env_steps == 2_000_000
    with pytest.raises(ValueError, match="budget_factor"):
        resolve(_compose("method=dsrnn", "method.budget_factor=0", *base))


def test_models_saved_before_the_options_load_as_they_ran():
    from crowdrl.policy import _spec_from

    rec = {"spec": {"method": "constvel", "humans": "sf", "reward": "tgrf", "seed": 0,
                    "kinematics": "holonomic", "env_overrides": None, "reward_overrides": None},
           "train": {}}
    spec = _spec_from(rec, None)
    assert spec.method_options == {"velocity": "latest", "gst_weights": "sf"}


def test_a_field_added_later_keeps_old_run_folders(tmp_path, monkeypatch):
    """A run folder written before a config field existed is the same config if the field has
    the value it ran with (crowdrl.experiment.spec.RUN_FIELDS), a different one otherwise."""
    import yaml

    import crowdrl.experiment.execute as cr
    from crowdrl.experiment import spec as S

    run = resolve(_compose("train=smoke", f"results_dir={tmp_path}"))
    assert cr.prepare_run_dir(run) == "new"
    cfg_path = run.run_dir / "config.yaml"
    old = yaml.safe_load(cfg_path.read_text())
    timing = old["reward"].pop("r_pred_timing")
    cfg_path.write_text(yaml.safe_dump(old, sort_keys=False))
    with pytest.raises(ValueError, match="reward.r_pred_timing: existing None"):
        cr.prepare_run_dir(run)
    monkeypatch.setitem(S.RUN_FIELDS, "reward.r_pred_timing", S.FieldRule(added=timing))
    assert cr.prepare_run_dir(run) == "resume"
    monkeypatch.setitem(S.RUN_FIELDS, "reward.r_pred_timing", S.FieldRule(added="pre_move"))
    if timing != "pre_move":
        with pytest.raises(ValueError, match="r_pred_timing"):
            cr.prepare_run_dir(run)

