"""The evaluation protocol: case bookkeeping, determinism, files, streaming metrics."""

import json
import math

import numpy as np
import pandas as pd
import pytest
import torch
from tensordict import TensorDict

from crowdrl import metrics as M
from crowdrl.baselines import GoalSeekingPolicy, OrcaRobotPolicy, SocialForceRobotPolicy
from crowdrl.envs import CrowdNavEnv
from crowdrl.evaluate import EPISODE_COLUMNS, SCHEMA_VERSION, evaluate
from crowdrl.metrics import METRIC_DOCS
from crowdrl.sim.outcome import Outcome

torch.set_num_threads(2)

HUMANS = 6


def make_env(n: int) -> CrowdNavEnv:
    return CrowdNavEnv(n, phase="test", compute_intrusion=True, num_humans=HUMANS)


@pytest.fixture(scope="module")
def runs():
    """12 cases in batch 5 (envs get refilled), again, and in batch 12."""
    pol = GoalSeekingPolicy()
    kw = dict(num_cases=12, progress=False)
    return (evaluate(pol, make_env, batch_size=5, **kw),
            evaluate(pol, make_env, batch_size=5, **kw),
            evaluate(pol, make_env, batch_size=12, **kw))


def test_every_case_once_and_counts(runs):
    r = runs[0]
    assert r.episodes["case_id"].tolist() == list(range(12))
    c = r.summary["counts"]
    assert c["goal"] + c["collision"] + c["timeout"] == 12 == r.summary["num_cases"]
    assert set(r.episodes["outcome"]) <= {int(Outcome.GOAL), int(Outcome.COLLISION),
                                          int(Outcome.TIMEOUT)}
    assert (r.episodes["steps"] > 0).all()


def test_deterministic_and_batch_independent(runs):
    a, b, c = runs
    pd.testing.assert_frame_equal(a.episodes, b.episodes, check_exact=True)
    pd.testing.assert_frame_equal(a.episodes, c.episodes, check_exact=True)
    assert a.summary == c.summary


def test_case_offset(runs):
    r = evaluate(GoalSeekingPolicy(), make_env, num_cases=3, batch_size=2, case_offset=7,
                 progress=False)
    assert r.episodes["case_id"].tolist() == [7, 8, 9]
    ref = runs[2].episodes.iloc[7:10].reset_index(drop=True)
    pd.testing.assert_frame_equal(r.episodes, ref, check_exact=True)
    assert r.summary["case_offset"] == 7


def test_write_files(runs, tmp_path):
    r = runs[0]
    r.write(tmp_path)
    s = json.loads((tmp_path / "eval.json").read_text())
    assert s["schema_version"] == SCHEMA_VERSION == 1
    assert s["num_cases"] == 12
    for key in ("SR", "CR", "TR", "NT", "PL", "ITR", "SD", "min_dist", "personal_space",
                "min_ttc", "path_irregularity", "jerk", "SPL", "return", "reward_terms",
                "counts", "env", "metrics", "episode_columns", "case_offset"):
        assert key in s, key
    assert set(s["metrics"]) == set(METRIC_DOCS)
    metric_keys = set(s) - {"schema_version", "num_cases", "case_offset", "env", "metrics",
                            "episode_columns", "native"}
    assert set(s["native"]) == {"attn", "gru", "gst", "lidar", "orca", "scenario", "sf"}
    assert metric_keys <= set(s["metrics"])  # every metric is documented
    df = pd.read_csv(tmp_path / "episodes.csv")
    assert len(df) == 12 and df["case_id"].tolist() == list(range(12))
    assert set(EPISODE_COLUMNS) <= set(df.columns)
    assert not list(tmp_path.glob(".*tmp"))  # no temp files left behind


