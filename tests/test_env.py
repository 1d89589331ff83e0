"""CrowdNavEnv: specs, resets, determinism, step order, observation layout, gym adapter."""

import gymnasium as gym
import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs

import crowdrl  # noqa: F401  (registers crowdrl/CrowdNav-v0)
from crowdrl.envs import CrowdNavEnv
from crowdrl.predict.base import Predictor
from crowdrl.rewards import get_preset, r_pred
from crowdrl.sim.heuristics import goal_seeking_action
from crowdrl.sim.outcome import Outcome


@pytest.mark.parametrize("humans", ["orca", "sf"])
@pytest.mark.parametrize("predictor", [None, "const_vel", "truth"])
def test_check_env_specs(humans, predictor):
    env = CrowdNavEnv(3, humans=humans, predictor=predictor, num_humans=6)
    check_env_specs(env)
    td = env.reset()
    assert td["spatial_edges"].shape == (3, 6, 2 if predictor is None else 12)


def test_unicycle_env_specs():
    env = CrowdNavEnv(2, kinematics="unicycle", num_humans=5, reward="liu")
    check_env_specs(env)
    td = env.reset()
    node = td["robot_node"]
    # unicycle starts on the arena circle
    assert torch.allclose(node[:, :2].norm(dim=-1), torch.full((2,), 6.0), atol=1e-5)


def _case_reset(env, cases):
    return env.reset(TensorDict({"case_id": torch.as_tensor(cases)}, batch_size=env.batch_size))


def _rollout(env, cases, steps=30):
    td = _case_reset(env, cases)
    traj = [td["human_pos"].clone()]
    for _ in range(steps):
        td.set("action", goal_seeking_action(td) * 0.3)
        td = env.step(td)["next"]
        traj.append(td["human_pos"].clone())
    return torch.stack(traj, 1)


@pytest.mark.parametrize("humans", ["orca", "sf"])
def test_test_cases_independent_of_batch_size(humans):
    a = _rollout(CrowdNavEnv(1, humans=humans, phase="test"), [7])
    b = _rollout(CrowdNavEnv(3, humans=humans, phase="test"), [3, 7, 11])
    assert torch.equal(a[0], b[1])
    c = _rollout(CrowdNavEnv(1, humans=humans, phase="test"), [7])
    assert torch.equal(a, c)
    assert not torch.equal(b[0], b[1])


def test_training_determinism_same_seed():
    def run(seed):
        env = CrowdNavEnv(4, seed=seed)
        td = env.reset()
        out = []
        for _ in range(25):
            td.set("action", goal_seeking_action(td))
            _, td = env.step_and_maybe_reset(td)
            out.append(td["robot_node"].clone())
        return torch.stack(out)

    assert torch.equal(run(1), run(1))
    assert not torch.equal(run(1), run(2))


def test_partial_reset_touches_only_masked_envs():
    env = CrowdNavEnv(4, num_humans=5)
    td = env.reset()
    for _ in range(3):
        td.set("action", goal_seeking_action(td))
        td = env.step(td)["next"]
    before = {k: v.clone() for k, v in env.state.items()}
    mask = torch.tensor([[False], [True], [False], [True]])
    out = env.reset(td.clone().set("_reset", mask))
    for k, v in env.state.items():
        for i in (0, 2):
            assert torch.equal(v[i], before[k][i]), k
    assert torch.all(env.state["time"][[1, 3]] == 0)
    assert out["is_init"][:, 0].tolist() == [False, True, False, True]
    assert torch.equal(out["robot_node"][0], td["robot_node"][0])


