"""PPO training loop: smoke run, resume equivalence, bad input."""

import csv
import math

import pytest
import torch

from crowdrl.machine import cpu_model
from crowdrl.train import RunSpec, TrainConfig, preset, train

SMALL_ENV = {"num_humans": 5}


def _spec(method="constvel", **kw):
    return RunSpec(method=method, humans="sf", reward="tgrf", seed=3, env_overrides=SMALL_ENV,
                   **kw)


def _cfg(**kw):
    base = dict(total_env_steps=4 * 6 * 4, num_envs=4, rollout_len=6, epochs=2, minibatches=2,
                net_size="small", checkpoint_every=1, log_every=1, eval_every=0,
                progress=False, lr=1e-3)
    base.update(kw)
    return TrainConfig(**base)


def _rows(path):
    with open(path) as f:
        return list(csv.DictReader(f))


@pytest.mark.parametrize("method", ["constvel", "dsrnn"])
def test_ppo_smoke_loss_finite_and_parameters_change(tmp_path, method):
    from crowdrl.policy import load

    res = train(_spec(method), _cfg(total_env_steps=4 * 6 * 2), tmp_path / "run")
    rows = _rows(tmp_path / "run" / "progress.csv")
    assert len(rows) == 2
    for r in rows:
        assert torch.isfinite(torch.tensor(float(r["loss_critic"])))
        assert torch.isfinite(torch.tensor(float(r["loss_objective"])))
    assert res.frames == 48
    pol = load(tmp_path / "run")
    td = pol.make_env(2).reset()
    assert pol(td).shape == (2, 2)
    # an env whose observation does not fit (no predictions for a const vel policy, or the
    # reverse for DS-RNN): an error naming both layouts, not a matmul shape error
    other = pol.make_env(2, method="nopred" if method == "constvel" else "constvel").reset()
    with pytest.raises(ValueError, match=r"spatial_edges is \[5 humans, (2|12)\] but this policy"):
        pol(other)
    saved = torch.load(tmp_path / "run" / "model.pt", weights_only=True)["model"]
    from crowdrl.train import make_actor_critic, make_env

    torch.manual_seed(3)
    make_env(_spec(method), 1)  # as train does: the env first, then the network
    init = make_actor_critic(_spec(method), "small").state_dict()
    changed = [k for k in saved if not torch.equal(saved[k], init[k])]
    assert changed, "no parameter changed during training"


def test_resume_reproduces_uninterrupted_run(tmp_path):
    full = tmp_path / "full"
    train(_spec(), _cfg(), full)
    part = tmp_path / "part"
    first = train(_spec(), _cfg(total_env_steps=4 * 6 * 2), part, commit="aaa")  # 2 updates
    cpu = cpu_model()
    assert first.parts == [{"from_update": 0, "commit": "aaa", "cpu": cpu}]
    # a crashed run: the final model is missing, the checkpoint is there
    (part / "model.pt").unlink()
    res = train(_spec(), _cfg(), part, commit="bbb")  # resumes from update 2, other code
    assert res.parts == [{"from_update": 0, "commit": "aaa", "cpu": cpu},
                         {"from_update": 2, "commit": "bbb", "cpu": cpu}]
    again = train(_spec(), _cfg(), part, commit="ccc")  # nothing left to train: no new part
    assert again.parts == res.parts
    a = torch.load(full / "model.pt", weights_only=True)["model"]
    b = torch.load(part / "model.pt", weights_only=True)["model"]
    for k in a:
        assert torch.equal(a[k], b[k]), k
    ra, rb = _rows(full / "progress.csv"), _rows(part / "progress.csv")
    assert [r["update"] for r in rb] == ["1", "2", "3", "4"]
    for x, y in zip(ra, rb, strict=True):
        for key in ("loss_critic", "episode_return", "SR", "frames"):
            assert x.get(key) == y.get(key)


def test_training_parts_of_a_checkpoint_without_records():
    from crowdrl.train import training_parts

    cpu = cpu_model()
    assert "(" in cpu  # the vector ISA is named: CPUs of one model name differ in it
    assert training_parts(None, 0, "x") == [{"from_update": 0, "commit": "x", "cpu": cpu}]
    assert training_parts({"update": 67}, 67, "y") == [{"from_update": 0, "commit": None},
                                                        {"from_update": 67, "commit": "y",
                                                         "cpu": cpu}]


