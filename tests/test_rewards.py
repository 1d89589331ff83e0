"""Fast tests of crowdrl.rewards: TGRF, terms, composition, presets."""

import math

import pytest
import torch

from crowdrl.rewards import (
    PRESETS,
    TERM_NAMES,
    Outcome,
    RewardConfig,
    RewardFunction,
    get_preset,
    normal_pdf,
    r_pred,
    resolve_pred_timing,
    tgrf,
)

NOTHING, DANGER, GOAL, COLLISION, TIMEOUT = (int(o) for o in list(Outcome)[:5])


def make_fn(name="tgrf", *, has_predictions=True, kinematics="holonomic", **overrides):
    cfg = get_preset(name, **overrides)
    return RewardFunction(cfg, has_predictions=has_predictions, kinematics=kinematics, dt=0.25)


def call(fn, d_min, *, outcome=None, goal_dist=None, potential=None, dtype=torch.float32, **kw):
    d_min = torch.as_tensor(d_min, dtype=dtype)
    b = d_min.shape[0]
    args = dict(
        outcome=torch.zeros(b, dtype=torch.long) if outcome is None else torch.as_tensor(outcome),
        d_min=d_min,
        goal_dist=torch.full((b,), 5.0, dtype=dtype) if goal_dist is None else goal_dist,
        potential=torch.full((b,), 5.0, dtype=dtype) if potential is None else potential,
        robot_pos=torch.zeros(b, 2, dtype=dtype),
        pred_pos=torch.full((b, 2, 5, 2), 10.0, dtype=dtype),
    )
    args.update(kw)
    args.setdefault("pred_mask", torch.ones(args["pred_pos"].shape[:2], dtype=torch.bool))
    return fn(**args)


# ---------------------------------------------------------------- TGRF
def test_outcome_codes_match_design():
    assert (NOTHING, DANGER, GOAL, COLLISION, TIMEOUT) == (0, 1, 2, 3, 4)


def test_tgrf_closed_form_and_peak():
    x = torch.linspace(-3, 3, 61, dtype=torch.float64)
    w, mu, sigma = 2.5, 0.4, 0.7
    expected = w * torch.exp(-((x - mu) ** 2) / (2 * sigma**2))
    torch.testing.assert_close(tgrf(x, w, mu, sigma), expected)
    assert float(tgrf(mu, w, mu, sigma)) == w
    assert float(tgrf(x, w, mu, sigma).max()) <= w


def test_tgrf_sigma_limits():
    x = torch.linspace(0, 5, 51, dtype=torch.float64)
    torch.testing.assert_close(tgrf(x, 1.5, 0.0, 1e6), torch.full_like(x, 1.5), rtol=1e-10, atol=0)
    impulse = tgrf(x, 1.0, 0.0, 1e-4)
    assert impulse[0] == 1.0 and impulse[1:].abs().max() < 1e-30


def test_tgrf_independent_of_pdf_prefactor():
    x = torch.linspace(-4, 4, 33, dtype=torch.float64)
    for sigma in (0.2, 1.0, 2.0, 1000.0):
        eq2 = 3.0 * normal_pdf(x, 0.5, sigma) / normal_pdf(0.5, 0.5, sigma)
        torch.testing.assert_close(eq2, tgrf(x, 3.0, 0.5, sigma))
        # the paper's eq. 1 prints 1/sqrt(2 pi sigma): any x-independent prefactor cancels
        paper_pdf = normal_pdf(x, 0.5, sigma) * sigma * math.sqrt(2 * math.pi)
        paper_pdf = paper_pdf / math.sqrt(2 * math.pi * sigma)
        peak = normal_pdf(0.5, 0.5, sigma) * sigma / math.sqrt(sigma)
        torch.testing.assert_close(3.0 * paper_pdf / peak, tgrf(x, 3.0, 0.5, sigma))
    torch.testing.assert_close(normal_pdf(0.0, 0.0, 1.0), torch.tensor(1 / math.sqrt(2 * math.pi)))


