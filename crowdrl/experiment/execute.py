"""A run folder from start to ``COMPLETE``: the folder's identity check, the lock, training,
the final evaluation of the model in memory, the checkpoint series' evaluations, the
evaluation grid (``eval.grid``), the marker, and the rendered test episode (``python -m
crowdrl.run`` executes every run through here).

A folder holds ``config.yaml`` (resolved), ``progress.csv``, ``curve.csv``, ``checkpoints/``
(with the kept series ``u<update>.pt``), ``model.pt``, ``eval.json``, ``episodes.csv``,
``checkpoint_evals.csv`` (the series on the same test cases), ``episode.gif`` (single runs)
and, last, the completion marker ``COMPLETE``. Executing a finished run skips it, an
interrupted one resumes; a folder made by a different config is never overwritten (a clear
error instead).
"""

from __future__ import annotations

import csv
import io
import json
import platform
import time
from pathlib import Path
from typing import Any

import yaml

from crowdrl.experiment.spec import ConfigError, comparable, record_diff
from crowdrl.io import exclusive_lock, write_text_atomic
from crowdrl.provenance import process_commit

COMPLETE = "COMPLETE"
LOCK = ".lock"  # held by the process training the run (crowdrl.io.exclusive_lock)
SERIES_CSV = "checkpoint_evals.csv"
SERIES_COLUMNS = ("update", "frames", "cases", "SR", "CR", "TR", "NT", "PL", "PL_ref", "ITR",
                  "SD")
EPISODE_GIF = "episode.gif"  # a single run's rendered test case 0 (the report embeds it)


def prepare_run_dir(run: Any) -> str:
    """Check the run directory of ``run`` (a `crowdrl.config.ResolvedRun`): ``"done"``
    (finished, same config), ``"resume"`` or ``"new"``.

    Raises `ConfigError` (a ``ValueError``) when the directory holds a run of a different
    config, and ``PermissionError`` when it cannot be written.
    """
    d = run.run_dir
    cfg_path = d / "config.yaml"
    if cfg_path.exists():
        existing = yaml.safe_load(cfg_path.read_text())
        diffs = record_diff(comparable(existing), comparable(run.record))
        if diffs:
            raise ConfigError(f"{d} holds a run made by a different config "
                             f"({'; '.join(diffs)}); use another sweep= name or remove that "
                             "directory")
        return "done" if (d / COMPLETE).exists() else "resume"
    try:
        d.mkdir(parents=True, exist_ok=True)
        probe = d / ".write-test"
        probe.write_text("")
        probe.unlink()
    except OSError as e:
        raise PermissionError(f"results directory {d} is not writable: {e}") from e
    write_text_atomic(cfg_path, yaml.safe_dump(run.record, sort_keys=False))
    return "new"


def execute(run: Any, *, render: bool = False) -> dict[str, Any]:
    """Train, evaluate and mark a run complete (skipping it when it is already complete); with
    ``render``, also its test case 0 as ``episode.gif``. Returns the ``COMPLETE`` record."""
    status = prepare_run_dir(run)
    marker, policy = None, None
    if status == "done":
        print(f"[crowdrl] {run.run_dir}: finished, skipped")
    else:
        # one process per run folder: two would interleave their checkpoints and CSV rows
        with exclusive_lock(run.run_dir / LOCK, f"run {run.run_dir}"):
            if not (run.run_dir / COMPLETE).exists():  # (else: finished while this waited)
                if status == "resume" and not (run.run_dir / "checkpoints" / "last.pt").exists():
                    print(f"[crowdrl] {run.run_dir}: resuming (no checkpoint yet: from update 0)")
                marker, policy = train_and_evaluate(run)
    if marker is None:
        marker = json.loads((run.run_dir / COMPLETE).read_text())
    if render:
        render_episode(run, policy)
    return marker


def train_and_evaluate(run: Any) -> tuple[dict[str, Any], Any]:
    """Train the run, evaluate the trained policy in memory, then its checkpoint series, and
    write ``COMPLETE``; returns the marker and the policy (a `crowdrl.policy.LoadedPolicy`)."""
    import torch

    from crowdrl._native import native_status
    from crowdrl.machine import machine_info
    from crowdrl.train import train

    t0 = time.time()
    result = train(run.spec, run.train, run.run_dir, resume=True, logger=run.logger,
                   commit=process_commit())
    if result.interrupted:
        raise KeyboardInterrupt
    policy = _trained_policy(run, result.model)
    ev = _evaluate(run, policy, progress=run.train.progress)
    ev.write(run.run_dir)
    t_series = time.time()
    series = evaluate_series(run, ev.summary)
    t_series = time.time() - t_series
    log_series(run, series, ev.summary)
    t_grid = time.time()
    if run.eval_grid:
        evaluate_grid(run, policy)
    t_grid = time.time() - t_grid
    marker = {"run": run.run_dir.name, "finished": time.strftime("%Y-%m-%dT%H:%M:%S"),
              "wall_s": time.time() - t0, "train_wall_s": result.wall_s,
              "series_eval_wall_s": t_series,
              **({"grid_eval_wall_s": t_grid} if run.eval_grid else {}),
              "frames": result.frames, "updates": result.updates,
              "episodes": result.episodes, "torch": torch.__version__,
              "python": platform.python_version(), "commit": process_commit(),
              "training_parts": result.parts,
              "native": native_status(build=False), "machine": machine_info(),
              "summary": {k: ev.summary[k] for k in ("SR", "CR", "TR", "NT", "PL", "ITR")
                          if k in ev.summary}}
    write_text_atomic(run.run_dir / COMPLETE, json.dumps(marker, indent=2))
    s = marker["summary"]
    print(f"[crowdrl] {run.run_dir.name}: SR {s.get('SR', float('nan')):.3f} "
          f"NT {s.get('NT', float('nan')):.2f} PL {s.get('PL', float('nan')):.2f} "
          f"ITR {s.get('ITR', float('nan')):.2f}")
    return marker, policy


