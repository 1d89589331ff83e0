"""The gymnasium adapter as a registered env (render modes, RecordVideo, outcome names) and the
SB3-style ``predict`` on single and ``gymnasium.vector`` observations (issue #32, 4-5)."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from crowdrl.policy import load

NAMES = {"nothing", "danger", "goal", "collision", "timeout"}


@pytest.fixture(scope="module")
def policy():
    return load("pretrained:constvel-tgrf-orca")


def _episode(env, act, case: int) -> tuple[int, str]:
    obs, info = env.reset(options={"case_id": case})
    steps, done = 0, False
    while not done:
        obs, _, term, trunc, info = env.step(act(obs))
        steps, done = steps + 1, term or trunc
    return steps, info["outcome"]


def test_make_gym_env_is_wrapped_as_gymnasium_make_does(policy):
    env = policy.make_gym_env(render_mode="rgb_array")
    assert env.spec.id == "crowdrl/CrowdNav-v0" and env.spec.max_episode_steps == 200
    assert isinstance(env, gym.wrappers.TimeLimit) and env.render_mode == "rgb_array"
    obs, info = env.reset(options={"case_id": 0})
    assert info["outcome"] == "nothing" and info["outcome_code"] == 0 and info["case_id"] == 0
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    assert frame.std() > 0  # something is drawn
    with pytest.raises(ValueError, match="render_mode='video' is not one of"):
        policy.make_gym_env(render_mode="video")


def test_record_video_writes_a_video(policy, tmp_path: Path):
    pytest.importorskip("moviepy")  # gymnasium's RecordVideo needs it (the dev extra has it)
    folder = tmp_path / "videos"
    env = gym.wrappers.RecordVideo(policy.make_gym_env(render_mode="rgb_array"),
                                   str(folder), episode_trigger=lambda e: e == 0,
                                   video_length=6)
    obs, _ = env.reset(options={"case_id": 0})
    state = None
    for _ in range(6):
        action, state = policy.predict(obs, state)
        obs, *_ = env.step(action)
    env.close()
    videos = list(folder.glob("*.mp4"))
    assert len(videos) == 1 and videos[0].stat().st_size > 1000


def test_human_mode_draws_a_window_figure(policy):
    env = policy.make_gym_env(render_mode="human")
    env.reset(options={"case_id": 1})
    env.step(np.zeros(2, dtype=np.float32))
    viewer = env.unwrapped._viewer
    assert viewer is not None and len(viewer.ax.patches) > 5  # robot, humans, goal circle
    assert env.render() is None
    env.close()
    assert env.unwrapped._viewer is None


def test_outcome_names_and_successive_test_cases(policy):
    env = policy.make_gym_env()
    steps, outcome = _episode(env, policy.gym_actor(), 0)
    assert outcome in NAMES - {"nothing", "danger"}
    _, info = env.reset()  # no case_id: the next case of the test phase
    assert info["case_id"] == 0
    _, info = env.reset()
    assert info["case_id"] == 1


def test_predict_is_the_gym_actor_and_carries_state(policy):
    env = policy.make_gym_env()
    actor = policy.gym_actor()
    obs, _ = env.reset(options={"case_id": 2})
    state = None
    for _ in range(15):
        action, state = policy.predict(obs, state, episode_start=np.array([False]))
        np.testing.assert_allclose(action, actor(obs), atol=1e-6)
        assert action.shape == (2,)
        obs, *_ = env.step(action)
    assert set(state) == set(policy.ac.recurrent_keys)
    sampled, _ = policy.predict(obs, state, deterministic=False)
    assert not np.allclose(sampled, policy.predict(obs, state)[0])


def test_vector_env_with_predict_runs_the_single_env_episodes(policy):
    """Sub-env i runs test cases i, i + n, ...; predict with SB3's episode_start gives each the
    episode of the single env."""
    single = policy.make_gym_env()
    want = {c: _episode(single, policy.gym_actor(), c) for c in (0, 1)}
    venv = policy.make_gym_vector_env(2)
    obs, info = venv.reset()
    assert list(info["case_id"]) == [0, 1]
    state, starts = None, np.ones(2, dtype=bool)
    steps, got = np.zeros(2, dtype=int), {}
    while len(got) < 2:
        action, state = policy.predict(obs, state, episode_start=starts)
        assert action.shape == (2, 2)
        obs, _, term, trunc, info = venv.step(action)
        steps += 1
        starts = term | trunc
        for i in np.nonzero(starts)[0]:
            got.setdefault(i, (int(steps[i]), info["final_info"]["outcome"][i]))
            steps[i] = 0
    venv.close()
    assert got == want
