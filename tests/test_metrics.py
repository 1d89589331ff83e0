"""Metric functions on hand-built trajectories with known values."""

import math

import numpy as np
import pytest
import torch

from crowdrl import metrics as M
from crowdrl.sim.outcome import Outcome

G, C, T = int(Outcome.GOAL), int(Outcome.COLLISION), int(Outcome.TIMEOUT)


def test_outcome_rates_numpy_and_torch():
    o = [G, G, C, T, G, C, G, G, G, T]
    for x in (o, np.array(o), torch.tensor(o)):
        assert M.success_rate(x) == pytest.approx(0.6)
        assert M.collision_rate(x) == pytest.approx(0.2)
        assert M.timeout_rate(x) == pytest.approx(0.2)


def test_navigation_time_successes_only():
    o = [G, C, G, T]
    t = [10.0, 3.0, 14.0, 49.0]
    assert M.navigation_time(o, t, time_limit=50.0) == pytest.approx(12.0)
    assert M.navigation_time([C, T], [3.0, 49.0], time_limit=50.0) == 50.0


def test_path_length_straight_and_l_shape():
    p = np.stack([np.linspace(0, 8, 33), np.zeros(33)], -1)  # 32 steps of 0.25 m
    assert M.path_length(p) == pytest.approx(8.0)
    ell = np.array([[0.0, 0.0], [3.0, 0.0], [3.0, 4.0]])
    assert M.path_length(torch.tensor(ell)) == pytest.approx(7.0)


def test_intrusion_ratio_and_social_distance():
    flags = np.zeros(10, bool)
    flags[[2, 5, 6]] = True  # 3 intrusion steps of 10
    assert M.episode_intrusion_ratio(flags) == pytest.approx(30.0)
    # two episodes: 3/10 and 0/20 -> mean of 30 % and 0 %
    assert M.intrusion_time_ratio([3, 0], [10, 20]) == pytest.approx(15.0)
    dists = [0.2, 0.4, 0.3]  # the 3 intrusion steps' distances
    assert M.social_distance([sum(dists), 0.0], [3, 0]) == pytest.approx(0.3)
    assert math.isnan(M.social_distance([0.0], [0]))


def test_min_distance_and_personal_space():
    d = [1.0, 0.6, 0.4, 0.3, 0.5, 2.0, 0.49, 0.8]
    assert M.min_distance(d) == pytest.approx(0.3)
    assert M.personal_space_compliance(d) == pytest.approx(5 / 8)


def test_time_to_collision_kernel():
    # head-on: gap 10 m centre, radii 0.5 + 0.5, closing at 2 m/s -> (10 - 1) / 2
    ttc = M.time_to_collision(torch.tensor([10.0, 0.0]), torch.tensor([-2.0, 0.0]), 1.0)
    assert float(ttc) == pytest.approx(4.5)
    # moving apart / parallel / missing / overlapping
    assert math.isinf(float(M.time_to_collision(torch.tensor([10.0, 0.0]),
                                                torch.tensor([1.0, 0.0]), 1.0)))
    assert math.isinf(float(M.time_to_collision(torch.tensor([10.0, 0.0]),
                                                torch.tensor([0.0, 0.0]), 1.0)))
    assert math.isinf(float(M.time_to_collision(torch.tensor([10.0, 2.0]),
                                                torch.tensor([-1.0, 0.0]), 1.0)))
    assert float(M.time_to_collision(torch.tensor([0.5, 0.0]), torch.tensor([1.0, 0.0]),
                                     1.0)) == 0.0


def test_min_time_to_collision_episode():
    # robot at rest at the origin; one human walks at it from x = 5, another passes far away
    steps = 4
    rp = np.zeros((steps, 2))
    rv = np.zeros((steps, 2))
    hp = np.zeros((steps, 2, 2))
    hv = np.zeros((steps, 2, 2))
    hp[:, 0, 0] = 5.0 - np.arange(steps)  # 5, 4, 3, 2
    hv[:, 0, 0] = -1.0
    hp[:, 1] = [0.0, 10.0]
    hv[:, 1] = [1.0, 0.0]
    hr = np.array([0.3, 0.3])
    # last state: gap 2 - 0.6 = 1.4 m at 1 m/s
    assert M.min_time_to_collision(rp, rv, 0.3, hp, hv, hr) == pytest.approx(1.4)
    assert math.isinf(M.min_time_to_collision(rp, rv, 0.3, hp[:, 1:], hv[:, 1:], hr[1:]))


