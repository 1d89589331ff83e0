"""What the parts of the ORCA port share: RVO2's epsilon, its square root, and the argument
normalisation of ``orca_velocities``: `crowdrl.sim.orca` (the torch backend),
`crowdrl.sim.orca_native` (the C++ one) and `crowdrl.sim.orca_obstacles` (the obstacle lines)."""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor

RVO_EPSILON = 1e-5
"""RVO2's ``RVO_EPSILON``: lines whose direction determinant is at most this are parallel."""


def rvo_sqrt(x: Tensor) -> Tensor:
    """``sqrt`` rounded like RVO2's ``std::sqrt`` (for ``x >= 0``).

    On CPU ``torch.sqrt`` goes through MKL VML, which is not correctly rounded (about 0.6% of
    float32 results are 1 ulp off) and, with more than one thread, enters MKL's own thread pool
    even for tiny inputs (stalls of a scheduler tick each when the cores are shared). Instead the
    root is taken as ``x * rsqrt(x)`` in float64 (error ~1e-16, well inside float32 rounding), so
    rounding back gives the correctly rounded float32 value; with it the float32 port reproduces
    RVO2 bit for bit. CUDA's ``sqrt`` is IEEE already.
    """
    if x.device.type != "cpu":
        return torch.sqrt(x)
    s = x.double()
    return (s * torch.rsqrt(s)).masked_fill(s == 0.0, 0.0).to(x.dtype)


def per_batch(value: float | Tensor, batch_shape: torch.Size, like: Tensor) -> Tensor:
    """A scalar or ``[...]`` parameter as a flat ``[B]`` tensor in ``like``'s dtype and device."""
    if isinstance(value, (int, float)):  # (torch.full: a few times cheaper than as_tensor)
        return torch.full((batch_shape.numel(),), value, dtype=like.dtype, device=like.device)
    t = torch.as_tensor(value, dtype=like.dtype, device=like.device)
    return t.expand(batch_shape).reshape(-1)


class OrcaInputs(NamedTuple):
    """``orca_velocities``' arguments flattened to ``B`` batch elements of ``N`` agents."""

    batch_shape: torch.Size
    pos: Tensor  # [B, N, 2]
    vel: Tensor  # [B, N, 2]
    pref_vel: Tensor  # [B, N, 2]
    radius: Tensor  # [B, N]
    max_speed: Tensor  # [B, N]
    mask: Tensor  # [B, N] bool
    neighbor_dist: Tensor  # [B]
    max_neighbors: Tensor  # [B] int64
    time_horizon: Tensor  # [B]
    dt: Tensor  # [B]
    max_neighbors_int: int | None  # max_neighbors if given as a Python int


def flatten_inputs(
    pos: Tensor,
    vel: Tensor,
    pref_vel: Tensor,
    radius: Tensor,
    max_speed: Tensor,
    neighbor_dist: float | Tensor,
    max_neighbors: int | Tensor,
    time_horizon: float | Tensor,
    dt: float | Tensor,
    mask: Tensor | None,
) -> OrcaInputs:
    """Normalise the arguments (shared by both backends): any leading batch shape to ``B``."""
    batch_shape = pos.shape[:-2]
    n = pos.shape[-2]
    dtype, device = pos.dtype, pos.device
    b = batch_shape.numel()

    def cast(t: Tensor) -> Tensor:  # (skipping a no-op .to saves a few us per call)
        return t if t.dtype == dtype else t.to(dtype)

    pos = pos.reshape(b, n, 2)
    vel = cast(vel).reshape(b, n, 2)
    pref_vel = cast(pref_vel).expand(*batch_shape, n, 2).reshape(b, n, 2)
    radius = cast(radius).expand(*batch_shape, n).reshape(b, n)
    max_speed = cast(max_speed).expand(*batch_shape, n).reshape(b, n)
    if mask is None:
        mask = torch.ones(b, n, dtype=torch.bool, device=device)
    else:
        mask = mask.to(device=device, dtype=torch.bool).expand(*batch_shape, n).reshape(b, n)
    if isinstance(max_neighbors, Tensor):
        mn = max_neighbors.to(device=device, dtype=torch.long).expand(batch_shape).reshape(b)
        mn_int = None
    else:
        mn = torch.full((b,), int(max_neighbors), dtype=torch.long, device=device)
        mn_int = int(max_neighbors)
    return OrcaInputs(
        batch_shape, pos, vel, pref_vel, radius, max_speed, mask,
        per_batch(neighbor_dist, batch_shape, pos), mn,
        per_batch(time_horizon, batch_shape, pos), per_batch(dt, batch_shape, pos), mn_int,
    )