def test_an_attempt_cut_before_its_first_checkpoint_starts_over(tmp_path):
    """A run folder with rows logged by an attempt that left no checkpoint (a machine shut down
    early): the new attempt starts at update 0 and its progress.csv holds its own rows once."""
    full = tmp_path / "full"
    train(_spec(), _cfg(), full)
    cut = tmp_path / "cut"
    cut.mkdir()
    rows = (full / "progress.csv").read_text().splitlines()
    (cut / "progress.csv").write_text("\n".join(rows[:3]) + "\n")  # 2 rows, no checkpoint
    train(_spec(), _cfg(), cut)
    got, want = _rows(cut / "progress.csv"), _rows(full / "progress.csv")
    assert [r["update"] for r in got] == [r["update"] for r in want] == ["1", "2", "3", "4"]
    assert [r["loss_critic"] for r in got] == [r["loss_critic"] for r in want]


def test_resume_with_different_config_is_refused(tmp_path):
    train(_spec(), _cfg(total_env_steps=24), tmp_path / "r")
    with pytest.raises(ValueError, match="train.lr"):
        train(_spec(), _cfg(total_env_steps=48, lr=5e-4), tmp_path / "r")
    with pytest.raises(ValueError, match="net_size"):
        train(_spec(), _cfg(total_env_steps=48, net_size="paper"), tmp_path / "r")
    with pytest.raises(ValueError, match="reward"):
        spec = _spec()
        spec.reward = "liu"
        train(spec, _cfg(total_env_steps=48), tmp_path / "r")


def test_bad_training_input():
    with pytest.raises(ValueError, match="rollout_len"):
        TrainConfig(rollout_len=0).validate()
    with pytest.raises(ValueError, match="minibatches"):
        TrainConfig(num_envs=2, minibatches=4).validate()
    with pytest.raises(ValueError, match="unknown method"):
        train(RunSpec(method="foo"), _cfg(), "/nonexistent/never-created")
    with pytest.raises(ValueError, match="unknown training preset"):
        preset("huge")
    with pytest.raises(ValueError, match="timeout"):
        TrainConfig(timeout="sometimes").validate()


def test_bootstrap_timeout_option_runs(tmp_path):
    res = train(_spec(), _cfg(total_env_steps=24, timeout="bootstrap"), tmp_path / "b")
    assert res.updates == 1


def test_no_pred_method_zeroes_r_pred(tmp_path, capsys):
    train(_spec("nopred"), _cfg(total_env_steps=24), tmp_path / "n")
    cap = capsys.readouterr()
    assert cap.err.count("r_pred of reward 'tgrf' is zeroed") == 1 and "zeroed" not in cap.out
    rows = _rows(tmp_path / "n" / "progress.csv")
    vals = [float(r["r_pred_per_step"]) for r in rows]
    assert all(v == 0.0 or math.isnan(v) for v in vals)  # NaN: no episode finished yet


def test_rollout_carries_the_recurrent_state():
    """The hidden state fed at step t is the one the policy produced at t-1 (zeros only at
    episode starts), so the rollout and the sequence-mode update see the same network."""
    from crowdrl.train import (
        EpisodeStats,
        make_actor_critic,
        make_env,
        rollout,
        with_recurrent_state,
    )

    spec, cfg = _spec(), _cfg(rollout_len=5)
    env = make_env(spec, cfg.num_envs)
    ac = make_actor_critic(spec, "small")
    stats = EpisodeStats(cfg.num_envs, env.reward_fn.term_names, torch.device("cpu"))
    collect_env = with_recurrent_state(env, ac)
    td = collect_env.reset()
    batch, _, _ = rollout(collect_env, ac, td, cfg, stats)
    h = batch["recurrent_state", "h_node"]  # [B, T, H]: the state fed at each step
    assert torch.all(h[:, 0] == 0)
    later = ~batch["is_init"][:, 1:, 0]
    assert later.any()
    assert torch.all(h[:, 1:][later].abs().sum(-1) > 0)
    # sequence-mode log-probs of the stored actions equal the rollout's
    with torch.no_grad():
        dist = ac.actor.get_dist(batch.clone())
    lp = dist.log_prob(batch["action"])
    assert torch.allclose(lp, batch["action_log_prob"], atol=1e-4)


def test_progress_csv_stays_aligned_when_columns_appear(tmp_path):
    from crowdrl.io import append_csv as _append_csv
    from crowdrl.io import truncate_csv as _truncate_csv

    path = tmp_path / "p.csv"
    _append_csv(path, {"update": 1, "loss": 0.5})
    _append_csv(path, {"update": 2, "loss": 0.4, "SR": 0.1})
    _append_csv(path, {"update": 3, "loss": 0.3, "SR": 0.2})
    rows = _rows(path)
    assert [r["SR"] for r in rows] == ["", "0.1", "0.2"]
    assert all(None not in r for r in rows)
    _truncate_csv(path, 2)
    assert [r["update"] for r in _rows(path)] == ["1", "2"]


