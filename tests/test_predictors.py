"""Trajectory predictors in the env (none / const_vel / truth / gst), GST data, training, eval."""

import csv
import json

import pytest
import torch
from tensordict import TensorDict

from crowdrl.envs import CrowdNavEnv
from crowdrl.predict.accuracy import RESULT_KEYS, evaluate, record_test_episodes
from crowdrl.predict.base import (
    PRED_STEPS,
    ConstVelPredictor,
    make_predictor,
    seen_velocity_step,
)
from crowdrl.predict.collect import (
    WindowDataset,
    collect,
    compact_batch,
    load_data,
    save_data,
    split_envs,
    train_tensors,
)
from crowdrl.predict.gst import GST, GSTConfig
from crowdrl.predict.gst_io import read_gst_checkpoint, save_gst
from crowdrl.predict.gst_loss import gst_nll_loss, gst_position_error
from crowdrl.predict.gst_predictor import HUMAN_MODELS, gst_weights_path
from crowdrl.predict.train_gst import main as train_main
from crowdrl.predict.train_gst import parse_args
from crowdrl.sim import core
from crowdrl.sim.heuristics import goal_seeking_action

DT = 0.25


@pytest.fixture(autouse=True, scope="module")
def _single_thread(one_thread):
    yield


def _case_reset(env, cases):
    return env.reset(TensorDict({"case_id": torch.as_tensor(cases)}, batch_size=env.batch_size))


def _step(env, td, scale=0.5):
    td.set("action", goal_seeking_action(td) * scale)
    return env.step(td)["next"]


@pytest.fixture(scope="module")
def tiny_data(tmp_path_factory):
    """A tiny collected dataset (SF humans: the cheap model), shared by the training tests."""
    path = tmp_path_factory.mktemp("gstdata") / "gst_sf.pt"
    save_data(collect("sf", 4, 60, seed=0, progress=False), path)
    return path


# ------------------------------------------------------------------ predictors
def test_const_vel_exact_on_straight_lines():
    g = torch.Generator().manual_seed(0)
    p0, v = torch.randn(3, 1, 7, 2, generator=g), torch.randn(3, 1, 7, 2, generator=g)
    hist = p0 + v * DT * torch.arange(5.0).view(1, 5, 1, 1)
    vis = torch.ones(3, 5, 7, dtype=torch.bool)
    vis[0, 3, 2] = False  # not seen at t-1: predicted standing still
    vis[1, 4, 4] = False  # not seen now: no valid prediction
    td = ConstVelPredictor(dt=DT, velocity="latest")(
        TensorDict({"human_pos_history": hist, "human_visible_history": vis}, [3]))
    k = torch.arange(1, PRED_STEPS + 1.0).view(1, 1, -1, 1)
    expect = hist[:, -1, :, None] + k * DT * v[:, 0, :, None]
    expect[0, 2] = hist[0, -1, 2]
    assert torch.equal(td["pred_mask"], vis[:, -1])
    assert torch.allclose(td["pred_pos"][vis[:, -1]], expect[vis[:, -1]], atol=1e-5)


def test_const_vel_latest_hand_computed():
    """``velocity="latest"``: p_t + k (p_t - p_{t-1}); standing still if unseen at t-1."""
    hist = torch.tensor([[[[0.0, 0.0], [5.0, 5.0]]] * 3 + [[[1.0, 0.0], [5.0, 5.0]],
                                                            [[1.5, 1.0], [6.0, 5.0]]]])
    vis = torch.tensor([[[True, False]] * 4 + [[True, True]]])  # human 1 not seen at t-1
    td = ConstVelPredictor(velocity="latest")(
        TensorDict({"human_pos_history": hist, "human_visible_history": vis}, [1]))
    assert torch.allclose(td["pred_pos"][0, 0, :2], torch.tensor([[2.0, 2.0], [2.5, 3.0]]))
    assert torch.allclose(td["pred_pos"][0, 1], torch.tensor([6.0, 5.0]).expand(PRED_STEPS, 2))


