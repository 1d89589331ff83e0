"""Static obstacles in the environment: state, placement, collisions, r_obst, occlusion, lidar,
the obstacle scenarios (corridor, doorway, circular crossing with obstacles), evaluation."""

import csv
import math

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs

from crowdrl.baselines import GoalSeekingPolicy, OrcaRobotPolicy
from crowdrl.envs import CrowdNavEnv
from crowdrl.evaluate import evaluate
from crowdrl.rewards import PRESETS, TERM_NAMES, RewardConfig, RewardFunction, step_state, tgrf
from crowdrl.sim import core
from crowdrl.sim import scenario as S
from crowdrl.sim.config import SimConfig
from crowdrl.sim.lidar import lidar_scan
from crowdrl.sim.obstacles import box, make_layout, point_distance
from crowdrl.sim.orca_obstacles import process_obstacles
from crowdrl.sim.outcome import Outcome
from crowdrl.sim.scenarios import common
from crowdrl.sim.sensing import lidar, visibility

OBSTACLE_SCENARIOS = ("corridor", "doorway", "circular_crossing_obstacles")


def _cases(env, ids):
    return env.reset(TensorDict({"case_id": torch.as_tensor(ids)}, batch_size=[len(ids)]))


@pytest.fixture
def toy():
    """A plugin scenario: a fixed wall segment x = 0 (|y| <= 3) and a box, robot from (-4, 0) to
    (4, 0) through the wall, humans in a 12 m square (registered for the test only)."""
    layout = [[(0.0, -3.0), (0.0, 3.0)], box(3.0, 4.0, 1.0, 1.0)]

    def robot(rng, idx, cfg, dtype):
        return common.fixed_robot((-4.0, 0.0), (4.0, 0.0), idx, dtype)

    def spawn(rng, idx, cfg, rp, rg, dtype, layout=None):
        return common.spawn_clear(rng, idx, cfg, rp, rg, dtype, slot=990_000,
                                  propose=lambda u: (u - 0.5) * 12.0, draws=2, layout=layout)

    S.register_scenario(S.Scenario(
        "toy_wall", robot, spawn, lambda *a: None, lambda cfg: 7.0, goal_changes=False,
        obstacles=common.fixed_layout(lambda cfg: layout, num_polygons=3, max_vertices=4)))
    yield "toy_wall"
    del S.SCENARIOS["toy_wall"]


# ------------------------------------------------------------------------------ state, placement
@pytest.mark.parametrize("scenario", OBSTACLE_SCENARIOS)
def test_placement_keeps_every_disc_clear_of_the_obstacles(scenario):
    env = CrowdNavEnv(48, scenario=scenario, num_humans=20, phase="test")
    _cases(env, range(48))
    s, cfg = env.state, env.cfg
    c = S.obstacle_clearance(cfg)
    assert c == 0.5  # the TGRF reward's d_disc
    d = point_distance(s["human_pos"], s["obstacles"], s["obstacle_vertices"])
    assert bool((d > s["human_radius"] + c).all())
    for k in ("robot_pos", "robot_goal"):
        d = point_distance(s[k][:, None], s["obstacles"], s["obstacle_vertices"])[:, 0]
        assert bool((d > cfg.robot_radius + c).all()), k
    p, v = env.obstacle_shape
    assert s["obstacles"].shape == (48, p, v, 2) and s["obstacle_vertices"].dtype == torch.int64


@pytest.mark.parametrize("scenario", OBSTACLE_SCENARIOS)
def test_a_case_is_the_same_scene_in_every_run_and_batch(scenario):
    a = CrowdNavEnv(3, scenario=scenario, num_humans=8, phase="test")
    b = CrowdNavEnv(2, scenario=scenario, num_humans=8, phase="test", seed=7)
    _cases(a, [5, 9, 2])
    _cases(b, [9, 5])
    for k in ("obstacles", "obstacle_vertices", "human_pos", "human_goal", "human_radius",
              "robot_pos", "robot_goal"):
        assert torch.equal(a.state[k][[1, 0]], b.state[k]), k
    assert not torch.equal(a.state["human_pos"][0], a.state["human_pos"][1])