def test_evaluate_cli_on_a_run_and_a_checkpoint_file(tmp_path, capsys):
    """``python -m crowdrl.evaluate``: a run dir and a kept checkpoint file give the same
    deterministic result; it writes eval.json and refuses to replace it silently."""
    import json
    import math

    from crowdrl.evaluate_cli import main

    train(_spec(), _cfg(total_env_steps=4 * 6 * 2), tmp_path / "run")
    ckpt = tmp_path / "kept.pt"
    ckpt.write_bytes((tmp_path / "run" / "checkpoints" / "last.pt").read_bytes())
    out = tmp_path / "ev"
    a = main([str(tmp_path / "run"), "--cases", "6", "--batch", "3", "--out", str(out),
              "--no-progress"])
    assert json.loads((out / "eval.json").read_text())["num_cases"] == 6
    assert len((out / "episodes.csv").read_text().splitlines()) == 7  # header + 6 cases
    b = main([str(ckpt), "--cases", "6", "--batch", "3", "--no-progress"])
    for k in ("SR", "CR", "TR", "NT", "PL", "ITR"):
        assert a[k] == b[k] or (math.isnan(a[k]) and math.isnan(b[k]))
    with pytest.raises(SystemExit):  # eval.json exists
        main([str(tmp_path / "run"), "--cases", "6", "--out", str(out), "--no-progress"])
    assert "--overwrite" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main([str(tmp_path / "missing"), "--no-progress"])
    (tmp_path / "junk.pt").write_bytes(b"")
    capsys.readouterr()
    with pytest.raises(SystemExit) as exc:
        main([str(tmp_path / "junk.pt"), "--no-progress"])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "junk.pt is unreadable" in err


def test_series_updates_closed_forms():
    from crowdrl.train import series_updates

    # the paper preset: every 2000 updates of 480 env-steps over 1e7 steps -> 10 + the final
    paper = preset("paper")
    assert paper.num_updates == 20834
    assert paper.series_updates == (*range(2000, 20001, 2000), 20834)
    # the cpu preset: 11 evenly spaced over ceil(2e6 / 3840) = 521 updates (cpu_v1: 4e6, 1042)
    cpu = preset("cpu")
    assert cpu.series_updates == tuple(round(i * 521 / 11) for i in range(1, 12))
    assert cpu.series_updates[-1] == 521 and len(cpu.series_updates) == 11
    assert preset("cpu_v1").series_updates[-1] == 1042
    assert series_updates(3, n=3) == (1, 2, 3)
    assert series_updates(2, n=3) == (1, 2)  # never more copies than updates
    assert series_updates(5, every=2) == (2, 4, 5)
    assert series_updates(5) == ()
    with pytest.raises(ValueError, match="not both"):
        TrainConfig(checkpoint_series=3, checkpoint_series_every=2).validate()
    with pytest.raises(ValueError, match="checkpoint_series"):
        TrainConfig(checkpoint_series=-1).validate()
    # cpu8m: the cpu preset at 8 M env-steps (2084 updates), its 11 plus the 2 M-step update,
    # the cpu preset's own final update (521: 2,000,640 env-steps), with the lr schedule's end
    long = preset("cpu8m")
    assert long.num_updates == 2084 and long.lr_schedule == "linear"
    assert long.series_updates == tuple(sorted({round(i * 2084 / 11) for i in range(1, 12)}
                                               | {521}))
    assert series_updates(10, n=2, extra=(3,)) == (3, 5, 10)
    assert series_updates(10, extra=(4,)) == (4,)
    with pytest.raises(ValueError, match="checkpoint_series_at"):
        TrainConfig(checkpoint_series_at=-1).validate()


def test_checkpoint_series_keeps_copies(tmp_path):
    from crowdrl.train import series_path

    res = train(_spec(), _cfg(checkpoint_series=2, checkpoint_every=10), tmp_path)
    assert res.updates == 4
    kept = sorted(p.name for p in (tmp_path / "checkpoints").glob("u*.pt"))
    assert kept == ["u000002.pt", "u000004.pt"]
    final = torch.load(tmp_path / "model.pt", weights_only=True)["model"]
    last = torch.load(series_path(tmp_path, 4), weights_only=True)
    assert last["update"] == 4
    assert all(torch.equal(final[k], last["model"][k]) for k in final)
    mid = torch.load(series_path(tmp_path, 2), weights_only=True)
    assert mid["update"] == 2
    assert any(not torch.equal(final[k], mid["model"][k]) for k in final)