def test_path_irregularity():
    straight = np.stack([np.arange(5.0), np.zeros(5)], -1)
    assert M.path_irregularity(straight) == pytest.approx(0.0)
    # 2 m east, then a 90-degree turn, 2 m north (one zero move in between is skipped)
    p = np.array([[0, 0], [1, 0], [2, 0], [2, 0], [2, 1], [2, 2]], float)
    assert M.path_irregularity(p) == pytest.approx((math.pi / 2) / 4.0)
    # a zig-zag: +-45 degrees each step
    z = np.array([[0, 0], [1, 1], [2, 0], [3, 1]], float)
    assert M.path_irregularity(z) == pytest.approx(2 * (math.pi / 2) / (3 * math.sqrt(2)))


def test_jerk():
    dt = 0.25
    # constant velocity: zero jerk
    line = np.stack([np.arange(10) * 0.25, np.zeros(10)], -1)
    assert M.jerk(line, dt) == pytest.approx(0.0, abs=1e-9)
    # constant acceleration: zero jerk; cubic x = t^3: third difference 6 dt^3 -> jerk 6
    t = np.arange(10) * dt
    assert M.jerk(np.stack([t**2, 0 * t], -1), dt) == pytest.approx(0.0, abs=1e-9)
    assert M.jerk(np.stack([t**3, 0 * t], -1), dt) == pytest.approx(6.0)
    # start at 1 m/s from rest: third differences (0.25, -0.25, 0) over the 3 quadruples
    p = np.zeros((6, 2))
    p[:, 0] = [0, 0, 0, 0.25, 0.5, 0.75]
    expect = (0.25 + 0.25 + 0.0) / 3 / dt**3
    assert M.jerk(p, dt) == pytest.approx(expect)
    assert math.isnan(M.jerk(p[:3], dt))


def test_spl():
    # success with a path 25 % longer than the straight line, a failure, a success at L
    assert M.spl([1, 0, 1], [8.0, 8.0, 10.0], [10.0, 3.0, 10.0]) == pytest.approx(
        (0.8 + 0.0 + 1.0) / 3)


def test_summarize_keys_and_nulls():
    ep = {
        "outcome": np.array([G, C]), "steps": np.array([10, 20]),
        "nav_time": np.array([2.25, 4.75]), "path_length": np.array([8.0, 4.0]),
        "start_goal_dist": np.array([8.0, 9.0]), "intrusion_steps": np.array([3, 0]),
        "intrusion_dist_sum": np.array([0.9, 0.0]), "min_dist": np.array([0.2, -0.1]),
        "personal_space": np.array([0.9, 0.5]), "min_ttc": np.array([math.inf, 0.0]),
        "path_irregularity": np.array([0.0, 0.1]), "jerk": np.array([1.0, math.nan]),
        "return": np.array([10.0, -5.0]), "term_r_goal": np.array([10.0, 0.0]),
    }
    s = M.summarize(ep, time_limit=50.0, term_names=["r_goal"])
    assert s["SR"] == 0.5 and s["CR"] == 0.5 and s["TR"] == 0.0
    assert s["NT"] == pytest.approx(2.25)
    assert s["PL"] == pytest.approx(6.0) and s["PL_success"] == pytest.approx(8.0)
    assert s["ITR"] == pytest.approx(15.0) and s["SD"] == pytest.approx(0.3)
    assert s["min_ttc"] == 0.0 and s["min_ttc_finite"] == 0.5
    assert s["jerk"] == pytest.approx(1.0)
    assert s["SPL"] == pytest.approx(0.5)
    assert s["reward_terms"] == {"r_goal": 5.0}
    assert s["counts"] == {"goal": 1, "collision": 1, "collision_obstacle": 0, "timeout": 0}
    assert s["CR_obstacle"] == 0.0
    assert set(M.METRIC_DOCS) >= {k for k in s}