def test_tgrf_gradients_and_dtypes():
    x = torch.tensor([0.1, 0.3], dtype=torch.float64, requires_grad=True)
    w = torch.tensor(2.0, dtype=torch.float64, requires_grad=True)
    sigma = torch.tensor(0.5, dtype=torch.float64, requires_grad=True)
    torch.autograd.gradcheck(lambda a, b, c: tgrf(a, b, 0.0, c), (x, w, sigma))
    assert tgrf(torch.zeros(3, dtype=torch.float64), 1.0, 0.0, 1.0).dtype == torch.float64
    assert tgrf(0.0, 1.0, 0.0, 1.0).dtype == torch.get_default_dtype()


@pytest.mark.parametrize("sigma", [0.0, -1.0, torch.tensor([1.0, 0.0])])
def test_tgrf_bad_sigma(sigma):
    with pytest.raises(ValueError, match="sigma"):
        tgrf(torch.zeros(2), 1.0, 0.0, sigma)
    with pytest.raises(ValueError, match="sigma"):
        normal_pdf(torch.zeros(2), 0.0, sigma)


# ---------------------------------------------------------------- presets: hand-computed values
@pytest.mark.parametrize(
    "name, overrides, d, expected",
    [
        # -2.5 exp(-d^2 / 0.08): -2.5, -2.2062, -1.1446, -0.3383
        ("tgrf", {}, [0.0, 0.1, 0.25, 0.4], [-2.5, -2.2062, -1.1446, -0.3383]),
        ("tgrf", {"disc_amplitude": "paper"}, [0.0, 0.2], [-0.25, -0.25 * math.exp(-0.5)]),
        ("liu", {}, [0.0, 0.1, 0.2], [-0.625, -0.375, -0.125]),
        # 10 (d - 0.5) 0.25 below 0.5 m (TGRF crowd_sim_var_num.py:569)
        ("liu_fork", {}, [0.0, 0.1, 0.25, 0.4, 0.49], [-1.25, -1.0, -0.625, -0.25, -0.025]),
        ("dsrnn", {}, [0.0, 0.1], [-0.625, -0.375]),
        ("scan", {}, [0.0, 0.1], [-0.625, -0.625 * math.exp(-1.0)]),
        ("camrl", {}, [0.0, 0.1], [-0.625, -0.375]),  # static humans: the 0.25 m circle
    ],
)
def test_preset_r_disc_values(name, overrides, d, expected):
    fn = make_fn(name, **overrides)
    d = torch.tensor(d)
    human = dict(
        human_pos=torch.stack([d + 0.6, torch.zeros_like(d)], -1)[:, None],
        human_vel=torch.zeros(len(d), 1, 2),
        human_radius=torch.full((len(d), 1), 0.3),
    )
    out = call(fn, d, **human)
    torch.testing.assert_close(out.terms["r_disc"], torch.tensor(expected), atol=1e-4, rtol=0)
    assert (out.outcome == DANGER).all()
    assert (out.terms["r_pot"] == 0).all()


@pytest.mark.parametrize(
    "name, d_disc", [("tgrf", 0.5), ("liu", 0.25), ("liu_fork", 0.5), ("scan", 0.25)]
)
def test_no_danger_beyond_d_disc(name, d_disc):
    out = call(make_fn(name), [d_disc, d_disc + 0.1, math.inf])
    assert (out.terms["r_disc"] == 0).all() and (out.outcome == NOTHING).all()


def test_preset_terminal_and_pot_values():
    table = {
        "tgrf": (10, -10, 1.5),
        "liu": (10, -20, 2),
        "liu_fork": (10, -10, 1.5),
        "dsrnn": (10, -20, 2),
    }
    for name, (goal, col, k_pot) in table.items():
        out = call(
            make_fn(name),
            [1.0, 1.0, 1.0, 1.0],
            outcome=[GOAL, COLLISION, TIMEOUT, NOTHING],
            goal_dist=torch.full((4,), 4.5),
        )
        assert out.terms["r_goal"].tolist() == [goal, 0, 0, 0]
        assert out.terms["r_col"].tolist() == [0, col, 0, 0]
        assert out.terms["r_timeout"].tolist() == [0, 0, 0, 0]
        assert out.terms["r_pot"].tolist() == pytest.approx([0, 0, 0, k_pot * 0.5])


