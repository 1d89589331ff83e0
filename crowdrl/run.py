"""``python -m crowdrl.run [overrides]``: one run = train + evaluate (+ learning curve).

With ``-m`` Hydra runs a grid, e.g. ``python -m crowdrl.run -m method=gst,truth,constvel
reward=tgrf,liu``. Each run writes ``results_dir/<sweep>/<method>-<reward>-<humans>-s<seed>/``:
``config.yaml`` (resolved), ``progress.csv``, ``curve.csv``, ``checkpoints/`` (with the kept
series ``u<update>.pt``), ``model.pt``, ``eval.json``, ``episodes.csv``, ``checkpoint_evals.csv``
(the series on the same test cases) and, last, the completion marker ``COMPLETE``. Re-running a
sweep skips finished runs and resumes interrupted ones; a run directory made by a different
config is never overwritten (a clear error instead).
"""

from __future__ import annotations

import json
import os
import platform
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

import hydra
import yaml
from hydra.experimental.callback import Callback
from omegaconf import DictConfig

from crowdrl.config import ADDED_ENV_FIELDS, ConfigError, ResolvedRun, register_configs, resolve
from crowdrl.io import LockHeld, UnreadableFile, code_commit, exclusive_lock, write_text_atomic

COMPLETE = "COMPLETE"
LOCK = ".lock"  # held by the process training the run (crowdrl.io.exclusive_lock)
# fields of a run's config that may change between a run and its resumption
BUDGET_FIELDS = {"total_env_steps", "checkpoint_every", "log_every", "eval_every", "progress",
                 "threads", "eval_cases", "eval_batch", "checkpoint_series",
                 "checkpoint_series_every", "checkpoint_series_at", "eval_case_offset",
                 "eval_intrusion"}
SERIES_CSV = "checkpoint_evals.csv"
SERIES_COLUMNS = ("update", "frames", "cases", "SR", "CR", "TR", "NT", "PL", "PL_ref", "ITR",
                  "SD")


# config fields added after runs were made, with the value those runs behaved as: a run folder
# whose config.yaml lacks one reads as having that value, so a new field with a behaviour-
# preserving default does not turn finished runs into "made by a different config"
ADDED_FIELDS: dict[str, Any] = {"plugins": [], "reward.extra_terms": [],
                                "reward.term_params": {}, "eval.grid": [],
                                **{f"env.{k}": v for k, v in ADDED_ENV_FIELDS.items()}}


def _with_added_fields(rec: dict[str, Any]) -> dict[str, Any]:
    for dotted, value in ADDED_FIELDS.items():
        *parents, leaf = dotted.split(".")
        node = rec
        for p in parents:
            node = node.setdefault(p, {})
        node.setdefault(leaf, value)
    return rec


def _comparable(record: dict[str, Any]) -> dict[str, Any]:
    rec = _with_added_fields(json.loads(json.dumps(record)))
    rec.pop("results_dir", None)
    rec.pop("report", None)
    rec.pop("device", None)
    rec.pop("logger", None)
    rec.get("eval", {}).pop("grid", None)  # what else is evaluated, not what is trained
    for k in BUDGET_FIELDS:
        rec.get("train", {}).pop(k, None)
    # a preset's name is a label: a renamed preset (cpu -> cpu_v1) still owns its runs
    rec.get("train", {}).pop("name", None)
    return rec


def _diff(a: Any, b: Any, prefix: str = "") -> list[str]:
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for k in sorted(set(a) | set(b)):
            out += _diff(a.get(k), b.get(k), f"{prefix}{k}.")
        return out
    return [] if a == b else [f"{prefix[:-1]}: existing {a!r} != requested {b!r}"]


# the code this process runs: taken at import, since a long sweep may outlive later commits
CODE_COMMIT = code_commit()


def prepare_run_dir(run: ResolvedRun) -> str:
    """Check the run directory: ``"done"`` (finished, same config), ``"resume"`` or ``"new"``.

    Raises `ConfigError` (a ``ValueError``) when the directory holds a run of a different
    config, and ``PermissionError`` when it cannot be written.
    """
    d = run.run_dir
    cfg_path = d / "config.yaml"
    if cfg_path.exists():
        existing = yaml.safe_load(cfg_path.read_text())
        diffs = _diff(_comparable(existing), _comparable(run.record))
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