def test_seen_velocity_step_reference_cases():
    """The reference's ``prev_human_pos`` velocity: at t the one stored at t-1 (true velocity if
    seen at t-1, else the last-seen one), zero after a reset; a respawn forgets it."""
    v = [torch.tensor([[[1.0, 0.0], [0.0, 2.0], [3.0, 3.0]]]) * (t + 1) for t in range(4)]
    seen_at = [[True, True, False], [True, False, False], [True, False, False],
               [True, True, True]]
    seen = torch.zeros(1, 3, 2)  # cleared on reset
    reads = []
    for t in range(4):
        prev, seen = seen_velocity_step(seen, v[t], torch.tensor([seen_at[t]]),
                                        torch.tensor([[False, False, t == 3]]))
        reads.append(prev[0])
    assert torch.equal(reads[0], torch.zeros(3, 2))  # first observation after reset
    assert torch.equal(reads[1][0], v[0][0, 0])  # seen at t-1: its velocity at t-1
    assert torch.equal(reads[3][0], v[2][0, 0])  # one step stale, not v[3]
    assert torch.equal(reads[3][1], v[0][0, 1])  # unseen at t-1, t-2: last seen at t-3
    assert torch.equal(reads[2][2], torch.zeros(2))  # never seen
    assert torch.equal(seen[0, 2], v[3][0, 2])  # seen now: stored for the next observation
    _, seen = seen_velocity_step(seen, v[3], torch.tensor([[False] * 3]),
                                 torch.tensor([[False, True, False]]))
    assert torch.equal(seen[0, 1], torch.zeros(2))  # respawned and unseen: forgotten


def test_const_vel_previous_hand_computed():
    """Default (reference) rule: p_t + k dt v_prev, for every human visible now."""
    hist = torch.zeros(1, 5, 3, 2)
    hist[0, -1] = torch.tensor([[1.0, 2.0], [0.0, 0.0], [4.0, 4.0]])
    vis = torch.ones(1, 5, 3, dtype=torch.bool)
    vis[0, -2, 1] = False  # unseen at t-1: its last-seen velocity still counts
    vis[0, -1, 2] = False  # unseen now: no prediction
    prev_vel = torch.tensor([[[0.4, 0.0], [0.0, -0.8], [1.0, 1.0]]])
    pred = ConstVelPredictor(dt=DT)
    assert pred.needs_velocity and "human_prev_velocity" in pred.in_keys
    td = pred(TensorDict({"human_pos_history": hist, "human_visible_history": vis,
                          "human_prev_velocity": prev_vel}, [1]))
    assert torch.allclose(td["pred_pos"][0, 0, [0, 4]], torch.tensor([[1.1, 2.0], [1.5, 2.0]]))
    assert torch.allclose(td["pred_pos"][0, 1, [0, 4]], torch.tensor([[0.0, -0.2], [0.0, -1.0]]))
    assert torch.equal(td["pred_mask"][0], torch.tensor([True, True, False]))
    assert not ConstVelPredictor(velocity="latest").needs_velocity


def test_const_vel_bad_velocity_option():
    for build in (lambda: ConstVelPredictor(velocity="current"),
                  lambda: make_predictor("const_vel", velocity="current"),
                  lambda: CrowdNavEnv(1, predictor="const_vel",
                                      predictor_options={"velocity": "current"})):
        with pytest.raises(ValueError, match=r"velocity='current' is not one of \('previous', "
                                             r"'latest'\)"):
            build()
    with pytest.raises(ValueError, match="predictor_options"):
        CrowdNavEnv(1, predictor=ConstVelPredictor(), predictor_options={"velocity": "latest"})


