"""Shared lazy loader of crowdrl's native (C++) extensions.

Each extension (``crowdrl/sim/csrc/orca.cpp``, ``crowdrl/predict/csrc/gst.cpp``, ...) is compiled
on first use with ``torch.utils.cpp_extension`` (needs a C++ compiler and ``ninja``; tens of
seconds once) and cached under a key of its sources, the shared headers (``crowdrl/csrc``), the
flags and the torch / Python versions: ``<cache>/<name>-<key>/``, with ``<cache>`` =
``$CROWDRL_NATIVE_CACHE``, else ``$TORCH_EXTENSIONS_DIR/crowdrl``, else
``~/.cache/crowdrl/native``. Two checkouts or virtualenvs with the same code and torch share a
build; different ones never rebuild each other's.

A build runs in a private temporary folder that is renamed into place when it succeeds, so
nothing ever waits on a lock: a build interrupted by Ctrl-C or a kill leaves only a stale
``.build-*`` folder (removed later), and two processes building at once both succeed (the first
rename wins). Nothing is built at import. If a build fails, :meth:`NativeExtension.available` is
False and :attr:`NativeExtension.error` keeps the reason (a warning is logged).

One dispatch idiom for every fast path: a ``backend="auto"|"torch"|"native"`` keyword (the
scenario samplers take it from their `BatchRNG`, GST from its ``backend`` attribute), decided by
:meth:`NativeExtension.applies`. ``None`` (the default everywhere) means the process default:
``"torch"`` when ``CROWDRL_<NAME>_NATIVE=0`` is set (read at every call, so a test can switch
it in-process), else ``"auto"``.
"""

from __future__ import annotations

import hashlib
import logging
import os
import shutil
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

__all__ = ["BACKENDS", "NativeExtension", "check_backend", "native_status", "ops_namespace"]

BACKENDS = ("auto", "torch", "native")
"""``"torch"``: the torch twin (any device, the reference); ``"native"``: the C++ kernel (CPU,
float32 / float64) or an error; ``"auto"``: native where it applies and builds, else torch."""


def check_backend(backend: str | None, what: str = "backend") -> None:
    """ValueError naming ``what`` unless ``backend`` is None or one of `BACKENDS`."""
    if backend is not None and backend not in BACKENDS:
        raise ValueError(f"unknown {what} {backend!r}; expected one of {BACKENDS} (or None: the "
                         "process default)")

# where each extension is declared (importing the module registers it)
_MODULES = {"orca": "crowdrl.sim.orca_native", "sf": "crowdrl.sim.social_force_native",
            "scenario": "crowdrl.sim.scenario_native", "gst": "crowdrl.predict.gst_native",
            "lidar": "crowdrl.sim.lidar_native",
            "attn": "crowdrl.policies.attention", "gru": "crowdrl.policies.gru"}
_REGISTRY: dict[str, NativeExtension] = {}

_log = logging.getLogger(__name__)
_MAX_ERROR = 2000  # characters of a build error kept
_HEADERS = Path(__file__).resolve().parent / "csrc"  # shared headers, part of every key
_STALE_S = 3600.0  # a .build-* folder this old belongs to a build that died


def cache_root() -> Path:
    """Where built extensions live (see the module docstring)."""
    if os.environ.get("CROWDRL_NATIVE_CACHE"):
        return Path(os.environ["CROWDRL_NATIVE_CACHE"])
    if os.environ.get("TORCH_EXTENSIONS_DIR"):
        return Path(os.environ["TORCH_EXTENSIONS_DIR"]) / "crowdrl"
    return Path.home() / ".cache" / "crowdrl" / "native"


def ops_namespace(namespace: str, *ops: str) -> Callable[[], Any]:
    """A `NativeExtension` ``resolve`` returning ``torch.ops.<namespace>`` once every op in
    ``ops`` is registered (an attribute error otherwise, so a broken build is noticed at load)."""

    def resolve() -> Any:
        import torch

        ns = getattr(torch.ops, namespace)
        for op in ops:
            getattr(ns, op)
        return ns

    return resolve