def test_circular_crossing_obstacles_samples_4_to_6_boxes_per_case():
    env = CrowdNavEnv(64, scenario="circular_crossing_obstacles", num_humans=5, phase="test")
    _cases(env, range(64))
    n = (env.state["obstacle_vertices"] == 4).sum(-1)
    assert set(n.tolist()) == {4, 5, 6}
    assert not torch.equal(env.state["obstacles"][0], env.state["obstacles"][1])
    centres = env.state["obstacles"].mean(-2)[env.state["obstacle_vertices"] == 4]
    assert bool((centres.norm(dim=-1) <= 3.5 + 1e-5).all())
    # the people are circle crossing's, case for case
    ref = CrowdNavEnv(4, scenario="circle_crossing", num_humans=5, phase="test")
    _cases(ref, range(4))
    for k in ("robot_pos", "robot_goal", "human_pos", "human_radius"):
        assert torch.equal(env.state[k][:4], ref.state[k]), k


@pytest.mark.parametrize("num_humans", [1, 40])
@pytest.mark.parametrize("scenario", OBSTACLE_SCENARIOS)
def test_obstacle_scenarios_from_1_to_40_humans(scenario, num_humans):
    env = CrowdNavEnv(4, scenario=scenario, num_humans=num_humans, phase="test", lidar_rays=8)
    td = env.reset()
    policy = OrcaRobotPolicy(env.cfg)
    for _ in range(6):
        _, td = env.step_and_reset(policy(td))
    for k in ("robot_pos", "human_pos", "human_vel"):
        assert bool(torch.isfinite(env.state[k]).all()), k
    assert td["lidar"].shape == (4, 8)


def test_specs_with_obstacles_and_lidar():
    for scenario in OBSTACLE_SCENARIOS:
        env = CrowdNavEnv(3, scenario=scenario, num_humans=6, phase="test", lidar_rays=12,
                          occlusion=True)
        check_env_specs(env)
        assert env.observation_spec["lidar"].shape == (3, 12)
        assert env.observation_spec["obstacles"].shape[1:] == (*env.obstacle_shape, 2)
    plain = CrowdNavEnv(2, num_humans=3)
    assert not {"lidar", "obstacles", "obstacle_vertices"} & set(plain.observation_spec.keys())
    assert not set(core.OBSTACLE_KEYS) & set(plain.state)


def test_no_obstacle_scene_is_refused_at_construction_or_first_reset(toy):
    def inside(rng, idx, cfg, dtype):
        return common.fixed_robot((0.0, 1.0), (4.0, 0.0), idx, dtype)  # on the wall

    sc = S.get_scenario(toy)
    S.register_scenario(S.Scenario("toy_bad", inside, sc.spawn, sc.arrive, sc.extent,
                                   goal_changes=False, obstacles=sc.obstacles))
    try:
        with pytest.raises(ValueError, match=r"toy_bad.*robot start \(robot_pos\) at \[0.0, 1.0\] "
                                             r"is not clear of the obstacles"):
            CrowdNavEnv(2, scenario="toy_bad")
    finally:
        del S.SCENARIOS["toy_bad"]
    # a crowd that cannot be placed in its free area: refused at the first reset
    env = CrowdNavEnv(2, scenario=toy, num_humans=120, phase="test")
    with pytest.raises(ValueError, match=r"toy_wall', case 0: human_pos\[\d+\] at .* is not clear"):
        env.reset()


def test_obstacles_are_processed_for_orca_only_where_envs_reset(toy, monkeypatch):
    env = CrowdNavEnv(4, scenario=toy, num_humans=3, phase="test")
    env.reset()
    sizes = []
    real = env._process
    monkeypatch.setattr(env, "_process", lambda v, c: sizes.append(v.shape[0]) or real(v, c))
    td = TensorDict({"_reset": torch.tensor([False, True, False, True])}, batch_size=[4])
    env.reset(td)
    assert sizes == [2]
    ref = process_obstacles(env.state["obstacles"], env.state["obstacle_vertices"])
    for a, b in zip(env.state["orca_obstacles"], ref, strict=True):
        assert torch.equal(a[:, : b.shape[1]] if a.dim() > 1 else a, b), a.shape
    # a checkpoint keeps the layout and remakes the processed form
    saved = env.get_state()
    assert "orca_obstacles" not in saved["state"]
    fresh = CrowdNavEnv(4, scenario=toy, num_humans=3, phase="test")
    fresh.set_state(saved)
    assert torch.equal(fresh.state["obstacles"], env.state["obstacles"])
    assert torch.equal(fresh.state["orca_obstacles"].count, ref.count)