def _ramp_velocities(monkeypatch, speed=0.1):
    """Every human moves along +x at ``speed * (j + 1)`` on its move j -> j+1 (known, not
    constant, so a one-step lag shows)."""
    def fake(s, cfg):
        v = torch.zeros_like(s["human_pos"])
        v[..., 0] = speed * (s["step_count"][:, None].to(v.dtype) + 1)
        return v

    monkeypatch.setattr(core, "human_velocities", fake)


def test_env_const_vel_rules_end_to_end(monkeypatch):
    """The env's default const_vel lags the latest displacement by one step, as the reference:
    at observation t it extrapolates the velocity of the move t-2 -> t-1 (zero at t <= 1)."""
    _ramp_velocities(monkeypatch)
    kw = dict(humans="sf", phase="test", num_humans=3, sensor_range=100.0,
              random_goal_changing=False)
    envs = {rule: CrowdNavEnv(1, predictor="const_vel", predictor_options={"velocity": rule},
                              **kw) for rule in ("previous", "latest")}
    tds = {rule: _case_reset(env, [0]) for rule, env in envs.items()}
    k = torch.arange(1, PRED_STEPS + 1.0)
    positions = [tds["previous"]["human_pos"][0].clone()]
    for t in range(1, 5):
        for rule, env in envs.items():
            tds[rule].set("action", torch.zeros(1, 2))
            tds[rule] = env.step(tds[rule])["next"]
        td = tds["previous"]
        positions.append(td["human_pos"][0].clone())
        assert td["visible_masks"].all() and td["pred_mask"].all()
        assert torch.allclose(td["human_vel"][0, :, 0], torch.full((3,), 0.1 * t))
        speed = {"previous": 0.1 * (t - 1), "latest": 0.1 * t}
        for rule in envs:
            expect = positions[t][:, None].repeat(1, PRED_STEPS, 1)
            expect[..., 0] += k * DT * speed[rule]
            assert torch.allclose(tds[rule]["pred_pos"][0], expect, atol=1e-5), (rule, t)
        if t >= 2:  # the reference's p_t + k (p_{t-1} - p_{t-2})
            lag = positions[t - 1] - positions[t - 2]
            assert torch.allclose(td["pred_pos"][0, :, 0], positions[t] + lag, atol=1e-5)
    assert "human_prev_velocity" not in tds["latest"].keys()
    assert "seen_vel" in envs["previous"].state and "seen_vel" not in envs["latest"].state


def test_velocity_buffer_cleared_on_partial_reset(monkeypatch):
    _ramp_velocities(monkeypatch)
    env = CrowdNavEnv(2, humans="sf", predictor="const_vel", num_humans=3, sensor_range=100.0,
                      random_goal_changing=False)
    td = env.reset()
    for _ in range(3):
        td.set("action", torch.zeros(2, 2))
        td = env.step(td)["next"]
    assert torch.allclose(td["human_prev_velocity"][..., 0], torch.full((2, 3), 0.2))
    other = env.state["seen_vel"][1].clone()
    assert torch.allclose(other[:, 0], torch.full((3,), 0.3))
    out = env.reset(td.clone().set("_reset", torch.tensor([[True], [False]])))
    assert torch.equal(out["human_prev_velocity"][0], torch.zeros(3, 2))
    assert torch.equal(env.state["seen_vel"][0], torch.zeros(3, 2))  # velocity 0 at a spawn
    assert torch.equal(env.state["seen_vel"][1], other)
    out.set("action", torch.zeros(2, 2))
    nxt = env.step(out)["next"]
    assert torch.equal(nxt["human_prev_velocity"][0], torch.zeros(3, 2))  # first step: still
    assert torch.equal(nxt["human_prev_velocity"][1], other)
    saved = env.get_state()
    assert "seen_vel" in saved["state"]
    env.state["seen_vel"].zero_()
    env.set_state(saved)
    assert torch.equal(env.state["seen_vel"][1], nxt["human_vel"][1])


