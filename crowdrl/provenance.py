"""Which code trained a run: the commit this process runs and a run's training parts.

A run resumed across code versions is trained by several processes; its ``COMPLETE`` and its
checkpoints carry ``training_parts``, one ``{"from_update", "commit"}`` record per process.
"""

from __future__ import annotations

import functools
from typing import Any

from crowdrl.io import code_commit


@functools.cache
def process_commit() -> str | None:
    """`crowdrl.io.code_commit` of this process, taken once, at the first call (the command
    lines call it as they start: a long sweep may outlive later commits of its checkout)."""
    return code_commit()


def training_parts(saved: dict[str, Any] | None, update: int, commit: str | None
                   ) -> list[dict[str, Any]]:
    """The processes that trained a run, as ``{"from_update", "commit", "cpu"}`` records: the
    saved checkpoint's (one part of unknown commit, None, if it predates these records), then
    this process's, which starts at ``update``, runs ``commit`` on this CPU
    (`crowdrl.machine.cpu_model`, with its vector ISA). A resumed run may span code versions
    and machines; its parts say which updates which code trained where (CPUs with other vector
    units round differently, so a run resumed on another one follows another trajectory)."""
    from crowdrl.machine import cpu_model

    if saved is None:
        earlier: list[dict[str, Any]] = []
    else:
        earlier = [dict(p) for p in saved.get("parts", [{"from_update": 0, "commit": None}])]
    return [*earlier, {"from_update": int(update), "commit": commit, "cpu": cpu_model()}]
