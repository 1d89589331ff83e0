"""Function length: no function or method in ``crowdrl/`` (the Python sources; the native C++
ones are not scanned) is longer than 80 lines, and ``crowdrl.train.train`` stays at 70 or
fewer (issue #31: a PPO run a reader can hold in their head)."""

from __future__ import annotations

import ast
from pathlib import Path

PKG = Path(__file__).resolve().parents[1] / "crowdrl"
MAX_LINES = 80
MAX_TRAIN_LINES = 70


def function_lengths() -> dict[str, int]:
    """``{"path:line name": lines}`` of every function and method in the package."""
    out = {}
    for path in sorted(PKG.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                where = f"{path.relative_to(PKG.parent)}:{node.lineno} {node.name}"
                out[where] = node.end_lineno - node.lineno + 1
    return out


def test_no_function_is_longer_than_80_lines():
    lengths = function_lengths()
    assert any(k.startswith("crowdrl/train.py:") for k in lengths)  # the scan sees the package
    long = {k: n for k, n in lengths.items() if n > MAX_LINES}
    assert not long, long


def test_train_is_at_most_70_lines():
    (n,) = [n for k, n in function_lengths().items()
            if k.startswith("crowdrl/train.py:") and k.endswith(" train")]
    assert n <= MAX_TRAIN_LINES, n
