"""The scenario registry and the named scenarios (crowdrl.sim.scenario, crowdrl.sim.scenarios)."""

import math

import pytest
import torch
from tensordict import TensorDict

from crowdrl.baselines import GoalSeekingPolicy, OrcaRobotPolicy
from crowdrl.envs import CrowdNavEnv
from crowdrl.sim import scenario as S
from crowdrl.sim.config import SimConfig
from crowdrl.sim.rng import BatchRNG, derive_key
from crowdrl.sim.scenarios import (
    common,
    crowd_navigation,
    delayed_circular_crossing,
    robot_crowding,
)

NAMED = ("parallel_traffic", "perpendicular_traffic", "robot_crowding",
         "delayed_circular_crossing", "crowd_navigation")

# Positions of the built-in scenarios recorded before they moved behind the registry (session of
# issue #33): case 7's robot (start, goal), case 123's first human, and case 123's human 4 after
# a goal change and a respawn (pos, goal); float64, 6 humans, clearance 0.25.
PINNED = {
    "circle_crossing": ([4.76193, -0.042268, -5.373179, -1.46708], [-1.889753, 8.764765],
                        [-3.353175, -7.160984, 3.353175, 7.160984]),
    "square_crossing": ([4.76193, -0.042268, -5.373179, -1.46708], [-4.277167, 0.406532],
                        [0.702586, -2.466778, -4.922774, 1.707101]),
}
# CrowdNavEnv (test phase, TGRF, float64), cases [0, 3, 9, 500], 12 goal-seeking steps:
# env 1's robot and env 3's human 1
PINNED_ENV = {"circle_crossing": ([0.151238, 4.199895], [-5.324042, 4.083069]),
              "square_crossing": ([2.50715, 5.036361], [-2.22685, -3.977912])}


@pytest.mark.parametrize("backend", ["torch", "native"])
@pytest.mark.parametrize("scenario", sorted(PINNED))
def test_builtin_scenarios_keep_their_numbers(scenario, backend):
    from crowdrl.sim import scenario_native

    if backend == "native" and not scenario_native.native_available():
        pytest.skip(f"native scenario backend unavailable: {scenario_native.native_error}")
    cfg = SimConfig(scenario=scenario, num_humans=6)
    rng, idx = BatchRNG(3, backend=backend), torch.arange(3)
    rng.seed(idx, derive_key(1000, 1, torch.tensor([0, 7, 123])))
    pos, goal, _ = S.sample_robot(rng, idx, cfg, torch.float64)
    h = S.spawn_humans(rng, idx, cfg, pos, goal, torch.float64)
    st = dict(h, robot_pos=pos, robot_goal=goal)
    rng.advance()
    which = torch.zeros(3, 6, dtype=torch.bool)
    which[:, 1] = True
    which[2, 4] = True
    S.resample_humans(rng, st, which, cfg, mode="goal")
    rng.advance()
    S.resample_humans(rng, st, which, cfg, mode="respawn")
    robot, human, after = PINNED[scenario]
    f64 = torch.float64
    torch.testing.assert_close(torch.cat((pos[1], goal[1])), torch.tensor(robot, dtype=f64),
                               atol=1e-5, rtol=0)
    torch.testing.assert_close(h["human_pos"][2, 0], torch.tensor(human, dtype=torch.float64),
                               atol=1e-5, rtol=0)
    torch.testing.assert_close(torch.cat((st["human_pos"][2, 4], st["human_goal"][2, 4])),
                               torch.tensor(after, dtype=torch.float64), atol=1e-5, rtol=0)


@pytest.mark.parametrize("scenario", sorted(PINNED_ENV))
def test_builtin_scenarios_keep_their_env_rollout(scenario):
    env = CrowdNavEnv(4, scenario=scenario, phase="test", seed=0, dtype=torch.float64)
    td = env.reset(TensorDict({"case_id": torch.tensor([0, 3, 9, 500])}, batch_size=[4]))
    policy = GoalSeekingPolicy()
    for _ in range(12):
        _, td = env.step_and_reset(policy(td))
    robot, human = PINNED_ENV[scenario]
    torch.testing.assert_close(env.state["robot_pos"][1], torch.tensor(robot, dtype=torch.float64),
                               atol=1e-5, rtol=0)
    torch.testing.assert_close(env.state["human_pos"][3, 1],
                               torch.tensor(human, dtype=torch.float64), atol=1e-5, rtol=0)
    assert "human_start_time" not in env.state  # only scenarios with waiting humans add it