def _rollout(case: int, policy) -> dict:
    """One episode by hand (batch 1), keeping the full trajectory."""
    env = make_env(1)
    td = env.reset(TensorDict({"case_id": torch.tensor([case])}, batch_size=[1]))
    pos, rvel, rr, hp, hv, hr = [td["robot_pos"][0]], [], [], [], [], []
    d_min, intr, idist = [], [], []
    ret = 0.0
    while True:
        rvel.append(td["temporal_edges"][0])
        rr.append(td["robot_node"][0, 2])
        hp.append(td["human_pos"][0])
        hv.append(td["human_vel"][0])
        hr.append(td["human_radius"][0])
        td = env.step(policy(td))["next"]
        pos.append(td["robot_pos"][0])
        d_min.append(float(td["info", "d_min"]))
        intr.append(bool(td["info", "intrusion"]))
        idist.append(float(td["info", "intrusion_dist"]))
        ret += float(td["reward"])
        if td["done"].item():
            break
    return dict(pos=torch.stack(pos), rvel=torch.stack(rvel), rr=torch.stack(rr),
                hp=torch.stack(hp), hv=torch.stack(hv), hr=torch.stack(hr), d_min=d_min,
                intr=np.array(intr), idist=np.array(idist), ret=ret,
                outcome=int(td["info", "outcome"]), time=float(td["info", "time"]),
                goal=td["robot_goal"][0])


@pytest.mark.parametrize("case", [0, 1])
def test_streaming_metrics_match_episode_functions(runs, case):
    """The vectorised per-step bookkeeping equals the per-episode definitions."""
    row = runs[0].episodes.iloc[case]
    ep = _rollout(case, GoalSeekingPolicy())
    approx = dict(rel=1e-9, abs=1e-9)
    assert row["outcome"] == ep["outcome"]
    assert row["steps"] == len(ep["d_min"])
    assert row["nav_time"] == pytest.approx(ep["time"])
    assert row["path_length"] == pytest.approx(M.path_length(ep["pos"]), **approx)
    assert row["intrusion_steps"] == int(ep["intr"].sum())
    assert row["itr"] == pytest.approx(M.episode_intrusion_ratio(ep["intr"]))
    assert row["intrusion_dist_sum"] == pytest.approx(ep["idist"][ep["intr"]].sum(), **approx)
    assert row["min_dist"] == pytest.approx(M.min_distance(ep["d_min"]), **approx)
    assert row["personal_space"] == pytest.approx(M.personal_space_compliance(ep["d_min"]))
    ttc = M.min_time_to_collision(ep["pos"][:-1], ep["rvel"], ep["rr"], ep["hp"], ep["hv"],
                                  ep["hr"])
    assert row["min_ttc"] == pytest.approx(ttc, **approx) or (math.isinf(ttc)
                                                               and math.isinf(row["min_ttc"]))
    assert row["path_irregularity"] == pytest.approx(M.path_irregularity(ep["pos"]), abs=1e-6)
    assert row["jerk"] == pytest.approx(M.jerk(ep["pos"], 0.25), rel=1e-6, abs=1e-6)
    start_goal = float(torch.linalg.vector_norm(ep["goal"].double() - ep["pos"][0].double()))
    success = float(ep["outcome"] == Outcome.GOAL)
    assert row["spl"] == pytest.approx(M.spl([success], [start_goal], [row["path_length"]]))
    assert row["return"] == pytest.approx(ep["ret"], rel=1e-5, abs=1e-5)


class _CountingPolicy:
    """Goal seeking plus a recurrent counter: checks the state is carried and reset."""

    def __init__(self) -> None:
        self.errors = 0
        self.base = GoalSeekingPolicy()

    def __call__(self, td):
        h = td.get(("recurrent_state", "h"), None)
        if h is None:
            h = torch.zeros(td.batch_size[0], 1)
        init = td["is_init"]
        h = torch.where(init, torch.zeros_like(h), h)
        # the counter must equal the number of steps taken in the episode; after a step the
        # root info.time is the clock of the assessed (pre-move) state, one step behind
        steps = torch.where(init[:, 0], 0.0, td["info", "time"] / 0.25 + 1)
        self.errors += int((h[:, 0] != steps).sum())
        td.set(("next", "recurrent_state", "h"), h + 1)
        return self.base(td)


def test_recurrent_state_is_carried(runs):
    pol = _CountingPolicy()
    r = evaluate(pol, make_env, num_cases=6, batch_size=4, progress=False)
    assert pol.errors == 0
    pd.testing.assert_frame_equal(r.episodes, runs[0].episodes.iloc[:6], check_exact=True)