def test_truth_equals_realised_future_without_goal_changes():
    env = CrowdNavEnv(1, humans="orca", predictor="truth", phase="test",
                      random_goal_changing=False)
    td = _case_reset(env, [3])
    td = _step(env, td)
    pred, mask = td["pred_pos"][0], td["pred_mask"][0]
    real, radius = [], td["human_radius"][0].clone()
    for _ in range(PRED_STEPS):
        td = _step(env, td)
        real.append(td["human_pos"][0])
        assert torch.equal(td["human_radius"][0], radius)  # no respawn inside the horizon
    real = torch.stack(real, 1)  # [N, K, 2]
    assert mask.any()
    assert torch.allclose(pred[mask], real[mask], atol=1e-5)


@pytest.mark.parametrize("name", ["const_vel", "truth", "gst"])
def test_pred_mask_subset_of_visible(name):
    env = CrowdNavEnv(2, humans="orca", predictor=name, seed=1, sensor_range=3.0)
    td = env.reset()
    if name == "gst":  # GST needs t-1: nothing is predicted on an episode's first frame
        assert not td["pred_mask"].any()
    if name == "const_vel":  # no t-1 yet: visible humans are predicted standing still
        still = td["human_pos"][:, :, None].expand(-1, -1, PRED_STEPS, -1)
        assert torch.equal(td["pred_pos"][td["pred_mask"]], still[td["pred_mask"]])
    for _ in range(4):
        td = _step(env, td)
        assert td["pred_pos"].shape == (2, 20, PRED_STEPS, 2)
        assert not (td["pred_mask"] & ~td["visible_masks"]).any()
        assert td["spatial_edges"].shape == (2, 20, 12)


def test_make_predictor_none_gives_2d_edges():
    assert make_predictor("none") is None
    td = CrowdNavEnv(1, predictor="none").reset()
    assert td["spatial_edges"].shape[-1] == 2 and "pred_pos" not in td.keys()
    with pytest.raises(ValueError, match="unknown predictor"):
        make_predictor("kalman")


def test_history_cleared_on_partial_reset():
    env = CrowdNavEnv(2, humans="sf", predictor="const_vel", seed=0)
    td = env.reset()
    for _ in range(6):
        td = _step(env, td)
    before = td["human_visible_history"].clone()
    pos_before = td["human_pos_history"].clone()
    assert before[:, :-1].any()
    out = env.reset(td.clone().set("_reset", torch.tensor([[True], [False]])))
    hist = out["human_visible_history"]
    assert not hist[0, :-1].any()
    assert torch.equal(hist[0, -1], out["visible_masks"][0])
    still = out["human_pos"][0, :, None].expand(-1, PRED_STEPS, -1)
    mask = out["pred_mask"][0]
    assert torch.equal(out["pred_pos"][0][mask], still[mask])  # no velocity from the old episode
    assert torch.equal(hist[1], before[1])
    assert torch.equal(out["human_pos_history"][1], pos_before[1])


def test_spatial_edges_layout_matches_reference():
    """Per visible human, sorted by distance: current rel pos, then the 5 predicted rel pos."""
    env = CrowdNavEnv(2, humans="orca", predictor="truth", phase="test")
    td = _case_reset(env, [0, 1])
    for _ in range(2):
        td = _step(env, td)
    robot = td["robot_node"][:, :2]
    for b in range(2):
        vis = td["visible_masks"][b]
        ids = torch.nonzero(vis).squeeze(-1)
        rel = td["human_pos"][b, ids] - robot[b]
        ids = ids[torch.argsort(rel.norm(dim=-1), stable=True)]
        edges = td["spatial_edges"][b, :len(ids)]
        assert torch.allclose(edges[:, :2], td["human_pos"][b, ids] - robot[b], atol=1e-5)
        pred = td["pred_pos"][b, ids] - robot[b]  # [n, K, 2]
        assert torch.allclose(edges[:, 2:], pred.reshape(len(ids), 10), atol=1e-5)
        assert torch.all(td["spatial_edges"][b, len(ids):] == 15.0)


