"""Adding a reward term, a human model, a predictor and a policy: one file (the plugin
tests/plugins/crowdrl_toy.py), one registry line each, one config entry each (reward/ and
method/ YAMLs in a config dir of the user's), run through a Hydra grid as docs/design.md's
"How to add ..." section describes."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pandas as pd

PLUGINS = Path(__file__).resolve().parent / "plugins"

REWARD_YAML = """\
defaults:
  - tgrf
  - _self_

name: tgrf_alive
extra_terms: [r_alive]
term_params:
  alive: -0.01
"""

# a fresh process, as a user's script: the run's saved spec brings its plugins back
CHECK = """
import json, sys, torch
from crowdrl.policy import load
from crowdrl.rewards import REWARD_TERMS
assert "r_alive" not in REWARD_TERMS  # nothing imported the plugin yet
policy = load(sys.argv[1])
env = policy.make_env(8)
td = env.reset()
pos0 = td["human_pos"].clone()
alive_ok, pred_ok, outcomes = True, True, []
for _ in range(12):
    td = env.step(policy.step(td))
    nxt = td["next"]
    running = ~nxt["done"][:, 0]
    alive = nxt["reward_terms", "r_alive"][:, 0]
    want = torch.where(running, torch.tensor(-0.01), torch.tensor(0.0))
    alive_ok &= bool(torch.equal(alive, want))
    seen = nxt["pred_mask"]
    stay = nxt["human_pos"][seen][:, None].expand(-1, 5, -1)
    pred_ok &= bool(torch.equal(nxt["pred_pos"][seen], stay))
    td = env.step_mdp(td)
print(json.dumps({"alive_ok": alive_ok, "pred_ok": pred_ok,
                  "humans_still": bool(torch.equal(td["human_pos"], pos0)),
                  "policy": type(policy.ac.trunk.base).__name__,
                  "terms": list(env.base_env.reward_fn.term_names)}))