def simd_cflags() -> list[str]:
    """``-DCROWDRL_VEC_BYTES=64`` on CPUs with AVX-512, else ``=32`` (crowdrl/csrc/vec_math.h).

    The kernels' 64-byte vector types are one register with AVX-512; on AVX2 CPUs GCC lowers
    them to spills and scalar code (the GST kernel ran 25x slower than with 32-byte vectors on an
    AMD EPYC), so the width follows the CPU torch reports. It is part of the build key.
    """
    import torch

    wide = torch.backends.cpu.get_cpu_capability().startswith("AVX512")
    return [f"-DCROWDRL_VEC_BYTES={64 if wide else 32}"]


def build_key(sources: Sequence[str | Path], flags: Sequence[str]) -> str:
    """16 hex digits of SHA-256 over the sources, the shared headers, the flags and the torch
    and Python versions: any change gives a new build folder."""
    import torch

    h = hashlib.sha256()
    files = [Path(s) for s in sources] + sorted(_HEADERS.glob("*.h"))
    for f in files:
        h.update(f.name.encode() + b"\0" + f.read_bytes() + b"\0")
    h.update("\0".join([*flags, torch.__version__, sys.version]).encode())
    return h.hexdigest()[:16]


def _remove_stale_builds(root: Path, now: float | None = None) -> None:
    """Best effort: delete ``.build-*`` folders of builds that died more than an hour ago."""
    now = time.time() if now is None else now
    for d in root.glob(".build-*"):
        try:
            if now - d.stat().st_mtime > _STALE_S:
                shutil.rmtree(d, ignore_errors=True)
        except OSError:
            pass