# ------------------------------------------------------------------ shipped GST
@pytest.mark.parametrize("humans", HUMAN_MODELS)
def test_shipped_gst_weights_load_safely(humans):
    path = gst_weights_path(humans)
    assert path.stat().st_size < 400_000
    raw = torch.load(path, map_location="cpu", weights_only=True)
    pred = make_predictor("gst", humans=humans)
    for k, v in pred.model.state_dict().items():
        assert torch.equal(v, raw["state_dict"][k]), k
    info = json.loads(path.with_suffix(".json").read_text())
    assert info["humans"] == humans and info["params"] == 67269
    assert {"best_val_nll", "val_ade", "val_fde"} <= set(info["results"])
    assert read_gst_checkpoint(path).meta["results"] == info["results"]


def test_gst_in_env_shapes_and_determinism():
    def run():
        env = CrowdNavEnv(2, humans="orca", predictor="gst", seed=3)
        td = env.reset()
        for _ in range(4):
            td = _step(env, td)
        return env, td

    env, td = run()
    _, td2 = run()
    assert td["pred_pos"].shape == (2, 20, PRED_STEPS, 2) and td["pred_mask"].any()
    assert torch.equal(td["pred_pos"], td2["pred_pos"])
    again = env.predictor(TensorDict({k: td[k] for k in ("human_pos_history",
                                                          "human_visible_history")}, [2]))
    assert torch.equal(again["pred_pos"][td["pred_mask"]], td["pred_pos"][td["pred_mask"]])
    assert not env.predictor.model.training


def test_gst_missing_or_wrong_weights_fail_clearly(tmp_path):
    with pytest.raises(FileNotFoundError, match="GST weights not found"):
        make_predictor("gst", weights=str(tmp_path / "missing.pt"))
    bare = GST(GSTConfig(d_model=32, n_heads=4)).state_dict()
    torch.save(bare, tmp_path / "small.pt")
    with pytest.raises(ValueError, match="shape"):
        make_predictor("gst", weights=str(tmp_path / "small.pt"))
    save_gst(GST(GSTConfig(obs_len=8)), tmp_path / "obs8.pt")
    with pytest.raises(ValueError, match="predict 5 steps from 8"):
        make_predictor("gst", weights=str(tmp_path / "obs8.pt"))


# ------------------------------------------------------------------ data
def test_windows_stay_inside_episodes(tiny_data):
    data = load_data(tiny_data)
    assert data["pos"].shape == (4, 61, 20, 2)
    train, val = split_envs(4)
    assert train.tolist() == [0, 1, 2] and val.tolist() == [3]
    ds = WindowDataset(data, train)
    assert len(ds) > 0
    w = ds.windows(ds.env, ds.start)
    ep = ds.episode[ds.env[:, None], ds.start[:, None] + torch.arange(10)]
    own = ep[:, 4:5]
    assert not (w.visible & (ep != own)[..., None]).any()
    assert torch.all(ep[:, 3:] == own)  # t-1, t and the whole future in one episode
    b = train_tensors(w)
    assert b.target[b.loss_mask].norm(dim=-1).max() < 1.0  # no displacement crosses a respawn
    assert b.disp.norm(dim=-1).max() < 1.0
    # targets stop at a random goal change ("mask", default); "keep" trains on them
    changed = w.goal_change[:, 5:].cumsum(1).transpose(1, 2) > 0  # [W, N, K]
    assert changed.any() and not (b.loss_mask & changed).any()
    kept = train_tensors(w, goal_changes="keep")
    assert (kept.loss_mask & changed).any() and not (b.loss_mask & ~kept.loss_mask).any()


