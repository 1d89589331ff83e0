"""Native CPU backend of :func:`crowdrl.sim.social_force.social_force_velocities` (C++).

``csrc/social_force.cpp`` evaluates the same formula in one pass over the agent pairs (each
pair once, the repulsion being symmetric), parallel over batch elements with
``at::parallel_for``; ~4x faster than the ~25 torch kernels over ``[B, N, N]`` temporaries at
B = 1024. It agrees with the torch function to rounding (the sums run in another order), not bit
for bit; the torch function stays the reference and the CUDA path. Built on first use (see
:mod:`crowdrl._native`); ``CROWDRL_SF_NATIVE=0`` disables it.
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import Tensor

from crowdrl._native import NativeExtension, ops_namespace, simd_cflags

__all__ = ["EXT", "native_available", "native_error", "social_force_velocities_native"]

EXT = NativeExtension(
    "sf", [Path(__file__).resolve().parent / "csrc" / "social_force.cpp"],
    # the op itself (callers use it directly), once both ops are registered
    lambda: ops_namespace("crowdrl_sf", "social_force_velocities_obst",
                          "social_force_velocities")().social_force_velocities,
    # no -ffast-math: -fno-math-errno / -fno-trapping-math only let the sqrt and the selects of
    # the pair loop vectorise; they do not change any result
    extra_cflags=["-O3", "-fno-math-errno", "-fno-trapping-math", "-fopenmp", *simd_cflags()],
    extra_ldflags=["-fopenmp"],
    what="native social-force extension")


native_error: str | None
"""Why the native backend is unavailable (None while it is, or before the first attempt)."""
__getattr__ = EXT.module_getattr(__name__)
native_available = EXT.available  # builds on the first call; never raises


def social_force_velocities_native(
    pos: Tensor, vel: Tensor, goal: Tensor, radius: Tensor, v_pref: Tensor, *, A: float,
    B: float, KI: float, dt: float, mask: Tensor | None = None, active: Tensor | None = None,
    obstacles: Tensor | None = None, obstacle_vertices: Tensor | None = None,
    wall_A: float = 25.0, wall_B: float = 0.08,
) -> Tensor:
    """The social-force update of the C++ extension; same arguments and result as the torch
    function (``[..., N, 2]`` CPU float32 / float64 tensors, float parameters; obstacles
    ``[..., P, V, 2]`` / ``[..., P]`` or one unbatched layout)."""
    op = EXT.require()
    lead, n = pos.shape[:-2], pos.shape[-2]
    flat = lambda x, *tail: x.reshape(-1, n, *tail).contiguous()  # noqa: E731
    ones = torch.ones(pos.shape[:-1], dtype=torch.bool, device=pos.device)
    args = (flat(pos, 2), flat(vel, 2), flat(goal, 2), flat(radius), flat(v_pref),
            flat(ones if mask is None else mask.expand_as(ones)),
            flat(ones if active is None else active.expand_as(ones)),
            float(A), float(B), float(KI), float(dt))
    if obstacles is None:
        out = op(*args)
    else:
        p, v = obstacles.shape[-3:-1]
        verts = obstacles.to(pos.dtype).expand(*lead, p, v, 2).reshape(-1, p, v, 2)
        counts = obstacle_vertices.to(torch.long).expand(*lead, p).reshape(-1, p)
        obst_op = torch.ops.crowdrl_sf.social_force_velocities_obst
        out = obst_op(*args, verts.contiguous(), counts.contiguous(), float(wall_A),
                      float(wall_B))
    return out.reshape(*lead, n, 2)