def evaluate_grid(run: Any, policy: Any) -> None:
    """``policy`` on every cell of the run's ``eval.grid`` (`crowdrl.evaluate_grid`), into the
    run folder's ``grid.csv`` (and its SR heatmap)."""
    from crowdrl.evaluate_grid import run_grid, write_grid

    table = run_grid(policy, run.eval_grid, num_cases=run.eval_cases, batch_size=run.eval_batch,
                     device=run.spec.device, progress=run.train.progress)
    write_grid(table, list(run.eval_grid), run.run_dir)
    print(f"[crowdrl] {run.run_dir.name}: {len(table)} grid cells -> grid.csv")


def _trained_policy(run: Any, model: Any):
    """The in-memory policy (``model.pt`` holds the same weights); a run whose training had
    already finished before this call (``model`` None) reads ``model.pt``."""
    from crowdrl.policy import LoadedPolicy, load

    if model is None:
        return load(run.run_dir, device=run.spec.device)
    return LoadedPolicy(run.spec, {"net_size": run.train.net_size}, model=model)


def _evaluate(run: Any, policy: Any, *, progress: bool):
    """``policy`` on the run's test cases (the 500-case protocol, `crowdrl.evaluate`)."""
    from crowdrl.evaluate import evaluate

    return evaluate(policy.step, lambda n: policy.make_env(n, phase="test"),
                    num_cases=run.eval_cases, batch_size=min(run.eval_batch, run.eval_cases),
                    device=run.spec.device, progress=progress)


def _series_row(update: int, frames: int, summary: dict[str, Any]) -> dict[str, Any]:
    return {"update": update, "frames": frames, "cases": summary["num_cases"],
            **{k: summary.get(k) for k in SERIES_COLUMNS[3:]}}


def evaluate_series(run: Any, final: dict[str, Any]) -> list[dict[str, Any]]:
    """Evaluate every kept checkpoint ``checkpoints/u<update>.pt`` on the run's test cases into
    ``checkpoint_evals.csv`` (one row per checkpoint, sorted; rows already there are kept, so an
    interrupted evaluation resumes). The final update's row is ``final`` (the final model's
    ``eval.json``, the same weights) instead of a second evaluation."""
    from crowdrl.policy import load
    from crowdrl.train import series_path

    cfg = run.train
    path = run.run_dir / SERIES_CSV
    rows: dict[int, dict[str, Any]] = {}
    if path.exists():
        import pandas as pd

        rows = {int(r["update"]): r for r in pd.read_csv(path).to_dict("records")}
    for u in cfg.series_updates:
        if u in rows:
            continue
        frames = min(u * cfg.frames_per_update, cfg.num_updates * cfg.frames_per_update)
        if u == cfg.num_updates:
            rows[u] = _series_row(u, frames, final)
        else:
            ckpt = series_path(run.run_dir, u)
            if not ckpt.exists():
                print(f"[crowdrl] {run.run_dir.name}: {ckpt.name} is missing, not evaluated")
                continue
            ev = _evaluate(run, load(ckpt, device=run.spec.device), progress=False)
            rows[u] = _series_row(u, frames, ev.summary)
            print(f"[crowdrl] {run.run_dir.name}: checkpoint u{u}: SR {ev.summary['SR']:.3f}")
        _write_series(path, rows)
    return [rows[u] for u in sorted(rows)]


def log_series(run: Any, rows: list[dict[str, Any]],
               final: dict[str, Any] | None = None) -> None:
    """Send the checkpoint evaluations, and the run's config as hyperparameters with its
    ``final`` test metrics, to the run's experiment tracker (none for csv)."""
    from crowdrl.tracking import close_tracker, log_hparams, make_tracker

    if run.logger == "csv":
        return
    tracker = make_tracker(run.logger, run.run_dir)
    for r in rows:
        for k in SERIES_COLUMNS[3:]:
            if isinstance(r.get(k), int | float):
                tracker.log_scalar(f"checkpoints/{k}", float(r[k]), step=int(r["frames"]))
    log_hparams(tracker, run.record, final or {})
    close_tracker(tracker)


def _write_series(path: Path, rows: dict[int, dict[str, Any]]) -> None:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(SERIES_COLUMNS), extrasaction="ignore")
    w.writeheader()
    for u in sorted(rows):
        w.writerow({k: ("" if rows[u].get(k) is None else rows[u].get(k))
                    for k in SERIES_COLUMNS})
    write_text_atomic(path, buf.getvalue())


def render_episode(run: Any, policy: Any = None) -> None:
    """The run's first test episode as ``<run>/episode.gif`` (the report embeds it), driven by
    ``policy`` (default: the run's ``model.pt``); a failure is reported, not raised (the run is
    done)."""
    from crowdrl.render import render_run_episode
    from crowdrl.sim.outcome import Outcome

    out = run.run_dir / EPISODE_GIF
    if out.exists():
        return
    try:
        if policy is None:
            from crowdrl.policy import load

            policy = load(run.run_dir, device=run.spec.device)
        path, frames, outcome = render_run_episode(policy, out)
        print(f"[crowdrl] {run.run_dir.name}: test case 0 rendered to {path} ({frames} frames, "
              f"{Outcome(outcome).name.lower()})")
    except Exception as e:  # noqa: BLE001 - e.g. no Pillow; the run and its report stand
        print(f"[crowdrl] {run.run_dir.name}: rendering test case 0 failed: {e}")
