"""The report with the paper's method names: ``crowdrl-report`` and the report of ``crowdrl.run``.

`crowdrl.report` reads run folders and knows nothing of methods (`crowdrl.report.naming`); this
module hands it `paper_naming`, built from ``crowdrl.methods``: a run's row is its variant key
(``gst``, ``gst+sfgst``; runs made before the method options existed keyed by what they ran),
labelled as in the paper with a variant's options in brackets, in the paper's method order.
``python -m crowdrl.experiment.report RESULTS_DIR`` is the ``crowdrl-report`` command.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from crowdrl.methods import METHODS, option_tags, variant_key, variant_label, with_legacy_options
from crowdrl.report import cli
from crowdrl.report.naming import MethodNaming


def paper_key(record: dict[str, Any], humans: str) -> str:
    """The variant key of a ``config.yaml`` method record of a run with the human model
    ``humans``; a record without the method options keyed by the options such runs used."""
    return variant_key(with_legacy_options(record, humans))


def method_record(key: str) -> dict[str, Any] | None:
    """The method record a variant key stands for (inverse of `variant_key`), or None."""
    name, *tags = key.split("+")
    by_tag = {tag: kv for kv, (tag, _) in option_tags().items()}
    if name not in METHODS or any(t not in by_tag for t in tags):
        return None
    rec = {"name": name, **dict(by_tag[t] for t in tags)}
    return rec if variant_key(rec) == key else None


def paper_label(key: str) -> str:
    """The paper's label of a variant key, with a variant's options in brackets (the key itself
    if unknown)."""
    rec = method_record(key)  # a bare method name is its own record
    return variant_label(rec) if rec is not None else key


def paper_naming() -> MethodNaming:
    """The paper's naming of the methods registered now (`crowdrl.methods.METHODS`, in its
    order: Tables I-II, Fig. 8; a plugin's methods after them)."""
    return MethodNaming(key=paper_key, label=paper_label, order=tuple(METHODS))


def build_report(*args: Any, **kwargs: Any) -> Path:
    """`crowdrl.report.cli.build_report` (same arguments) with the paper's method names."""
    return cli.build_report(*args, naming=paper_naming(), **kwargs)


def main(argv: Sequence[str] | None = None) -> int:
    """The ``crowdrl-report`` console script: `crowdrl.report.cli.main` with the paper's
    method names."""
    return cli.main(argv, naming=paper_naming())


if __name__ == "__main__":
    sys.exit(main())