def test_unicycle_kinematics_values():
    kw = dict(cmd_dtheta=torch.tensor([0.06, -0.06]), cmd_v=torch.tensor([-0.5, 0.5]))
    presets = (("liu", 4.5, 3.0), ("dsrnn", 2.0, 2.0), ("tgrf", 4.5, 1.5), ("liu_fork", 4.5, 1.5))
    for name, spin, k_pot in presets:
        fn = make_fn(name, kinematics="unicycle")
        out = call(fn, [1.0, 1.0], goal_dist=torch.full((2,), 4.0), **kw)
        torch.testing.assert_close(out.terms["r_spin"], torch.full((2,), -spin * 0.0036))
        torch.testing.assert_close(out.terms["r_back"], torch.tensor([-1.0, 0.0]))
        torch.testing.assert_close(out.terms["r_pot"], torch.full((2,), k_pot))
    with pytest.raises(ValueError, match="unicycle"):
        call(make_fn("liu", kinematics="unicycle"), [1.0])
    out = call(make_fn("liu"), [1.0], **{k: v[:1] for k, v in kw.items()})
    assert out.terms["r_spin"] == 0 and out.terms["r_back"] == 0


def test_preset_provenance():
    for name in ("tgrf", "liu", "liu_fork", "dsrnn"):
        assert PRESETS[name].provenance.startswith("published:")
        assert not PRESETS[name].is_reconstruction
    for name in ("scan", "camrl"):
        assert PRESETS[name].provenance.startswith("reconstruction:")
        assert PRESETS[name].is_reconstruction
    assert RewardConfig().validate().disc_peak == -2.5


# ---------------------------------------------------------------- r_pred
def _pred_batch(hit_steps, n_humans=3, k=5):
    """One env per entry: human 0 is 0.3 m from the robot at the given steps, far elsewhere."""
    pred = torch.full((len(hit_steps), n_humans, k, 2), 10.0)
    for b, steps in enumerate(hit_steps):
        for s in steps:
            pred[b, 0, s - 1] = torch.tensor([0.3, 0.0])
    return torch.zeros(len(hit_steps), 2), pred


def test_r_pred_reference_indexing():
    robot, pred = _pred_batch([[1], [2], [3], [4], [5], [], [3, 5], [2, 1]])
    out = r_pred(robot, pred, None, r_col=-20.0)
    assert out.tolist() == [-5.0, -2.5, -1.25, -0.625, -0.3125, 0.0, -1.25, -5.0]
    out_tgrf = r_pred(robot, pred, None, r_col=-10.0)
    assert out_tgrf.tolist()[:5] == [-2.5, -1.25, -0.625, -0.3125, -0.15625]
    eq5 = r_pred(robot, pred, None, r_col=-20.0, exponent_offset=0)
    assert eq5.tolist()[:2] == [-10.0, -5.0]


def test_r_pred_min_over_humans_radius_and_mask():
    robot = torch.zeros(1, 2)
    pred = torch.full((1, 3, 5, 2), 10.0)
    pred[0, 0, 3] = torch.tensor([0.5, 0.0])  # human 0 hit at k=4
    pred[0, 2, 1] = torch.tensor([0.0, -0.59])  # human 2 hit at k=2
    pred[0, 1, 0] = torch.tensor([0.6, 0.0])  # human 1 at exactly 0.6: no hit (strict <)
    assert r_pred(robot, pred, None, r_col=-20.0).tolist() == [-2.5]
    mask = torch.tensor([[True, True, False]])
    assert r_pred(robot, pred, mask, r_col=-20.0).tolist() == [-0.625]
    assert r_pred(robot, pred, torch.zeros(1, 3, dtype=torch.bool), r_col=-20.0).tolist() == [0.0]
    assert r_pred(robot, torch.zeros(1, 0, 5, 2), None, r_col=-20.0).tolist() == [0.0]


