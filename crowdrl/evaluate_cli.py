"""``python -m crowdrl.evaluate RUN``: the test protocol (`crowdrl.evaluate`) on a trained
policy (`crowdrl.policy.load`), or on a grid of env variations (`crowdrl.evaluate_grid`). Its
own module, above the inference API it loads policies with (the protocol stays below it)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import torch

from crowdrl.evaluate import evaluate


def main(argv: list[str] | None = None) -> dict[str, Any]:
    """``python -m crowdrl.evaluate RUN [--cases 500] [--out DIR]``: evaluate a trained policy.

    RUN is a run directory (its ``model.pt``, else ``checkpoints/last.pt``) or a model /
    checkpoint file. Prints the summary as JSON; ``--out`` also writes ``eval.json`` and
    ``episodes.csv`` there (refusing to replace an existing ``eval.json`` without
    ``--overwrite``). ``--grid AXIS=V1,V2 ...`` (``scenario``, ``humans``, ``env.<field>``)
    evaluates the policy on every cell instead and writes ``grid.csv`` and ``grid_sr.png`` into
    ``--out`` (:mod:`crowdrl.evaluate_grid`).
    """
    import argparse

    from crowdrl.policy import load

    ap = argparse.ArgumentParser(prog="python -m crowdrl.evaluate",
                                 description="Evaluate a trained policy on the fixed test cases.")
    ap.add_argument("run", help="run directory, model / checkpoint file, or pretrained:<name>")
    ap.add_argument("--cases", type=int, default=500, help="number of test cases (500)")
    ap.add_argument("--case-offset", type=int, default=0, help="first test case (0)")
    ap.add_argument("--batch", type=int, default=100, help="envs run at once (100)")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--threads", type=int, default=0, help="torch threads (0: torch default)")
    ap.add_argument("--out", type=Path, default=None, help="write eval.json / episodes.csv here")
    ap.add_argument("--overwrite", action="store_true", help="replace an existing eval.json")
    ap.add_argument("--no-progress", action="store_true")
    ap.add_argument("--grid", nargs="+", metavar="AXIS=V1,V2", default=None,
                    help="evaluate every cell of scenario=..., humans=..., env.<field>=... and "
                         "write grid.csv and grid_sr.png into --out (crowdrl.evaluate_grid)")
    args = ap.parse_args(argv)
    if args.cases < 1 or args.batch < 1 or args.case_offset < 0:
        ap.error("--cases and --batch must be >= 1 and --case-offset >= 0")
    if not args.run.startswith("pretrained:") and not Path(args.run).exists():
        ap.error(f"{args.run} does not exist (expected a run directory, a checkpoint file or "
                 "pretrained:<name>)")
    grid = None
    if args.grid is not None:
        from crowdrl.evaluate_grid import parse_grid

        try:
            grid = parse_grid(args.grid)
        except ValueError as e:
            ap.error(str(e))
        if args.out is None:
            ap.error("--grid needs --out (where grid.csv and grid_sr.png go)")
    written = "grid.csv" if grid is not None else "eval.json"
    if args.out is not None and (args.out / written).exists() and not args.overwrite:
        ap.error(f"{args.out / written} exists; pass --overwrite to replace it")
    if args.threads:
        torch.set_num_threads(args.threads)
    try:
        pol = load(args.run, device=args.device)
    except (ValueError, FileNotFoundError) as e:
        ap.exit(2, f"python -m crowdrl.evaluate: error: {e}\n")
    if grid is not None:
        return _main_grid(pol, grid, args)
    try:
        res = evaluate(pol.step, lambda n: pol.make_env(n), num_cases=args.cases,
                       batch_size=args.batch, case_offset=args.case_offset, device=args.device,
                       progress=not args.no_progress, out_dir=args.out)
    except KeyboardInterrupt:
        ap.exit(130, "python -m crowdrl.evaluate: interrupted, nothing written\n")
    keys = ("num_cases", "SR", "CR", "TR", "NT", "PL", "ITR", "SD")
    print(json.dumps({k: res.summary[k] for k in keys if k in res.summary}, indent=2))
    return res.summary


def _main_grid(pol: Any, grid: dict[str, list[Any]], args: Any) -> dict[str, Any]:
    """``main --grid``: the grid table (grid.csv) and its SR heatmap (grid_sr.png) in --out."""
    from crowdrl.evaluate_grid import run_grid, write_grid

    try:
        table = run_grid(pol, grid, num_cases=args.cases, batch_size=args.batch,
                         device=args.device, case_offset=args.case_offset,
                         progress=not args.no_progress)
    except ValueError as e:
        raise SystemExit(f"python -m crowdrl.evaluate: error: {e}") from None
    except KeyboardInterrupt:
        raise SystemExit("python -m crowdrl.evaluate: interrupted, nothing written") from None
    write_grid(table, list(grid), args.out)
    print(table.to_string(index=False))
    return {"grid": {k: list(v) for k, v in grid.items()}, "cells": table.to_dict("records")}


if __name__ == "__main__":
    main()