# ------------------------------------------------------------------------------ collisions
def test_obstacle_collision_at_the_closed_form_distance(toy):
    env = CrowdNavEnv(2, scenario=toy, num_humans=1, phase="test", randomize_attributes=False)
    env.reset()
    r = env.cfg.robot_radius
    s = env.state
    s["human_pos"][:] = torch.tensor([[[5.0, -5.0]]])  # far away
    s["robot_pos"][:] = torch.tensor([[-(r + 1e-3), 0.0], [-(r - 1e-3), 0.0]])  # the wall x = 0
    d_obst = core.obstacle_distance(s, env.cfg)
    torch.testing.assert_close(d_obst, torch.tensor([1e-3, -1e-3]), atol=1e-6, rtol=0)
    outcome, _, _ = core.assess(s, env.cfg, d_obst)
    assert outcome.tolist() == [Outcome.NOTHING, Outcome.COLLISION_OBSTACLE]
    td = TensorDict({"action": torch.zeros(2, 2)}, batch_size=[2])
    nxt = env.step(td)["next"]
    assert nxt["info", "outcome"].tolist() == [Outcome.NOTHING, Outcome.COLLISION_OBSTACLE]
    assert nxt["done"].reshape(-1).tolist() == [False, True]
    assert nxt["terminated"].reshape(-1).tolist() == [False, True]
    assert nxt["reward_terms", "r_col"].reshape(-1).tolist() == [0.0, env.reward_fn.config.r_col]
    # a human collision takes precedence over an obstacle one
    s = env.state
    s["human_pos"][1] = s["robot_pos"][1] + torch.tensor([0.5, 0.0])
    s["robot_pos"][1] = torch.tensor([-(r - 1e-3), 0.0])
    s["human_pos"][1] = s["robot_pos"][1] + torch.tensor([0.0, 0.4])
    outcome, _, _ = core.assess(s, env.cfg, core.obstacle_distance(s, env.cfg))
    assert int(outcome[1]) == Outcome.COLLISION


def test_r_obst_closed_form_and_presets_unchanged():
    assert "r_obst" not in TERM_NAMES
    assert all("r_obst" not in p.extra_terms for p in PRESETS.values())
    d = torch.tensor([-0.1, 0.0, 0.1, 0.29, 0.31, math.inf])
    cfg = RewardConfig(extra_terms=["r_obst"], term_params={"obst_sigma": 0.3, "obst_range": 0.3})
    fn = RewardFunction(cfg, has_predictions=False, kinematics="holonomic", dt=0.25)
    b = d.numel()
    z = torch.zeros(b)
    out = fn(step_state(outcome=torch.zeros(b, dtype=torch.int64), d_min=torch.full((b,), 9.0),
                        goal_dist=z + 5, potential=z + 5, d_obst=d))
    want = torch.where(d < 0.3, -2.5 * torch.exp(-d**2 / (2 * 0.3**2)), torch.zeros(b))
    torch.testing.assert_close(out.terms["r_obst"], want)
    torch.testing.assert_close(out.terms["r_obst"][1:4], tgrf(d[1:4], -2.5, 0.0, 0.3))
    torch.testing.assert_close(out.reward, want)  # r_pot 0: D_prev = D_t
    # 0 without obstacles (no d_obst), and bad numbers are refused by name
    out = fn(step_state(outcome=torch.zeros(1, dtype=torch.int64), d_min=torch.ones(1),
                        goal_dist=torch.ones(1), potential=torch.ones(1)))
    assert out.terms["r_obst"].tolist() == [0.0]
    bad = RewardFunction(RewardConfig(extra_terms=["r_obst"], term_params={"obst_sigma": 0.0}),
                         has_predictions=False, kinematics="holonomic", dt=0.25)
    with pytest.raises(ValueError, match="term_params.obst_sigma must be > 0"):
        bad(step_state(outcome=torch.zeros(1, dtype=torch.int64), d_min=torch.ones(1),
                       goal_dist=torch.ones(1), potential=torch.ones(1)))


def test_r_obst_in_the_env_reads_the_robot_surface_distance(toy):
    reward = RewardConfig(extra_terms=["r_obst"])
    env = CrowdNavEnv(1, scenario=toy, num_humans=1, phase="test", reward=reward)
    env.reset()
    env.state["human_pos"][:] = torch.tensor([[[5.0, -5.0]]])
    env.state["robot_pos"][:] = torch.tensor([[-0.5, 0.0]])  # 0.2 m from the wall's surface
    nxt = env.step(TensorDict({"action": torch.zeros(1, 2)}, batch_size=[1]))["next"]
    want = -2.5 * math.exp(-0.2**2 / (2 * 0.2**2))
    assert nxt["reward_terms", "r_obst"].item() == pytest.approx(want, abs=1e-5)


