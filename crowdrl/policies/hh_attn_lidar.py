"""HH Attn with a 2-D lidar branch into the robot node (``hh_attn_lidar``).

For scenes with static obstacles (walls, pillars: `crowdrl.sim.obstacles`), which the humans'
spatial edges do not show. The env's ``"lidar"`` observation (``SimConfig.lidar_rays`` = R
ranges in ``[0, 1]``: hit distance / ``lidar_range``, ray i at ``heading + 2 pi i / R``) is
encoded and merged into the robot embedding, so it reaches both the robot-human attention (as
part of its query) and the node GRU; everything else is HH Attn (`crowdrl.policies.hh_attn`).

* lidar encoder: ``1 - scan`` (near = large, nothing in range = 0) -> Linear(R, 2 Dr) + ReLU ->
  Linear(2 Dr, Dr) + ReLU (orthogonal √2, as the robot encoder);
* merge: ``cat(robot embedding, lidar embedding)`` -> Linear(2 Dr, Dr) + ReLU: the robot node.

An MLP rather than a convolution: a scan of a few dozen rays is small, and the ray order is
fixed, so position-specific weights are affordable and can learn direction-dependent rules
(e.g. walls ahead matter more than behind). The HH Attn trunk's parameters are created first, so
the same seed gives the same trunk parameters as ``hh_attn`` (the heads, created after the lidar
layers, differ).
"""

from __future__ import annotations

from collections.abc import Mapping

import torch
from torch import Tensor, nn

from .common import init_, linear_macs
from .hh_attn import SIZES, HHAttnNet, HHAttnSizes, hh_attn_macs
from .registry import register_policy

LIDAR_KEY = "lidar"


class HHAttnLidarNet(HHAttnNet):
    """HH Attn whose robot node also sees a lidar scan (module docstring)."""

    obs_keys = (*HHAttnNet.obs_keys, LIDAR_KEY)

    def __init__(self, sizes: HHAttnSizes, num_humans: int, edge_dim: int, lidar_rays: int,
                 pack_detected: bool | None = None) -> None:
        if int(lidar_rays) < 1:
            raise ValueError(f"lidar_rays must be >= 1 for the lidar policy, got {lidar_rays} "
                             "(set env.lidar_rays)")
        super().__init__(sizes, num_humans, edge_dim, pack_detected=pack_detected)
        d = sizes.robot_embed
        self.lidar_rays = int(lidar_rays)
        self.lidar_encoder = nn.Sequential(
            init_(nn.Linear(self.lidar_rays, 2 * d)), nn.ReLU(), init_(nn.Linear(2 * d, d)),
            nn.ReLU())
        self.robot_merge = nn.Sequential(init_(nn.Linear(2 * d, d)), nn.ReLU())

    def robot_embedding(self, obs: Mapping[str, Tensor], P: int) -> Tensor:
        scan = obs[LIDAR_KEY].reshape(P, -1)
        if scan.shape[-1] != self.lidar_rays:
            raise ValueError(f"observation {LIDAR_KEY!r} has {scan.shape[-1]} rays, the policy "
                             f"was built for lidar_rays={self.lidar_rays}")
        lidar = self.lidar_encoder(1.0 - scan)
        return self.robot_merge(torch.cat([super().robot_embedding(obs, P), lidar], -1))


def hh_attn_lidar_macs(s: HHAttnSizes, num_humans: int, edge_dim: int, *, lidar_rays: int,
                       **kw) -> int:
    """Multiply-adds per env step: HH Attn's plus the lidar encoder and the merge layer."""
    d = s.robot_embed
    extra = linear_macs(lidar_rays, 2 * d) + linear_macs(2 * d, d) + linear_macs(2 * d, d)
    return hh_attn_macs(s, num_humans, edge_dim, **kw) + extra


def build(size: str, num_humans: int, edge_dim: int, lidar_rays: int = 0,
          pack_detected: bool | None = None) -> tuple[HHAttnLidarNet, int]:
    """The registry's builder; ``lidar_rays`` comes from the run's env (``env_fields``)."""
    net = HHAttnLidarNet(SIZES[size], num_humans, edge_dim, lidar_rays,
                         pack_detected=pack_detected)
    return net, SIZES[size].head_hidden


register_policy("hh_attn_lidar", build, env_fields=("lidar_rays",), trunk=HHAttnLidarNet,
                macs=lambda size, n, e, lidar_rays=32, **kw: hh_attn_lidar_macs(
                    SIZES[size], n, e, lidar_rays=lidar_rays, **kw))
