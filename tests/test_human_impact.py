"""What the robot costs the humans: the paired robot-free rollout of ``crowdrl.evaluate``."""

import json
import math

import pytest
import torch

import crowdrl.evaluate as ev
from crowdrl import metrics as M
from crowdrl.baselines import OrcaRobotPolicy
from crowdrl.envs import CrowdNavEnv


def test_human_costs_by_hand():
    # steps 10, dt 0.5 (end 5 s): both arrive; only with the robot; only without; neither
    first_with = torch.tensor([[4, 6, 0, 0]])
    first_alone = torch.tensor([[2, 0, 6, 0]])
    path_with = torch.tensor([[1.0, 2.0, 3.0, 4.0]])
    path_alone = torch.tensor([[1.5, 2.0, 1.0, 4.0]])
    delay, extra = M.human_costs(first_with, first_alone, torch.tensor([10]), path_with,
                                 path_alone, 0.5)
    assert delay[0, :3].tolist() == [1.0, 3.0 - 5.0, 5.0 - 3.0] and math.isnan(delay[0, 3])
    assert extra[0].tolist() == [-0.5, 0.0, 2.0, 0.0]
    ep = M.human_episode_costs(delay, extra, torch.tensor([[0.1, 0.2, 0.3, 0.6]]))
    assert ep["human_delay"].item() == pytest.approx(1.0 / 3.0)
    assert ep["human_delay_max"].item() == 2.0 and ep["human_delay_n"].item() == 3
    assert ep["human_extra_path"].item() == pytest.approx(0.375)
    assert ep["human_closest"].item() == pytest.approx(0.3)
    none = M.human_episode_costs(torch.full((1, 2), math.nan), torch.zeros(1, 2),
                                 torch.zeros(1, 2))
    assert math.isnan(none["human_delay"].item()) and math.isnan(none["human_delay_max"].item())
    assert none["human_delay_n"].item() == 0


def _spy(monkeypatch) -> list:
    """Record the per-human ``(delay, extra path)`` the evaluation computes."""
    seen: list = []

    def spy(*args, **kwargs):
        out = M.human_costs(*args, **kwargs)
        seen.append(out)
        return out

    monkeypatch.setattr(ev, "human_costs", spy)
    return seen


def test_invisible_robot_costs_nothing(monkeypatch, tmp_path):
    """The paper's invisible robot: the humans' rollout is the robot-free one, bit for bit."""
    seen = _spy(monkeypatch)

    def make_env(n):
        return CrowdNavEnv(n, phase="test", compute_intrusion=True)

    res = ev.evaluate(OrcaRobotPolicy(make_env(1).cfg), make_env, num_cases=6, batch_size=3,
                      progress=False)  # batch 3 < 6 cases: slots are reset mid-evaluation
    delay = torch.cat([d.flatten() for d, _ in seen])
    extra = torch.cat([e.flatten() for _, e in seen])
    counted = delay[~delay.isnan()]
    assert counted.numel() > 0 and extra.numel() == 6 * 20
    assert (counted == 0).all() and (extra == 0).all()
    df = res.episodes
    assert (df["human_extra_path"] == 0).all()
    assert (df["human_closest"] >= df["min_dist"]).all()  # mean over humans >= the smallest
    hum = res.summary["humans"]
    assert hum["delay"]["mean"] == 0.0 and hum["extra_path"]["mean"] == 0.0
    assert hum["closest"]["n"] == 6 and hum["closest"]["ci"][0] < hum["closest"]["ci"][1]
    res.write(tmp_path)
    s = json.loads((tmp_path / "eval.json").read_text())
    assert s["humans"] == hum and "humans" in s["metrics"]
    assert set(M.HUMAN_COLUMNS.values()) <= set(s["episode_columns"])


def _to_centre(td):
    """A holonomic robot that walks to the arena's centre and stands there."""
    td.set("action", -4.0 * td.get("robot_pos"))
    return td


def test_visible_robot_in_the_way_delays_the_humans(monkeypatch):
    """A visible robot standing in the middle of circle crossing: the humans go around it."""
    seen = _spy(monkeypatch)

    def make_env(n):
        return CrowdNavEnv(n, phase="test", robot_visible=True, time_limit=25.0, num_humans=10)

    res = ev.evaluate(_to_centre, make_env, num_cases=4, batch_size=4, progress=False)
    df = res.episodes
    assert (df["outcome"] == 4).all()  # it stands there until the time limit
    assert (df["human_delay_max"] > 0).all()
    assert res.summary["humans"]["delay"]["mean"] > 0
    extra = torch.cat([e.flatten() for _, e in seen])
    assert (extra != 0).any()
