"""How the report names the methods of its runs: a run's key, its label and the rows' order.

The report reads run folders and knows nothing of the methods that made them (it imports no
crowdrl code outside ``crowdrl/report/``, so it runs without torch or the predictors). The
naming is handed in from above: `crowdrl.experiment.report.paper_naming` is the paper's
(variant keys, the paper's labels and order, from ``crowdrl.methods``); without one the report
uses `PLAIN` (a method's record, ``name[field=value,...]``, is its key and label).
`using_naming` installs one for a block; `crowdrl.report.collect.method_key` /
``method_label`` / ``method_order`` read `current_naming`.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager
from contextvars import ContextVar
from dataclasses import dataclass
from typing import Any


def _record_key(record: dict[str, Any], humans: str) -> str:
    """``name[field=value,...]``: a method record's name and its other fields (``budget_factor``
    aside, a consequence of the name), sorted; two runs share a key iff their records agree."""
    rest = {k: v for k, v in record.items() if k not in ("name", "budget_factor")}
    fields = ",".join(f"{k}={rest[k]}" for k in sorted(rest))
    return f"{record['name']}[{fields}]" if fields else str(record["name"])


def _same(key: str) -> str:
    return key


@dataclass(frozen=True)
class MethodNaming:
    """The names of a report's methods.

    ``key(record, humans)``: the row key of a ``config.yaml`` ``method`` record of a run with
    the human model ``humans`` (it may raise ``ValueError`` / ``KeyError`` / ``TypeError`` for a
    record it cannot key: the report then keys it by its bare name). ``label(key)``: the label
    shown for a key. ``order``: the method names in table order; a key ``name+tag`` (a variant)
    sorts right after ``name``, and names not in ``order`` come last.
    """

    key: Callable[[dict[str, Any], str], str] = _record_key
    label: Callable[[str], str] = _same
    order: tuple[str, ...] = ()


# no knowledge of methods: the whole record is the key (a variant is never merged into its
# method's rows, nor taken for a duplicate of its runs) and the label
PLAIN = MethodNaming()

_CURRENT: ContextVar[MethodNaming] = ContextVar("crowdrl_report_naming", default=PLAIN)


def current_naming() -> MethodNaming:
    """The naming in force (`PLAIN` unless a `using_naming` block installed another)."""
    return _CURRENT.get()


@contextmanager
def using_naming(naming: MethodNaming) -> Iterator[MethodNaming]:
    """Install ``naming`` for the block; the previous one is back after it, also on an
    exception (a context variable: builds in other threads keep their own naming)."""
    token = _CURRENT.set(naming)
    try:
        yield naming
    finally:
        _CURRENT.reset(token)