class NativeExtension:
    """One native extension: built on the first :meth:`load`, thread-safe, never raises there.

    Args:
        name: short name (``"orca"``); the env switch is ``CROWDRL_<NAME>_NATIVE`` and the
            built library ``crowdrl_<name>_native``.
        sources: the C++ files.
        resolve: returns the op (e.g. ``lambda: torch.ops.crowdrl.orca_velocities``) once the
            library is loaded; it registers its ops with ``TORCH_LIBRARY``.
        extra_cflags, extra_ldflags: compiler / linker flags.
        what: human-readable name for the log and error messages.
    """

    def __init__(self, name: str, sources: Sequence[str | Path], resolve: Callable[[], Any], *,
                 extra_cflags: Sequence[str] = (), extra_ldflags: Sequence[str] = (),
                 what: str | None = None) -> None:
        self.name = name
        self.sources = [str(s) for s in sources]
        self.resolve = resolve
        self.extra_cflags = list(extra_cflags)
        self.extra_ldflags = list(extra_ldflags)
        self.what = what or f"native {name} extension"
        self.env_var = f"CROWDRL_{name.upper()}_NATIVE"
        self.op: Any = None
        self.error: str | None = None  # why it is unavailable (None while it is / untried)
        self.tried = False
        self._lock = threading.Lock()
        _REGISTRY[name] = self

    def load(self) -> Any:
        """The compiled op, building it on the first call; None if that failed or is disabled."""
        if self.tried:
            return self.op
        with self._lock:
            if self.tried:
                return self.op
            try:
                self._load_library()
                self.op = self.resolve()
            except Exception as exc:  # no compiler, no ninja, build error, ...
                msg = str(exc).strip()
                if len(msg) > _MAX_ERROR:
                    msg = "..." + msg[-_MAX_ERROR:]
                self.op = None
                self.error = f"{type(exc).__name__}: {msg}"
                _log.warning("%s unavailable, using torch: %s", self.what, self.error)
            self.tried = True
        return self.op

    @property
    def library_name(self) -> str:
        return f"crowdrl_{self.name}_native"

    def build_dir(self) -> Path:
        """The final folder of this extension's build for the current sources and torch."""
        flags = [*self.extra_cflags, "|", *self.extra_ldflags]
        return cache_root() / f"{self.name}-{build_key(self.sources, flags)}"

    def _load_library(self) -> None:
        """Load the cached library, building it first (privately, then renamed) if needed."""
        import torch

        final = self.build_dir()
        lib = final / f"{self.library_name}.so"
        if lib.exists():
            torch.ops.load_library(str(lib))
            return
        from torch.utils import cpp_extension

        root = final.parent
        root.mkdir(parents=True, exist_ok=True)
        _remove_stale_builds(root)
        tmp = Path(tempfile.mkdtemp(prefix=f".build-{self.name}-", dir=root))
        t0 = time.perf_counter()
        print(f"[crowdrl] building the {self.what} (once per code version, ~1 min)",
              file=sys.stderr, flush=True)
        try:
            cpp_extension.load(name=self.library_name, sources=self.sources,
                               extra_cflags=self.extra_cflags, extra_ldflags=self.extra_ldflags,
                               build_directory=str(tmp), is_python_module=False, verbose=False)
            try:
                os.rename(tmp, final)  # atomic; fails if another process got there first
            except OSError:
                shutil.rmtree(tmp, ignore_errors=True)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        _log.info("built the %s in %.0f s", self.what, time.perf_counter() - t0)

    def module_getattr(self, module: str) -> Callable[[str], Any]:
        """A module-level ``__getattr__`` serving ``native_error``: this extension's
        :attr:`error`, read on every access (it is set by the first build attempt)."""

        def __getattr__(name: str) -> Any:
            if name == "native_error":
                return self.error
            raise AttributeError(f"module {module!r} has no attribute {name!r}")

        return __getattr__

    def default_backend(self) -> str:
        """``"torch"`` when ``CROWDRL_<NAME>_NATIVE=0`` is set now, else ``"auto"``."""
        return "torch" if os.environ.get(self.env_var, "1") == "0" else "auto"

    def applies(self, backend: str | None, *tensors: Any, dtype: Any = None,
                device: Any = None, grad_ok: bool = False) -> bool:
        """Whether a call with ``backend`` on ``tensors`` runs the native kernel.

        ``None`` is the process default (`default_backend`). ``"auto"``: CPU tensors, float32 /
        float64 (``dtype``, else the first tensor's; ``device`` for a call with no tensor yet),
        no autograd through them (unless
        ``grad_ok``) and the extension builds. ``"native"`` raises instead of falling back:
        ValueError for a non-CPU tensor, TypeError for another dtype, RuntimeError with the build
        error when it does not build.
        """
        import torch

        check_backend(backend, f"{self.name} backend")
        backend = self.default_backend() if backend is None else backend
        if backend == "torch":
            return False
        devices = [t.device for t in tensors]
        if device is not None:
            devices.append(torch.device(device))
        device = next((d for d in devices if d.type != "cpu"), torch.device("cpu"))
        dtype = tensors[0].dtype if dtype is None and tensors else dtype
        floating = dtype in (torch.float32, torch.float64)
        needs_grad = (not grad_ok and torch.is_grad_enabled()
                      and any(t.requires_grad for t in tensors))
        if backend == "native":
            if device.type != "cpu":
                raise ValueError(f"the {self.what} is CPU only (got {device})")
            if not floating:
                raise TypeError(f"the {self.what} needs float32 or float64 (got {dtype})")
            self.require()
            return True
        return device.type == "cpu" and floating and not needs_grad and self.available()

    def available(self) -> bool:
        """Whether the extension can be used (builds it on the first call; never raises)."""
        try:
            return self.load() is not None
        except Exception:  # pragma: no cover - load() already catches build errors
            return False

    def require(self) -> Any:
        """The op, or RuntimeError with the build error."""
        op = self.load()
        if op is None:
            raise RuntimeError(f"{self.what} unavailable: {self.error}")
        return op


def native_status(build: bool = True) -> dict[str, bool | str]:
    """Which native backends this process uses by default: ``{name: True | reason it is not}``.

    For benchmark records and bug reports. ``build=True`` builds the missing ones first (the
    first time only); with ``build=False`` an extension this process has not used reads ``"not
    used (not loaded)"``, so a run's record names the backends it ran on without building others.
    """
    import importlib

    for module in _MODULES.values():
        importlib.import_module(module)
    out: dict[str, bool | str] = {}
    for name, ext in sorted(_REGISTRY.items()):
        if ext.default_backend() == "torch":
            out[name] = f"disabled by {ext.env_var}=0 (the default backend is torch)"
            continue
        if build:
            ext.available()
        if ext.op is not None:
            out[name] = True
        else:
            out[name] = ext.error or "not used (not loaded)"
    return out