def test_r_pred_added_on_every_step_and_zeroed_without_predictions():
    robot, pred = _pred_batch([[1]] * 5)
    outcome = [NOTHING, GOAL, COLLISION, TIMEOUT, NOTHING]
    d = [1.0, 1.0, 1.0, 1.0, 0.1]
    out = call(make_fn("liu"), d, outcome=outcome, robot_pos=robot, pred_pos=pred)
    assert out.terms["r_pred"].tolist() == [-5.0] * 5
    fn = make_fn("liu", has_predictions=False)
    assert fn.pred_zeroed
    out = fn(
        outcome=torch.tensor(outcome),
        d_min=torch.tensor(d),
        goal_dist=torch.ones(5),
        potential=torch.ones(5),
    )
    assert (out.terms["r_pred"] == 0).all()
    assert not make_fn("dsrnn", has_predictions=False).pred_zeroed
    assert not make_fn("liu").pred_zeroed
    with pytest.raises(ValueError, match="pred_pos"):
        make_fn("liu")(
            outcome=torch.tensor(outcome),
            d_min=torch.tensor(d),
            goal_dist=torch.ones(5),
            potential=torch.ones(5),
        )


def test_liu_fork_preset_against_liu():
    """liu_fork: the TGRF fork's 'future' mode (its shared config), liu: the CN++ constants."""
    fork, liu = make_fn("liu_fork"), make_fn("liu")
    d = [0.0, 0.2, 0.3, 0.45, 0.5]
    torch.testing.assert_close(call(fork, d).terms["r_disc"],
                               torch.tensor([-1.25, -0.75, -0.5, -0.125, 0.0]))
    torch.testing.assert_close(call(liu, d).terms["r_disc"],
                               torch.tensor([-0.625, -0.125, 0.0, 0.0, 0.0]))
    assert call(fork, [0.3]).outcome.item() == DANGER and call(liu, [0.3]).outcome.item() == NOTHING
    robot, pred = _pred_batch([[1], [2], [5]])
    assert r_pred(robot, pred, None, r_col=PRESETS["liu_fork"].r_col).tolist() == [
        -2.5, -1.25, -0.15625]
    out = call(fork, [0.0, 1.0], robot_pos=robot[:2], pred_pos=pred[:2])
    assert out.terms["r_pred"].tolist() == [-2.5, -1.25]
    # the paper's "nine-fold" r_pred / r_disc (k = 1 hit vs r_disc at contact) fits liu only
    ratio = {n: -PRESETS[n].r_col / 4 / (PRESETS[n].disc_factor * PRESETS[n].d_disc * 0.25)
             for n in ("liu", "liu_fork")}
    assert ratio == {"liu": 8.0, "liu_fork": 2.0}


# ---------------------------------------------------------------- r_pred timing
def test_r_pred_timing_auto_resolution():
    """"auto" is the predictor's own timing (`Predictor.r_pred_timing`); the registered ones
    declare the reference's: post-move for GST only."""
    from crowdrl.predict.base import make_predictor

    assert RewardConfig().r_pred_timing == "auto"
    assert resolve_pred_timing("auto", "post_move") == "post_move"
    for own in ("pre_move", None):
        assert resolve_pred_timing("auto", own) == "pre_move"
    for timing in ("pre_move", "post_move"):
        assert resolve_pred_timing(timing, "post_move") == timing
        assert resolve_pred_timing(timing, None) == timing
    with pytest.raises(ValueError, match="r_pred_timing"):
        resolve_pred_timing("later", "post_move")
    assert make_predictor("gst").r_pred_timing == "post_move"
    assert make_predictor("const_vel").r_pred_timing == make_predictor("truth").r_pred_timing == (
        "pre_move")


