"""Native CPU backend of :mod:`crowdrl.sim.scenario` and of ``BatchRNG.uniform_at`` (C++).

``csrc/scenario.cpp`` ports the counter-based draws (``mix32`` / ``uniform_at``, bitwise equal to
:mod:`crowdrl.sim.rng`) and the rejection sampling of :func:`~crowdrl.sim.scenario.place_humans`,
:func:`~crowdrl.sim.scenario.sample_robot` and :func:`~crowdrl.sim.scenario.sample_attributes`:
the same algorithm on the same random elements (rounds, ``CANDIDATES`` proposals per pending human
from slot ``slot + r``, first valid proposal, rejection of same-round clashes with lower-indexed
humans, the ``MAX_ROUNDS`` fallback), one env after the other per thread and parallel over envs
with ``at::parallel_for`` (it follows ``torch.set_num_threads``; small calls run on one thread).
Instead of ~40 small kernels and a host sync per round, a call is one pass over the pending humans.

Exactness: the draws are bitwise equal. Every float expression is evaluated in the torch code's
order and precision (Python scalars rounded to the dtype first, ``_sq_dist`` as
``|a|^2 + |b|^2 - 2 a.b``), built with ``-ffp-contract=off`` and without ``-ffast-math`` /
``-march=native``. The one difference: torch's CPU ``sin`` / ``cos`` are SLEEF's vectorised ones
(within 1 ulp), the C++ uses ``std::sin`` / ``std::cos``, so circle-crossing points can differ in
the last ulp (~1e-6 m in float32) and a clearance test that sits exactly on that ulp could decide
differently (never seen in the tests, which compare to 1e-4 m). Square crossing and the
holonomic robot involve no sin / cos and match bitwise.

Built on first use through :class:`crowdrl._native.NativeExtension`; ``CROWDRL_SCENARIO_NATIVE=0``
disables it (the torch code, which is also the CUDA path, then runs everywhere).
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import Tensor

from crowdrl._native import NativeExtension

__all__ = ["EXT", "native_available", "native_error", "uniform", "uniform_at", "derive_key",
           "sample_attributes", "sample_robot", "place_humans", "resample_humans"]

_SOURCE = Path(__file__).resolve().parent / "csrc" / "scenario.cpp"
# No -ffast-math and no FMA contraction: either changes the rounding (and so the decisions).
# -fopenmp: at::parallel_for is inline and uses OpenMP (torch's own libgomp at run time).
_CFLAGS = ["-O3", "-fopenmp", "-ffp-contract=off"]

EXT = NativeExtension(
    "scenario", [_SOURCE], lambda: torch.ops.crowdrl_scenario,
    extra_cflags=_CFLAGS, extra_ldflags=["-fopenmp"], what="native scenario backend",
)


native_error: str | None
"""Why the native backend is unavailable (None while it is, or before the first attempt)."""


__getattr__ = EXT.module_getattr(__name__)


native_available = EXT.available  # builds on the first call; never raises


def _idx(idx: Tensor | None, envs: int) -> Tensor:
    if idx is None:
        return torch.arange(envs, dtype=torch.int64)
    if idx.dtype == torch.bool:  # a mask, as torch indexing reads it
        return idx.nonzero().squeeze(-1)
    return idx.to(torch.int64).contiguous()


def uniform_at(key: Tensor, counter: Tensor, idx: Tensor | None, elem: Tensor, slot: int,
               dtype: torch.dtype) -> Tensor | None:
    """:meth:`BatchRNG.uniform_at` natively; None where the arguments need the torch code (an
    ``elem`` that does not broadcast to ``[R, K]`` against ``[R, 1]``)."""
    idx = _idx(idx, key.shape[0])
    if idx.dim() != 1 or elem.dim() > 2:
        return None
    shape = torch.broadcast_shapes((idx.shape[0], 1), elem.shape)
    if len(shape) != 2 or shape[0] != idx.shape[0]:
        return None
    return EXT.require().uniform_at(key, counter, idx, elem.to(torch.int64).expand(shape), slot,
                                     dtype == torch.float64)


def uniform(key: Tensor, counter: Tensor, idx: Tensor | None, n: int, slot: int,
            dtype: torch.dtype) -> Tensor:
    """:meth:`BatchRNG.uniform` natively, as ``[R, n]`` (elements ``0 .. n-1``)."""
    if idx is not None:
        idx = _idx(idx, key.shape[0])
    return EXT.require().uniform_rows(key, counter, idx, n, slot, dtype == torch.float64)


def derive_key(parts: list[Tensor]) -> Tensor:
    """:func:`crowdrl.sim.rng.derive_key` of int64 CPU tensors (broadcast here)."""
    parts = [p.contiguous() for p in torch.broadcast_tensors(*parts)]
    return EXT.require().derive_key(parts)


def sample_attributes(key: Tensor, counter: Tensor, idx: Tensor, n: int, slot: int,
                      radius_range: tuple[float, float], v_pref_range: tuple[float, float],
                      dtype: torch.dtype) -> tuple[Tensor, Tensor]:
    (r0, r1), (v0, v1) = radius_range, v_pref_range
    return EXT.require().sample_attributes(key, counter, _idx(idx, key.shape[0]), n, slot,
                                            float(r0), float(r1), float(v0), float(v1),
                                            dtype == torch.float64)


def sample_robot(key: Tensor, counter: Tensor, idx: Tensor, *, unicycle: bool, arena: float,
                 min_dist: float, slot: int, candidates: int, max_rounds: int,
                 dtype: torch.dtype) -> tuple[Tensor, Tensor, Tensor]:
    return EXT.require().sample_robot(key, counter, _idx(idx, key.shape[0]), unicycle,
                                       float(arena), float(min_dist), slot, candidates,
                                       max_rounds, dtype == torch.float64)


def place_humans(key: Tensor, counter: Tensor, idx: Tensor, todo: Tensor, pos: Tensor,
                 goal: Tensor, radius: Tensor, v_pref: Tensor, robot_pos: Tensor,
                 robot_goal: Tensor, *, slot: int, circle: bool, goal_mode: bool, centered: bool,
                 unicycle: bool, circle_radius: float, square_width: float, robot_radius: float,
                 spawn_clearance: float, candidates: int, max_rounds: int,
                 ) -> tuple[Tensor, Tensor]:
    dt = pos.dtype

    def c(t: Tensor) -> Tensor:
        return t.to(dt).contiguous()

    return EXT.require().place_humans(
        key, counter, _idx(idx, key.shape[0]), todo.to(torch.bool).contiguous(), c(pos),
        c(goal), c(radius), c(v_pref), c(robot_pos), c(robot_goal), slot, circle, goal_mode,
        centered, unicycle, float(circle_radius), float(square_width), float(robot_radius),
        float(spawn_clearance), candidates, max_rounds)


def resample_humans(key: Tensor, counter: Tensor, which: Tensor, state: dict[str, Tensor], *,
                    respawn: bool, randomize: bool, attr_slot: int,
                    radius_range: tuple[float, float], v_pref_range: tuple[float, float],
                    radius_const: float, v_pref_const: float, slot: int, circle: bool,
                    centered: bool, unicycle: bool, circle_radius: float, square_width: float,
                    robot_radius: float, spawn_clearance: float, candidates: int,
                    max_rounds: int) -> bool:
    """:func:`crowdrl.sim.scenario.resample_humans` in place in one native call; False (nothing
    done) where the state tensors are not contiguous float32/64 of one dtype."""
    keys = ("human_pos", "human_goal", "human_vel", "human_radius", "human_v_pref", "robot_pos",
            "robot_goal")
    dt = state["human_pos"].dtype
    if any(not state[k].is_contiguous() or state[k].dtype != dt for k in keys):
        return False
    (r0, r1), (v0, v1) = radius_range, v_pref_range
    if not randomize:
        r0, r1, v0, v1 = radius_const, radius_const, v_pref_const, v_pref_const
    EXT.require().resample_humans(
        key, counter, which.to(torch.bool).contiguous(), *(state[k] for k in keys), respawn,
        randomize, attr_slot, float(r0), float(r1), float(v0), float(v1), slot, circle, centered,
        unicycle, float(circle_radius), float(square_width), float(robot_radius),
        float(spawn_clearance), candidates, max_rounds)
    return True