def test_compaction_is_exact(tiny_data):
    ds = WindowDataset(load_data(tiny_data))
    idx = torch.arange(min(len(ds), 32))
    full = train_tensors(ds.windows(ds.env[idx], ds.start[idx]))
    small = compact_batch(full)
    assert small.disp.shape[2] <= full.disp.shape[2]
    torch.manual_seed(0)
    model = GST().eval()
    with torch.no_grad():
        a = gst_nll_loss(model(full.disp, full.rel)[0], full.target, full.loss_mask)
        b = gst_nll_loss(model(small.disp, small.rel)[0], small.target, small.loss_mask)
    assert torch.allclose(a, b, atol=1e-5)


def test_eval_windows_match_env_history():
    """The evaluation gives the predictors exactly the env's history buffers."""
    from crowdrl.predict.accuracy import case_speed
    from crowdrl.predict.collect import dodging_action

    cases = torch.tensor([5])
    data = record_test_episodes("sf", cases, max_steps=12)
    ds = WindowDataset(data, keep=lambda w: torch.ones(w.pos.shape[0], dtype=torch.bool))
    env = CrowdNavEnv(1, humans="sf", predictor="const_vel", phase="test")
    td = _case_reset(env, cases)
    speed = case_speed(cases)
    hist = {}
    for t in range(12):
        hist[t] = (td["human_pos_history"][0].clone(), td["human_visible_history"][0].clone(),
                   td["human_prev_velocity"][0].clone())
        td.set("action", dodging_action(td, speed))
        td = env.step(td)["next"]
    checked = 0
    for e, s in zip(ds.env.tolist(), ds.start.tolist(), strict=True):
        t = s + 4 - 3  # frame index of "now" (the data are left-padded by 3 frames)
        if t not in hist:
            continue
        w = ds.windows(torch.tensor([e]), torch.tensor([s]))
        pos, vis, prev_vel = hist[t]
        assert torch.equal(w.visible[0, :5], vis)
        assert torch.allclose(w.pos[0, :5][vis], pos[vis])
        assert torch.allclose(data["prev_vel"][e, s + 1], prev_vel)
        checked += 1
    assert checked >= 4


# ------------------------------------------------------------------ training / evaluation
def _train_args(data, tmp, name, *extra):
    return ["humans=sf", f"data={data}", f"out={tmp / name}.pt", f"run_dir={tmp / name}",
            "batch_size=16", "max_batches=4", "progress=false", *extra]


def _log(tmp, name):
    with (tmp / name / "log.csv").open() as f:
        return list(csv.DictReader(f))


def test_train_gst_loss_decreases(tiny_data, tmp_path):
    info = train_main(_train_args(tiny_data, tmp_path, "a", "epochs=3"))
    rows = _log(tmp_path, "a")
    assert [int(r["epoch"]) for r in rows] == [1, 2, 3]
    assert float(rows[-1]["train_loss"]) < float(rows[0]["train_loss"])
    assert float(rows[-1]["val_nll"]) < float(rows[0]["val_nll"])
    assert set(rows[0]) == {"epoch", "train_loss", "val_nll", "val_pos", "val_ade", "val_fde",
                            "lr", "seconds"}
    sidecar = json.loads((tmp_path / "a.json").read_text())
    assert sidecar == info and sidecar["data"]["windows_train"] > 0
    assert read_gst_checkpoint(tmp_path / "a.pt").meta["training"]["epochs"] == 3


def test_train_gst_fine_tunes_with_position_error(tiny_data, tmp_path):
    """``init=`` starts from saved weights (recorded in the sidecar) and ``pos_weight=`` adds the
    position error (here squared), which then falls from the starting weights' value."""
    train_main(_train_args(tiny_data, tmp_path, "base", "epochs=2"))
    start = _log(tmp_path, "base")[-1]
    info = train_main(_train_args(tiny_data, tmp_path, "ft", "epochs=2", "pos_weight=10",
                                  "pos_loss=mse", f"init={tmp_path / 'base.pt'}", "lr=3e-4"))
    rows = _log(tmp_path, "ft")
    assert float(rows[-1]["val_pos"]) < float(start["val_pos"])
    assert info["training"]["pos_weight"] == 10 and info["training"]["init"].endswith("base.pt")
    assert info["init_from"]["training"]["epochs"] == 2
    with pytest.raises(ValueError, match="pos_weight"):
        train_main(_train_args(tiny_data, tmp_path, "bad", "pos_weight=-1"))
    with pytest.raises(ValueError, match="pos_loss"):
        train_main(_train_args(tiny_data, tmp_path, "bad", "pos_loss=huber"))
    with pytest.raises(ValueError, match="no such weight file"):
        train_main(_train_args(tiny_data, tmp_path, "bad", "init=/nonexistent.pt"))