# ------------------------------------------------------------------------------ sensing
def _scene(robot, humans, layout, theta=0.0):
    verts, counts = make_layout(layout, num_polygons=2, max_vertices=4)
    n = len(humans)
    return {"robot_pos": torch.tensor([robot]), "robot_vel": torch.zeros(1, 2),
            "robot_theta": torch.tensor([theta]), "human_pos": torch.tensor([humans]),
            "human_radius": torch.full((1, n), 0.3), "obstacles": verts[None],
            "obstacle_vertices": counts[None]}


def test_occlusion_hides_a_human_behind_a_wall_not_one_beside_it():
    s = _scene((0.0, 0.0), [(4.0, 0.0), (4.0, 3.0), (1.0, 0.0)], [[(2.0, -1.0), (2.0, 1.0)]])
    cfg = SimConfig(sensor_range=10.0)
    assert visibility(s, cfg).tolist() == [[True, True, True]]
    assert visibility(s, cfg.replace(occlusion=True)).tolist() == [[False, True, True]]
    # in an env: the occluded human is undetected (spatial edge 15, mask False)
    s2 = _scene((0.0, 0.0), [(4.0, 0.0)], [box(2.0, 0.0, 0.5, 2.0)])
    assert visibility(s2, cfg.replace(occlusion=True)).tolist() == [[False]]


def test_lidar_against_a_wall_at_a_known_distance():
    s = _scene((0.0, 0.0), [(0.0, 3.0)], [[(2.0, -10.0), (2.0, 10.0)]])
    cfg = SimConfig(lidar_rays=8, lidar_range=5.0, kinematics="unicycle")
    scan = lidar(s, cfg)[0]
    # ray i at 2 pi i / 8: the wall x = 2 at 2 / cos(angle) for the rays facing it
    want = torch.tensor([2.0, 2 * math.sqrt(2), 5.0, 5.0, 5.0, 5.0, 5.0, 2 * math.sqrt(2)]) / 5
    torch.testing.assert_close(scan, want)
    # humans only with lidar_humans: the disc at (0, 3), radius 0.3, on ray 2 (90 deg)
    torch.testing.assert_close(lidar(s, cfg.replace(lidar_humans=True))[0, 2],
                               torch.tensor(2.7 / 5))
    # the scan turns with the robot: heading pi/2 puts the wall on ray 6 (270 deg + 90 deg)
    s["robot_theta"] = torch.tensor([math.pi / 2])
    turned = lidar(s, cfg)[0]
    assert turned[6].item() == pytest.approx(0.4, abs=1e-6)
    assert turned[0].item() == 1.0
    # inside an obstacle: 0
    s = _scene((0.0, 0.0), [(0.0, 3.0)], [box(0.0, 0.0, 1.0, 1.0)])
    assert lidar(s, cfg)[0].tolist() == [0.0] * 8


def test_lidar_observation_in_the_env(toy):
    env = CrowdNavEnv(2, scenario=toy, num_humans=2, phase="test", lidar_rays=4,
                      lidar_range=5.0, randomize_attributes=False)
    td = env.reset()
    # the robot at (-4, 0) at rest (heading 0): ray 0 hits the wall x = 0 at 4 m
    assert td["lidar"][:, 0].tolist() == pytest.approx([0.8, 0.8])
    assert bool(((td["lidar"] >= 0) & (td["lidar"] <= 1)).all())


@pytest.mark.parametrize("scenario", ["corridor", "circular_crossing_obstacles"])
def test_native_and_torch_agree_with_obstacles(scenario, monkeypatch):
    from crowdrl.sim import lidar_native, orca_native

    if not (orca_native.native_available() and lidar_native.native_available()):
        pytest.skip("native backends unavailable")

    def rollout():
        env = CrowdNavEnv(4, scenario=scenario, num_humans=10, phase="test", lidar_rays=16,
                          lidar_humans=True, occlusion=True)
        td = env.reset()
        policy = OrcaRobotPolicy(env.cfg)
        scans = []
        for _ in range(10):
            nxt, td = env.step_and_reset(policy(td))
            scans.append(nxt["next", "lidar"])
        return env.state, torch.stack(scans)

    native_state, native_scans = rollout()
    for var in ("CROWDRL_ORCA_NATIVE", "CROWDRL_LIDAR_NATIVE", "CROWDRL_SF_NATIVE"):
        monkeypatch.setenv(var, "0")
    torch_state, torch_scans = rollout()
    torch.testing.assert_close(native_scans, torch_scans, atol=1e-5, rtol=0)
    for k in ("robot_pos", "human_pos", "human_vel"):
        torch.testing.assert_close(native_state[k], torch_state[k], atol=1e-4, rtol=0)
    s = native_state
    for backend in ("torch", "native"):
        got = lidar_scan(s["robot_pos"], s["obstacles"], s["obstacle_vertices"], num_rays=16,
                         max_range=5.0, backend=backend)
        ref = lidar_scan(s["robot_pos"], s["obstacles"], s["obstacle_vertices"], num_rays=16,
                         max_range=5.0, backend="torch")
        torch.testing.assert_close(got, ref, atol=1e-5, rtol=0)