def test_reference_step_order_one_step_lag():
    """Collision caused by the action at t is only reported on the next step (reference)."""
    def setup(order):
        env = CrowdNavEnv(1, num_humans=1, humans="sf", step_order=order, reward="liu",
                          random_goal_changing=False)
        env.reset()
        s = env.state
        s["robot_pos"][:] = torch.tensor([0.3, 0.0])
        s["robot_goal"][:] = torch.tensor([5.0, 0.0])
        s["human_pos"][:] = torch.tensor([[1.1, 0.0]])
        s["human_goal"][:] = torch.tensor([[1.1, 0.5]])  # outside its arrival radius
        s["human_v_pref"][:] = 0.5
        s["human_vel"][:] = 0.0
        s["human_radius"][:] = 0.3
        return env

    td = TensorDict({"action": torch.tensor([[1.0, 0.0]])}, batch_size=[1])
    ref = setup("reference")
    first = ref.step(td.clone())["next"]
    assert first["info", "outcome"].item() != Outcome.COLLISION
    second = ref.step(td.clone())["next"]
    assert second["info", "outcome"].item() == Outcome.COLLISION
    assert second["terminated"].item()
    post = setup("post_move")
    first = post.step(td.clone())["next"]
    assert first["info", "outcome"].item() == Outcome.COLLISION


def test_timeout_after_197_steps_reference():
    env = CrowdNavEnv(1, num_humans=1, humans="sf", reward="liu", random_goal_changing=False)
    td = env.reset()
    n = 0
    while True:
        td.set("action", torch.zeros(1, 2))
        td = env.step(td)["next"]
        n += 1
        # keep the single human far away so nothing else happens
        env.state["human_pos"][:] = 30.0
        if td["done"].item():
            break
    assert n == 197
    assert td["truncated"].item() and not td["terminated"].item()
    assert td["info", "outcome"].item() == Outcome.TIMEOUT
    assert td["reward"].item() == 0.0


def test_observation_layout_sorted_and_invisible_at_15():
    env = CrowdNavEnv(2, predictor="const_vel", phase="test")
    td = _case_reset(env, [0, 1])
    for _ in range(3):
        td.set("action", goal_seeking_action(td) * 0.5)
        td = env.step(td)["next"]
    edges = td["spatial_edges"]
    vis = td["visible_masks"]
    n_vis = vis.sum(-1)
    norms = edges[..., :2].norm(dim=-1)
    assert torch.all(norms[:, 1:] >= norms[:, :-1])
    for b in range(2):
        k = int(n_vis[b])
        assert torch.all(edges[b, k:] == 15.0)
        rel = td["human_pos"][b, vis[b]] - td["robot_node"][b, :2]
        got = edges[b, :k, :2]
        order = torch.argsort(rel.norm(dim=-1))
        assert torch.allclose(got, rel[order], atol=1e-6)
        # columns 2..12: the constant-velocity predictions relative to the current robot position
        pred_rel = td["pred_pos"][b, vis[b]] - td["robot_node"][b, :2]
        assert torch.allclose(edges[b, :k, 2:], pred_rel[order].flatten(1), atol=1e-5)
    assert torch.equal(td["detected_human_num"], n_vis.clamp_min(1))


def test_reward_terms_sum_to_reward():
    env = CrowdNavEnv(8, predictor="const_vel", reward="tgrf")
    td = env.reset()
    for _ in range(20):
        td.set("action", goal_seeking_action(td))
        stepped, td = env.step_and_maybe_reset(td)
        nxt = stepped["next"]
        total = sum(nxt["reward_terms", k] for k in env.reward_fn.term_names)
        assert torch.allclose(total, nxt["reward"], atol=1e-6)


def test_bad_input_raises_value_error():
    with pytest.raises(ValueError, match="num_envs"):
        CrowdNavEnv(0)
    with pytest.raises(ValueError, match="human_model"):
        CrowdNavEnv(1, humans="rvo")
    with pytest.raises(ValueError, match="kinematics"):
        CrowdNavEnv(1, kinematics="ackermann")
    with pytest.raises(ValueError, match="sensor_range"):
        CrowdNavEnv(1, sensor_range=-2.0)
    with pytest.raises(ValueError, match="scenario"):
        CrowdNavEnv(1, scenario="maze")
    with pytest.raises(ValueError, match="unknown predictor"):
        CrowdNavEnv(1, predictor="oracle")


def test_nan_action_is_detected():
    env = CrowdNavEnv(2)
    td = env.reset()
    td.set("action", torch.tensor([[float("nan"), 0.0], [0.0, 0.0]]))
    with pytest.raises(FloatingPointError, match="robot_pos"):
        env.step(td)