"""


def test_plugin_term_model_predictor_policy_through_a_grid(tmp_path):
    conf = tmp_path / "conf"
    (conf / "reward").mkdir(parents=True)
    (conf / "method").mkdir()
    (conf / "reward" / "tgrf_alive.yaml").write_text(REWARD_YAML)
    (conf / "method" / "staymean.yaml").write_text("name: staymean\n")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(PLUGINS),
                                                         os.environ.get("PYTHONPATH", "")])}
    grid = subprocess.run(
        [sys.executable, "-m", "crowdrl.run", "-m", "--config-dir", str(conf),
         "plugins=[crowdrl_toy]", "method=staymean", "reward=tgrf_alive",
         "humans.model=stopped", "train=smoke", "eval.num_cases=4", "eval.batch_size=4",
         f"results_dir={tmp_path / 'results'}", "sweep=toy"],
        capture_output=True, text=True, env=env, timeout=600)
    assert grid.returncode == 0, grid.stderr[-3000:]
    run = tmp_path / "results" / "toy" / "staymean-tgrf_alive-stopped-s0"
    assert (run / "COMPLETE").exists() and (run / "eval.json").exists()
    progress = pd.read_csv(run / "progress.csv")
    alive = progress["r_alive_per_step"].dropna()  # NaN until an episode has finished
    assert len(alive) and alive.between(-0.01, -0.005).all()  # -0.01 on all but the last step
    assert "Stay + MeanEdge" in (tmp_path / "results" / "toy" / "report" / "report.md").read_text()

    out = subprocess.run([sys.executable, "-c", CHECK, str(run)], capture_output=True,
                         text=True, env=env, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    got = json.loads(out.stdout.strip().splitlines()[-1])
    assert got == {"alive_ok": True, "pred_ok": True, "humans_still": True,
                   "policy": "MeanEdgeNet",
                   "terms": ["r_goal", "r_col", "r_timeout", "r_disc", "r_pot", "r_pred",
                             "r_spin", "r_back", "r_alive"]}


def test_a_missing_plugin_is_one_line_before_any_run_folder(tmp_path):
    out = subprocess.run(
        [sys.executable, "-m", "crowdrl.run", "plugins=[no_such_plugin_module]", "train=smoke",
         f"results_dir={tmp_path}"], capture_output=True, text=True, timeout=300)
    assert out.returncode != 0
    assert "plugins: cannot import 'no_such_plugin_module'" in out.stderr
    assert "Traceback" not in out.stderr
    assert not any(tmp_path.iterdir())


def test_extra_terms_must_be_registered():
    import pytest

    from crowdrl.rewards import RewardConfig

    with pytest.raises(ValueError, match="extra_terms: unknown reward term 'r_nope'"):
        RewardConfig(extra_terms=["r_nope"]).validate()
    with pytest.raises(ValueError, match="built-in"):
        RewardConfig(extra_terms=["r_pot"]).validate()


def test_checkpoints_saved_before_the_term_fields_still_resume():
    """A checkpoint's spec without extra_terms / term_params compares as having the defaults;
    one that had other terms is a different config."""
    import pytest

    from crowdrl.experiment import RunSpec
    from crowdrl.experiment.spec import check_resume_compatible, checkpoint_record
    from crowdrl.rewards import PRESETS
    from crowdrl.train_config import preset

    fields = dict(vars(PRESETS["tgrf"]))
    spec, cfg = RunSpec(reward_overrides=fields), preset("smoke")
    old = checkpoint_record(spec, cfg)
    for key in ("extra_terms", "term_params"):
        del old["spec"]["reward_overrides"][key]
    check_resume_compatible(old, spec, cfg)
    old["spec"]["reward_overrides"]["extra_terms"] = ["r_other"]
    with pytest.raises(ValueError, match="reward_overrides"):
        check_resume_compatible(old, spec, cfg)


def test_registries_share_one_behaviour():
    """A clash is an error, the same definition twice is not (a script that is also a plugin),
    and an unknown name lists the registered ones."""
    import pytest

    from crowdrl.registry import add, lookup

    def make():
        return lambda x: x  # one source line: every call gives "the same definition"

    table: dict = {}
    add(table, "a", make(), kind="thing")
    add(table, "a", make(), kind="thing")  # same lines: fine
    with pytest.raises(ValueError, match="thing 'a' is already registered"):
        add(table, "a", lambda x: -x, kind="thing")
    add(table, "a", abs, kind="thing", replace=True)
    assert lookup(table, "a", kind="thing", adder="add") is abs
    with pytest.raises(ValueError, match=r"unknown thing 'b'; registered: \['a'\] \(add adds"):
        lookup(table, "b", kind="thing", adder="add")


def test_a_policy_is_sized_from_its_spec(monkeypatch):
    """observation_layout(spec) is the env's layout for every method, and loading a policy
    builds no environment."""
    import crowdrl.policy as P
    from crowdrl.experiment import RunSpec, make_env, observation_layout
    from crowdrl.methods import METHODS

    for name in ("dsrnn", "nopred", "constvel", "truth", "gst"):
        assert name in METHODS
        spec = RunSpec(method=name, env_overrides={"num_humans": 7})
        env = make_env(spec, 1)
        assert observation_layout(spec) == (env.cfg.num_humans, env.edge_dim) == (
            7, 2 if METHODS[name].predictor == "none" else 12), name

    def no_env(*a, **k):
        raise AssertionError("loading a policy built an environment")

    monkeypatch.setattr(P, "make_env", no_env)
    policy = P.load("pretrained:constvel-tgrf-orca")
    assert policy.edges_shape == (20, 12)


def test_a_plugins_method_and_reward_preset_need_no_yaml(tmp_path):
    """plugins=[...] on the command line is imported before Hydra composes the config: the
    method and the reward preset the plugin registers are options without a --config-dir."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    (tmp_path / "my_preset.py").write_text(
        "from dataclasses import replace\n"
        "import crowdrl_toy  # noqa: F401  (the method staymean and the term r_alive)\n"
        "from crowdrl.rewards import PRESETS\n"
        "PRESETS['tgrf_alive'] = replace(PRESETS['tgrf'], extra_terms=['r_alive'],\n"
        "                                term_params={'alive': -0.01})\n")
    root = Path(__file__).resolve().parents[1]
    path = os.pathsep.join([str(tmp_path), str(root / "tests" / "plugins")])
    out = subprocess.run([sys.executable, "-m", "crowdrl.run", "plugins=[my_preset]",
                          "method=staymean", "reward=tgrf_alive", "--cfg", "job"], cwd=root,
                         env={**os.environ, "PYTHONPATH": path}, capture_output=True,
                         text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "name: staymean" in out.stdout and "name: tgrf_alive" in out.stdout
    assert "- r_alive" in out.stdout and "alive: -0.01" in out.stdout
    bad = subprocess.run([sys.executable, "-m", "crowdrl.run", "plugins=[no_such_plugin]"],
                         cwd=root, capture_output=True, text=True, timeout=300)
    assert bad.returncode == 2 and "Traceback" not in bad.stderr
    assert "plugins: cannot import 'no_such_plugin'" in bad.stderr