def test_registry_lists_names_and_rejects_unknown_and_duplicates():
    names = S.scenario_names()
    assert {"circle_crossing", "square_crossing", *NAMED} <= set(names)
    with pytest.raises(ValueError, match=r"scenario='nowhere' is not one of .*parallel_traffic"):
        SimConfig(scenario="nowhere").validate()
    with pytest.raises(ValueError, match=r"unknown scenario 'nowhere'; registered: .*robot_crowd"):
        S.get_scenario("nowhere")
    other = S.Scenario("parallel_traffic", robot_crowding.robot, robot_crowding.spawn,
                       robot_crowding.stay, lambda cfg: 1.0)
    with pytest.raises(ValueError, match="scenario 'parallel_traffic' is already registered"):
        S.register_scenario(other)


def test_plugin_scenario_is_one_registration():
    def robot(rng, idx, cfg, dtype):
        return common.fixed_robot((-3.0, 0.0), (3.0, 0.0), idx, dtype)

    def spawn(rng, idx, cfg, robot_pos, robot_goal, dtype):
        return common.spawn_clear(rng, idx, cfg, robot_pos, robot_goal, dtype, slot=990_000,
                                  propose=lambda u: (u - 0.5) * 4.0, draws=2)

    S.register_scenario(S.Scenario("toy_box", robot, spawn, robot_crowding.stay,
                                   lambda cfg: 3.0, goal_changes=False))
    try:
        env = CrowdNavEnv(2, scenario="toy_box", num_humans=3, phase="test")
        env.reset()
        assert torch.equal(env.state["robot_goal"], torch.tensor([[3.0, 0.0]] * 2))
        assert bool((env.state["human_pos"].abs() <= 2.0).all())
    finally:
        del S.SCENARIOS["toy_box"]


def _clearances(env):
    """Smallest surface gaps minus the clearance: human-human and human-robot (start, goal)."""
    s, cfg = env.state, env.cfg
    c = cfg.effective_spawn_clearance
    p, r = s["human_pos"], s["human_radius"]
    n = p.shape[1]
    gap = (p[:, :, None] - p[:, None]).norm(dim=-1) - (r[:, :, None] + r[:, None] + c)
    gap = gap[:, ~torch.eye(n, dtype=torch.bool)]
    hh = gap.min().item() if n > 1 else math.inf
    hr = min(((p - s[k][:, None]).norm(dim=-1) - (r + cfg.robot_radius + c)).min().item()
             for k in ("robot_pos", "robot_goal"))
    return hh, hr


@pytest.mark.parametrize("num_humans", [1, 40])
@pytest.mark.parametrize("scenario", ("circle_crossing", "square_crossing", *NAMED))
def test_every_scenario_from_1_to_40_humans(scenario, num_humans):
    # square crossing keeps its 10 m square (its numbers): 40 humans need a wider one
    extra = {"square_width": 16.0} if scenario == "square_crossing" and num_humans > 20 else {}
    env = CrowdNavEnv(6, scenario=scenario, num_humans=num_humans, phase="test", **extra)
    td = env.reset()
    hh, hr = _clearances(env)
    assert hh >= -1e-6 and hr >= -1e-6, (hh, hr)
    policy = OrcaRobotPolicy(env.cfg)
    for _ in range(8):
        _, td = env.step_and_reset(policy(td))
    for k in ("robot_pos", "human_pos", "human_goal", "human_vel"):
        assert bool(torch.isfinite(env.state[k]).all()), k
    assert td["spatial_edges"].shape == (6, num_humans, 2)


@pytest.mark.parametrize("scenario", NAMED)
def test_case_k_is_the_same_scene_in_every_batch(scenario):
    a = CrowdNavEnv(3, scenario=scenario, num_humans=10, phase="test")
    b = CrowdNavEnv(2, scenario=scenario, num_humans=10, phase="test")
    a.reset(TensorDict({"case_id": torch.tensor([5, 9, 2])}, batch_size=[3]))
    b.reset(TensorDict({"case_id": torch.tensor([9, 5])}, batch_size=[2]))
    for k in ("human_pos", "human_goal", "human_radius", "human_v_pref"):
        assert torch.equal(a.state[k][[1, 0]], b.state[k]), k
    assert not torch.equal(a.state["human_pos"][0], a.state["human_pos"][1])


