"""Shipped policies (crowdrl/pretrained) and the inference helpers around a loaded policy."""

from __future__ import annotations

import json
import math

import pytest
import torch

from crowdrl.evaluate import evaluate
from crowdrl.experiment.execute import COMPLETE
from crowdrl.policy import list_pretrained, load
from crowdrl.pretrained import EPISODE_FIELDS, export, pretrained_info, pretrained_path
from crowdrl.train import RunSpec, make_env, preset, train

# the campaign's seed-0 runs behind them; gst-tgrf-orca / gst-tgrf-sf join when theirs finish
REQUIRED = ("constvel-tgrf-orca", "gst-tgrf-orca", "constvel-tgrf-sf", "gst-tgrf-sf",
            # Table I's [13] row and its TGRF partner at the same preset and seed (issue #32)
            "constvel-liu-orca-s3", "constvel-tgrf-orca-s3", "dsrnn-tgrf-orca-s3",
            # the lidar policy trained with static obstacles (issue #30)
            "constvel_lidar-tgrf-orca")


def test_required_policies_are_shipped():
    assert set(REQUIRED) <= set(list_pretrained())


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("run")
    train(RunSpec(method="constvel"), preset("smoke", progress=False), d)
    pol = load(d)
    evaluate(pol.step, pol.make_env, num_cases=10, batch_size=5, progress=False).write(d)
    (d / COMPLETE).write_text(json.dumps({"commit": "abc", "native": {}, "machine": {}}))
    return d


def _check_episodes(pol, episodes) -> None:
    """Re-run the sidecar's test cases: the same outcomes and steps, times and paths."""
    cases = [int(e["case_id"]) for e in episodes]
    assert cases == list(range(len(cases)))
    res = evaluate(pol.step, pol.make_env, num_cases=len(cases), batch_size=len(cases),
                   progress=False)
    got = res.episodes.sort_values("case_id").to_dict("records")
    for want, have in zip(episodes, got, strict=True):
        assert int(have["outcome"]) == want["outcome"] and int(have["steps"]) == want["steps"]
        for k in ("nav_time", "path_length"):
            assert math.isclose(have[k], want[k], rel_tol=1e-4, abs_tol=1e-4), (k, have, want)


def test_export_round_trip(run_dir, tmp_path):
    path = export(run_dir, "toy", root=tmp_path)
    assert pretrained_path("pretrained:toy", tmp_path) == path
    info = pretrained_info("toy", tmp_path)
    assert info["commit"] == "abc" and info["eval"]["num_cases"] == 10
    assert [set(e) for e in info["episodes"]] == [set(EPISODE_FIELDS)] * 8
    assert "optim" not in torch.load(path, weights_only=False)
    _check_episodes(load(path), info["episodes"])
    with pytest.raises(ValueError, match="no pretrained policy 'nope'; available: \\['toy'\\]"):
        pretrained_path("pretrained:nope", tmp_path)


def test_rerecord_restores_the_check_episodes_and_says_why(run_dir, tmp_path):
    """After a rounding-level code change the check episodes are recorded again from the
    shipped weights (crowdrl.experiment.pretrained): tampered episodes come back as this code
    runs them, with the commit and the reason; a reason is required."""
    from crowdrl.experiment.pretrained import rerecord

    path = export(run_dir, "toy", root=tmp_path)
    info = pretrained_info("toy", tmp_path)
    true = info["episodes"]
    info["episodes"] = [{**e, "steps": e["steps"] + 1} for e in true]
    path.with_suffix(".json").write_text(json.dumps(info))
    with pytest.raises(ValueError, match="note"):
        rerecord("toy", " ", root=tmp_path)
    out = rerecord("toy", "a kernel's rounding", root=tmp_path)
    assert out == pretrained_info("toy", tmp_path)
    assert out["episodes_recorded"]["note"] == "a kernel's rounding"
    # the run's own episodes again (its eval ran in batches of 5, the check in one: rounding)
    for want, have in zip(true, out["episodes"], strict=True):
        assert (have["case_id"], have["outcome"], have["steps"]) == (
            want["case_id"], want["outcome"], want["steps"])
        assert math.isclose(have["path_length"], want["path_length"], rel_tol=1e-5)
    _check_episodes(load(path), out["episodes"])


@pytest.mark.parametrize("name", list_pretrained())
def test_pretrained_policy_reproduces_its_episodes(name):
    info = pretrained_info(name)
    assert pretrained_path(name).stat().st_size <= 1_000_000
    assert info["eval"]["num_cases"] == 500
    pol = load(f"pretrained:{name}")
    method, reward, humans, *seed = name.split("-")  # <method>-<reward>-<humans>[-s<seed>]
    assert (pol.spec.method, pol.spec.reward, pol.spec.humans) == (method, reward, humans)
    assert seed in ([], [f"s{pol.spec.seed}"])  # a seed in the name is the run's
    _check_episodes(pol, info["episodes"])


def test_make_env_carries_the_recurrent_state(run_dir):
    """``env.rollout(T, policy.step)`` on ``policy.make_env(n)``: each step's hidden state is
    the previous step's output, and evaluation gives the same episodes as on the bare env."""
    pol = load(run_dir)
    r = pol.make_env(2).rollout(15, pol.step, break_when_any_done=False)
    h_in, h_out = r["recurrent_state", "h_node"], r["next", "recurrent_state", "h_node"]
    assert h_in[:, 1:].abs().sum() > 0
    init = r["is_init"][:, 1:, 0]
    torch.testing.assert_close(h_in[:, 1:][~init], h_out[:, :-1][~init], rtol=0, atol=0)
    bare = evaluate(pol.step, lambda n: make_env(pol.spec, n, phase="test",
                                                 compute_intrusion=True),
                    num_cases=6, batch_size=3, progress=False).episodes
    wrapped = evaluate(pol.step, pol.make_env, num_cases=6, batch_size=3,
                       progress=False).episodes
    assert bare.drop(columns="outcome_name").equals(wrapped.drop(columns="outcome_name"))


def test_gym_actor_runs_the_evaluated_episode(run_dir):
    pol = load(run_dir)
    ref = evaluate(pol.step, pol.make_env, num_cases=3, batch_size=3,
                   progress=False).episodes.set_index("case_id")
    env, actor = pol.make_gym_env(), pol.gym_actor()
    for case in (0, 2):
        obs, info = env.reset(options={"case_id": case})
        actor.reset()
        steps, done = 0, False
        while not done:
            obs, _, term, trunc, info = env.step(actor(obs))
            steps, done = steps + 1, term or trunc
        assert (steps, info["outcome_code"]) == (ref.loc[case, "steps"],
                                                 ref.loc[case, "outcome"])
        assert info["outcome"] == ref.loc[case, "outcome_name"]
    with pytest.raises(ValueError, match="unknown environment override"):
        pol.make_env(1, num_humans=3)