def test_add_post_move_pred_replaces_r_pred_and_is_zero_on_done():
    fn = make_fn("tgrf")
    robot, pred = _pred_batch([[3]] * 4)
    outcome = [NOTHING, GOAL, COLLISION, TIMEOUT]
    pre = call(fn, [1.0] * 4, outcome=outcome, robot_pos=robot, pred_pos=pred,
               goal_dist=torch.full((4,), 4.5), with_pred=False)
    assert (pre.terms["r_pred"] == 0).all()
    # the moved robot at (0.3, 0) is hit at k = 1 by human 0's fresh prediction (0.6, 0)
    fresh = torch.full((4, 3, 5, 2), 10.0)
    fresh[:, 0, 0] = torch.tensor([0.6, 0.0])
    post = fn.add_post_move_pred(pre, robot_pos=torch.tensor([[0.3, 0.0]] * 4), pred_pos=fresh,
                                 pred_mask=torch.ones(4, 3, dtype=torch.bool))
    assert post.terms["r_pred"].tolist() == [-2.5, 0.0, 0.0, 0.0]
    assert post.reward.tolist() == pytest.approx([1.5 * 0.5 - 2.5, 10.0, -10.0, 0.0])
    torch.testing.assert_close(sum(post.terms.values()), post.reward)
    assert list(post.terms) == list(TERM_NAMES)
    assert torch.equal(post.outcome, pre.outcome) and torch.equal(post.potential, pre.potential)
    no_pred = make_fn("tgrf", has_predictions=False)
    pre = call(no_pred, [1.0], robot_pos=robot[:1], pred_pos=pred[:1])
    post = no_pred.add_post_move_pred(pre, robot_pos=robot[:1], pred_pos=fresh[:1], pred_mask=None)
    assert post.terms["r_pred"].tolist() == [0.0]


# ---------------------------------------------------------------- composition
def test_precedence_and_terms_sum():
    robot, pred = _pred_batch([[2]] * 6)
    outcome = [TIMEOUT, COLLISION, GOAL, NOTHING, NOTHING, GOAL]
    d = [0.1, 0.1, 0.1, 0.1, 1.0, 1.0]
    fn = make_fn("tgrf")
    out = call(
        fn, d, outcome=outcome, goal_dist=torch.full((6,), 4.0), robot_pos=robot, pred_pos=pred
    )
    assert set(out.terms) == set(TERM_NAMES)
    assert torch.equal(sum(out.terms.values()), out.reward)
    r_disc_01 = -2.5 * math.exp(-0.01 / 0.08)
    expected = [0.0, -10.0, 10.0, r_disc_01, 1.5, 10.0]
    torch.testing.assert_close(out.reward - out.terms["r_pred"], torch.tensor(expected))
    assert out.terms["r_pred"].tolist() == [-1.25] * 6
    assert out.outcome.tolist() == [TIMEOUT, COLLISION, GOAL, DANGER, NOTHING, GOAL]
    for name in TERM_NAMES:  # only one of the outcome terms is active per step
        assert out.terms[name].shape == (6,)
    active = torch.stack([out.terms[n] != 0 for n in ("r_goal", "r_col", "r_disc", "r_pot")])
    assert active.sum(0).tolist() == [0, 1, 1, 1, 1, 1]


def test_potential_frozen_in_danger_then_paid():
    fn = make_fn("tgrf")
    goal_dists = [9.5, 9.0, 8.5, 8.0]
    d_mins = [1.0, 0.2, 0.2, 1.0]
    potential = torch.tensor([10.0])
    r_pot, outcomes = [], []
    for gd, d in zip(goal_dists, d_mins, strict=True):
        out = call(fn, [d], goal_dist=torch.tensor([gd]), potential=potential)
        potential = out.potential
        r_pot.append(out.terms["r_pot"].item())
        outcomes.append(out.outcome.item())
    assert outcomes == [NOTHING, DANGER, DANGER, NOTHING]
    assert r_pot == pytest.approx([0.75, 0.0, 0.0, 1.5 * 1.5])
    # unfrozen: the danger steps' progress is dropped
    fn = make_fn("tgrf", freeze_potential_in_danger=False)
    potential = torch.tensor([10.0])
    r_pot = []
    for gd, d in zip(goal_dists, d_mins, strict=True):
        out = call(fn, [d], goal_dist=torch.tensor([gd]), potential=potential)
        potential = out.potential
        r_pot.append(out.terms["r_pot"].item())
    assert r_pot == pytest.approx([0.75, 0.0, 0.0, 0.75])
    out = call(
        make_fn("tgrf"),
        [1.0],
        outcome=[GOAL],
        goal_dist=torch.tensor([0.2]),
        potential=torch.tensor([0.5]),
    )
    assert out.potential.tolist() == [0.5]  # terminal steps keep D_prev (reference)