def test_goal_change_every_five_seconds():
    env = CrowdNavEnv(16, num_humans=5, humans="sf", reward="liu", goal_change_chance=1.0)
    td = env.reset()
    goals = env.state["human_goal"].clone()
    for step in range(1, 21):
        td.set("action", torch.zeros(16, 2))
        td = env.step(td)["next"]
        if step < 20:
            # no human can reach its goal (>= 12 m away) in 5 s, so nothing changes before
            assert torch.equal(env.state["human_goal"], goals)
    changed = (env.state["human_goal"] != goals).any(-1)
    assert changed.float().mean() > 0.9


def test_gymnasium_checker():
    from gymnasium.utils.env_checker import check_env

    env = gym.make("crowdrl/CrowdNav-v0", num_humans=5)
    check_env(env.unwrapped, skip_render_check=True)
    obs, info = env.reset(seed=3)
    assert obs["spatial_edges"].shape == (5, 2)
    obs2, *_ = env.step(np.zeros(2, dtype=np.float32))
    assert set(obs2) == set(obs)


def test_gymnasium_test_cases_bounds_and_time_limit():
    """reset(options={"case_id": k}) in the test phase is test case k of crowdrl.evaluate (same
    start), the action space is the v_pref box, and the registration has a TimeLimit."""
    from tensordict import TensorDict

    env = gym.make("crowdrl/CrowdNav-v0", num_humans=5, phase="test")
    assert env.spec.max_episode_steps == 200
    assert np.allclose(env.action_space.low, -1.0) and np.allclose(env.action_space.high, 1.0)
    obs, info = env.reset(options={"case_id": 7})
    ref = CrowdNavEnv(1, num_humans=5, phase="test")
    td = ref.reset(TensorDict({"case_id": torch.tensor([7])}, batch_size=[1]))
    assert info["case_id"] == 7
    np.testing.assert_array_equal(obs["robot_node"], td["robot_node"][0].numpy())
    obs_b, _ = env.reset(options={"case_id": 8})
    assert not np.array_equal(obs_b["robot_node"], obs["robot_node"])
    with pytest.raises(ValueError, match="unknown reset option"):
        env.reset(options={"case": 1})


def test_respawn_clears_that_humans_history():
    env = CrowdNavEnv(1, predictor="const_vel", phase="test", humans="sf", num_humans=4,
                      sensor_range=100.0, random_goal_changing=False)
    td = _case_reset(env, [0])
    for _ in range(4):
        td.set("action", torch.zeros(1, 2))
        td = env.step(td)["next"]
    assert td["human_visible_history"][0, -2:].all()
    env.state["human_pos"][0, 2] += 5.0  # a teleport, as a respawn does
    td.set("action", torch.zeros(1, 2))
    td = env.step(td)["next"]
    hist = td["human_visible_history"][0]
    assert not hist[:-1, 2].any() and hist[-1, 2]
    assert hist[:, [0, 1, 3]].all()
    assert not td["pred_mask"][0, 2] or torch.allclose(
        td["pred_pos"][0, 2, 0], td["human_pos"][0, 2])  # no jump extrapolated
    # the reference keeps the stale last-seen velocity row; crowdrl forgets it, as the history
    assert torch.equal(td["human_prev_velocity"][0, 2], torch.zeros(2))
    assert td["human_prev_velocity"][0, [0, 1, 3]].abs().sum() > 0


# ---------------------------------------------------------------- r_pred timing (audit 1.7)
class FixedPredictor(Predictor):
    """Predicts the same world points ``points [N, K, 2]`` for every visible human, every step;
    with GST's timing, so that ``r_pred_timing="auto"`` resolves as for GST."""

    name = "fixed"
    r_pred_timing = "post_move"

    def __init__(self, points: torch.Tensor) -> None:
        super().__init__(horizon=points.shape[1])
        self.in_keys = ["visible_masks"]
        self.register_buffer("points", points)

    def forward(self, td):
        vis = td.get("visible_masks")
        td.set("pred_pos", self.points.expand(vis.shape[0], *self.points.shape).clone())
        td.set("pred_mask", vis.clone())
        return td


