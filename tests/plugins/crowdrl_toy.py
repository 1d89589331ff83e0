"""A plugin adding one of each extension point (docs/design.md, "How to add ..."): a reward
term, a human model, a predictor, a policy and the method using the last two.
tests/test_extensions.py runs them through a Hydra grid (``plugins=[crowdrl_toy]``)."""

from __future__ import annotations

from collections.abc import Mapping

import torch
from tensordict import TensorDictBase
from torch import Tensor, nn

from crowdrl.methods import Method, register_method
from crowdrl.policies import register_policy
from crowdrl.policies.common import TrunkBase
from crowdrl.predict.base import Predictor, register_predictor
from crowdrl.rewards import register_term
from crowdrl.sim.humans import register_human_model


@register_term("r_alive", when="running")
def r_alive(state, reward):
    """A constant per running step, from term_params (a closed form for the test)."""
    return torch.full_like(state["d_min"], reward.config.term_params["alive"])


@register_human_model("stopped")
def stopped(state, cfg):
    """Humans that stand where they are."""
    return torch.zeros_like(state["human_vel"])


class StayPredictor(Predictor):
    """Every human stays at its last observed position."""

    name = "stay"
    needs_history = True

    def __init__(self) -> None:
        super().__init__()
        self.in_keys = ["human_pos_history", "human_visible_history"]

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        last = td.get("human_pos_history")[:, -1]
        td.set("pred_pos", last[:, :, None].expand(-1, -1, self.horizon, -1).clone())
        td.set("pred_mask", td.get("human_visible_history")[:, -1].clone())
        return td


register_predictor("stay", lambda **_: StayPredictor())


class MeanEdgeNet(TrunkBase):
    """Features: an MLP of the robot node and the mean spatial edge; one GRU over time."""

    obs_keys = ("robot_node", "spatial_edges")

    def __init__(self, edge_dim: int, hidden: int) -> None:
        super().__init__()
        self.state_shapes = {"h": (hidden,)}
        self.feature_dim = hidden
        self.embed = nn.Linear(7 + edge_dim, hidden)
        self.gru = nn.GRUCell(hidden, hidden)

    def forward(self, obs: Mapping[str, Tensor], state: Mapping[str, Tensor],
                is_init: Tensor) -> tuple[Tensor, dict[str, Tensor]]:
        robot = obs["robot_node"]  # [M, T, 7]
        edges = obs["spatial_edges"].mean(2)  # [M, T, E]
        x = torch.tanh(self.embed(torch.cat([robot, edges], -1)))
        h, out = state["h"], []
        for t in range(x.shape[1]):
            h = torch.where(is_init[:, t, None], torch.zeros_like(h), h)
            h = self.gru(x[:, t], h)
            out.append(h)
        hs = torch.stack(out, 1)
        return hs, {"h": hs}


register_policy("mean_edge", lambda size, num_humans, edge_dim: (MeanEdgeNet(edge_dim, 16), 16))
register_method(Method("staymean", "Stay + MeanEdge", "mean_edge", "stay"))
