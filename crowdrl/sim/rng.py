"""Counter-based random numbers, one independent stream per environment.

Every environment owns a 32-bit ``key`` (derived from the run seed and the episode's case id) and
a ``counter`` that advances once per reset / step. A draw is a pure hash of
``(key, counter, slot, element index)``, so an episode's randomness depends only on its own key:
test case ``k`` is the same episode whatever the batch size, the device or the other envs do.
This is what makes the 500-case evaluation reproducible and batch-size independent.
"""

from __future__ import annotations

import torch

from crowdrl.sim import scenario_native

_MASK32 = 0xFFFFFFFF


def _native_ok(backend: str | None, key: torch.Tensor, dtype: torch.dtype) -> bool:
    return scenario_native.EXT.applies(backend, key, dtype=dtype)


def mix32(x: torch.Tensor) -> torch.Tensor:
    """The `lowbias32` integer hash on int64 tensors holding 32-bit values (wrap-around mul)."""
    x = x & _MASK32
    x = x ^ (x >> 16)
    x = (x * 0x7FEB352D) & _MASK32
    x = x ^ (x >> 15)
    x = (x * 0x846CA68B) & _MASK32
    x = x ^ (x >> 16)
    return x


def derive_key(*parts: int | torch.Tensor, device: torch.device | str = "cpu",
               backend: str | None = None) -> torch.Tensor:
    """Hash integers (or int64 tensors, broadcast) into a 32-bit key tensor (``backend``: see
    `crowdrl._native`; the native one computes the same bits)."""
    if parts and scenario_native.EXT.applies(backend, dtype=torch.float32, device=device):
        return scenario_native.derive_key(
            [torch.as_tensor(p, dtype=torch.int64, device=device) for p in parts])
    h = torch.zeros((), dtype=torch.int64, device=device)
    for p in parts:
        p = torch.as_tensor(p, dtype=torch.int64, device=device)
        h = mix32(h ^ mix32(p + 0x9E3779B9))
    return h


class BatchRNG:
    """Per-environment counter-based generator: ``key`` and ``counter`` are ``[B]`` int64.

    ``backend`` ("auto" | "torch" | "native" | None = the process default, `crowdrl._native`)
    chooses the implementation of its draws and of the scenario samplers given this generator;
    every backend draws the same bits.
    """

    def __init__(self, num_envs: int, device: torch.device | str = "cpu",
                 backend: str | None = None) -> None:
        from crowdrl._native import check_backend

        check_backend(backend, "BatchRNG backend")
        self.backend = backend
        self.key = torch.zeros(num_envs, dtype=torch.int64, device=device)
        self.counter = torch.zeros(num_envs, dtype=torch.int64, device=device)

    def to(self, device: torch.device | str) -> BatchRNG:
        self.key = self.key.to(device)
        self.counter = self.counter.to(device)
        return self

    def seed(self, idx: torch.Tensor, keys: torch.Tensor) -> None:
        """Start fresh streams for envs ``idx`` (int64 index tensor)."""
        self.key[idx] = keys & _MASK32
        self.counter[idx] = 0

    def advance(self, idx: torch.Tensor | None = None) -> None:
        if idx is None:
            self.counter += 1
        else:
            self.counter[idx] += 1

    def uniform(
        self,
        idx: torch.Tensor | None,
        shape: tuple[int, ...],
        slot: int,
        dtype: torch.dtype = torch.float32,
    ) -> torch.Tensor:
        """Uniform [0, 1) draws of shape ``[len(idx), *shape]`` for envs ``idx`` (None = all)."""
        n = 1
        for s in shape:
            n *= s
        rows = self.key.shape[0] if idx is None else idx.shape[0]
        if _native_ok(self.backend, self.key, dtype) and (idx is None or idx.dim() == 1):
            out = scenario_native.uniform(self.key, self.counter, idx, n, slot, dtype)
            return out.reshape((out.shape[0], *shape))
        elem = torch.arange(n, dtype=torch.int64, device=self.key.device)[None, :]
        return self.uniform_at(idx, elem, slot, dtype).reshape((rows, *shape))

    def uniform_at(
        self,
        idx: torch.Tensor | None,
        elem: torch.Tensor,
        slot: int,
        dtype: torch.dtype = torch.float32,
    ) -> torch.Tensor:
        """Elements ``elem [R, K]`` (int64, broadcastable) of the streams of envs ``idx [R]``.

        ``uniform(idx, shape, slot)`` is ``uniform_at`` with ``elem = arange(prod(shape))``; asking
        for chosen elements only gives the same numbers without drawing the rest. On CPU in
        float32 / float64 the native backend (:mod:`crowdrl.sim.scenario_native`) computes the
        same bits in one pass instead of ~15 int64 kernels.
        """
        if _native_ok(self.backend, self.key, dtype):
            out = scenario_native.uniform_at(self.key, self.counter, idx, elem, slot, dtype)
            if out is not None:
                return out
        return self._uniform_at_torch(idx, elem, slot, dtype)

    def _uniform_at_torch(
        self,
        idx: torch.Tensor | None,
        elem: torch.Tensor,
        slot: int,
        dtype: torch.dtype = torch.float32,
    ) -> torch.Tensor:
        """:meth:`uniform_at` in torch ops (the CUDA path, and the reference of the native one)."""
        key = self.key if idx is None else self.key[idx]
        ctr = self.counter if idx is None else self.counter[idx]
        base = mix32(key ^ mix32(ctr * 0x632BE5AB + slot * 0x85EBCA6B + 0x27D4EB2F))
        h = mix32(base[:, None] ^ mix32(elem * 0x9E3779B9 + 0x7F4A7C15))
        return (h >> 8).to(dtype) * (1.0 / 16777216.0)
