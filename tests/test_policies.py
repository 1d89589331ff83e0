"""Tests of crowdrl.policies: shapes, masking, recurrent resets and modes, PPO loss gradients."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torch import nn

from crowdrl.policies import (
    FEATURES_KEY,
    LOG_PROB_KEY,
    build_actor_critic,
    policy_mflops,
)
from crowdrl.policies.common import RecurrentTrunk
from crowdrl.policies.gru import ResetGRU

N = 6


@pytest.fixture(autouse=True, scope="module")
def _single_thread(one_thread):
    yield


def make_obs(batch: tuple[int, ...], n: int = N, e: int = 12, seed: int = 0, p_init: float = 0.0):
    g = torch.Generator().manual_seed(seed)
    dhn = torch.randint(1, n + 1, batch, generator=g)
    edges = torch.randn(*batch, n, e, generator=g)
    undetected = torch.arange(n) >= dhn.unsqueeze(-1)
    edges = edges.masked_fill(undetected.unsqueeze(-1), 15.0)
    return TensorDict(
        robot_node=torch.randn(*batch, 7, generator=g),
        temporal_edges=torch.randn(*batch, 2, generator=g),
        spatial_edges=edges,
        detected_human_num=dhn,
        visible_masks=torch.ones(*batch, n, dtype=torch.bool),
        is_init=torch.rand(*batch, 1, generator=g) < p_init,
        batch_size=batch,
    )


def run(ac, td):
    """Actor then critic, without sampling noise in the comparison keys."""
    with torch.no_grad():
        ac.actor(td)
        ac.critic(td)
    return td


def step_through(ac, seq, h0):
    """Run the ``[B, T]`` observations ``seq`` one step at a time from the hidden state ``h0``,
    as the rollout does: the stacked ``loc`` and ``state_value`` ``[B, T, ...]`` and the last
    hidden state."""
    state = dict(h0)
    locs, values = [], []
    for t in range(seq.shape[1]):
        step = seq[:, t].clone()
        for k, v in state.items():
            step["recurrent_state", k] = v
        step = run(ac, step)
        locs.append(step["loc"])
        values.append(step["state_value"])
        state = {k: step["next", "recurrent_state", k] for k in state}
    return torch.stack(locs, 1), torch.stack(values, 1), state


POLICY_SIZES = [(p, s) for p in ("hh_attn", "dsrnn") for s in ("paper", "small")]


@pytest.mark.parametrize("policy,size", POLICY_SIZES)
@pytest.mark.parametrize("edge_dim", [2, 12])
def test_output_shapes(policy: str, size: str, edge_dim: int) -> None:
    torch.manual_seed(0)
    ac = build_actor_critic(policy, size=size, num_humans=N, edge_dim=edge_dim)
    for batch in [(3,), (2, 4)]:
        td = run(ac, make_obs(batch, e=edge_dim))
        assert td["action"].shape == (*batch, 2)
        assert td["loc"].shape == td["scale"].shape == (*batch, 2)
        assert td[LOG_PROB_KEY].shape == batch
        assert td["state_value"].shape == (*batch, 1)
        for key, shape in ac.state_shapes.items():
            assert td["next", "recurrent_state", key].shape == (*batch, *shape)
        assert torch.isfinite(td["action"]).all() and torch.isfinite(td["state_value"]).all()
    init = ac.initial_state(5)
    assert set(init["recurrent_state"].keys()) == set(ac.state_shapes)
    spec = ac.recurrent_spec((5,))
    assert spec.is_in(init)


@pytest.mark.parametrize("pack", [True, False])
def test_hh_attn_masks_undetected_humans(pack: bool) -> None:
    torch.manual_seed(0)
    ac = build_actor_critic("hh_attn", size="small", num_humans=N, pack_detected=pack)
    for batch in [(4,), (3, 5)]:
        td = make_obs(batch, p_init=0.3)
        td["detected_human_num"] = torch.randint(1, N, batch)  # at least one undetected row
        ref = run(ac, td.clone())
        changed = td.clone()
        undetected = torch.arange(N) >= td["detected_human_num"].unsqueeze(-1)
        noise = torch.randn_like(td["spatial_edges"]) * 5
        changed["spatial_edges"] = torch.where(undetected.unsqueeze(-1), noise, td["spatial_edges"])
        out = run(ac, changed)
        torch.testing.assert_close(out["loc"], ref["loc"], atol=1e-6, rtol=1e-5)
        torch.testing.assert_close(out["state_value"], ref["state_value"], atol=1e-6, rtol=1e-5)
        # sanity: a detected row does change the output
        changed["spatial_edges"] = td["spatial_edges"] + 0.5
        assert not torch.allclose(run(ac, changed)["loc"], ref["loc"])


def test_hh_attn_pack_and_fuse_are_exact() -> None:
    torch.manual_seed(0)
    dense = build_actor_critic("hh_attn", size="small", num_humans=N, pack_detected=False)
    packed = build_actor_critic("hh_attn", size="small", num_humans=N, pack_detected=True)
    packed.load_state_dict(dense.state_dict())
    td = make_obs((8, 10), p_init=0.1)  # enough rows to fuse
    a, b = run(dense, td.clone()), run(packed, td.clone())
    torch.testing.assert_close(a["loc"], b["loc"], atol=1e-5, rtol=1e-4)
    torch.testing.assert_close(a["state_value"], b["state_value"], atol=1e-5, rtol=1e-4)
    base = dense.trunk.base
    x = torch.randn(50, base.spatial_attn.attn_size)
    with torch.no_grad():
        fused = base.fused_weights()
        assert base.fused_weights() is fused  # cached without grad
        torch.testing.assert_close(
            base.spatial_attn.qkv(x, fused[:2]), base.spatial_attn.qkv(x), atol=1e-5, rtol=1e-4
        )
        torch.testing.assert_close(
            base._spatial_out(x, fused[2:]), base._spatial_out(x), atol=1e-5, rtol=1e-4
        )
        base.spatial_attn.q_linear.weight.add_(0.1)
        assert base.fused_weights() is not fused  # a parameter changed: recomposed
        again = base.fused_weights()
        base.spatial_attn.q_linear.weight.data.add_(0.1)  # no version bump: still cached
        assert base.fused_weights() is again
        base.clear_cache()
        assert base.fused_weights() is not again
    # few rows with grad on: the two-matmul form; no grad: the composed form
    small = make_obs((2,), seed=4)
    with_grad = dense.actor(small.clone())["loc"]
    assert with_grad.requires_grad
    torch.testing.assert_close(with_grad.detach(), run(dense, small)["loc"], atol=1e-5, rtol=1e-4)


@pytest.mark.parametrize("backend", ["native", "torch"])
def test_hh_attn_packed_gradients_match_dense(backend: str, monkeypatch: pytest.MonkeyPatch
                                              ) -> None:
    """The packed CPU path (ragged HH attention, packed RH attention) has the dense path's
    parameter gradients, in float64 to rounding."""
    from crowdrl.policies import attention

    if backend == "native" and not attention.EXT.available():
        pytest.skip(f"native attention unavailable: {attention.EXT.error}")
    monkeypatch.setenv("CROWDRL_ATTN_NATIVE", "1" if backend == "native" else "0")
    torch.manual_seed(0)
    nets = [build_actor_critic("hh_attn", size="small", num_humans=N, pack_detected=p).double()
            for p in (False, True)]
    nets[1].load_state_dict(nets[0].state_dict())
    td = make_obs((6, 7), p_init=0.1).apply(
        lambda x: x.double() if x.is_floating_point() else x)
    grads = []
    for ac in nets:
        out = ac.critic(ac.actor(td.clone()))
        (out["loc"].sum() + out["state_value"].square().sum()).backward()
        grads.append({k: p.grad for k, p in ac.named_parameters()})
    assert grads[0].keys() == grads[1].keys()
    for k in grads[0]:
        torch.testing.assert_close(grads[1][k], grads[0][k], atol=1e-10, rtol=1e-8, msg=k)


@pytest.mark.parametrize("policy", ["hh_attn", "dsrnn"])
def test_policy_kernels_native_and_torch_agree(policy: str, monkeypatch: pytest.MonkeyPatch
                                               ) -> None:
    """The whole actor-critic (sequence mode, resets inside) with the native policy kernels and
    with their torch twins (what CUDA runs): the same outputs and parameter gradients in
    float64, to rounding."""
    torch.manual_seed(0)
    ac = build_actor_critic(policy, size="small", num_humans=N).double()
    td = make_obs((5, 6), p_init=0.2).apply(
        lambda x: x.double() if x.is_floating_point() else x)
    res = {}
    for flag in ("1", "0"):
        monkeypatch.setenv("CROWDRL_ATTN_NATIVE", flag)
        monkeypatch.setenv("CROWDRL_GRU_NATIVE", flag)
        ac.zero_grad()
        out = ac.critic(ac.actor(td.clone()))
        (out["loc"].sum() + out["state_value"].square().sum()).backward()
        res[flag] = (out["loc"].detach(), {k: p.grad.clone() for k, p in ac.named_parameters()
                                            if p.grad is not None})
    torch.testing.assert_close(res["1"][0], res["0"][0], atol=1e-10, rtol=1e-8)
    assert res["1"][1].keys() == res["0"][1].keys() and len(res["0"][1]) > 10
    for k, g in res["0"][1].items():
        torch.testing.assert_close(res["1"][1][k], g, atol=1e-10, rtol=1e-8, msg=k)


def test_hh_self_attention_matches_multihead_attention() -> None:
    torch.manual_seed(0)
    ac = build_actor_critic("hh_attn", size="small", num_humans=N, pack_detected=False)
    base = ac.trunk.base
    sa = base.spatial_attn
    edges = torch.randn(5, N, 12)
    valid = torch.arange(N) < torch.tensor([1, 2, 3, 6, 4]).unsqueeze(-1)
    feat, _, _ = base._human_features(edges, valid)
    emb = sa.embedding_layer(edges).transpose(0, 1)  # the reference is sequence-first
    z, _ = sa.multihead_attn(
        sa.q_linear(emb), sa.k_linear(emb), sa.v_linear(emb), key_padding_mask=~valid
    )
    ref = base.spatial_linear(z.transpose(0, 1))
    torch.testing.assert_close(feat[valid], ref[valid], atol=1e-5, rtol=1e-4)


def test_small_attention_matches_sdpa_values_and_gradients() -> None:
    """The CPU attention is softmax(q k^T / sqrt(d), masked) v, forward and backward."""
    from crowdrl.policies.attention import SmallAttention, masked_attention

    g = torch.Generator().manual_seed(0)
    P, h, n, d = 6, 3, 7, 5
    valid = torch.arange(n) < torch.tensor([1, 7, 3, 5, 2, 6]).unsqueeze(-1)
    qkv = [torch.randn(P, h, n, d, generator=g, dtype=torch.float64, requires_grad=True)
           for _ in range(3)]
    w = torch.randn(P, h, n, d, generator=g, dtype=torch.float64)
    outs = {}
    for impl in ("small", "sdpa"):
        z = masked_attention(*qkv, valid, impl=impl)
        grads = torch.autograd.grad((z * w).sum(), qkv)
        outs[impl] = (z.detach(), grads)
    torch.testing.assert_close(outs["small"][0], outs["sdpa"][0])
    for a, b in zip(outs["small"][1], outs["sdpa"][1], strict=True):
        torch.testing.assert_close(a, b)
    # masked keys get no gradient; the hand-written backward passes torch's gradcheck
    assert outs["small"][1][1][~valid[:, None, :, None].expand(P, h, n, d)].abs().max() == 0
    flat = [x.detach().reshape(P * h, n, d).requires_grad_() for x in qkv]
    assert torch.autograd.gradcheck(lambda q, k, v: SmallAttention.apply(q, k, v, valid, 0.4),
                                    flat)
    with pytest.raises(ValueError, match="impl"):
        masked_attention(*qkv, valid, impl="flash")


def test_packed_attention_is_the_padded_attention_of_the_valid_rows() -> None:
    """PackedAttention = masked attention over the zero-padded grid, read at the valid rows;
    forward and backward (torch's gradcheck on the hand-written backward)."""
    from crowdrl.policies.attention import PackedAttention, masked_attention, packed_attention

    g = torch.Generator().manual_seed(1)
    P, h, n, d = 5, 2, 6, 4
    valid = torch.arange(n) < torch.tensor([1, 6, 3, 4, 2]).unsqueeze(-1)
    rows, cols = valid.nonzero(as_tuple=True)
    R = rows.numel()
    qkv = torch.randn(R, 3, h, d, generator=g, dtype=torch.float64, requires_grad=True)
    w = torch.randn(R, h * d, generator=g, dtype=torch.float64)
    z = packed_attention(qkv, rows, cols, valid)
    (gz,) = torch.autograd.grad((z * w).sum(), qkv)
    dense = torch.zeros(P, n, 3, h, d, dtype=torch.float64)
    dense[rows, cols] = qkv.detach()
    dense.requires_grad_()
    q, k, v = dense.permute(2, 0, 3, 1, 4)
    ref = masked_attention(q, k, v, valid, impl="sdpa").transpose(1, 2)[rows, cols]
    (gref,) = torch.autograd.grad((ref.reshape(R, h * d) * w).sum(), dense)
    torch.testing.assert_close(z, ref.reshape(R, h * d))
    torch.testing.assert_close(gz, gref[rows, cols])
    x0 = qkv.detach().requires_grad_()
    assert torch.autograd.gradcheck(lambda x: PackedAttention.apply(x, rows, cols, valid, 0.3),
                                    (x0,))


def test_reset_gru_matches_nn_gru() -> None:
    torch.manual_seed(0)
    g = ResetGRU(5, 7)
    x, h0 = torch.randn(3, 4, 5), torch.randn(3, 7)
    out = g(x, h0, torch.zeros(3, 4, dtype=torch.bool))
    ref, _ = g.gru(x.transpose(0, 1), h0.unsqueeze(0))
    torch.testing.assert_close(out, ref.transpose(0, 1), atol=1e-6, rtol=1e-5)


@pytest.mark.parametrize("policy", ["hh_attn", "dsrnn"])
def test_state_resets_at_is_init(policy: str) -> None:
    torch.manual_seed(0)
    ac = build_actor_critic(policy, size="small", num_humans=N)
    td = make_obs((4,))
    fresh = run(ac, td.clone())  # no state: zeros
    stale = td.clone()
    for key, shape in ac.state_shapes.items():
        stale["recurrent_state", key] = torch.randn(4, *shape)
    not_reset = run(ac, stale.clone())
    assert not torch.allclose(not_reset["loc"], fresh["loc"])
    stale["is_init"] = torch.ones(4, 1, dtype=torch.bool)
    reset = run(ac, stale)
    torch.testing.assert_close(reset["loc"], fresh["loc"])
    torch.testing.assert_close(reset["state_value"], fresh["state_value"])
    for key in ac.state_shapes:
        torch.testing.assert_close(
            reset["next", "recurrent_state", key], fresh["next", "recurrent_state", key]
        )


@pytest.mark.parametrize("policy,size", POLICY_SIZES)
def test_sequence_mode_equals_single_steps(policy: str, size: str) -> None:
    torch.manual_seed(0)
    B, T = 3, 7
    ac = build_actor_critic(policy, size=size, num_humans=N)
    seq = make_obs((B, T), seed=1)
    is_init = torch.zeros(B, T, 1, dtype=torch.bool)
    is_init[0, 3] = is_init[1, 5] = is_init[2, 0] = True
    seq["is_init"] = is_init
    h0 = {k: torch.randn(B, *s) for k, s in ac.state_shapes.items()}
    locs, values, state = step_through(ac, seq, h0)
    # the stored rollout state: h0 at t=0, then whatever (only t=0 is read)
    for k, s in ac.state_shapes.items():
        stored = torch.randn(B, T, *s)
        stored[:, 0] = h0[k]
        seq["recurrent_state", k] = stored
    out = run(ac, seq)
    torch.testing.assert_close(out["loc"], locs, atol=2e-5, rtol=1e-4)
    torch.testing.assert_close(out["state_value"], values, atol=2e-5, rtol=1e-4)
    for k in state:
        torch.testing.assert_close(
            out["next", "recurrent_state", k][:, -1], state[k], atol=2e-5, rtol=1e-4
        )


@pytest.mark.parametrize("policy", ["hh_attn", "dsrnn"])
def test_act_and_log_std(policy: str) -> None:
    torch.manual_seed(0)
    ac = build_actor_critic(policy, size="small", num_humans=N)
    torch.testing.assert_close(ac.actor_head.log_std.detach(), torch.zeros(2))
    td = ac.act(make_obs((5,)), deterministic=True)
    torch.testing.assert_close(td["action"], td["loc"])
    torch.testing.assert_close(td["scale"], torch.ones(5, 2))
    td = ac.act(make_obs((5,)), deterministic=False)
    assert not torch.allclose(td["action"], td["loc"])
    assert not td["action"].requires_grad


def _fake_batch(ac, B: int = 4, T: int = 6) -> TensorDict:
    td = make_obs((B, T), p_init=0.2, seed=3)
    with torch.no_grad():
        ac.actor(td)
        ac.critic(td)
    td["advantage"] = torch.randn(B, T, 1)
    td["value_target"] = td["state_value"] + torch.randn(B, T, 1)
    td["action"] = td["action"] + 0.1 * torch.randn(B, T, 2)
    return td.exclude(FEATURES_KEY)


@pytest.mark.parametrize("policy", ["hh_attn", "dsrnn"])
def test_clip_ppo_loss_gradients(policy: str, monkeypatch: pytest.MonkeyPatch) -> None:
    from torchrl.objectives import ClipPPOLoss

    torch.manual_seed(0)
    ac = build_actor_critic(policy, size="small", num_humans=N)
    loss = ClipPPOLoss(
        ac.actor,
        ac.critic,
        clip_epsilon=0.2,
        clip_value=0.2,
        entropy_coeff=0.0,
        critic_coeff=0.5,
        loss_critic_type="l2",
    )
    assert loss.tensor_keys.sample_log_prob == LOG_PROB_KEY
    td = _fake_batch(ac)

    calls = []
    trunk_forward = RecurrentTrunk.forward

    def counting(self, data):
        calls.append(data.batch_size)
        return trunk_forward(self, data)

    monkeypatch.setattr(RecurrentTrunk, "forward", counting)
    out = loss(td)
    assert len(calls) == 1  # actor and critic share one trunk pass
    total = out["loss_objective"] + out["loss_critic"] + out["loss_entropy"]
    assert torch.isfinite(total)
    total.backward()
    grads = {n: p.grad.clone() for n, p in ac.named_parameters()}
    for name, g in grads.items():
        assert torch.isfinite(g).all(), name
    for prefix in ("trunk.", "actor_head.", "critic_head."):
        assert any(g.abs().sum() > 0 for n, g in grads.items() if n.startswith(prefix)), prefix
    assert grads["actor_head.log_std"].abs().sum() > 0
    last_trunk = [n for n in grads if n.startswith("trunk.")][-1]
    assert grads[last_trunk].abs().sum() > 0

    # the same gradients as running the trunk twice (no feature re-use)
    ac.zero_grad()
    monkeypatch.setattr(RecurrentTrunk, "has_fresh_features", lambda self, data: False)
    out = loss(td)
    assert len(calls) == 3
    (out["loss_objective"] + out["loss_critic"] + out["loss_entropy"]).backward()
    for name, p in ac.named_parameters():
        torch.testing.assert_close(p.grad, grads[name], atol=1e-6, rtol=1e-4, msg=name)


def test_critic_recomputes_stale_features() -> None:
    torch.manual_seed(0)
    ac = build_actor_critic("dsrnn", size="small", num_humans=N)
    td = make_obs((3,))
    with torch.no_grad():
        ac.actor(td)
        assert ac.trunk.has_fresh_features(td)
        copy = td.clone()  # a copy is not the tensor the trunk produced
        assert not ac.trunk.has_fresh_features(copy)
    assert not ac.trunk.has_fresh_features(td)  # grad on, features without graph
    with torch.no_grad():
        for p in ac.trunk.parameters():
            p.add_(0.01)
        assert not ac.trunk.has_fresh_features(td)  # parameters changed since


def test_step_mdp_moves_recurrent_state() -> None:
    from torchrl.envs.utils import step_mdp

    ac = build_actor_critic("dsrnn", size="small", num_humans=N)
    td = run(ac, make_obs((3,)))
    td["next"].update(make_obs((3,), seed=1))
    nxt = step_mdp(td)
    for k in ac.state_shapes:
        assert nxt["recurrent_state", k] is td["next", "recurrent_state", k]


@pytest.mark.parametrize("edge_dim", [2, 12])
def test_mflops(edge_dim: int) -> None:
    for policy in ("hh_attn", "dsrnn"):
        paper = policy_mflops(policy, "paper", 20, edge_dim)
        small = policy_mflops(policy, "small", 20, edge_dim)
        assert 0 < small < paper / 10
    dense = policy_mflops("hh_attn", "paper", 20, edge_dim)
    assert policy_mflops("hh_attn", "paper", 20, edge_dim, fused=True, detected=10) < 0.3 * dense


def test_param_init() -> None:
    ac = build_actor_critic("hh_attn", size="paper", num_humans=N)
    w = ac.critic_head.critic[0].weight
    torch.testing.assert_close(w @ w.T, 2.0 * torch.eye(w.shape[0]), atol=1e-4, rtol=0)
    assert torch.all(ac.actor_head.dist_mean.bias == 0)
    gru = ac.trunk.base.node_rnn.gru.gru
    assert torch.all(gru.bias_hh_l0 == 0)
    assert isinstance(ac.trunk.base.spatial_attn.multihead_attn, nn.MultiheadAttention)
    names = [n for n, _ in ac.named_parameters()]
    assert len(names) == len(set(names)) == len(ac.state_dict())


def _mock_env(batch: int = 3, episode_len: int = 4):
    """A tiny batched EnvBase with the crowdrl observation keys and fixed-length episodes."""
    from torchrl.data import Composite, Unbounded
    from torchrl.envs import EnvBase

    class MockCrowdEnv(EnvBase):
        def __init__(self) -> None:
            super().__init__(batch_size=torch.Size([batch]))
            B = batch
            self.observation_spec = Composite(
                robot_node=Unbounded((B, 7)),
                temporal_edges=Unbounded((B, 2)),
                spatial_edges=Unbounded((B, N, 2)),
                detected_human_num=Unbounded((B,), dtype=torch.int64),
                is_init=Unbounded((B, 1), dtype=torch.bool),
                shape=(B,),
            )
            self.action_spec = Unbounded((B, 2))
            self.reward_spec = Unbounded((B, 1))
            self.t = torch.zeros(B, dtype=torch.long)

        def _obs(self, is_init: torch.Tensor) -> TensorDict:
            td = make_obs((batch,), e=2, seed=int(torch.randint(1000, ())))
            td["is_init"] = is_init.view(batch, 1)
            return td.exclude("visible_masks")

        def _reset(self, td):
            mask = torch.ones(batch, dtype=torch.bool)
            if td is not None and "_reset" in td.keys():
                mask = td["_reset"].view(batch)
            self.t[mask] = 0
            out = self._obs(mask.clone())
            out["done"] = out["terminated"] = torch.zeros(batch, 1, dtype=torch.bool)
            return out

        def _step(self, td):
            self.t += 1
            out = self._obs(torch.zeros(batch, dtype=torch.bool))
            out["done"] = (self.t >= episode_len).view(batch, 1)
            out["terminated"] = out["done"].clone()
            out["reward"] = torch.randn(batch, 1)
            return out

        def _set_seed(self, seed):
            return seed

    return MockCrowdEnv()


@pytest.mark.parametrize("policy", ["hh_attn", "dsrnn"])
def test_rollout_with_primer_and_shifted_gae(policy: str) -> None:
    from torchrl.envs import TransformedEnv
    from torchrl.objectives.value import GAE

    torch.manual_seed(0)
    ac = build_actor_critic(policy, size="small", num_humans=N, edge_dim=2)
    env = TransformedEnv(_mock_env(), ac.make_primer())
    T = 9
    with torch.no_grad():
        ro = env.rollout(T, ac.actor, break_when_any_done=False)
    init = ro["is_init"].squeeze(-1)[:, 1:]
    assert init.any()
    for k in ac.state_shapes:  # carried over between steps, zeroed at resets
        now, prev = ro["recurrent_state", k][:, 1:], ro["next", "recurrent_state", k][:, :-1]
        assert torch.equal(now[~init], prev[~init])
        assert torch.all(now[init] == 0)
    with torch.no_grad():
        seq = ac.actor(ro.clone())  # sequence mode reproduces the rollout
        torch.testing.assert_close(seq["loc"], ro["loc"], atol=1e-5, rtol=1e-4)
        v_root = torch.stack([ac.critic(ro[:, t].clone())["state_value"] for t in range(T)], 1)
        v_next = torch.stack(
            [ac.critic(ro[:, t]["next"].clone())["state_value"] for t in range(T)], 1
        )
        data = ro.clone()
        GAE(gamma=0.99, lmbda=0.95, value_network=ac.critic, shifted=True)(data)
        exact = ac.add_values(ro.clone())
        adv = GAE(gamma=0.99, lmbda=0.95, value_network=None)(exact.clone())["advantage"]
    # add_values: exact everywhere (single-step calls with the stored states)
    torch.testing.assert_close(exact["state_value"], v_root, atol=1e-5, rtol=1e-4)
    torch.testing.assert_close(exact["next", "state_value"], v_next, atol=1e-5, rtol=1e-4)
    assert adv.shape == (3, T, 1) and torch.isfinite(adv).all()
    # torchrl's shifted GAE: exact root values and live next values, except the last step when
    # it is an episode start (torchrl ORs the root is_init into next.is_init)
    torch.testing.assert_close(data["state_value"], v_root, atol=1e-5, rtol=1e-4)
    live = ~data["next", "done"].squeeze(-1)
    live[:, -1] &= ~ro["is_init"][:, -1, 0]
    torch.testing.assert_close(
        data["next", "state_value"][live], v_next[live], atol=1e-5, rtol=1e-4
    )


@pytest.mark.parametrize("policy", ["hh_attn", "dsrnn"])
def test_step_is_critic_of_actor(policy: str) -> None:
    """``ActorCritic.step`` (the rollout's one trunk pass) writes the keys and numbers of
    ``critic(actor(td))``, with the same random draws."""
    e = 12 if policy == "hh_attn" else 2
    torch.manual_seed(0)
    ac = build_actor_critic(policy, size="small", num_humans=N, edge_dim=e)
    td = make_obs((6,), e=e, p_init=0.3)
    td.update(ac.initial_state(6).apply(torch.randn_like))
    a, b = td.clone(), td.clone()
    with torch.no_grad():
        torch.manual_seed(1)
        a = ac.critic(ac.actor(a))
    torch.manual_seed(1)
    b = ac.step(b)
    assert set(a.keys(True, True)) == set(b.keys(True, True))
    for k in a.keys(True, True):
        assert torch.equal(a[k], b[k]), k


def test_registered_trunk_answers_any_crowd_size_without_a_build() -> None:
    """The registered trunk class says whether a policy runs on any crowd size (no net built);
    a policy registered without one is asked through a built net; a builder that makes
    another class than its registered trunk is refused."""
    from crowdrl.policies import (
        POLICIES,
        build_actor_critic,
        policy_any_crowd_size,
        register_policy,
    )
    from crowdrl.policies.dsrnn import DSRNNNet
    from crowdrl.policies.registry import POLICY_ENV_FIELDS, POLICY_TRUNKS

    def no_build():
        raise AssertionError("built a net")

    assert policy_any_crowd_size("hh_attn", no_build)
    assert policy_any_crowd_size("hh_attn_lidar", no_build)
    assert not policy_any_crowd_size("dsrnn", no_build)
    built = []
    register_policy("t_untyped", POLICIES["hh_attn"])
    register_policy("t_wrong", POLICIES["hh_attn"], trunk=DSRNNNet)
    try:
        def build():
            built.append(1)
            return build_actor_critic("t_untyped", size="small", edge_dim=2)

        assert policy_any_crowd_size("t_untyped", build) and built == [1]
        with pytest.raises(TypeError, match="made a HHAttnNet, not the registered trunk DSRNNNet"):
            build_actor_critic("t_wrong", size="small", edge_dim=2)
    finally:
        for name in ("t_untyped", "t_wrong"):
            POLICIES.pop(name)
            POLICY_ENV_FIELDS.pop(name)
            POLICY_TRUNKS.pop(name, None)