def _timing_step(timing: str, human_xy: tuple[float, float]):
    """One step by hand: robot (0, 0) -> (0.25, 0), goal 5 m ahead (r_pot 0 on this step).

    Pre-move predictions (set in the state): k = 2 at (-0.5, 0), 0.5 m from the pre-move robot
    (-10 / 2^3 = -1.25) but 0.75 m from the moved one. Fresh predictions (the predictor): k = 1
    at (0.75, 0), 0.5 m from the moved robot (-10 / 2^2 = -2.5) but 0.75 m from the pre-move one.
    """
    fresh = torch.full((1, 5, 2), 10.0)
    fresh[0, 0] = torch.tensor([0.75, 0.0])
    env = CrowdNavEnv(1, num_humans=1, humans="sf", predictor=FixedPredictor(fresh),
                      reward=get_preset("tgrf", r_pred_timing=timing), random_goal_changing=False)
    env.reset()
    s = env.state
    s["robot_pos"][:] = torch.tensor([0.0, 0.0])
    s["robot_goal"][:] = torch.tensor([5.0, 0.0])
    s["potential"][:] = 5.0
    s["human_pos"][:] = torch.tensor([human_xy])
    s["human_goal"][:] = torch.tensor([[human_xy[0], human_xy[1] + 20.0]])
    s["human_vel"][:] = 0.0
    s["human_radius"][:] = 0.3
    s["pred_pos"][:] = 10.0
    s["pred_pos"][0, 0, 1] = torch.tensor([-0.5, 0.0])
    s["pred_mask"][:] = True
    out = env.step(TensorDict({"action": torch.tensor([[1.0, 0.0]])}, batch_size=[1]))["next"]
    torch.testing.assert_close(env.state["robot_pos"], torch.tensor([[0.25, 0.0]]))
    total = sum(out["reward_terms", k] for k in env.reward_fn.term_names)
    torch.testing.assert_close(total, out["reward"])
    return env, out


@pytest.mark.parametrize("timing, free, collision", [
    ("pre_move", -1.25, -10.0 - 1.25),
    ("post_move", -2.5, -10.0),  # done step: r_col only (the reference's next-episode start)
    ("auto", -2.5, -10.0),  # the predictor's own timing: post-move
])
def test_r_pred_timing_by_hand(timing, free, collision):
    env, out = _timing_step(timing, (2.0, 3.0))  # a visible human 3 m away: nothing else
    assert env.pred_timing == ("post_move" if timing == "auto" else timing)
    assert out["info", "outcome"].item() == Outcome.NOTHING and not out["done"].item()
    assert out["reward_terms", "r_pred"].item() == free
    assert out["reward"].item() == pytest.approx(free)
    _, out = _timing_step(timing, (0.5, 0.0))  # overlapping the pre-move robot: a collision
    assert out["info", "outcome"].item() == Outcome.COLLISION and out["done"].item()
    assert out["reward_terms", "r_col"].item() == -10.0
    assert out["reward_terms", "r_pred"].item() == pytest.approx(collision + 10.0)
    assert out["reward"].item() == pytest.approx(collision)


def test_r_pred_timing_auto_follows_the_predictor():
    assert CrowdNavEnv(1, num_humans=3, predictor="const_vel").pred_timing == "pre_move"
    assert CrowdNavEnv(1, num_humans=3, predictor="truth").pred_timing == "pre_move"
    assert CrowdNavEnv(1, num_humans=3).pred_timing == "pre_move"
    assert CrowdNavEnv(1, num_humans=3, predictor="gst").pred_timing == "post_move"
    pre = get_preset("tgrf", r_pred_timing="pre_move")
    assert CrowdNavEnv(1, num_humans=3, predictor="gst", reward=pre).pred_timing == "pre_move"
    post = get_preset("liu", r_pred_timing="post_move")
    assert CrowdNavEnv(1, num_humans=3, predictor="truth", reward=post).pred_timing == "post_move"


