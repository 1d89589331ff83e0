"""Native CPU backend of :func:`crowdrl.sim.orca.orca_velocities` (C++ extension).

``csrc/orca.cpp`` is a line-by-line C++ port of RVO2's ``computeNeighbors``,
``computeNewVelocity`` and ``linearProgram1/2/3`` (with static obstacles processed on the host
by :func:`crowdrl.sim.orca_obstacles.process_obstacles`), one agent at a time and
parallel over all agents with ``at::parallel_for`` (it follows ``torch.set_num_threads``).
float32 inputs compute in float like RVO2 itself; float64 inputs in double.

The extension is compiled on first use by `crowdrl._native.NativeExtension` (a C++ compiler and
``ninja``; ~20-60 s once, then cached by a key of its sources in ``$CROWDRL_NATIVE_CACHE``, else
``$TORCH_EXTENSIONS_DIR/crowdrl``, else ``~/.cache/crowdrl/native``). Nothing is built at import.
If the build fails, :func:`native_available` is False and :data:`native_error` says why;
``CROWDRL_ORCA_NATIVE=0`` makes torch the process default (``backend="native"`` still uses it).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import torch
from torch import Tensor

from crowdrl._native import NativeExtension, ops_namespace
from crowdrl.sim.orca_common import flatten_inputs, per_batch

if TYPE_CHECKING:
    from crowdrl.sim.orca_obstacles import RVOObstacles

__all__ = ["EXT", "native_available", "native_error", "orca_velocities_native"]

_SOURCE = Path(__file__).resolve().parent / "csrc" / "orca.cpp"
# No -ffast-math and no FMA contraction: either changes the rounding (and so exactness).
# -fopenmp: at::parallel_for is inline and uses OpenMP (torch's own libgomp at run time).
_CFLAGS = ["-O3", "-fopenmp", "-ffp-contract=off"]

EXT = NativeExtension(
    "orca", [_SOURCE], ops_namespace("crowdrl", "orca_velocities", "orca_velocities_obst",
                           "process_obstacles"),
    extra_cflags=_CFLAGS, extra_ldflags=["-fopenmp"], what="native ORCA backend",
)


native_error: str | None
"""Why the native backend is unavailable (None while it is, or before the first attempt); read
from the shared loader on every access (module ``__getattr__``)."""


__getattr__ = EXT.module_getattr(__name__)


native_available = EXT.available  # builds on the first call; never raises


def orca_velocities_native(
    pos: Tensor,
    vel: Tensor,
    pref_vel: Tensor,
    radius: Tensor,
    max_speed: Tensor,
    *,
    neighbor_dist: float | Tensor,
    max_neighbors: int | Tensor,
    time_horizon: float | Tensor,
    dt: float | Tensor,
    mask: Tensor | None = None,
    obstacles: RVOObstacles | None = None,
    time_horizon_obst: float | Tensor | None = None,
) -> Tensor:
    """:func:`crowdrl.sim.orca.orca_velocities` computed by the C++ extension.

    Same arguments, broadcasting and result; CPU float32 / float64 tensors only; obstacles
    already processed (`crowdrl.sim.orca_obstacles.process_obstacles`, one layout or one per
    batch element) with their ``time_horizon_obst``. Raises RuntimeError (with the build error)
    if the extension is unavailable.
    """
    if pos.device.type != "cpu":
        raise ValueError(f"the native ORCA backend is CPU only (got {pos.device})")
    if pos.dtype not in (torch.float32, torch.float64):
        raise TypeError(f"the native ORCA backend needs float32 or float64 (got {pos.dtype})")
    op = EXT.require()
    x = flatten_inputs(
        pos, vel, pref_vel, radius, max_speed, neighbor_dist, max_neighbors, time_horizon, dt,
        mask,
    )
    args = (
        x.pos.contiguous(), x.vel.contiguous(), x.pref_vel.contiguous(),
        x.radius.contiguous(), x.max_speed.contiguous(), x.neighbor_dist.contiguous(),
        x.max_neighbors.contiguous(), x.time_horizon.contiguous(), x.dt.contiguous(),
        x.mask.contiguous(),
    )
    if obstacles is None:
        out = op.orca_velocities(*args)
    else:
        ob = obstacles.expand(x.batch_shape.numel())
        tho = per_batch(time_horizon_obst if time_horizon_obst is not None else time_horizon,
                         x.batch_shape, x.pos)
        out = op.orca_velocities_obst(*args, tho.contiguous(),
                                      ob.edge_f.to(x.pos.dtype).contiguous(),
                                      ob.edge_i.contiguous(), ob.root.contiguous())
    return out.reshape(*x.batch_shape, pos.shape[-2], 2)