def test_baselines_produce_bounded_actions():
    env = make_env(3)
    td = env.reset(TensorDict({"case_id": torch.arange(3)}, batch_size=[3]))
    for pol in (OrcaRobotPolicy(env.cfg), SocialForceRobotPolicy(env.cfg), GoalSeekingPolicy()):
        a = pol(td.clone())["action"]
        assert a.shape == (3, 2) and torch.isfinite(a).all()
        assert (torch.linalg.vector_norm(a, dim=-1) <= 1.0 + 1e-5).all()


def _baseline_srs(num_cases: int, *, reference_quirk: bool = False) -> dict[str, dict]:
    """Evaluate the robot baselines on ``num_cases`` test cases with 20 ORCA humans."""
    def make(n):
        # intrusion is not needed for SR; it would make this 5x slower
        return CrowdNavEnv(n, phase="test", humans="orca", compute_intrusion=False)

    pols = {"orca": OrcaRobotPolicy(), "sf": SocialForceRobotPolicy(),
            "goal": GoalSeekingPolicy()}
    if reference_quirk:
        pols["orca_r0.3"] = OrcaRobotPolicy(human_radius=0.3)
    out = {}
    for name, pol in pols.items():
        s = evaluate(pol, make, num_cases=num_cases, batch_size=100, progress=False).summary
        out[name] = {k: s[k] for k in ("SR", "CR", "TR", "NT", "PL")}
        print(f"{name:10s} {num_cases} cases: {out[name]}")
    return out


def test_baselines_success_rate_fast():
    """ORCA robot SR near the reference's 0.69 and above goal seeking (24 cases: the 100-case
    version below takes several minutes on a shared 2-core CPU)."""
    r = _baseline_srs(24)
    assert 0.4 <= r["orca"]["SR"] <= 0.95
    assert r["orca"]["SR"] > r["goal"]["SR"]


@pytest.mark.slow
def test_baselines_success_rate_100_cases():
    r = _baseline_srs(100, reference_quirk=True)
    assert 0.4 <= r["orca"]["SR"] <= 0.95
    assert r["orca"]["SR"] > r["sf"]["SR"] > r["goal"]["SR"]
    assert 0.15 <= r["sf"]["SR"] <= 0.55  # reference 0.34
    # humans at radius 0.3 in the robot's ORCA (the reference's stale RVO2 radii): SR ~ 0.69
    assert abs(r["orca_r0.3"]["SR"] - 0.69) <= 0.1


def test_case_starts_are_the_reset_positions():
    from crowdrl.evaluate import case_starts

    env = make_env(4)
    ids = torch.tensor([3, 7, 0, 499])
    obs = env.reset(TensorDict({"case_id": ids}, batch_size=[4]))
    assert torch.equal(case_starts(env, ids), obs["robot_pos"])
    assert torch.equal(obs["robot_pos"], env.state["robot_pos"])  # case_starts left env alone


def test_reference_path_length_adds_the_jump_to_the_next_start():
    """A robot that never moves: PL = 0 and the reference's PL is exactly the jump from case k's
    start to case k + 1's start (what the reference reads from the auto-reset observation)."""
    from crowdrl.evaluate import case_starts

    def still(td):
        td.set("action", torch.zeros(td.batch_size[0], 2))
        return td

    res = evaluate(still, make_env, num_cases=6, batch_size=3, progress=False)
    ep = res.episodes
    assert (ep["path_length"] == 0).all()
    starts = case_starts(make_env(1), torch.arange(7)).double()
    jump = torch.linalg.vector_norm(starts[1:] - starts[:-1], dim=-1).numpy()
    np.testing.assert_allclose(ep["path_length_ref"].to_numpy(), jump, rtol=1e-12)
    assert res.summary["PL_ref"] == pytest.approx(float(jump.mean()), rel=1e-12)
    assert res.summary["PL"] == 0.0


def test_reference_path_length_replaces_only_the_final_move(runs):
    """PL_ref - PL = jump - final move (both >= 0), per episode."""
    ep = runs[0].episodes
    assert "path_length_ref" in ep.columns and "PL_ref" in runs[0].summary
    diff = ep["path_length_ref"] - ep["path_length"]
    assert (diff > -0.5).all()  # the final move is at most 0.25 m (v <= 1 m/s, dt 0.25 s)
    assert diff.mean() > 2.0  # the next start is metres away on average
