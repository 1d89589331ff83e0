"""``python -m crowdrl.run [overrides]``: one run = train + evaluate (+ learning curve).

With ``-m`` Hydra runs a grid, e.g. ``python -m crowdrl.run -m method=gst,truth,constvel
reward=tgrf,liu``. Each run writes ``results_dir/<sweep>/<method>-<reward>-<humans>-s<seed>/``
(`crowdrl.experiment.execute`: what a run folder holds, skipping finished runs and resuming
interrupted ones). This module is the Hydra entry alone: compose (`crowdrl.config`: schemas,
validation), execute, report.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import Any

import hydra
from hydra.experimental.callback import Callback
from omegaconf import DictConfig

from crowdrl.config import ConfigError, ResolvedRun, register_configs, resolve
from crowdrl.experiment.execute import execute
from crowdrl.experiment.spec import import_plugins
from crowdrl.io import LockHeld, UnreadableFile
from crowdrl.provenance import process_commit

# runs of this process's multirun that stopped with a one-line error (basic launcher: the
# jobs run in this process); the sweep exits 2 when there are any
FAILED_RUNS: list[str] = []


def _debug() -> bool:
    return os.environ.get("HYDRA_FULL_ERROR") == "1" or os.environ.get("CROWDRL_DEBUG") == "1"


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
                print(f"crowdrl.run: {len(FAILED_RUNS)} run(s) of the sweep stopped with an "
                      "error (the lines above); the others ran", file=sys.stderr, flush=True)
                sys.exit(2)

    def _report(self, config: DictConfig) -> None:
        if not config.get("report", True):
            return
        sweep_dir = Path(config.results_dir) / config.sweep
        try:
            from crowdrl.experiment.report import build_report

            out = build_report(sweep_dir)
            print(f"[crowdrl] report: {out / 'report.md'}")
        except Exception as e:  # noqa: BLE001 - the runs are done; the report can be rebuilt
            print(f"[crowdrl] report of {sweep_dir} failed: {e}; rerun crowdrl-report {sweep_dir}")


def import_cli_plugins(argv: list[str]) -> None:
    """Import the ``plugins=[...]`` of the command line before Hydra composes the config, so
    that the methods and reward presets they register (`crowdrl.methods.register_method`,
    ``crowdrl.rewards.PRESETS[name] = ...``) are config options with no YAML of their own."""
    for arg in argv[1:]:
        key, eq, value = arg.lstrip("+~").partition("=")
        if key != "plugins" or not eq:
            continue
        try:
            import_plugins([n.strip() for n in value.strip("[]").split(",") if n.strip()])
        except ValueError as e:
            if _debug():
                raise
            print(f"crowdrl.run: error: {e}", file=sys.stderr)
            sys.exit(2)


@hydra.main(version_base="1.3", config_path="../conf", config_name="config")
def main(cfg: DictConfig) -> None:
    from hydra.core.hydra_config import HydraConfig

    process_commit()  # the code this process runs, taken before the first run starts
    multirun = HydraConfig.get().mode.name == "MULTIRUN"
    try:
        run = resolve(cfg)
        if multirun:
            _threads_for_launcher(run, HydraConfig.get().launcher)
        execute(run, render=bool(cfg.report) and not multirun)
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
        from crowdrl.experiment.report import build_report

        out = build_report(run.run_dir.parent)
        print(f"[crowdrl] report: {out / 'report.md'}")


# Hydra's ConfigStore and the run-name resolver: registered when this module loads, since the
# launchers' worker processes import it to run a job (and resolve the sweep's subdir there);
# from the command line the plugins it names are imported first, so that their methods and
# reward presets are config options
if __name__ == "__main__":
    import_cli_plugins(sys.argv)
register_configs()

if __name__ == "__main__":
    main()