def test_gst_post_move_r_pred_in_rollout():
    """With GST (auto: post-move) the logged terms still sum to the reward, r_pred is 0 on done
    steps, and it equals r_pred of the moved robot against the fresh predictions otherwise."""
    env = CrowdNavEnv(4, num_humans=6, predictor="gst", reward="tgrf")
    td = env.reset()
    for _ in range(12):
        td.set("action", goal_seeking_action(td))
        nxt = env.step(td)["next"]
        terms = nxt["reward_terms"]
        torch.testing.assert_close(sum(terms[k] for k in env.reward_fn.term_names), nxt["reward"])
        want = r_pred(nxt["robot_pos"], nxt["pred_pos"], nxt["pred_mask"], r_col=-10.0)
        want = torch.where(nxt["done"][:, 0], torch.zeros_like(want), want)
        torch.testing.assert_close(terms["r_pred"][:, 0], want)
        td = nxt


# ---------------------------------------------------------------- spawn clearance (audit 1.11)
def _surface_gaps(s: dict) -> tuple[torch.Tensor, torch.Tensor]:
    """The reference's spawn check as surface gaps: each human's start against the robot's start
    and goal ``[B, N]``, and against the other humans' starts and goals ``[B, N, N]``."""
    p, g, r = s["human_pos"], s["human_goal"], s["human_radius"]
    robot = torch.stack([(p - s["robot_pos"][:, None]).norm(dim=-1),
                         (p - s["robot_goal"][:, None]).norm(dim=-1)]).amin(0) - r - 0.3
    hh = torch.stack([torch.cdist(p, p), torch.cdist(p, g)]).amin(0)
    hh = hh - r[:, :, None] - r[:, None, :]
    eye = torch.eye(p.shape[1], dtype=torch.bool)
    return robot, torch.where(eye, torch.full_like(hh, float("inf")), hh)


@pytest.mark.parametrize("reward, override, clearance", [
    ("tgrf", None, 0.5), ("liu_fork", None, 0.5), ("liu", None, 0.25), ("dsrnn", None, 0.25),
    ("tgrf", 0.25, 0.25), ("liu", 0.5, 0.5), ("liu", 0.0, 0.0),
])
def test_spawn_clearance_follows_the_reward(reward, override, clearance):
    kw = {} if override is None else {"spawn_clearance": override}
    env = CrowdNavEnv(64, reward=reward, **kw)
    assert env.cfg.spawn_clearance == clearance == env.cfg.effective_spawn_clearance
    env.reset()
    robot, hh = _surface_gaps({k: v.double() for k, v in env.state.items()})
    assert robot.min() >= clearance - 1e-5 and hh.min() >= clearance - 1e-5
    assert hh.min() < clearance + 0.05  # binding: some pair sits close to it
    assert CrowdNavEnv(1, reward=reward, config=env.cfg).cfg.spawn_clearance == clearance


@pytest.mark.parametrize("method,envs", [("constvel", 3), ("dsrnn", 1), ("gst", 2)])
def test_step_and_reset_is_torchrls_step_and_maybe_reset(method, envs):
    """The training loop's `CrowdNavEnv.step_and_reset` gives the (stepped, next root) pair
    of TorchRL's generic ``step_and_maybe_reset`` on the env with the recurrent-state primer,
    key for key and bit for bit, over partial and whole-batch resets (a 3 s time limit makes
    episodes end together)."""
    from crowdrl.train import RunSpec, make_actor_critic, make_env, with_recurrent_state

    spec = RunSpec(method=method, humans="sf", seed=2,
                   env_overrides={"num_humans": 5, "time_limit": 4.0})

    def run(fast: bool) -> list:
        torch.manual_seed(0)
        env = make_env(spec, envs)
        ac = make_actor_critic(spec, "small")
        wrapped = with_recurrent_state(env, ac)
        env.set_seed(spec.seed)
        td, out = wrapped.reset(), []
        for _ in range(30):
            td = ac.step(td)
            stepped, td = (env.step_and_reset(td, tuple(ac.recurrent_keys)) if fast
                           else wrapped.step_and_maybe_reset(td))
            out.append((stepped.clone(), td.clone()))
        return out

    resets = 0
    for (s1, r1), (s2, r2) in zip(run(False), run(True), strict=True):
        for a, b in ((s1, s2), (r1, r2)):
            assert set(a.keys(True, True)) == set(b.keys(True, True))
            for k in a.keys(True, True):
                assert a[k].dtype == b[k].dtype and torch.equal(a[k], b[k]), k
        resets += int(s1["next", "done"].sum())
    assert resets >= 2 * envs  # every env restarted at least twice