def execute(run: ResolvedRun) -> dict[str, Any]:
    """Train, evaluate and mark a run complete (skipping it when it is already complete)."""
    status = prepare_run_dir(run)
    if status == "done":
        print(f"[crowdrl] {run.run_dir}: finished, skipped")
        return json.loads((run.run_dir / COMPLETE).read_text())
    # one process per run folder: two would interleave their checkpoints and CSV rows
    with exclusive_lock(run.run_dir / LOCK, f"run {run.run_dir}"):
        if (run.run_dir / COMPLETE).exists():  # finished while this process waited to start
            return json.loads((run.run_dir / COMPLETE).read_text())
        if status == "resume" and not (run.run_dir / "checkpoints" / "last.pt").exists():
            print(f"[crowdrl] {run.run_dir}: resuming (no checkpoint yet: from update 0)")
        return _train_and_evaluate(run)


def _train_and_evaluate(run: ResolvedRun) -> dict[str, Any]:
    import torch

    from crowdrl._native import native_status
    from crowdrl.evaluate import evaluate
    from crowdrl.machine import machine_info
    from crowdrl.policy import LoadedPolicy, load
    from crowdrl.train import train

    t0 = time.time()
    result = train(run.spec, run.train, run.run_dir, resume=True, logger=run.logger,
                   commit=CODE_COMMIT)
    if result.interrupted:
        raise KeyboardInterrupt
    # the in-memory policy (model.pt holds the same weights); a run whose training had already
    # finished before this call reads model.pt
    policy = (LoadedPolicy(run.spec, asdict(run.train), model=result.model)
              if result.model is not None else load(run.run_dir, device=run.spec.device))
    ev = evaluate(policy.step, lambda n: policy.make_env(n, phase="test"),
                  num_cases=run.eval_cases, batch_size=min(run.eval_batch, run.eval_cases),
                  device=run.spec.device, progress=run.train.progress)
    ev.write(run.run_dir)
    t_series = time.time()
    series = evaluate_series(run, ev.summary)
    t_series = time.time() - t_series
    log_series(run, series, ev.summary)
    t_grid = time.time()
    if run.eval_grid:
        from crowdrl.evaluate_grid import run_grid, write_grid

        table = run_grid(policy, run.eval_grid, num_cases=run.eval_cases,
                         batch_size=run.eval_batch, device=run.spec.device,
                         progress=run.train.progress)
        write_grid(table, list(run.eval_grid), run.run_dir)
        print(f"[crowdrl] {run.run_dir.name}: {len(table)} grid cells -> grid.csv")
    t_grid = time.time() - t_grid
    marker = {"run": run.run_dir.name, "finished": time.strftime("%Y-%m-%dT%H:%M:%S"),
              "wall_s": time.time() - t0, "train_wall_s": result.wall_s,
              "series_eval_wall_s": t_series,
              **({"grid_eval_wall_s": t_grid} if run.eval_grid else {}),
              "frames": result.frames, "updates": result.updates,
              "episodes": result.episodes, "torch": torch.__version__,
              "python": platform.python_version(), "commit": CODE_COMMIT,
              "training_parts": result.parts,
              "native": native_status(build=False), "machine": machine_info(),
              "summary": {k: ev.summary[k] for k in ("SR", "CR", "TR", "NT", "PL", "ITR")
                          if k in ev.summary}}
    write_text_atomic(run.run_dir / COMPLETE, json.dumps(marker, indent=2))
    s = marker["summary"]
    print(f"[crowdrl] {run.run_dir.name}: SR {s.get('SR', float('nan')):.3f} "
          f"NT {s.get('NT', float('nan')):.2f} PL {s.get('PL', float('nan')):.2f} "
          f"ITR {s.get('ITR', float('nan')):.2f}")
    return marker


def _series_row(update: int, frames: int, summary: dict[str, Any]) -> dict[str, Any]:
    return {"update": update, "frames": frames, "cases": summary["num_cases"],
            **{k: summary.get(k) for k in SERIES_COLUMNS[3:]}}