def test_gst_position_error_closed_form():
    """Two steps of displacement error (0.1, 0) and (0.1, 0): positions off by 0.1 then 0.2."""
    params = torch.zeros(1, 1, 2, 5)
    params[..., 2:4] = 1.0
    target = torch.full((1, 1, 2, 2), 0.0)
    target[..., 0] = -0.1
    mask = torch.ones(1, 1, 2, dtype=torch.bool)
    assert torch.allclose(gst_position_error(params, target, mask, squared=True),
                          torch.tensor(0.025))
    assert torch.allclose(gst_position_error(params, target, mask), torch.tensor(0.15))
    mask[..., 0] = False  # a position needs every displacement before it: nothing counts
    assert gst_position_error(params, target, mask) == 0


def test_train_gst_resumes(tiny_data, tmp_path):
    train_main(_train_args(tiny_data, tmp_path, "full", "epochs=2"))
    part = train_main(_train_args(tiny_data, tmp_path, "cut", "epochs=2", "stop_after=1"))
    assert part["epochs_done"] == 1 and len(_log(tmp_path, "cut")) == 1
    train_main(_train_args(tiny_data, tmp_path, "cut", "epochs=2"))
    a = read_gst_checkpoint(tmp_path / "full.pt").state_dict
    b = read_gst_checkpoint(tmp_path / "cut.pt").state_dict
    assert all(torch.equal(a[k], b[k]) for k in a)
    la, lb = _log(tmp_path, "full"), _log(tmp_path, "cut")
    assert [r["val_nll"] for r in la] == [r["val_nll"] for r in lb]
    with pytest.raises(ValueError, match="different config"):
        train_main(_train_args(tiny_data, tmp_path, "cut", "epochs=2", "seed=1"))
    other = save_data(collect("sf", 4, 30, seed=1, progress=False), tmp_path / "other.pt")
    with pytest.raises(ValueError, match="different data"):
        train_main(_train_args(other, tmp_path, "cut", "epochs=2"))


def test_train_gst_args():
    cfg = parse_args(["humans=sf", "epochs=3", "progress=false"])
    assert (cfg.humans, cfg.epochs, cfg.progress) == ("sf", 3, False)
    with pytest.raises(ValueError, match="unknown key"):
        parse_args(["epoch=3"])
    with pytest.raises(ValueError, match="key=value"):
        parse_args(["--humans", "sf"])


def test_evaluate_keys():
    res = evaluate("orca", 2, max_steps=25, progress=False)
    assert set(RESULT_KEYS) <= set(res)
    assert res["episodes"] == 2 and res["windows"] > 0 and res["humans"] == "orca"
    for name in ("const_vel", "const_vel_latest", "gst"):
        assert res[name]["ade"] > 0 and res[name]["fde"] >= 0
        assert set(res["steady"][name]) == {"ade", "fde"}
    assert (res["const_vel"]["velocity"], res["const_vel_latest"]["velocity"]) == ("previous",
                                                                                   "latest")
    assert res["const_vel"]["ade"] != res["const_vel_latest"]["ade"]
    assert res["gst"]["val_nll"] is not None
    for key in ("paired", "paired_latest"):
        assert set(res[key]["ade"]) == {"mean", "ci95", "gst_better"}