def test_float64_and_batch_shapes():
    fn = make_fn("camrl")
    b, n = 7, 4
    g = torch.Generator().manual_seed(0)
    human_pos = torch.rand(b, n, 2, generator=g, dtype=torch.float64) * 2
    out = call(
        fn,
        torch.rand(b, generator=g, dtype=torch.float64),
        dtype=torch.float64,
        goal_dist=torch.ones(b, dtype=torch.float64),
        potential=torch.ones(b, dtype=torch.float64),
        robot_pos=torch.zeros(b, 2, dtype=torch.float64),
        pred_pos=torch.zeros(b, n, 5, 2, dtype=torch.float64),
        pred_mask=torch.ones(b, n, dtype=torch.bool),
        human_pos=human_pos,
        human_vel=torch.randn(b, n, 2, generator=g, dtype=torch.float64),
        human_radius=torch.full((b, n), 0.3, dtype=torch.float64),
    )
    assert out.reward.dtype == torch.float64 and out.reward.shape == (b,)
    assert all(t.dtype == torch.float64 for t in out.terms.values())


def test_camrl_warning_zone_is_speed_dependent():
    fn = make_fn("camrl")
    # human 0.5 m (surface) ahead of the robot: outside the static 0.25 m zone ...
    d = torch.tensor([0.5, 0.5, 0.5])
    pos = torch.tensor([[[1.1, 0.0]]]).expand(3, 1, 2)
    vel = torch.tensor([[[0.0, 0.0]], [[-1.0, 0.0]], [[1.0, 0.0]]])  # still, towards, away
    out = call(fn, d, human_pos=pos, human_vel=vel, human_radius=torch.full((3, 1), 0.3))
    # ... inside the 0.75 m zone of a human walking at the robot, outside behind a walking human
    assert out.outcome.tolist() == [NOTHING, DANGER, NOTHING]
    torch.testing.assert_close(out.terms["r_disc"], torch.tensor([0.0, -10 * 0.25 * 0.25, 0.0]))
    with pytest.raises(ValueError, match="human_vel"):
        call(fn, d)


# ---------------------------------------------------------------- config validation
@pytest.mark.parametrize(
    "field, value",
    [
        ("sigma_disc", 0.0),
        ("sigma_pot", -1.0),
        ("d_disc", -0.1),
        ("disc_shape", "cubic"),
        ("pot_shape", "quadratic"),
        ("disc_amplitude", "both"),
        ("danger_zone", "ellipse"),
        ("pred_exponent_offset", -1),
        ("r_pred_timing", "later"),
    ],
)
def test_bad_config_names_field(field, value):
    with pytest.raises(ValueError, match=field):
        RewardConfig(**{field: value}).validate()
    with pytest.raises(ValueError, match=field):
        get_preset("tgrf", **{field: value})


def test_unknown_preset_and_field():
    with pytest.raises(ValueError, match="camrl.*dsrnn.*liu.*scan.*tgrf"):
        get_preset("sarl")
    with pytest.raises(ValueError, match="w_dsic"):
        get_preset("tgrf", w_dsic=1.0)
    with pytest.raises(ValueError, match="kinematics"):
        RewardFunction(RewardConfig(), has_predictions=False, kinematics="car", dt=0.25)
    cfg = get_preset("liu", r_col=-5.0)
    assert cfg.r_col == -5.0 and PRESETS["liu"].r_col == -20.0


def test_config_fields_are_plain():
    """Hydra schema types only: scalars, and the added terms' name list and number dict."""
    import dataclasses

    for f in dataclasses.fields(RewardConfig):
        assert f.type in ("float", "int", "str", "bool", "list[str]", "dict[str, float]"), f.name
