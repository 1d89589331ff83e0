"""The native (C++) GST inference kernel against the torch forward pass (``backend="torch"``).

The first run on a machine compiles the extension (about a minute, then cached in torch's
extensions directory); the tests themselves take a few seconds.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from crowdrl.predict import gst_native
from crowdrl.predict.gst import GST, GSTConfig
from crowdrl.predict.gst_data import build_rel_mask, observed_displacements, predict_positions
from crowdrl.predict.gst_io import load_gst

SHIPPED = Path(__file__).resolve().parents[1] / "crowdrl" / "assets" / "gst_orca.pt"
TOL = {torch.float32: 1e-5, torch.float64: 1e-10}
# a config with every tail of the kernel: head dim 10, widths that are not vector multiples
ODD = GSTConfig(d_model=40, n_heads=4, d_ff=72, lstm_hidden=24, n_layers=2)


@pytest.fixture(scope="module", autouse=True)
def _native_and_one_thread(one_thread):
    if not gst_native.native_available():
        pytest.skip(f"native GST backend unavailable: {gst_native.native_error}")
    yield


def _model(kind: str, dtype: torch.dtype) -> GST:
    torch.manual_seed(0)
    if kind == "shipped":
        model = load_gst(SHIPPED)
    elif kind == "layers2":
        model = GST(GSTConfig(n_layers=2))
    elif kind == "odd":
        model = GST(ODD)
    else:
        model = GST()
    return model.to(dtype).eval()


def _history(b: int, n: int, p_vis: float, seed: int, m: int = 5):
    g = torch.Generator().manual_seed(seed)
    pos = (torch.rand(b, 1, n, 2, generator=g, dtype=torch.float64) * 8 - 4
           + 0.3 * torch.randn(b, m, n, 2, generator=g, dtype=torch.float64).cumsum(1))
    vis = torch.rand(b, m, n, generator=g) < p_vis
    return pos, vis


def _both(model: GST, disp, rel, pred_mask=None):
    """(torch params, native params, pred_mask) of one call, checking the masks agree."""
    try:
        with torch.no_grad():
            model.backend = "torch"
            ref, m_ref = model(disp, rel, pred_mask=pred_mask)
            model.backend = "native"
            out, m_out = model(disp, rel, pred_mask=pred_mask)
    finally:
        model.backend = "auto"
    assert torch.equal(m_ref, m_out)
    assert out.shape == ref.shape and out.dtype == ref.dtype
    return ref, out, m_ref


def _check(model, disp, rel, pred_mask=None):
    ref, out, _ = _both(model, disp, rel, pred_mask)
    err = (ref - out).abs().max().item() if ref.numel() else 0.0
    assert err <= TOL[disp.dtype], err
    return err


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("kind", ["random", "shipped", "layers2", "odd"])
@pytest.mark.parametrize("b", [1, 3, 64])
def test_matches_torch_random_visibility(dtype, kind, b):
    model = _model(kind, dtype)
    pos, vis = _history(b, 20, 0.7, seed=b)
    for quirk in (False, True):
        rel = build_rel_mask(vis, mask_quirk=quirk)
        _check(model, observed_displacements(pos, rel).to(dtype), rel)


def _patterns(n: int = 7, m: int = 5) -> torch.Tensor:
    """[6, M, N] visibility: nobody, everyone, one pedestrian, only some steps, gaps, random."""
    g = torch.Generator().manual_seed(3)
    nobody = torch.zeros(m, n, dtype=torch.bool)
    everyone = torch.ones(m, n, dtype=torch.bool)
    single = nobody.clone()
    single[:, 2] = True
    some = nobody.clone()
    some[2:, 0] = True  # appears late (predicted)
    some[:3, 1] = True  # leaves early (not predicted)
    some[3:, 4] = True  # seen at the last two steps only
    some[4:, 5] = True  # last step only (not predicted)
    gaps = everyone.clone()
    gaps[2, :] = False  # the mask-quirk case
    gaps[:, 3] = False
    rand = torch.rand(m, n, generator=g) < 0.5
    return torch.stack((nobody, everyone, single, some, gaps, rand))


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("kind", ["random", "shipped", "odd"])
def test_matches_torch_visibility_patterns(dtype, kind):
    model = _model(kind, dtype)
    vis = _patterns()
    pos, _ = _history(vis.shape[0], vis.shape[2], 1.0, seed=5)
    for quirk in (False, True):
        rel = build_rel_mask(vis, mask_quirk=quirk)
        disp = observed_displacements(pos, rel).to(dtype)
        _check(model, disp, rel)
        for i in range(vis.shape[0]):  # one scene at a time (B = 1)
            _check(model, disp[i:i + 1], rel[i:i + 1])
    # a single pedestrian in the scene (N = 1), seen or not
    rel = torch.tensor([[[1], [1], [0], [1], [1]], [[1], [1], [1], [1], [0]]], dtype=torch.bool)
    _check(model, torch.randn(2, 5, 1, 2, dtype=dtype) * rel.unsqueeze(-1), rel)


def test_explicit_pred_mask_float_masks_and_ignored_values():
    model = _model("shipped", torch.float32)
    pos, vis = _history(4, 12, 0.6, seed=11)
    rel = build_rel_mask(vis)
    disp = observed_displacements(pos, rel).float()
    pm = torch.rand(4, 12, generator=torch.Generator().manual_seed(1)) < 0.5
    _check(model, disp, rel, pred_mask=pm)
    _check(model, disp, rel.float(), pred_mask=pm.float())
    # values where rel = 0 are never read (torch: masked; native: skipped)
    ref, _, _ = _both(model, disp, rel)
    with torch.no_grad():
        out, _ = model(torch.where(rel.unsqueeze(-1), disp, torch.nan), rel)
    torch.testing.assert_close(out, ref, atol=1e-5, rtol=0)
    # non-predicted pedestrians: the head of a zero LSTM state
    with torch.no_grad():
        out, mask = model(disp, rel)
        zero = model.hidden2pos.bias
        expect = torch.cat((zero[:2], zero[2:4].exp(), zero[4:].tanh()))
    assert (~mask).any()
    torch.testing.assert_close(out[~mask], expect.expand_as(out[~mask]), atol=1e-6, rtol=0)


def test_empty_inputs():
    model = _model("random", torch.float32)
    for b, n in ((0, 5), (2, 0)):
        disp = torch.zeros(b, 5, n, 2)
        rel = torch.zeros(b, 5, n, dtype=torch.bool)
        ref, out, _ = _both(model, disp, rel)
        assert out.shape == ref.shape == (b, n, 5, 5)


def test_threads_and_inference_mode_and_predict_positions():
    model = _model("shipped", torch.float32)
    pos, vis = _history(64, 20, 0.8, seed=2)
    rel = build_rel_mask(vis)
    disp = observed_displacements(pos, rel).float()
    with torch.inference_mode():
        one, _ = model(disp, rel)
        torch.set_num_threads(2)
        try:
            two, _ = model(disp, rel)
        finally:
            torch.set_num_threads(1)
        pred, mask, stats = predict_positions(model, pos.float(), vis)
        model.backend = "torch"
        pred_t, mask_t, stats_t = predict_positions(model, pos.float(), vis)
        model.backend = "auto"
    assert torch.equal(one, two)  # scenes are independent: bit-identical
    assert torch.equal(mask, mask_t)
    torch.testing.assert_close(pred, pred_t, atol=1e-5, rtol=0)
    torch.testing.assert_close(stats, stats_t, atol=1e-5, rtol=0)


# --- dispatch ----------------------------------------------------------------------------------


@pytest.fixture
def spy(monkeypatch):
    calls = []
    real = gst_native.native_params

    def wrapped(*args, **kwargs):
        calls.append(args[1].shape)
        return real(*args, **kwargs)

    monkeypatch.setattr(gst_native, "native_params", wrapped)
    return calls


def test_dispatch(spy):
    model = _model("random", torch.float32)
    pos, vis = _history(2, 6, 0.8, seed=4)
    rel = build_rel_mask(vis)
    disp = observed_displacements(pos, rel).float()
    with torch.no_grad():
        model(disp, rel)
    assert len(spy) == 1  # auto: eval + no_grad on CPU -> native
    with torch.no_grad():
        model(disp, rel, sampling=True)  # sampling: torch
        model(disp, rel, att_mask=rel.unsqueeze(-1) & rel.unsqueeze(-2))  # explicit mask: torch
        model.backend = "torch"
        model(disp, rel)
        model.backend = "auto"
        model.double()(disp.double(), rel)  # float64: native
        model.float()
        with pytest.raises(RuntimeError, match="dtype"):
            model(disp.double(), rel)  # dtype mismatch with the weights: torch (which raises)
    assert len(spy) == 2
    model(disp, rel)  # grad enabled: torch
    model.train()
    with torch.no_grad():
        model(disp, rel)  # train mode: torch
    assert len(spy) == 2
    model.backend = "native"
    with pytest.raises(RuntimeError, match="train mode"):
        with torch.no_grad():
            model(disp, rel)
    model.eval()
    with pytest.raises(RuntimeError, match="autograd"):
        model(disp, rel)
    with pytest.raises(RuntimeError, match="sampling"), torch.no_grad():
        model(disp, rel, sampling=True)
    model.backend = "cuda"
    with pytest.raises(ValueError, match="backend"), torch.no_grad():
        model(disp, rel)


def test_unavailable_extension(monkeypatch):
    model = _model("random", torch.float32)
    pos, vis = _history(2, 6, 0.8, seed=4)
    rel = build_rel_mask(vis)
    disp = observed_displacements(pos, rel).float()
    with torch.no_grad():
        model.backend = "torch"
        ref, _ = model(disp, rel)
        monkeypatch.setattr(gst_native.EXT, "op", None)
        monkeypatch.setattr(gst_native.EXT, "error", "RuntimeError: no compiler (test)")
        assert not gst_native.native_available()
        model.backend = "auto"
        out, _ = model(disp, rel)  # falls back to torch
        assert torch.equal(out, ref)
        model.backend = "native"
        with pytest.raises(RuntimeError, match="no compiler"):
            model(disp, rel)
    # The environment switch sets the default backend only.
    monkeypatch.setenv("CROWDRL_GST_NATIVE", "0")
    assert gst_native.EXT.default_backend() == "torch"


# --- weight cache ------------------------------------------------------------------------------


def test_weight_cache_invalidation():
    model = _model("random", torch.float32)
    pos, vis = _history(3, 8, 0.8, seed=6)
    rel = build_rel_mask(vis)
    disp = observed_displacements(pos, rel).float()
    _check(model, disp, rel)
    packed = gst_native.packed_weights(model)
    assert gst_native.packed_weights(model) is packed  # cached

    # an optimizer step (train mode, autograd) changes every parameter in place
    model.train()
    opt = torch.optim.Adam(model.parameters(), lr=1e-2)
    params, _ = model(disp, rel)
    params[..., :2].square().sum().backward()
    opt.step()
    model.eval()
    before = _both(model, disp, rel)[1]
    assert gst_native.packed_weights(model) is not packed
    _check(model, disp, rel)

    # in-place updates under no_grad, load_state_dict, dtype conversion
    with torch.no_grad():
        model.lstm.weight_hh_l0.mul_(1.5)
    _check(model, disp, rel)
    state = {k: v + 0.01 for k, v in model.state_dict().items()}
    model.load_state_dict(state)
    _check(model, disp, rel)
    model.double()
    _check(model, disp.double(), rel)
    model.float()

    # writes through .data bypass the version counters: clear_cache covers them
    packed = gst_native.packed_weights(model)
    model.hidden2pos.bias.data.add_(0.5)
    gst_native.clear_cache(model)
    assert gst_native.packed_weights(model) is not packed
    _check(model, disp, rel)
    assert not torch.equal(before, _both(model, disp, rel)[1])
