"""DS-RNN: the reference's `SRNN` (policy ``srnn``, reference §5.2).

Per env step (widths of the ``paper`` size):

* temporal edge RNN: robot velocity (2) -> Linear 64 + ReLU -> GRU(64, 256);
* spatial edge RNN: each human's edge (E) -> Linear 64 + ReLU -> GRU(64, 256), one module shared
  by all humans, each row with its own hidden state ``h_spatial[.., i, :]``. Rows are the env's
  (distance-sorted) rows, so a row's state follows the row, not the human, as in the reference
  when it runs on the sorted CrowdNav++ observation;
* attention: Linear(256, 64) of the temporal state (query) and of each spatial state (keys), score
  x N/√64 (the reference's ``num_edges / sqrt(d)``), softmax over **all** N rows (no mask),
  weighted sum of the 256-d spatial states;
* node RNN: robot_node (7) -> Linear(7, 3) (orthogonal √2, no activation) -> Linear(3, 64) + ReLU;
  ``cat(h_temporal, attention)`` (512) -> Linear 64 + ReLU; concat 128 -> GRU(128, 128) ->
  Linear(128, 256) = the features of the actor and critic heads.

The reference's unused layers (``spatial_linear``, ``human_node_final_linear``,
``HumanNodeRNN.edge_embed``) are left out. Its CN++ ``robot_size`` bug is moot: the robot input
is always 7 wide.

Sequence mode: one loop over T steps the two edge GRUs (they do not depend on the node), then
the attention and node embeddings run for all ``[M, T]`` at once, then one loop steps the node
GRU. Forward cost per env step, N = 20, E = 2 (`policy_mflops`): paper 11.9 MFLOP, small 0.97.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .common import TrunkBase, gru_macs, head_macs, init_, linear_macs
from .gru import ResetGRU
from .registry import register_policy


@dataclass(frozen=True)
class DSRNNSizes:
    """Widths of DS-RNN (defaults: the reference's)."""

    edge_embed: int = 64  # edge encoders (GRU inputs)
    edge_rnn: int = 256  # temporal and spatial edge GRU hidden
    attn_size: int = 64  # attention query/key width
    robot_proj: int = 3  # robot_linear output
    node_embed: int = 64  # node embeddings (GRU input = 2x)
    node_rnn: int = 128
    output: int = 256  # node output_linear = head input
    head_hidden: int = 256


SIZES: dict[str, DSRNNSizes] = {
    "paper": DSRNNSizes(),
    "small": DSRNNSizes(
        edge_embed=32,
        edge_rnn=64,
        attn_size=32,
        robot_proj=3,
        node_embed=32,
        node_rnn=64,
        output=64,
        head_hidden=64,
    ),
}


class EdgeRNN(nn.Module):
    """Linear + ReLU encoder followed by a resettable GRU (reference `HumanHumanEdgeRNN`)."""

    def __init__(self, input_size: int, embed: int, hidden: int) -> None:
        super().__init__()
        self.encoder_linear = nn.Linear(input_size, embed)
        self.gru = ResetGRU(embed, hidden)

    def forward(self, x: Tensor, h0: Tensor, is_init: Tensor) -> Tensor:
        return self.gru(F.relu(self.encoder_linear(x)), h0, is_init)


class DSRNNNet(TrunkBase):
    """The DS-RNN trunk (see the module docstring); features = node RNN output."""

    obs_keys = ("robot_node", "temporal_edges", "spatial_edges")

    def __init__(self, sizes: DSRNNSizes, num_humans: int, edge_dim: int) -> None:
        super().__init__()
        s = self.sizes = sizes
        self.num_humans = num_humans
        self.edge_dim = edge_dim
        self.state_shapes = {
            "h_temporal": (s.edge_rnn,),
            "h_spatial": (num_humans, s.edge_rnn),
            "h_node": (s.node_rnn,),
        }
        self.feature_dim = s.output
        self.temporal_edge_rnn = EdgeRNN(2, s.edge_embed, s.edge_rnn)
        self.spatial_edge_rnn = EdgeRNN(edge_dim, s.edge_embed, s.edge_rnn)
        self.attn = nn.Module()
        self.attn.temporal_edge_layer = nn.Linear(s.edge_rnn, s.attn_size)
        self.attn.spatial_edge_layer = nn.Linear(s.edge_rnn, s.attn_size)
        self.robot_linear = init_(nn.Linear(7, s.robot_proj))
        self.node_rnn = nn.Module()
        self.node_rnn.encoder_linear = nn.Linear(s.robot_proj, s.node_embed)
        self.node_rnn.edge_attention_embed = nn.Linear(2 * s.edge_rnn, s.node_embed)
        self.node_rnn.gru = ResetGRU(2 * s.node_embed, s.node_rnn)
        self.node_rnn.output_linear = nn.Linear(s.node_rnn, s.output)

    def forward(
        self, obs: Mapping[str, Tensor], state: Mapping[str, Tensor], is_init: Tensor
    ) -> tuple[Tensor, dict[str, Tensor]]:
        edges = obs["spatial_edges"]  # [M, T, N, E]
        N = edges.shape[2]
        h_t = self.temporal_edge_rnn(obs["temporal_edges"], state["h_temporal"], is_init)
        h_s = self.spatial_edge_rnn(edges, state["h_spatial"], is_init)  # [M, T, N, He]
        query = self.attn.temporal_edge_layer(h_t).unsqueeze(-1)  # [M, T, a, 1]
        key = self.attn.spatial_edge_layer(h_s)  # [M, T, N, a]
        score = (key @ query).squeeze(-1) * (N / math.sqrt(key.shape[-1]))  # [M, T, N]
        weight = torch.softmax(score, -1)
        attn_out = (weight.unsqueeze(-2) @ h_s).squeeze(-2)  # [M, T, He]
        nr = self.node_rnn
        node_in = F.relu(nr.encoder_linear(self.robot_linear(obs["robot_node"])))
        edge_in = F.relu(nr.edge_attention_embed(torch.cat([h_t, attn_out], -1)))
        h_n = nr.gru(torch.cat([node_in, edge_in], -1), state["h_node"], is_init)
        return nr.output_linear(h_n), {"h_temporal": h_t, "h_spatial": h_s, "h_node": h_n}


def dsrnn_macs(s: DSRNNSizes, num_humans: int, edge_dim: int) -> int:
    """Multiply-adds per env step (see `crowdrl.policies.policy_mflops`)."""
    N = num_humans
    edge = gru_macs(s.edge_embed, s.edge_rnn)
    macs = linear_macs(2, s.edge_embed) + edge  # temporal edge RNN
    macs += N * (linear_macs(edge_dim, s.edge_embed) + edge)  # spatial edge RNNs
    macs += (N + 1) * linear_macs(s.edge_rnn, s.attn_size) + N * s.attn_size + N * s.edge_rnn
    macs += linear_macs(7, s.robot_proj) + linear_macs(s.robot_proj, s.node_embed)
    macs += linear_macs(2 * s.edge_rnn, s.node_embed) + gru_macs(2 * s.node_embed, s.node_rnn)
    macs += linear_macs(s.node_rnn, s.output)
    return macs + head_macs(s.output, s.head_hidden)


def build(size: str, num_humans: int, edge_dim: int) -> tuple[DSRNNNet, int]:
    """The registry's builder (`crowdrl.policies.register_policy`)."""
    return DSRNNNet(SIZES[size], num_humans, edge_dim), SIZES[size].head_hidden


register_policy("dsrnn", build, trunk=DSRNNNet,
                macs=lambda size, n, e: dsrnn_macs(SIZES[size], n, e))
