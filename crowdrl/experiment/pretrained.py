"""Re-record a shipped policy's check episodes with the current code (maintainers).

A shipped policy's sidecar (`crowdrl.pretrained`) keeps its first test episodes, which
tests/test_pretrained.py re-runs exactly (outcomes and steps). A code change that computes the
same function with other float rounding (a native kernel's summation order) can shift a long
episode by a step; then the episodes are recorded again from the shipped weights, and the sidecar
says when and why (``episodes_recorded``). The ``eval`` summary stays the source run's.

    python -m crowdrl.experiment.pretrained NAME --note "why"
"""

from __future__ import annotations

import argparse
from pathlib import Path

from crowdrl.evaluate import evaluate
from crowdrl.io import code_commit
from crowdrl.policy import load
from crowdrl.pretrained import DIR, EPISODE_FIELDS, pretrained_info, pretrained_path, write_info


def rerecord(name: str, note: str, root: Path = DIR) -> dict:
    """The sidecar of ``name`` with its check episodes recorded again by this code (the check's
    cases, ``0 .. n - 1`` in one batch); written in place and returned. ``note``: why (kept in
    ``episodes_recorded`` with the commit)."""
    if not note.strip():
        raise ValueError("note: say why the episodes are recorded again")
    info = pretrained_info(name, root)
    path = pretrained_path(name, root)
    n = len(info["episodes"])
    pol = load(path)
    res = evaluate(pol.step, pol.make_env, num_cases=n, batch_size=n, progress=False)
    info["episodes"] = res.episodes.sort_values("case_id")[list(EPISODE_FIELDS)].to_dict("records")
    info["episodes_recorded"] = {"commit": code_commit(), "note": note}
    write_info(path, info)
    return info


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(prog="python -m crowdrl.experiment.pretrained",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("name", help="a shipped policy (python -m crowdrl.pretrained lists them)")
    ap.add_argument("--note", required=True, help="why the episodes are recorded again")
    args = ap.parse_args(argv)
    try:
        info = rerecord(args.name, args.note)
    except ValueError as e:  # an unknown name or an empty note: one line, before any compute
        raise SystemExit(f"python -m crowdrl.experiment.pretrained: error: {e}") from None
    print(f"{args.name}: {len(info['episodes'])} check episodes recorded at "
          f"{info['episodes_recorded']['commit']}")


if __name__ == "__main__":
    main()
