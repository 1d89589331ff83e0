"""GST predictor: golden match with the shipped CrowdNav++ weights, invariants, loss, I/O."""

from pathlib import Path

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from crowdrl.predict.gst import GST, GSTConfig, masked_attention
from crowdrl.predict.gst_data import build_rel_mask, observed_displacements, predict_positions
from crowdrl.predict.gst_io import load_gst, load_npz_state_dict, read_gst_checkpoint, save_gst
from crowdrl.predict.gst_loss import gst_nll_loss
from crowdrl.predict.gst_predictor import GSTPredictor


@pytest.fixture(autouse=True, scope="module")
def _single_thread(one_thread):
    yield

# gst.md §8: human 5 with the intended mask m_{t-1} m_t, (P1, P5)
INTENDED_H5 = {
    "non_rand": ((-2.3398, 1.0034), (-1.6983, 1.0445)),
    "rand": ((-2.3599, 1.0081), (-1.8415, 0.9955)),
}


def _golden_inputs(fixtures_dir: Path) -> tuple[torch.Tensor, torch.Tensor, np.lib.npyio.NpzFile]:
    g = np.load(fixtures_dir / "gst_golden.npz")
    pos = torch.from_numpy(g["input_traj"]).permute(0, 2, 1, 3).contiguous()  # [B, M, N, 2]
    vis = torch.from_numpy(g["input_mask"][..., 0]).permute(0, 2, 1).bool()  # [B, M, N]
    return pos, vis, g


def _reference_model(fixtures_dir: Path, name: str) -> GST:
    model = GST()
    model.load_state_dict(load_npz_state_dict(fixtures_dir / f"gst_weights_{name}.npz"))
    return model.eval()