def evaluate_series(run: ResolvedRun, final: dict[str, Any]) -> list[dict[str, Any]]:
    """Evaluate every kept checkpoint ``checkpoints/u<update>.pt`` on the run's test cases into
    ``checkpoint_evals.csv`` (one row per checkpoint, sorted; rows already there are kept, so an
    interrupted evaluation resumes). The final update's row is ``final`` (the final model's
    ``eval.json``, the same weights) instead of a second evaluation."""
    from crowdrl.evaluate import evaluate
    from crowdrl.policy import load
    from crowdrl.train import series_path

    cfg = run.train
    updates = cfg.series_updates
    path = run.run_dir / SERIES_CSV
    rows: dict[int, dict[str, Any]] = {}
    if path.exists():
        import pandas as pd

        rows = {int(r["update"]): r for r in pd.read_csv(path).to_dict("records")}
    for u in updates:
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
            pol = load(ckpt, device=run.spec.device)
            ev = evaluate(pol.step, lambda n, p=pol: p.make_env(n, phase="test"),
                          num_cases=run.eval_cases,
                          batch_size=min(run.eval_batch, run.eval_cases),
                          device=run.spec.device, progress=False)
            rows[u] = _series_row(u, frames, ev.summary)
            print(f"[crowdrl] {run.run_dir.name}: checkpoint u{u}: SR {ev.summary['SR']:.3f}")
        _write_series(path, rows)
    return [rows[u] for u in sorted(rows)]


def log_series(run: ResolvedRun, rows: list[dict[str, Any]],
               final: dict[str, Any] | None = None) -> None:
    """Send the checkpoint evaluations, and the run's config as hyperparameters with its
    ``final`` test metrics, to the run's experiment tracker (none for csv)."""
    from crowdrl.train import close_tracker, make_tracker

    if run.logger == "csv":
        return
    tracker = make_tracker(run.logger, run.run_dir)
    for r in rows:
        for k in SERIES_COLUMNS[3:]:
            if isinstance(r.get(k), int | float):
                tracker.log_scalar(f"checkpoints/{k}", float(r[k]), step=int(r["frames"]))
    log_hparams(tracker, run.record, final or {})
    close_tracker(tracker)


def _flat(record: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """``{"train.lr": 0.001, ...}``: scalars as they are, anything else as its text."""
    out: dict[str, Any] = {}
    for k, v in record.items():
        if isinstance(v, dict):
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v if isinstance(v, bool | int | float | str) else str(v)
    return out


def log_hparams(tracker: Any, record: dict[str, Any], final: dict[str, Any]) -> None:
    """The run's config as hyperparameters beside its final test metrics (``final/SR``, ...):
    TensorBoard's HParams tab, in the tracker's own event file; other trackers' log_hparams."""
    hp = _flat(record)
    metrics = {f"final/{k}": float(final[k]) for k in ("SR", "CR", "TR", "NT", "PL", "ITR")
               if isinstance(final.get(k), int | float)}
    writer = getattr(tracker, "experiment", None)
    if writer is not None and hasattr(writer, "file_writer"):  # a tensorboard SummaryWriter
        from torch.utils.tensorboard.summary import hparams

        for summary in hparams(hp, metrics):
            writer.file_writer.add_summary(summary)
        for k, v in metrics.items():
            writer.add_scalar(k, v)
    else:
        tracker.log_hparams({**hp, **metrics})


def _write_series(path: Path, rows: dict[int, dict[str, Any]]) -> None:
    import csv
    import io

    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(SERIES_COLUMNS), extrasaction="ignore")
    w.writeheader()
    for u in sorted(rows):
        w.writerow({k: ("" if rows[u].get(k) is None else rows[u].get(k))
                    for k in SERIES_COLUMNS})
    write_text_atomic(path, buf.getvalue())


# runs of this process's multirun that stopped with a one-line error (basic launcher: the
# jobs run in this process); the sweep exits 2 when there are any
FAILED_RUNS: list[str] = []


def _threads_for_launcher(run: ResolvedRun, launcher: Any) -> None:
    """``train.threads=0`` (torch's default: every core) under a launcher that runs several
    jobs at once on this machine (joblib): the cores split between them instead, since N
    runs each asking for every core slow to a crawl."""
    from crowdrl.io import notice
    from crowdrl.machine import parallel_threads

    target = str(launcher.get("_target_", "")) if launcher is not None else ""
    if run.train.threads or "joblib" not in target.lower():
        return
    run.train.threads = parallel_threads(int(launcher.get("n_jobs", -1)))
    notice(f"train.threads=0 under the joblib launcher: {run.train.threads} torch thread(s) "
           "per run (the cores split between its jobs; set train.threads to choose)")


