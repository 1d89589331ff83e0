"""Shared lazy loader of crowdrl's native (C++) extensions.

Each extension (``crowdrl/sim/csrc/orca.cpp``, ``crowdrl/predict/csrc/gst.cpp``) is compiled on
first use with ``torch.utils.cpp_extension.load`` (needs a C++ compiler and ``ninja``; tens of
seconds once, then cached in torch's extensions directory, ``$TORCH_EXTENSIONS_DIR`` or
``~/.cache/torch_extensions``). Nothing is built at import. The build runs once per process under
a lock; if it fails, :meth:`NativeExtension.available` is False and :attr:`NativeExtension.error`
keeps the reason (a warning is logged). ``CROWDRL_<NAME>_NATIVE=0`` disables an extension.
"""

from __future__ import annotations

import logging
import os
import threading
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

__all__ = ["NativeExtension", "native_status"]

# where each extension is declared (importing the module registers it)
_MODULES = {"orca": "crowdrl.sim.orca_native", "sf": "crowdrl.sim.social_force_native",
            "scenario": "crowdrl.sim.scenario_native", "gst": "crowdrl.predict.gst_native"}
_REGISTRY: dict[str, NativeExtension] = {}

_log = logging.getLogger(__name__)
_MAX_ERROR = 2000  # characters of a build error kept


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
            if os.environ.get(self.env_var, "1") == "0":
                self.error = f"disabled by {self.env_var}=0"
            else:
                try:
                    from torch.utils import cpp_extension

                    _log.info("loading the %s (first build: up to a minute)", self.what)
                    cpp_extension.load(
                        name=f"crowdrl_{self.name}_native",
                        sources=self.sources,
                        extra_cflags=self.extra_cflags,
                        extra_ldflags=self.extra_ldflags,
                        is_python_module=False,
                        verbose=False,
                    )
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

    def module_getattr(self, module: str) -> Callable[[str], Any]:
        """A module-level ``__getattr__`` serving ``native_error``: this extension's
        :attr:`error`, read on every access (it is set by the first build attempt)."""

        def __getattr__(name: str) -> Any:
            if name == "native_error":
                return self.error
            raise AttributeError(f"module {module!r} has no attribute {name!r}")

        return __getattr__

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
    """Which native backends this process uses: ``{name: True | reason it is not}``.

    For benchmark records and bug reports. ``build=True`` builds the missing ones first (the
    first time only); with ``build=False`` an extension not tried yet reads ``"not loaded yet"``.
    """
    import importlib

    for module in _MODULES.values():
        importlib.import_module(module)
    out: dict[str, bool | str] = {}
    for name, ext in sorted(_REGISTRY.items()):
        if build:
            ext.available()
        if ext.op is not None:
            out[name] = True
        else:
            out[name] = ext.error or "not loaded yet"
    return out