@pytest.mark.parametrize("scenario", NAMED)
def test_attributes_follow_randomize_attributes(scenario):
    env = CrowdNavEnv(4, scenario=scenario, num_humans=8, phase="test")
    env.reset()
    r = env.state["human_radius"]
    assert bool(((r >= 0.3) & (r <= 0.5)).all()) and r.std() > 0
    fixed = CrowdNavEnv(4, scenario=scenario, num_humans=8, phase="test",
                        randomize_attributes=False)
    fixed.reset()
    assert bool((fixed.state["human_radius"] == 0.3).all())
    assert bool((fixed.state["human_v_pref"] == 1.0).all())


def _env(scenario, n=20, b=16, **kw):
    env = CrowdNavEnv(b, scenario=scenario, num_humans=n, phase="test", **kw)
    return env, env.reset()


@pytest.mark.parametrize("scenario", ["parallel_traffic", "perpendicular_traffic"])
def test_traffic_geometry_and_requeue(scenario):
    env, _ = _env(scenario)
    s = env.state
    p, g = s["human_pos"], s["human_goal"]
    assert bool((p[..., 1].abs() <= 1.5).all())
    assert bool((g[..., 0] == -10.0).all()) and torch.equal(g[..., 1], p[..., 1])
    start, goal = ((-6.0, 0.0), (6.0, 0.0)) if scenario == "parallel_traffic" else \
        ((0.0, 7.0), (0.0, -7.0))
    assert torch.equal(s["robot_pos"][0], torch.tensor(start))
    assert torch.equal(s["robot_goal"][0], torch.tensor(goal))
    which = torch.zeros_like(p[..., 0], dtype=torch.bool)
    which[:, [2, 5]] = True
    back = p[..., 0].max(-1).values.clamp_min(7.0 - common.spacing(env.cfg))
    common.requeue(s, which, env.cfg, entry_x=7.0, half_height=1.5)
    x = s["human_pos"][..., 0]
    step = common.spacing(env.cfg)
    torch.testing.assert_close(x[:, 2], back + step)
    torch.testing.assert_close(x[:, 5], back + 2 * step)
    assert torch.equal(s["human_pos"][:, 0], p[:, 0])  # the others stay


def test_robot_crowding_humans_stand_in_the_square():
    env, td = _env("robot_crowding")
    s = env.state
    side = robot_crowding.side(env.cfg)
    assert side == 14.0
    assert bool((s["human_pos"].abs() <= side / 2).all())
    assert torch.equal(s["human_goal"], s["human_pos"])
    assert torch.equal(s["robot_pos"][0], torch.tensor([6.0, 0.0]))
    assert torch.equal(s["robot_goal"][0], torch.tensor([-8.0, 0.0]))
    start = s["human_pos"].clone()
    policy = OrcaRobotPolicy(env.cfg)
    for _ in range(10):  # the robot is invisible to them: nobody moves, nobody respawns
        _, td = env.step_and_reset(policy(td))
    assert torch.allclose(env.state["human_pos"], start, atol=1e-4)


def test_delayed_circular_crossing_waits_then_crosses():
    env, td = _env("delayed_circular_crossing")
    s, cfg = env.state, env.cfg
    radius = delayed_circular_crossing.radius(cfg)
    p, g, t0 = s["human_pos"], s["human_goal"], s["human_start_time"]
    dist = p.norm(dim=-1)
    assert bool(((dist >= radius - 0.1 - 1e-5) & (dist <= radius + 0.5 + 1e-5)).all())
    torch.testing.assert_close(g, -radius * p / dist[..., None])  # the opposite point
    steps = t0 / cfg.dt
    assert torch.allclose(steps, steps.round(), atol=1e-4)
    assert bool(((t0 >= 0) & (t0 <= 5.0 + 1e-6)).all()) and t0.unique().numel() > 5
    policy = OrcaRobotPolicy(cfg)
    prev = p.clone()
    for k in range(12):
        _, td = env.step_and_reset(policy(td))
        now = env.state["human_pos"]
        moved = (now - prev).norm(dim=-1) > 1e-7
        waiting = t0 > k * cfg.dt + 1e-6  # the step from time k dt still held them
        assert not bool((moved & waiting).any())
        assert bool(moved[~waiting & (env.state["time"][:, None] > 0)].all())
        prev = now.clone()
    # arrival: the goal flips to the mirror point
    st = {k: v.clone() for k, v in env.state.items()}
    which = torch.zeros_like(st["human_radius"], dtype=torch.bool)
    which[:, 0] = True
    delayed_circular_crossing.turn_back(None, st, which, cfg)
    assert torch.equal(st["human_goal"][:, 0], -env.state["human_goal"][:, 0])
    assert torch.equal(st["human_goal"][:, 1], env.state["human_goal"][:, 1])


