"""The shared native-extension loader."""

from __future__ import annotations

import pytest

from crowdrl._native import NativeExtension, native_status


def test_native_status_lists_every_backend():
    status = native_status(build=False)
    assert set(status) >= {"orca", "sf", "scenario", "gst", "attn", "gru"}
    for value in status.values():
        assert value is True or isinstance(value, str)


def test_status_without_build_names_an_unused_backend_and_builds_nothing():
    """A run's COMPLETE records native_status(build=False): an extension the process never
    used reads "not used (not loaded)" and is not built for the record."""
    from crowdrl._native import _REGISTRY

    calls = []
    ext = NativeExtension("testunused", ["/nonexistent.cpp"], lambda: calls.append(1) or "op")
    ext._load_library = lambda: calls.append("build")
    try:
        assert native_status(build=False)["testunused"] == "not used (not loaded)"
        assert calls == []
    finally:
        _REGISTRY.pop("testunused", None)


def test_the_environment_switch_only_sets_the_default_backend(monkeypatch):
    """CROWDRL_<NAME>_NATIVE=0 makes None mean "torch" (read at every call, no build); an
    explicit backend is obeyed whatever the switch says."""
    import torch

    from crowdrl._native import _REGISTRY

    calls = []
    ext = NativeExtension("testdummy", ["/nonexistent.cpp"], lambda: calls.append(1) or "op")
    ext._load_library = lambda: None  # a "build" that succeeds at once
    x = torch.zeros(3)
    monkeypatch.setenv("CROWDRL_TESTDUMMY_NATIVE", "0")
    assert ext.default_backend() == "torch" and not ext.applies(None, x) and not calls
    assert native_status(build=False)["testdummy"].startswith(
        "disabled by CROWDRL_TESTDUMMY_NATIVE=0")
    assert ext.applies("native", x) and ext.applies("auto", x)
    monkeypatch.delenv("CROWDRL_TESTDUMMY_NATIVE")
    assert ext.default_backend() == "auto" and ext.applies(None, x)
    assert not ext.applies("torch", x)
    assert not ext.applies(None, x.int())  # "auto" falls back for other dtypes ...
    with pytest.raises(TypeError, match="float32 or float64"):
        ext.applies("native", x.int())  # ... "native" says why
    with pytest.raises(ValueError, match="testdummy backend 'fast'"):
        ext.applies("fast", x)
    assert not ext.applies(None, x.requires_grad_())  # no autograd in the kernels
    _REGISTRY.pop("testdummy")


def test_a_failed_build_reports_why():
    ext = NativeExtension("testbroken", ["/nonexistent.cpp"], lambda: None)
    ext._load_library = lambda: (_ for _ in ()).throw(OSError("no compiler (test)"))
    assert not ext.available() and "no compiler (test)" in ext.error
    with pytest.raises(RuntimeError, match="no compiler"):
        ext.applies("native", __import__("torch").zeros(1))
    from crowdrl._native import _REGISTRY

    _REGISTRY.pop("testbroken")


def test_failed_build_is_kept_not_raised(tmp_path, monkeypatch):
    monkeypatch.setenv("TORCH_EXTENSIONS_DIR", str(tmp_path / "ext"))  # no junk in the cache
    bad = tmp_path / "bad.cpp"
    bad.write_text("this is not C++\n")
    ext = NativeExtension("testbroken", [bad], lambda: None)
    assert not ext.available()
    assert ext.error and "Error" in ext.error


_TINY = """
#include <torch/library.h>
#include <ATen/ATen.h>
at::Tensor twice(const at::Tensor& x) { return x * 2; }
TORCH_LIBRARY(crowdrl_test_%(tag)s, m) { m.def("twice(Tensor x) -> Tensor", &twice); }
"""


def test_build_key_follows_sources_and_flags(tmp_path):
    from crowdrl._native import build_key

    src = tmp_path / "a.cpp"
    src.write_text("int a;\n")
    k = build_key([src], ["-O2"])
    assert len(k) == 16 and build_key([src], ["-O2"]) == k
    assert build_key([src], ["-O3"]) != k
    src.write_text("int b;\n")
    assert build_key([src], ["-O2"]) != k


def test_stale_build_folders_are_removed(tmp_path):
    import os
    import time

    from crowdrl._native import _remove_stale_builds

    old, fresh, done = tmp_path / ".build-x-old", tmp_path / ".build-x-new", tmp_path / "x-123"
    for d in (old, fresh, done):
        d.mkdir()
        (d / "lock").write_text("")  # what an interrupted torch build leaves behind
    t = time.time() - 7200
    os.utime(old, (t, t))
    os.utime(done, (t, t))
    _remove_stale_builds(tmp_path)
    assert not old.exists() and fresh.exists() and done.exists()


def test_interrupted_build_does_not_block_the_next_load(tmp_path):
    """Kill a process in the middle of a build (its torch lock file stays behind), then load
    the same extension: it builds and works, and a third load reuses the cached library."""
    import os
    import signal
    import subprocess
    import sys
    import textwrap
    import time

    src = tmp_path / "tiny.cpp"
    src.write_text(_TINY % {"tag": "tiny"})
    cache = tmp_path / "cache"
    code = textwrap.dedent(f"""
        import torch
        from crowdrl._native import NativeExtension
        ext = NativeExtension("testtiny", [{str(src)!r}],
                              lambda: torch.ops.crowdrl_test_tiny.twice)
        op = ext.require()
        print(float(op(torch.tensor([1.5]))[0]), ext.build_dir())
    """)
    env = dict(os.environ, CROWDRL_NATIVE_CACHE=str(cache))
    victim = subprocess.Popen([sys.executable, "-c", code], env=env, start_new_session=True,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while time.time() < deadline and not list(cache.glob(".build-*/lock")):
        time.sleep(0.1)
    assert list(cache.glob(".build-*/lock")), "the build never started"
    os.killpg(victim.pid, signal.SIGKILL)
    victim.wait()
    assert not [d for d in cache.iterdir() if not d.name.startswith(".build-")]
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    value, build_dir = out.stdout.split()
    assert float(value) == 3.0
    lib = next((cache / os.path.basename(build_dir)).glob("*.so"))
    mtime = lib.stat().st_mtime
    again = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                           text=True, timeout=120)
    assert again.returncode == 0 and "building" not in again.stderr
    assert lib.stat().st_mtime == mtime