def _random_history(b: int, n: int, m: int = 5, p_vis: float = 0.8, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    start = torch.rand(b, 1, n, 2, generator=g) * 8 - 4
    vel = torch.randn(b, 1, n, 2, generator=g) * 0.3
    t = torch.arange(m, dtype=torch.float32).view(1, m, 1, 1)
    pos = start + vel * t
    vis = torch.rand(b, m, n, generator=g) < p_vis
    return pos, vis


@pytest.mark.parametrize("name", ["non_rand", "rand"])
def test_golden_quirk_matches_reference(fixtures_dir, name):
    pos, vis, g = _golden_inputs(fixtures_dir)
    model = _reference_model(fixtures_dir, name)
    with torch.no_grad():
        pred, mask, stats = predict_positions(model, pos, vis, mask_quirk=True)
    ref = torch.from_numpy(g[f"output_traj_{name}"])
    ref_mask = torch.from_numpy(g[f"output_mask_{name}"])[..., 0].bool()
    assert torch.equal(mask, ref_mask)
    assert (pred[mask] - ref[..., :2][mask]).abs().max() < 1e-5
    assert (stats[mask] - ref[..., 2:][mask]).abs().max() < 1e-5
    # unpredicted humans: filled with the last history position, stats as the reference (unmasked)
    assert torch.equal(pred[~mask], pos[:, -1][~mask].unsqueeze(1).expand(-1, 5, -1))
    assert (stats - ref[..., 2:]).abs().max() < 1e-5


@pytest.mark.parametrize("name", ["non_rand", "rand"])
def test_golden_intended_mask_human5(fixtures_dir, name):
    pos, vis, _ = _golden_inputs(fixtures_dir)
    model = _reference_model(fixtures_dir, name)
    with torch.no_grad():
        pred, mask, _ = predict_positions(model, pos, vis, mask_quirk=False)
    p1, p5 = INTENDED_H5[name]
    assert mask[0, 5]
    assert torch.allclose(pred[0, 5, 0], torch.tensor(p1), atol=1e-4)
    assert torch.allclose(pred[0, 5, 4], torch.tensor(p5), atol=1e-4)


def test_golden_raw_head_non_rand(fixtures_dir):
    """gst.md §8: non_rand human 0, step 1 mu, sigma, rho; cumulative stats at step 5."""
    pos, vis, _ = _golden_inputs(fixtures_dir)
    model = _reference_model(fixtures_dir, "non_rand")
    rel = build_rel_mask(vis, mask_quirk=True)
    with torch.no_grad():
        params, _ = model(observed_displacements(pos, rel), rel)
        _, _, stats = predict_positions(model, pos, vis, mask_quirk=True)
    expected = torch.tensor([0.2453, -0.0038, 0.0078, 0.0067, 0.1335])
    assert torch.allclose(params[0, 0, 0], expected, atol=1e-4)
    assert torch.allclose(stats[0, 0, 4], torch.tensor([0.0722, 0.1022, 0.0032]), atol=1e-4)


def test_rel_mask_forms():
    vis = torch.tensor([[1, 1, 0, 1, 1]], dtype=torch.bool).T.unsqueeze(0)  # [1, M=5, N=1]
    quirk = build_rel_mask(vis, mask_quirk=True)[0, :, 0].tolist()
    intended = build_rel_mask(vis, mask_quirk=False)[0, :, 0].tolist()
    assert quirk == [True, True, True, False, True]
    assert intended == [True, True, False, False, True]


def test_parameter_count_and_names(fixtures_dir):
    model = GST()
    assert sum(p.numel() for p in model.parameters()) == 67_269
    ref = load_npz_state_dict(fixtures_dir / "gst_weights_non_rand.npz")
    assert set(model.state_dict()) == set(ref)


def test_config_rejects_edge_heads():
    with pytest.raises(ValueError, match="edge_heads"):
        GSTConfig(edge_heads=2)


def test_eval_deterministic_train_stochastic():
    torch.manual_seed(0)
    model = GST()
    pos, vis = _random_history(4, 6)
    model.eval()
    with torch.no_grad():
        a = predict_positions(model, pos, vis)
        b = predict_positions(model, pos, vis)
    for x, y in zip(a, b, strict=True):
        assert torch.equal(x, y)
    model.train()
    with torch.no_grad():
        c = predict_positions(model, pos, vis)
    assert not torch.allclose(a[0][a[1]], c[0][c[1]])  # dropout active in train mode


def test_permutation_equivariance():
    torch.manual_seed(1)
    model = GST().eval()
    pos, vis = _random_history(3, 7, seed=3)
    perm = torch.randperm(7)
    with torch.no_grad():
        pred, mask, stats = predict_positions(model, pos, vis)
        pred_p, mask_p, stats_p = predict_positions(model, pos[:, :, perm], vis[:, :, perm])
    assert torch.equal(mask[:, perm], mask_p)
    assert torch.allclose(pred[:, perm], pred_p, atol=1e-5)
    assert torch.allclose(stats[:, perm], stats_p, atol=1e-5)


@pytest.mark.parametrize("quirk", [False, True])
def test_invisible_humans_not_predicted_and_ignored(quirk):
    torch.manual_seed(2)
    model = GST().eval()
    pos, vis = _random_history(8, 6, p_vis=0.6, seed=5)
    vis[:, :, 0] = False  # human 0 never seen
    with torch.no_grad():
        pred, mask, _ = predict_positions(model, pos, vis, mask_quirk=quirk)
        pos2 = pos.clone()
        pos2[:, :, 0] = 123.0  # garbage position of the never-seen human
        pred2, mask2, _ = predict_positions(model, pos2, vis, mask_quirk=quirk)
    assert torch.equal(mask, vis[:, -1] & vis[:, -2])
    assert not mask[:, 0].any()
    assert torch.equal(mask, mask2)
    assert torch.allclose(pred[:, 1:], pred2[:, 1:], atol=1e-6)  # no influence on the others
    fill = pos[:, -1].unsqueeze(2).expand_as(pred)
    assert torch.equal(pred[~mask], fill[~mask])


def test_grad_path_and_chunking_match_fast_path(monkeypatch):
    import crowdrl.predict.gst as gst_module

    torch.manual_seed(4)
    model = GST(GSTConfig(dropout=0.0))
    pos, vis = _random_history(5, 6, p_vis=0.7, seed=9)
    rel = build_rel_mask(vis)
    disp = observed_displacements(pos, rel)
    model.train()
    with_grad, _ = model(disp, rel)  # autograd attention path (dropout 0)
    model.eval()
    with torch.no_grad():
        fast, _ = model(disp, rel)
        monkeypatch.setattr(gst_module, "SCORE_BUDGET", 1)  # one observed step per call
        chunked, _ = model(disp, rel)
        monkeypatch.setattr(gst_module, "LSTM_FUSED_MIN_ROWS", 1)  # nn.LSTM decode steps
        fused, _ = model(disp, rel)
    assert torch.allclose(with_grad.detach(), fast, atol=1e-6)
    assert torch.allclose(chunked, fast, atol=1e-6)
    assert torch.allclose(fused, fast, atol=1e-6)


@pytest.mark.parametrize("custom_att", [False, True])
def test_packed_rows_match_dense(custom_att):
    """Computing only the present pedestrians (the CPU default) is the dense network, outputs
    and gradients, also with a custom attention mask and an explicit pred_mask."""
    torch.manual_seed(5)
    model = GST(GSTConfig(dropout=0.0)).eval()
    pos, vis = _random_history(6, 9, p_vis=0.5, seed=11)
    rel = build_rel_mask(vis)
    disp = observed_displacements(pos, rel)
    att = None
    if custom_att:
        g = torch.Generator().manual_seed(2)
        att = ((torch.rand(6, 5, 9, 9, generator=g) < 0.6) & rel.unsqueeze(-1)).float()
    pm = torch.rand(6, 9, generator=torch.Generator().manual_seed(3)) < 0.6
    outs = {}
    for pack in (False, True):
        model.pack_rows = pack
        model.zero_grad()
        params, mask = model(disp, rel, att_mask=att, pred_mask=pm)
        params[..., :2].square().sum().backward()
        outs[pack] = (params.detach(), mask,
                      torch.cat([p.grad.flatten() for p in model.parameters()]))
    assert torch.allclose(outs[True][0], outs[False][0], atol=2e-6)
    assert torch.equal(outs[True][1], outs[False][1])
    assert torch.allclose(outs[True][2], outs[False][2], atol=1e-4, rtol=1e-4)


def test_empty_scenes():
    model = GST().eval()
    with torch.no_grad():
        for b, n in ((0, 4), (2, 0)):
            pred, mask, stats = predict_positions(
                model, torch.zeros(b, 5, n, 2), torch.zeros(b, 5, n, dtype=torch.bool)
            )
            assert pred.shape == (b, n, 5, 2) and mask.shape == (b, n)
            assert stats.shape == (b, n, 5, 3)


def test_masked_attention_paths_agree():
    torch.manual_seed(0)
    q, k, v = (torch.randn(3, 2, 4, 5) for _ in range(3))
    valid = torch.tensor([[1, 1, 0, 1], [0, 0, 0, 0], [1, 0, 0, 0]], dtype=torch.float32)
    adj = valid.unsqueeze(-1) * valid.unsqueeze(-2)
    q.requires_grad_(True)
    grad_path = masked_attention(q, k, v, adj)
    with torch.no_grad():
        fast_path = masked_attention(q, k, v, adj)
    w = torch.softmax(q.detach() @ k.transpose(-1, -2), -1) * adj.unsqueeze(1)
    ref = (w / (w.sum(-1, keepdim=True) + 1e-10)) @ v
    assert torch.allclose(grad_path.detach(), ref, atol=1e-6)
    assert torch.allclose(fast_path, ref, atol=1e-6)
    assert torch.equal(fast_path[1], torch.zeros_like(fast_path[1]))  # fully masked rows -> 0
    assert torch.isfinite(grad_path).all()


def test_sampling_and_float64():
    torch.manual_seed(0)
    model = GST().eval()
    pos, vis = _random_history(2, 5)
    rel = build_rel_mask(vis)
    disp = observed_displacements(pos, rel)
    with torch.no_grad():
        g1, g2 = torch.Generator().manual_seed(7), torch.Generator().manual_seed(7)
        s1, _ = model(disp, rel, sampling=True, generator=g1)
        s2, _ = model(disp, rel, sampling=True, generator=g2)
        mean, _ = model(disp, rel, sampling=False, tau=0.03, hard=True)
        pred64, mask64, _ = predict_positions(model.double(), pos.double(), vis)
        model.float()
        pred32, mask32, _ = predict_positions(model, pos, vis)
    assert torch.equal(s1, s2)
    # step 1 comes before any feedback (the mean may come from the native kernel: ~1e-7 apart)
    torch.testing.assert_close(s1[:, :, 0], mean[:, :, 0], atol=1e-5, rtol=0)
    assert not torch.allclose(s1[:, :, 1:], mean[:, :, 1:])
    assert pred64.dtype == torch.float64 and torch.equal(mask64, mask32)
    assert torch.allclose(pred64.float(), pred32, atol=1e-4)


def test_nll_loss_formula_and_masking():
    torch.manual_seed(0)
    params = torch.cat(
        (torch.randn(2, 3, 4, 2), torch.rand(2, 3, 4, 2) + 0.5, torch.rand(2, 3, 4, 1) - 0.5), -1
    )
    target = torch.randn(2, 3, 4, 2)
    mask = torch.rand(2, 3, 4) < 0.7
    mask[1] = False  # scene without valid entries is excluded from the mean
    target[~mask] = float("nan")  # masked garbage must not leak
    loss = gst_nll_loss(params, target, mask)
    mu, sx, sy, rho = params[..., :2], params[..., 2], params[..., 3], params[..., 4]
    zx, zy = ((target - mu)[..., 0] / sx), ((target - mu)[..., 1] / sy)
    one = 1 - rho**2
    nll = sx.log() + sy.log() + 0.5 * one.log() + (zx**2 - 2 * rho * zx * zy + zy**2) / (2 * one)
    expected = nll[0][mask[0]].mean()
    assert torch.isfinite(loss) and torch.allclose(loss, expected, atol=1e-6)
    assert gst_nll_loss(params, target, torch.zeros_like(mask)) == 0


def _const_vel_batch(b: int, n: int, seed: int):
    g = torch.Generator().manual_seed(seed)
    vel = (torch.rand(b, 1, n, 2, generator=g) - 0.5) * 0.5  # metres per 0.25 s step
    start = torch.rand(b, 1, n, 2, generator=g) * 6 - 3
    traj = start + vel * torch.arange(10, dtype=torch.float32).view(1, 10, 1, 1)
    vis = torch.ones(b, 10, n, dtype=torch.bool)
    rel = build_rel_mask(vis[:, :5])
    disp = observed_displacements(traj[:, :5], rel)
    target = traj.diff(dim=1)[:, 4:].transpose(1, 2)  # [B, N, K, 2]
    return disp, rel, target


def test_loss_decreases_constant_velocity():
    torch.manual_seed(0)
    model = GST().train()
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    disp, rel, target = _const_vel_batch(16, 4, seed=0)
    losses = []
    for _ in range(50):
        params, pred_mask = model(disp, rel)
        loss_mask = pred_mask.unsqueeze(-1).expand(-1, -1, target.shape[2])
        loss = gst_nll_loss(params, target, loss_mask)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert all(np.isfinite(losses))
    assert np.mean(losses[-5:]) < losses[0] - 1.0


def test_save_load_roundtrip(tmp_path):
    torch.manual_seed(0)
    model = GST().eval()
    path = tmp_path / "sub" / "gst.pt"
    save_gst(model, path, {"dataset": "synthetic", "epochs": 3, "nll": [-1.5, -2.0]})
    obj = torch.load(path, weights_only=True)  # plain data only
    assert set(obj["state_dict"]) == set(model.state_dict())
    loaded = load_gst(path)
    assert not loaded.training
    assert read_gst_checkpoint(path).meta == {"dataset": "synthetic", "epochs": 3,
                                              "nll": [-1.5, -2.0]}
    pos, vis = _random_history(2, 5)
    with torch.no_grad():
        a = predict_positions(model, pos, vis)
        b = predict_positions(loaded, pos, vis)
    assert all(torch.equal(x, y) for x, y in zip(a, b, strict=True))
    with pytest.raises(TypeError):
        save_gst(model, tmp_path / "bad.pt", {"x": object()})


def test_load_errors(tmp_path):
    with pytest.raises(FileNotFoundError):
        load_gst(tmp_path / "missing.pt")
    sd = GST().state_dict()
    key = "gumbel_social_transformer.node_encoder_layers.0.linear1.weight"
    bad = dict(sd)
    bad[key] = torch.zeros(3, 3)
    torch.save(bad, tmp_path / "bad_shape.pt")
    with pytest.raises(ValueError, match=r"linear1\.weight.*\(128, 64\)"):
        load_gst(tmp_path / "bad_shape.pt")
    missing = {k: v for k, v in sd.items() if k != "hidden2pos.bias"}
    torch.save(missing, tmp_path / "missing_key.pt")
    with pytest.raises(ValueError, match=r"hidden2pos\.bias"):
        load_gst(tmp_path / "missing_key.pt")


def test_tensordict_predictor():
    torch.manual_seed(0)
    model = GST()
    model.train()
    predictor = GSTPredictor(model)
    pos, vis = _random_history(3, 4)
    td = TensorDict({"human_pos_history": pos, "human_visible_history": vis}, batch_size=[3])
    out = predictor(td)
    assert out["pred_pos"].shape == (3, 4, 5, 2)
    assert out["pred_mask"].dtype == torch.bool and out["pred_mask"].shape == (3, 4)
    assert model.training  # mode restored
    with torch.no_grad():
        ref_pos, ref_mask, _ = predict_positions(model.eval(), pos, vis)
    assert torch.equal(out["pred_pos"], ref_pos) and torch.equal(out["pred_mask"], ref_mask)
    assert not out["pred_pos"].requires_grad
    short = TensorDict(
        {"human_pos_history": pos[:, 1:], "human_visible_history": vis[:, 1:]}, batch_size=[3]
    )
    with pytest.raises(ValueError, match="obs_len=5"):
        predictor(short)
