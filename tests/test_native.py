"""The shared native-extension loader."""

from __future__ import annotations

import pytest

from crowdrl._native import NativeExtension, native_status


def test_native_status_lists_every_backend():
    status = native_status(build=False)
    assert set(status) >= {"orca", "sf", "scenario", "gst"}
    for value in status.values():
        assert value is True or isinstance(value, str)


def test_disabled_extension_reports_why(monkeypatch):
    monkeypatch.setenv("CROWDRL_TESTDUMMY_NATIVE", "0")
    ext = NativeExtension("testdummy", ["/nonexistent.cpp"], lambda: None)
    assert not ext.available()
    assert ext.error == "disabled by CROWDRL_TESTDUMMY_NATIVE=0"
    with pytest.raises(RuntimeError, match="disabled by CROWDRL_TESTDUMMY_NATIVE=0"):
        ext.require()


def test_failed_build_is_kept_not_raised(tmp_path, monkeypatch):
    monkeypatch.setenv("TORCH_EXTENSIONS_DIR", str(tmp_path / "ext"))  # no junk in the cache
    bad = tmp_path / "bad.cpp"
    bad.write_text("this is not C++\n")
    ext = NativeExtension("testbroken", [bad], lambda: None)
    assert not ext.available()
    assert ext.error and "Error" in ext.error