@pytest.mark.parametrize("humans,weights", [("sf", "orca"), ("sf", "sf"), ("orca", "orca")])
def test_gst_weights_option_loads_that_file(humans, weights):
    """method.gst_weights picks the shipped file whatever the human model (the reference ran its
    ORCA-trained GST on SF humans too); the default is orca."""
    from crowdrl.predict.gst_io import load_gst
    from crowdrl.predict.gst_predictor import gst_weights_path
    from crowdrl.train import make_env

    opts = {} if weights == "orca" and humans == "orca" else {"gst_weights": weights}
    env = make_env(RunSpec(method="gst", humans=humans, method_options=opts), 1)
    got = env.predictor.model.state_dict()
    want = load_gst(gst_weights_path(weights), "cpu").state_dict()
    assert got.keys() == want.keys() and all(torch.equal(got[k], want[k]) for k in got)
    other = load_gst(gst_weights_path("sf" if weights == "orca" else "orca"), "cpu").state_dict()
    assert any(not torch.equal(got[k], other[k]) for k in got)


def test_velocity_option_reaches_the_predictor():
    from crowdrl.train import make_env

    assert make_env(RunSpec(method="constvel"), 1).predictor.velocity == "previous"
    env = make_env(RunSpec(method="constvel", method_options={"velocity": "latest"}), 1)
    assert env.predictor.velocity == "latest" and "seen_vel" not in env.state


def _rollout_batch(method: str, **cfg_kw):
    from crowdrl.train import EpisodeStats, make_actor_critic, make_env, rollout
    from crowdrl.train import with_recurrent_state as wrs

    spec, cfg = _spec(method), _cfg(rollout_len=8, num_envs=6, **cfg_kw)
    torch.manual_seed(0)
    env = make_env(spec, cfg.num_envs)
    ac = make_actor_critic(spec, "small")
    wrapped = wrs(env, ac)
    env.set_seed(0)
    stats = EpisodeStats(cfg.num_envs, env.reward_fn.term_names, torch.device("cpu"))
    batch, _, _ = rollout(wrapped, ac, wrapped.reset(), cfg, stats)
    with torch.no_grad():  # away from the rollout's policy, so that some ratios are clipped
        for p in ac.parameters():
            p.add_(0.05 * torch.randn_like(p))
    return ac, cfg, batch


@pytest.mark.parametrize("method,cfg_kw", [("constvel", {}), ("dsrnn", {}),
                                           ("constvel", {"entropy_coef": 0.01,
                                                         "clip_value": False})])
def test_ppo_loss_is_clip_ppo_loss(method, cfg_kw):
    """`ppo_loss` (the update's direct form) gives ClipPPOLoss's (`make_loss`) terms and the
    same parameter gradients on the same minibatch (bit for bit here; the same ops)."""
    from crowdrl.train import make_loss, ppo_loss

    ac, cfg, batch = _rollout_batch(method, **cfg_kw)
    mb = batch[torch.tensor([0, 2, 5])]
    params = list(ac.parameters())
    ref = make_loss(ac, cfg)(mb.clone())
    out = ppo_loss(ac, mb.clone(), cfg)
    assert 0 < float(out["clip_fraction"]) < 1
    terms = [k for k in ("loss_objective", "loss_critic", "loss_entropy") if k in out]
    assert terms == [k for k in ("loss_objective", "loss_critic", "loss_entropy")
                     if k in ref.keys()]
    for k in (*terms, "clip_fraction", "kl_approx", *(("entropy",) if "entropy" in out else ())):
        torch.testing.assert_close(out[k], ref[k], rtol=1e-6, atol=1e-7)
    grads_ref = torch.autograd.grad(sum(ref[k] for k in terms), params)
    grads = torch.autograd.grad(sum(out[k] for k in terms), params)
    for a, b in zip(grads, grads_ref, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-6, atol=1e-7)


def test_fused_adam_step_bumps_versions_and_matches_foreach():
    """`optimizer_step` runs the fused Adam and bumps the parameters' version counters (the
    HH Attn weight cache keys on them); 3 steps land within float rounding of foreach Adam."""
    from crowdrl.train import make_actor_critic, make_optimizer, optimizer_step

    torch.manual_seed(0)
    ac = make_actor_critic(_spec(), "small")
    params = list(ac.parameters())
    twins = [p.detach().clone().requires_grad_() for p in params]
    cfg = _cfg()
    fused, ref = make_optimizer(params, cfg), torch.optim.Adam(twins, lr=cfg.lr,
                                                               eps=cfg.adam_eps, foreach=True)
    for _ in range(3):
        for p, q in zip(params, twins, strict=True):
            p.grad = torch.randn_like(p)
            q.grad = p.grad.clone()
        versions = [p._version for p in params]
        optimizer_step(fused, params)
        ref.step()
        assert all(p._version > v for p, v in zip(params, versions, strict=True))
    for p, q in zip(params, twins, strict=True):
        torch.testing.assert_close(p.detach(), q.detach(), rtol=1e-6, atol=1e-6)