def test_crowd_navigation_goals_ahead_in_the_disc():
    env, _ = _env("crowd_navigation")
    s, cfg = env.state, env.cfg
    radius = crowd_navigation.radius(cfg)
    p, g = s["human_pos"], s["human_goal"]
    assert bool((p.norm(dim=-1) <= radius + 1e-5).all())
    assert bool((g.norm(dim=-1) <= radius + 1e-5).all())

    def turn(a, b):
        d = torch.atan2(b[..., 1], b[..., 0]) - torch.atan2(a[..., 1], a[..., 0])
        return torch.remainder(d + math.pi, 2 * math.pi) - math.pi

    assert bool((turn(p, g).abs() <= math.pi / 4 + 1e-4).all())
    which = torch.zeros_like(s["human_radius"], dtype=torch.bool)
    which[3, 4] = True
    st = {k: v.clone() for k, v in s.items()}
    crowd_navigation.new_goal(env.rng, st, which, cfg)
    changed = (st["human_goal"] != g).any(-1)
    assert torch.equal(changed, which)
    assert abs(turn(p[3, 4], st["human_goal"][3, 4]).item()) <= math.pi / 4 + 1e-4


@pytest.mark.parametrize("scenario", (*NAMED, "corridor", "doorway"))
def test_a_holonomic_robot_reads_the_crossings_heading_in_every_scenario(scenario):
    """theta = pi/2, as circle crossing's, so a policy trained there is in distribution."""
    env = CrowdNavEnv(3, scenario=scenario, num_humans=5, phase="test")
    td = env.reset()
    assert torch.equal(env.state["robot_theta"], torch.full((3,), math.pi / 2))
    assert torch.equal(td["robot_node"][:, 6], torch.full((3,), math.pi / 2))


@pytest.mark.parametrize("scenario", NAMED)
def test_named_scenarios_face_the_goal_and_run_unicycle_and_float64(scenario):
    env = CrowdNavEnv(3, scenario=scenario, num_humans=5, phase="test", kinematics="unicycle",
                      reward="liu", dtype=torch.float64)
    td = env.reset()
    s = env.state
    d = s["robot_goal"] - s["robot_pos"]
    torch.testing.assert_close(s["robot_theta"], torch.atan2(d[:, 1], d[:, 0]))
    assert s["human_pos"].dtype == torch.float64
    for _ in range(5):
        td.set("action", torch.tensor([[0.05, 0.0]] * 3, dtype=torch.float64))
        _, td = env.step_and_reset(td)
    assert bool(torch.isfinite(env.state["human_pos"]).all())
    assert bool(torch.isfinite(env.state["robot_pos"]).all())


def test_scenario_state_keys_survive_a_checkpoint():
    env, _ = _env("delayed_circular_crossing", n=4, b=2)
    saved = env.get_state()
    fresh = CrowdNavEnv(2, scenario="delayed_circular_crossing", num_humans=4, phase="test")
    fresh.set_state(saved)  # a resumed run: a new env, no reset
    assert torch.equal(fresh.state["human_start_time"], env.state["human_start_time"])
    assert "human_start_time" not in CrowdNavEnv(2, num_humans=4).state


@pytest.mark.slow
def test_docfigures_scenarios_draws_and_tabulates_every_scenario(tmp_path):
    from crowdrl.docfigures.scenarios import baseline, figure

    assert figure(tmp_path / "s.png").stat().st_size > 10_000
    text = baseline(3, tmp_path / "b.md", batch_size=3).read_text()
    rows = [line for line in text.splitlines() if line.startswith("| ") and "SR" not in line]
    assert [r.split("|")[1].strip() for r in rows] == list(S.scenario_names())
    assert "Command: `nice -n 10 python -m crowdrl.docfigures.scenarios baseline --cases 3`" in text