class ReportCallback(Callback):
    """After a multirun, rebuild the sweep's report unless ``report=false`` (failures are
    reported, not raised), then exit 2 if some runs stopped with an error."""

    def on_multirun_end(self, config: DictConfig, **kwargs: Any) -> None:
        try:
            self._report(config)
        finally:
            if FAILED_RUNS:
                import sys

                print(f"crowdrl.run: {len(FAILED_RUNS)} run(s) of the sweep stopped with an "
                      "error (the lines above); the others ran", file=sys.stderr, flush=True)
                sys.exit(2)

    def _report(self, config: DictConfig) -> None:
        if not config.get("report", True):
            return
        sweep_dir = Path(config.results_dir) / config.sweep
        try:
            from crowdrl.report.cli import build_report

            out = build_report(sweep_dir)
            print(f"[crowdrl] report: {out / 'report.md'}")
        except Exception as e:  # noqa: BLE001 - the runs are done; the report can be rebuilt
            print(f"[crowdrl] report of {sweep_dir} failed: {e}; rerun crowdrl-report {sweep_dir}")


def _import_cli_plugins(argv: list[str]) -> None:
    """Import the ``plugins=[...]`` of the command line before Hydra composes the config, so
    that the methods and reward presets they register (`crowdrl.methods.register_method`,
    ``crowdrl.rewards.PRESETS[name] = ...``) are config options with no YAML of their own."""
    import sys

    from crowdrl.experiment import import_plugins

    for arg in argv[1:]:
        key, eq, value = arg.lstrip("+~").partition("=")
        if key != "plugins" or not eq:
            continue
        try:
            import_plugins([n.strip() for n in value.strip("[]").split(",") if n.strip()])
        except ValueError as e:
            if os.environ.get("HYDRA_FULL_ERROR") == "1" or os.environ.get("CROWDRL_DEBUG"):
                raise
            print(f"crowdrl.run: error: {e}", file=sys.stderr)
            sys.exit(2)


if __name__ == "__main__":
    import sys as _sys

    _import_cli_plugins(_sys.argv)
register_configs()


def render_episode(run: ResolvedRun) -> None:
    """A single run's first test episode as ``<run>/episode.gif`` (the report embeds it);
    a failure is reported, not raised (the run is done)."""
    from crowdrl.policy import load
    from crowdrl.render import EPISODE_GIF, render_run_episode
    from crowdrl.sim.outcome import Outcome

    out = run.run_dir / EPISODE_GIF
    if out.exists():
        return
    try:
        path, frames, outcome = render_run_episode(load(run.run_dir, device=run.spec.device),
                                                   out)
        print(f"[crowdrl] {run.run_dir.name}: test case 0 rendered to {path} ({frames} frames, "
              f"{Outcome(outcome).name.lower()})")
    except Exception as e:  # noqa: BLE001 - e.g. no Pillow; the run and its report stand
        print(f"[crowdrl] {run.run_dir.name}: rendering test case 0 failed: {e}")


def _debug() -> bool:
    return os.environ.get("HYDRA_FULL_ERROR") == "1" or os.environ.get("CROWDRL_DEBUG") == "1"


@hydra.main(version_base="1.3", config_path="../conf", config_name="config")
def main(cfg: DictConfig) -> None:
    import sys

    from hydra.core.hydra_config import HydraConfig

    multirun = HydraConfig.get().mode.name == "MULTIRUN"
    try:
        run = resolve(cfg)
        if multirun:
            _threads_for_launcher(run, HydraConfig.get().launcher)
        execute(run)
    except (ConfigError, UnreadableFile, PermissionError, LockHeld) as e:
        # a bad config, a damaged checkpoint, a run folder made by another config, not writable
        # or in use by another process: one line saying what and what to do, no traceback
        # (HYDRA_FULL_ERROR=1 or CROWDRL_DEBUG=1 keep it); in a multirun the other runs go on
        # and the sweep exits 2 at its end (ReportCallback)
        if _debug():
            raise
        print(f"crowdrl.run: error: {e}", file=sys.stderr, flush=True)
        if not multirun:
            sys.exit(2)
        # the callback reads the list of the imported module (this one may run as __main__)
        from crowdrl import run as this_module

        this_module.FAILED_RUNS.append(str(e))
        return
    except KeyboardInterrupt:
        # Ctrl-C: one line, no traceback; checkpoints/last.pt resumes the run
        print("crowdrl.run: interrupted; run the same command again to resume",
              file=sys.stderr, flush=True)
        sys.exit(130)
    if cfg.report and not multirun:
        from crowdrl.report.cli import build_report

        render_episode(run)
        out = build_report(run.run_dir.parent)
        print(f"[crowdrl] report: {out / 'report.md'}")


if __name__ == "__main__":
    main()
