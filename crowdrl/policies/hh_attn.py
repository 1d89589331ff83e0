"""HH Attn: the reference's `selfAttn_merge_SRNN` (CN++ / TGRF policy ``selfAttn_merge_srnn``).

Per env step (reference §5.1; widths of the ``paper`` size):

* robot encoder: ``cat(temporal_edges, robot_node)`` (9) -> Linear 256 + ReLU (orthogonal √2);
* human-human attention: each human's edge (E) -> Linear 128 + ReLU -> Linear 512 + ReLU ->
  separate q/k/v Linear(512, 512) -> ``nn.MultiheadAttention(512, 8)`` (its own in/out
  projections) with a key-padding mask on rows ``>= detected_human_num`` -> Linear(512, 256) +
  ReLU (orthogonal √2);
* robot-human attention (1 head): query Linear(256, 64) of the robot embedding, keys
  Linear(256, 64) of the human features, score x **N/√64** (the reference multiplies by
  ``num_edges / sqrt(d)``), masked with -1e9, softmax over N, weighted sum of the 256-d human
  features;
* node GRU: Linear(256, 64) + ReLU of the robot embedding and of the attention output, concat 128
  -> GRU(128, 128) -> Linear(128, 256) = the features of the actor and critic heads.

Layers without an explicit init keep PyTorch's default init, as in the reference.

Only the GRU is recurrent, so in sequence mode everything else runs once for all ``[M, T]``
positions and only ``h @ W_hh`` is stepped. Two exact speed-ups (same function of the same
parameters, so the same gradients up to float rounding):

* packing (CPU default): the per-human layers run on detected rows only. Undetected rows only
  ever enter as masked keys (HH attention) or with softmax weight exactly 0 (RH attention), so
  both attentions run on the packed rows too (`packed_attention`: the native ragged kernel;
  `packed_rh_attention`: a segment softmax).
* fusing: q_linear∘in_proj_q (and k, v) and out_proj∘spatial_linear are composed into single
  matmuls, halving the per-human cost. With grad, only when a call has enough rows to pay for the
  composition (PPO minibatches); without grad always, with the composed weights cached until a
  parameter changes (rollouts, evaluation).

Forward cost per env step, N = 20, E = 12 (`policy_mflops`): paper 83.7 MFLOP (reference, dense),
41.8 fused; small 1.70 MFLOP.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .attention import masked_attention, packed_attention
from .common import TrunkBase, gru_macs, head_macs, init_, linear_macs
from .gru import ResetGRU, is_batched
from .registry import register_policy


@dataclass(frozen=True)
class HHAttnSizes:
    """Widths of HH Attn (defaults: the reference's)."""

    robot_embed: int = 256  # robot_linear output
    edge_hidden: int = 128  # first human embedding layer
    attn_size: int = 512  # HH self-attention width
    attn_heads: int = 8
    human_feat: int = 256  # spatial_linear output (RH attention values)
    rh_attn: int = 64  # RH attention query/key width
    node_embed: int = 64  # EndRNN embeddings (GRU input = 2x)
    node_rnn: int = 128
    output: int = 256  # EndRNN output_linear = head input
    head_hidden: int = 256


SIZES: dict[str, HHAttnSizes] = {
    "paper": HHAttnSizes(),
    "small": HHAttnSizes(
        robot_embed=64,
        edge_hidden=32,
        attn_size=64,
        attn_heads=4,
        human_feat=64,
        rh_attn=32,
        node_embed=32,
        node_rnn=64,
        output=64,
        head_hidden=64,
    ),
}


class SpatialEdgeSelfAttn(nn.Module):
    """Human-human multi-head self-attention (reference `SpatialEdgeSelfAttn`), parameters only.

    The attention itself is computed by `HHAttnNet._human_features` with
    `crowdrl.policies.attention.masked_attention` on the `nn.MultiheadAttention` parameters
    (``in_proj_weight``, ``in_proj_bias``, ``out_proj``), which is what `nn.MultiheadAttention`
    computes (no dropout).
    """

    def __init__(self, edge_dim: int, hidden: int, attn_size: int, heads: int) -> None:
        super().__init__()
        self.embedding_layer = nn.Sequential(
            nn.Linear(edge_dim, hidden), nn.ReLU(), nn.Linear(hidden, attn_size), nn.ReLU()
        )
        self.q_linear = nn.Linear(attn_size, attn_size)
        self.v_linear = nn.Linear(attn_size, attn_size)
        self.k_linear = nn.Linear(attn_size, attn_size)
        self.multihead_attn = nn.MultiheadAttention(attn_size, heads)
        self.attn_size = attn_size
        self.heads = heads

    def fused_qkv_weights(self) -> tuple[Tensor, Tensor]:
        """``W_in_i @ W_i`` and ``W_in_i @ b_i + b_in_i`` for i = q, k, v: ``[3A, A]``, ``[3A]``."""
        A = self.attn_size
        w_in = self.multihead_attn.in_proj_weight.view(3, A, A)
        b_in = self.multihead_attn.in_proj_bias.view(3, A)
        lins = (self.q_linear, self.k_linear, self.v_linear)
        w_lin = torch.stack([m.weight for m in lins])  # [3, A, A]
        b_lin = torch.stack([m.bias for m in lins])  # [3, A]
        w = torch.bmm(w_in, w_lin).reshape(3 * A, A)
        b = (torch.bmm(w_in, b_lin.unsqueeze(-1)).squeeze(-1) + b_in).reshape(3 * A)
        return w, b

    def qkv(self, emb: Tensor, fused: tuple[Tensor, Tensor] | None = None) -> Tensor:
        """``[R, A] -> [R, 3A]``: (q, k, v) after q/k/v_linear and the MHA input projection,
        in one matmul if the `fused_qkv_weights` are given."""
        if fused is not None:
            return F.linear(emb, *fused)
        A = self.attn_size
        w_in = self.multihead_attn.in_proj_weight.view(3, A, A)
        b_in = self.multihead_attn.in_proj_bias.view(3, A)
        lins = (self.q_linear, self.k_linear, self.v_linear)
        w1 = torch.cat([m.weight for m in lins])
        b1 = torch.cat([m.bias for m in lins])
        x = F.linear(emb, w1, b1).view(-1, 3, A)
        return torch.cat([F.linear(x[:, i], w_in[i], b_in[i]) for i in range(3)], -1)


class HHAttnNet(TrunkBase):
    """The HH Attn trunk (see the module docstring); features = EndRNN output."""

    obs_keys = ("robot_node", "temporal_edges", "spatial_edges", "detected_human_num")
    any_crowd_size = True  # per-human layers and attention over however many rows N there are

    def __init__(
        self,
        sizes: HHAttnSizes,
        num_humans: int,
        edge_dim: int,
        pack_detected: bool | None = None,
    ) -> None:
        super().__init__()
        s = self.sizes = sizes
        self.num_humans = num_humans
        self.edge_dim = edge_dim
        self.pack_detected = pack_detected
        self.state_shapes = {"h_node": (s.node_rnn,)}
        self.feature_dim = s.output
        self.robot_linear = nn.Sequential(init_(nn.Linear(9, s.robot_embed)), nn.ReLU())
        self.spatial_attn = SpatialEdgeSelfAttn(edge_dim, s.edge_hidden, s.attn_size, s.attn_heads)
        self.spatial_linear = nn.Sequential(init_(nn.Linear(s.attn_size, s.human_feat)), nn.ReLU())
        # robot-human attention (EdgeAttention_M), default init
        self.attn = nn.Module()
        self.attn.temporal_edge_layer = nn.Linear(s.robot_embed, s.rh_attn)
        self.attn.spatial_edge_layer = nn.Linear(s.human_feat, s.rh_attn)
        # node RNN (EndRNN), default init for the Linear layers
        self.node_rnn = nn.Module()
        self.node_rnn.encoder_linear = nn.Linear(s.robot_embed, s.node_embed)
        self.node_rnn.edge_attention_embed = nn.Linear(s.human_feat, s.node_embed)
        self.node_rnn.gru = ResetGRU(2 * s.node_embed, s.node_rnn)
        self.node_rnn.output_linear = nn.Linear(s.node_rnn, s.output)
        # rows above which composing the Linear pairs costs less than it saves
        self._fuse_rows = (3 * s.attn_size + s.human_feat) // 4
        self._fused_cache: tuple[tuple, tuple[Tensor, ...]] | None = None

    def _fused_params(self) -> list[Tensor]:
        sa = self.spatial_attn
        mods = (sa.q_linear, sa.k_linear, sa.v_linear, sa.multihead_attn, self.spatial_linear)
        return [p for m in mods for p in m.parameters()]

    def clear_cache(self) -> None:
        """Forget the cached composed weights. Needed only after parameter writes that do not
        bump version counters (``param.data`` writes, ``fused=True`` optimisers)."""
        self._fused_cache = None

    def fused_weights(self) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """Composed (qkv weight, qkv bias, out weight, out bias).

        Without grad the result is cached until a parameter changes (object or version), so
        rollout steps with few rows also use the one-matmul form.
        """
        caching = not torch.is_grad_enabled()
        if caching:
            key = tuple((id(p), p._version, p.device, p.dtype) for p in self._fused_params())
            if self._fused_cache is not None and self._fused_cache[0] == key:
                return self._fused_cache[1]  # type: ignore[return-value]
        w_qkv, b_qkv = self.spatial_attn.fused_qkv_weights()
        out_proj = self.spatial_attn.multihead_attn.out_proj
        lin = self.spatial_linear[0]
        w_out = lin.weight @ out_proj.weight
        b_out = lin.weight @ out_proj.bias + lin.bias
        weights = (w_qkv, b_qkv, w_out, b_out)
        if caching:
            self._fused_cache = (key, weights)
        return weights

    def _spatial_out(self, z: Tensor, fused: tuple[Tensor, Tensor] | None = None) -> Tensor:
        """MHA out_proj then spatial_linear + ReLU: ``[R, A] -> [R, D]`` (one matmul if fused)."""
        if fused is not None:
            return F.relu(F.linear(z, *fused))
        return F.relu(self.spatial_linear[0](self.spatial_attn.multihead_attn.out_proj(z)))

    def _human_features(self, edges: Tensor, valid: Tensor
                        ) -> tuple[Tensor, Tensor, Tensor | None]:
        """Human features and RH keys: packed ``[R, D]``, ``[R, a]`` with each row's position
        in ``[0, P)`` (``valid``'s True entries in row-major order) if packing, else padded
        ``[P, N, D]``, ``[P, N, a]`` and None."""
        P, N, E = edges.shape
        pack = self.pack_detected
        if pack is None:
            pack = edges.device.type == "cpu"
        pack = pack and not is_batched(edges)
        flat = edges.reshape(P * N, E)
        idx = valid.reshape(-1).nonzero().squeeze(-1) if pack else None
        rows = idx // N if pack else None
        x = flat.index_select(0, idx) if pack else flat
        fuse = x.shape[0] > self._fuse_rows or not torch.is_grad_enabled()
        w = self.fused_weights() if fuse else (None, None, None, None)
        sa = self.spatial_attn
        A, h = sa.attn_size, sa.heads
        qkv = sa.qkv(sa.embedding_layer(x), (w[0], w[1]) if fuse else None)
        if pack:  # the detected rows' (q, k, v) in, their attention output out
            z = packed_attention(qkv.view(-1, 3, h, A // h), rows, idx % N, valid)
        else:
            q, k, v = qkv.view(P, N, 3, h, A // h).permute(2, 0, 3, 1, 4)  # [P, h, N, dh]
            z = masked_attention(q, k, v, valid).transpose(1, 2).reshape(P * N, A)
        feat = self._spatial_out(z, (w[2], w[3]) if fuse else None)
        key = self.attn.spatial_edge_layer(feat)
        if pack:
            return feat, key, rows
        return feat.view(P, N, -1), key.view(P, N, -1), None

    def robot_embedding(self, obs: Mapping[str, Tensor], P: int) -> Tensor:
        """The robot node's embedding ``[P, Dr]`` of ``cat(temporal_edges, robot_node)``: the
        RH attention's query and the node GRU's first input (a subclass may add sensors)."""
        robot_in = torch.cat([obs["temporal_edges"], obs["robot_node"]], -1).reshape(P, 9)
        return self.robot_linear(robot_in)

    def forward(
        self, obs: Mapping[str, Tensor], state: Mapping[str, Tensor], is_init: Tensor
    ) -> tuple[Tensor, dict[str, Tensor]]:
        edges = obs["spatial_edges"]
        M, T, N, E = edges.shape
        P = M * T
        robot = self.robot_embedding(obs, P)  # [P, Dr]
        dhn = obs["detected_human_num"].reshape(P, 1).clamp(1, N)
        valid = torch.arange(N, device=edges.device) < dhn  # [P, N]
        feat, key, rows = self._human_features(edges.reshape(P, N, E), valid)
        query = self.attn.temporal_edge_layer(robot)  # [P, a]
        scale = N / math.sqrt(key.shape[-1])
        if rows is None:
            score = torch.bmm(key, query.unsqueeze(-1)).squeeze(-1) * scale
            weight = torch.softmax(score.masked_fill(~valid, -1e9), -1)
            attn_out = torch.bmm(weight.unsqueeze(1), feat).squeeze(1)  # [P, D]
        else:
            attn_out = packed_rh_attention(query, key, feat, rows, scale)
        nr = self.node_rnn
        x = torch.cat(
            [F.relu(nr.encoder_linear(robot)), F.relu(nr.edge_attention_embed(attn_out))], -1
        )
        hs = nr.gru(x.view(M, T, -1), state["h_node"], is_init)  # [M, T, H]
        return nr.output_linear(hs), {"h_node": hs}


def packed_rh_attention(query: Tensor, key: Tensor, feat: Tensor, rows: Tensor,
                        scale: float) -> Tensor:
    """Robot-human attention over packed rows: position p's output is
    ``sum_r softmax_r(scale * key_r . query_p) feat_r`` over its rows r (``rows[r] == p``).

    The padded form's masked rows get softmax weight exactly 0, so this is the same function
    without the zero-padded ``[P, N, D]`` tensors and their batched matrix-vector products.
    """
    P = query.shape[0]
    score = (key * query.index_select(0, rows)).sum(-1) * scale
    # the softmax's shift: any constant per position gives the same value and gradient
    top = score.new_full((P,), float("-inf")).scatter_reduce_(0, rows, score.detach(), "amax")
    e = torch.exp(score - top.index_select(0, rows))
    weight = e / e.new_zeros(P).index_add(0, rows, e).index_select(0, rows)
    return feat.new_zeros(P, feat.shape[-1]).index_add(0, rows, weight.unsqueeze(-1) * feat)


def hh_attn_macs(
    s: HHAttnSizes,
    num_humans: int,
    edge_dim: int,
    *,
    detected: int | None = None,
    fused: bool = False,
) -> int:
    """Multiply-adds per env step (see `crowdrl.policies.policy_mflops`)."""
    N = num_humans
    n = N if detected is None else detected
    A, D = s.attn_size, s.human_feat
    per_human = linear_macs(edge_dim, s.edge_hidden) + linear_macs(s.edge_hidden, A)
    per_human += 3 * A * A if fused else 6 * A * A  # q/k/v linear (+ MHA in_proj)
    per_human += A * D if fused else A * A + A * D  # (MHA out_proj +) spatial_linear
    per_human += linear_macs(D, s.rh_attn)  # RH keys
    macs = linear_macs(9, s.robot_embed) + n * per_human
    macs += 2 * N * N * A  # HH attention scores and weighted values (padded to N)
    macs += linear_macs(s.robot_embed, s.rh_attn) + N * s.rh_attn + N * D  # RH attention
    macs += linear_macs(s.robot_embed, s.node_embed) + linear_macs(D, s.node_embed)
    macs += gru_macs(2 * s.node_embed, s.node_rnn) + linear_macs(s.node_rnn, s.output)
    return macs + head_macs(s.output, s.head_hidden)


def build(size: str, num_humans: int, edge_dim: int,
          pack_detected: bool | None = None) -> tuple[HHAttnNet, int]:
    """The registry's builder (`crowdrl.policies.register_policy`)."""
    return HHAttnNet(SIZES[size], num_humans, edge_dim, pack_detected=pack_detected), \
        SIZES[size].head_hidden


register_policy("hh_attn", build, trunk=HHAttnNet,
                macs=lambda size, n, e, **kw: hh_attn_macs(SIZES[size], n, e, **kw))