# ------------------------------------------------------------------------------ no obstacles
def test_an_empty_layout_behaves_as_no_obstacles(monkeypatch):
    """The obstacle code paths with every polygon padding give the obstacle-free rollout."""
    sc = S.get_scenario("parallel_traffic")

    def empty(rng, idx, cfg, dtype):
        return (torch.zeros(idx.shape[0], 2, 2, 2, dtype=dtype),
                torch.zeros(idx.shape[0], 2, dtype=torch.int64))

    def spawn(rng, idx, cfg, rp, rg, dtype, layout=None):
        return sc.spawn(rng, idx, cfg, rp, rg, dtype)

    S.register_scenario(S.Scenario("toy_empty", sc.robot, spawn, sc.arrive, sc.extent,
                                   goal_changes=False, obstacles=empty))
    try:
        for humans in ("orca", "sf"):
            runs = []
            for name in ("parallel_traffic", "toy_empty"):
                env = CrowdNavEnv(3, scenario=name, humans=humans, num_humans=8, phase="test")
                td = env.reset()
                policy = GoalSeekingPolicy()
                for _ in range(15):
                    _, td = env.step_and_reset(policy(td))
                runs.append(env.state)
            for k in ("robot_pos", "human_pos", "human_vel", "human_goal"):
                assert torch.equal(runs[0][k], runs[1][k]), (humans, k)
    finally:
        del S.SCENARIOS["toy_empty"]


# ------------------------------------------------------------------------------ evaluation
def test_evaluation_counts_obstacle_collisions_apart():
    def make(b):
        return CrowdNavEnv(b, scenario="circular_crossing_obstacles", num_humans=3,
                           phase="test", compute_intrusion=True)

    res = evaluate(GoalSeekingPolicy(), make, num_cases=24, batch_size=8, progress=False)
    m = res.summary
    assert m["SR"] + m["CR"] + m["CR_obstacle"] + m["TR"] == pytest.approx(1.0)
    assert m["counts"]["collision_obstacle"] > 0  # the goal-seeking robot walks into boxes
    assert m["CR_obstacle"] == m["counts"]["collision_obstacle"] / 24
    named = res.episodes["outcome_name"][res.episodes["outcome"] == Outcome.COLLISION_OBSTACLE]
    assert set(named) == {"collision_obstacle"}
    orca = evaluate(OrcaRobotPolicy(make(1).cfg), make, num_cases=24, batch_size=8,
                    progress=False).summary
    assert orca["CR_obstacle"] < m["CR_obstacle"]  # RVO2's obstacle lines keep it off them


def test_orca_robot_passes_the_door_without_touching_the_wall():
    def make(b):
        return CrowdNavEnv(b, scenario="doorway", num_humans=1, phase="test",
                           compute_intrusion=True)

    m = evaluate(OrcaRobotPolicy(make(1).cfg), make, num_cases=8, batch_size=8,
                 progress=False).summary
    assert m["CR_obstacle"] == 0.0 and m["SR"] >= 0.75


@pytest.mark.slow
def test_training_smoke_in_the_corridor_with_a_lidar(tmp_path):
    from crowdrl.train import RunSpec, TrainConfig, train

    spec = RunSpec(method="constvel", humans="orca", reward="tgrf", seed=1,
                   env_overrides={"scenario": "corridor", "lidar_rays": 8, "num_humans": 4})
    cfg = TrainConfig(total_env_steps=4 * 6 * 2, num_envs=4, rollout_len=6, epochs=1,
                      minibatches=2, net_size="small", checkpoint_every=1, log_every=1,
                      eval_every=0, progress=False)
    res = train(spec, cfg, tmp_path / "run")
    assert res.updates == 2 and res.frames == 48
    with open(tmp_path / "run" / "progress.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 2 and all(math.isfinite(float(r["loss_objective"])) for r in rows)
    from crowdrl.policy import load

    env = load(tmp_path / "run").make_env(2)
    assert env.cfg.scenario == "corridor" and env.reset()["lidar"].shape == (2, 8)
