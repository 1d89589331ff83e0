"""The reproduction campaign (66 runs + 9 extra) and its follow-up: what is done, what runs next.

    python sweeps/campaign.py status                 # every run: done / partial / to do
    python sweeps/campaign.py next --hours 2.5       # the runs that fit, as two lanes
    python sweeps/campaign.py next --hours 2.5 --launch   # ... started in the background,
                                                          # from a snapshot of HEAD
    python sweeps/campaign.py finished               # finished runs git does not hold yet
    python sweeps/campaign.py finished --docs --how "two runs at once"  # ... and their rows
                                                     # added to docs/results.md
    python sweeps/campaign.py --train cpu_v1 status  # another training preset's campaign

The campaign of training preset P lives in the grids' ``results_dir`` (``results/paper_<P>/``,
read from ``sweeps/<grid>.yaml``); the default is the ``cpu`` preset.

A part is the runs whose estimated wall time fits in the hours given. A run still computing
when a sitting ends keeps its last checkpoint (every 50 updates, a few minutes of training);
the next part resumes such interrupted runs first. A run whose folder's ``.lock`` is held by a
live process is *running* and is not handed out again, so `next` can top up a sitting while
other lanes still compute; a lock from another host cannot be checked for liveness, so it
counts as running and `next` names it, to be removed once that sitting is over. A run that a
live lane has still to start is *queued* and is not handed out either: each launched lane
leaves ``lane<i>-<launch time>.pid`` (``host pid``, as a lock) and ``.runs`` beside its log.

The estimate per method and human model is the wall time (training and every evaluation) of
its most recently finished run (``COMPLETE``; the latest code and machine), else a default.
Runs go ``--jobs`` at a time (default 2), each with one torch thread: on the 2-core machines
two single-thread runs give ~1.4x the env-steps/s of one two-thread run (docs/benchmarks.md).
Each lane runs its runs one after the other through the grid's own command, so folders, names
and the skip/resume logic are the grids'; it logs to ``<results>/logs/lane<i>-<launch time>.log``.

Launched lanes run a snapshot of the code: a git worktree of HEAD in ``.campaign/<commit>/``
whose results folders link to this checkout's, so code edited or checked out here meanwhile
never reaches a running run (``--here`` runs this checkout as it is; uncommitted changes are not
in a snapshot, and `next` says so).

Order: the runs behind the shipped policies, then seed 0 of Tables I and II, then seeds 1 and 2,
then Fig. 8 and the [13]-constants sensitivity; then the labelled extras (`EXTRA`): the
SF-trained GST row and Truth with the fork's [13] constants. Last the follow-up
(`FOLLOWUP`, docs/analysis-plan.md): first a DS-RNN policy to ship (`shipped`) and the lidar
policy for scenes with obstacles beside its no-lidar twin (`obstacles`), then seeds 3-7
of the eight Tier-1 groups, one seed at a time over all eight (so a contrast's arms at a seed
tend to share a sitting and its machine), then
the fair tuning of Const vel + HH Attn (`results/tuning/`), seed by seed, then the
cross-evaluation of issue #33 (`cross_eval`: 12 runs into `results/cross_eval/`, each evaluating
its `eval.grid` of test settings before it is complete; `grid_minutes` adds that to its
estimate), then claim 1 at 8 M env-steps (`budget8m`, preset `cpu8m`) and claim 3 under the
paper's profile (`claim3_paper`, preset `paper`): these two grids fix their own preset
(`FIXED_TRAIN`). The follow-up belongs to the `cpu` campaign only.
"""

from __future__ import annotations

import argparse
import functools
import itertools
import json
import os
import re
import shlex
import shutil
import socket
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path

import yaml

from crowdrl.config import run_name
from crowdrl.io import lock_holder, write_text_atomic

ROOT = Path(__file__).resolve().parents[1]
SNAPSHOTS = ".campaign"  # under ROOT: the launched lanes' code snapshots (git worktrees)
RESULTS = ROOT / "results"
TRAIN = "cpu"  # the default training preset
GRIDS = ("table1", "table2", "fig8", "table1_fork", "table2_sfgst", "table1_fork_truth",
         "shipped", "obstacles", "seeds8", "seeds8_sf", "tune_lr1e-3", "tune_lr5e-4", "tune_lr2e-3",
         "cross_eval", "budget8m", "claim3_paper")
EXTRA = ("table2_sfgst", "table1_fork_truth")  # labelled extra rows: run last, not in the 66
# the decisive-verdicts follow-up (docs/analysis-plan.md): seeds 3-7, then the fair tuning
SEEDS8 = ("seeds8", "seeds8_sf")
SHIPPED = ("shipped",)  # a policy to ship (results/shipped/, not a campaign row): run first
OBSTACLES = ("obstacles",)  # the lidar policy to ship and its no-lidar twin (results/obstacles/)
TUNING = ("tune_lr1e-3", "tune_lr5e-4", "tune_lr2e-3")
BUDGET = ("budget8m", "claim3_paper")  # budget and profile (docs/analysis-plan.md section 2)
CROSS_EVAL = ("cross_eval",)  # trained with one crowd, tested with another (plan section 3)
FOLLOWUP = SHIPPED + OBSTACLES + SEEDS8 + TUNING + CROSS_EVAL + BUDGET
FIXED_TRAIN = {"budget8m": "cpu8m", "claim3_paper": "paper"}  # grids with a preset of their own
# default minutes relative to the cpu preset's, until a finished run gives measured ones
# (cpu8m: 4x the env-steps; paper: ~7x, its small batches at one busy thread)
TRAIN_SCALE = {"cpu8m": 4.0, "paper": 7.0}
# minutes per run, 1 thread with two runs at once on a 2-core AMD EPYC, until COMPLETE files
# give measured ones (the cpu preset: 2 M env-steps, DS-RNN 4 M; the series included; the
# native policy kernels, docs/benchmarks.md session 9)
DEFAULT_MINUTES = {"dsrnn": 65.0, "gst": 28.0}
OTHER_MINUTES = 20.0
# minutes per cell of a grid's eval.grid (500 test cases of the small net, one busy thread)
GRID_CELL_MINUTES = 0.6
PRETRAINED = ("constvel-tgrf-orca-s0", "gst-tgrf-orca-s0", "constvel-tgrf-sf-s0",
              "gst-tgrf-sf-s0")


@dataclass(frozen=True)
class Run:
    grid: str
    folder: str  # <results_root>/<folder>/<name>
    name: str
    overrides: tuple[str, ...]
    train: str = TRAIN

    @property
    def dir(self) -> Path:
        return results_root(self.grid, self.train) / self.folder / self.name

    @property
    def status(self) -> str:
        if (self.dir / "COMPLETE").exists():
            return "done"
        if lock_holder(self.dir / ".lock") is not None:
            return "running"
        return "partial" if (self.dir / "config.yaml").exists() else "todo"

    @property
    def method(self) -> str:
        return self.name.split("-")[0].split("+")[0]

    @property
    def humans(self) -> str:
        return self.name.split("-")[-2]

    def command(self) -> str:
        """The grid's own command for this one run: one thread, and no sweep report after it
        (the campaign's report is built once, over every grid, when the runs are done)."""
        return " ".join(["python -m crowdrl.run -m --config-dir sweeps --config-name",
                         self.grid, *map(shlex.quote, self.overrides), f"train={self.train}",
                         "train.threads=1", "report=false"])


@functools.cache
def _grid_config(grid: str) -> dict:
    """``sweeps/<grid>.yaml``, read once (every run's folder is derived from it)."""
    return yaml.safe_load((ROOT / "sweeps" / f"{grid}.yaml").read_text())


def results_root(grid: str, train: str = TRAIN) -> Path:
    """The grid's ``results_dir`` for preset ``train`` (``results/...`` resolved under
    `RESULTS`)."""
    text = _grid_config(grid)["results_dir"].replace("${train.name}", train)
    parts = Path(text).parts
    if not parts or parts[0] != "results" or "$" in text:
        raise ValueError(f"sweeps/{grid}.yaml: results_dir {text!r} is not results/<folder> "
                         "with ${train.name} the only interpolation")
    return RESULTS.joinpath(*parts[1:])


def grid_runs(grid: str, train: str = TRAIN) -> list[Run]:
    """The runs of ``sweeps/<grid>.yaml`` (its sweeper params' product), named by
    `crowdrl.config.run_name` as crowdrl.run names them; a `FIXED_TRAIN` grid runs its own
    preset whatever ``train``."""
    train = FIXED_TRAIN.get(grid, train)
    cfg = _grid_config(grid)
    params = {k: str(v).split(",") for k, v in cfg["hydra"]["sweeper"]["params"].items()}
    runs = []
    for values in itertools.product(*params.values()):
        p = dict(zip(params, values, strict=True))
        method = {"name": p["method"], **{k.split(".", 1)[1]: v for k, v in p.items()
                                          if k.startswith("method.")}}
        name = run_name({"method": method, "reward": {"name": p["reward"]},
                         "humans": {"model": p["humans"]}, "seed": p["seed"]})
        runs.append(Run(grid, cfg["sweep"], name, tuple(f"{k}={v}" for k, v in p.items()),
                        train))
    return runs


def campaign(train: str = TRAIN) -> list[Run]:
    """The 66 runs, the 9 extra ones and the follow-up of preset ``train``, in the order they
    are run."""
    grids = [g for g in GRIDS if train == TRAIN or g not in FOLLOWUP]
    runs = [r for g in grids for r in grid_runs(g, train)]

    def rank(r: Run) -> tuple:
        seed = int(r.name.rsplit("-s", 1)[1])
        first = r.name in PRETRAINED and r.grid in ("table1", "table2")
        phase = (4 + BUDGET.index(r.grid) if r.grid in BUDGET else 3.5 if r.grid in CROSS_EVAL
                 else 3 if r.grid in TUNING
                 else 2 if r.grid in SEEDS8 else 1.6 if r.grid in OBSTACLES
                 else 1.5 if r.grid in SHIPPED
                 else int(r.grid in EXTRA))
        return (not first, phase, r.grid not in FOLLOWUP and GRIDS.index(r.grid) >= 2, seed,
                GRIDS.index(r.grid))

    return sorted(runs, key=rank)


def est_key(run: Run) -> tuple[str, str, str]:
    """What a run's wall time is estimated by: (method, humans, training preset)."""
    return run.method, run.humans, run.train


def minutes(runs: list[Run]) -> dict[tuple[str, str, str], float]:
    """Measured wall minutes per `est_key`: its most recently finished run's, else the defaults
    (scaled by `TRAIN_SCALE`)."""
    latest: dict[tuple[str, str, str], tuple[str, float]] = {}
    for r in runs:
        if r.status == "done":
            done = json.loads((r.dir / "COMPLETE").read_text())
            # wall_s is the last sitting's; training + series evaluation is the whole run
            wall = (done.get("train_wall_s", 0) + done.get("series_eval_wall_s", 0)
                    or done.get("wall_s"))
            key, when = est_key(r), str(done.get("finished", ""))
            if wall and (key not in latest or when >= latest[key][0]):
                latest[key] = (when, wall / 60)
    out = {k: v[1] for k, v in latest.items()}
    for r in runs:
        out.setdefault(est_key(r), DEFAULT_MINUTES.get(r.method, OTHER_MINUTES)
                       * TRAIN_SCALE.get(r.train, 1.0))
    return out


def grid_minutes(run: Run) -> float:
    """Estimated minutes of the run's ``eval.grid`` evaluation (0 for a grid without one)."""
    axes = (_grid_config(run.grid).get("eval") or {}).get("grid") or []
    cells = 1
    for axis in axes:
        cells *= len([v for v in axis.partition("=")[2].split(",") if v])
    return GRID_CELL_MINUTES * cells if axes else 0.0


def left_of(run: Run) -> float:
    """The fraction of a run's env-steps still to train (1 for a run not started)."""
    progress = run.dir / "progress.csv"
    if run.status != "partial" or not progress.exists():
        return 1.0
    total = yaml.safe_load((run.dir / "config.yaml").read_text())["train"]["total_env_steps"]
    rows = progress.read_text().strip().splitlines()
    frames = int(rows[-1].split(",")[1]) if len(rows) > 1 else 0
    return max(0.0, 1.0 - frames / total)


def run_key(run: Run) -> str:
    """``<folder>/<name>``: a run's folder under its results root, as lane records list it."""
    return f"{run.folder}/{run.name}"


def queued(logs: Path) -> set[str]:
    """The `run_key` of every run that a live launched lane lists (``lane*.pid`` held, as
    `crowdrl.io.lock_holder` reads it; a lane on another host counts as live)."""
    keys: set[str] = set()
    for pid in sorted(logs.glob("lane*.pid")) if logs.is_dir() else []:
        listed = pid.with_suffix(".runs")
        if lock_holder(pid) is not None and listed.exists():
            keys.update(ln for ln in listed.read_text().splitlines() if ln)
    return keys


def next_part(runs: list[Run], hours: float, jobs: int,
              skip: set[str] = frozenset()) -> list[list[Run]]:
    """Lanes of runs whose estimated minutes fit in ``hours``: interrupted runs first (they
    resume from their last checkpoint), then to-do runs in campaign order; runs whose
    `run_key` is in ``skip`` (queued in a live lane) are left to that lane."""
    est = minutes(runs)
    lanes: list[list[Run]] = [[] for _ in range(jobs)]
    used = [0.0] * jobs
    ordered = [r for st in ("partial", "todo") for r in runs
               if r.status == st and run_key(r) not in skip]
    for r in ordered:
        m = est[est_key(r)] * left_of(r) + grid_minutes(r)
        i = min(range(jobs), key=used.__getitem__)
        if used[i] + m <= 60 * hours:
            lanes[i].append(r)
            used[i] += m
    return [lane for lane in lanes if lane]


def _git(*args: str) -> str:
    out = subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True)
    if out.returncode != 0:
        raise SystemExit(f"campaign.py: git {' '.join(args)} failed in {ROOT}: "
                         f"{out.stderr.strip()}")
    return out.stdout


def snapshot(train: str = TRAIN) -> Path:
    """A git worktree of HEAD at ``.campaign/<commit>`` (made once per commit) whose campaign
    results folders are links to this checkout's, so its runs write here."""
    head = _git("rev-parse", "HEAD").strip()
    dest = ROOT / SNAPSHOTS / head[:12]
    if not (dest / ".git").exists():
        _git("worktree", "prune")
        _git("worktree", "add", "--detach", str(dest), head)
    for root in sorted({results_root(g, FIXED_TRAIN.get(g, train)) for g in GRIDS}):
        link = dest / root.relative_to(ROOT)
        if link.is_symlink():
            continue
        if link.exists():  # the committed run files checked out with the worktree
            shutil.rmtree(link)
        link.parent.mkdir(parents=True, exist_ok=True)
        root.mkdir(parents=True, exist_ok=True)
        link.symlink_to(root, target_is_directory=True)
    return dest


def unsnapshotted_changes() -> list[str]:
    """Tracked files changed in this checkout (outside results/), which a snapshot lacks."""
    out = _git("status", "--porcelain", "--untracked-files=no", "--", ".", ":!results")
    return [ln[3:] for ln in out.splitlines() if ln.strip()]


def uncommitted(runs: list[Run]) -> list[Run]:
    """The finished runs whose ``COMPLETE`` git does not track (nor stage) yet; run from the
    checkout that commits them."""
    done = [r for r in runs if r.status == "done"]
    if not done:
        return []
    listed = _git("ls-files", "--", *(str(r.dir / "COMPLETE") for r in done))
    tracked = {(ROOT / p).resolve() for p in listed.splitlines()}
    return [r for r in done if (r.dir / "COMPLETE").resolve() not in tracked]


def table_row(run: Run, how: str = "") -> str:
    """The run's row of docs/results.md's campaign table: final SR, the checkpoint series' SR
    in whole percent, training and series minutes (with ``how`` it ran, e.g. "two runs at
    once", in brackets), commit."""
    done = json.loads((run.dir / "COMPLETE").read_text())
    lines = (run.dir / "checkpoint_evals.csv").read_text().strip().splitlines()
    col = lines[0].split(",").index("SR")
    series = " ".join(str(round(100 * float(ln.split(",")[col]))) for ln in lines[1:])
    return (f"| `{run.folder}/{run.name}` | {done['summary']['SR']:.3f} | {series} | "
            f"{done.get('train_wall_s', 0) / 60:.1f} min, "
            f"{done.get('series_eval_wall_s', 0) / 60:.1f} min{f' ({how})' if how else ''} | "
            f"{code_cell(done)} |")


ROWS_END = "\n\n**Code versions.**"  # the campaign table ends where this paragraph starts
COUNT = re.compile(r"^(## The reproduction campaign .*?: )(\d+)( of \d+ runs)", re.M)


def unlisted_rows(text: str, rows: list[str]) -> list[str]:
    """The ``rows`` whose run the campaign table of docs/results.md ``text`` does not list."""
    end = text.find(ROWS_END)
    if end < 0 or not COUNT.search(text):
        raise ValueError("docs/results.md: no campaign table ending before '**Code versions.**' "
                         "under a '## The reproduction campaign ...: N of M runs' heading")
    return [r for r in rows if r.split(" | ")[0] + " |" not in text[:end]]


def docs_with_rows(text: str, rows: list[str], done: int) -> str:
    """docs/results.md with ``rows`` appended to the campaign table (rows whose run is already
    listed are left out) and its heading's count of finished runs set to ``done``."""
    new = unlisted_rows(text, rows)
    end = text.find(ROWS_END)
    text = text[:end] + "".join("\n" + r for r in new) + text[end:]
    return COUNT.sub(lambda m: f"{m.group(1)}{done}{m.group(3)}", text, count=1)


def core(runs: list[Run]) -> list[Run]:
    """The 66: the runs outside the `EXTRA` and `FOLLOWUP` grids."""
    return [r for r in runs if r.grid not in EXTRA + FOLLOWUP]


def core_done(runs: list[Run]) -> int:
    """How many of the 66 are done."""
    return sum(r.status == "done" for r in core(runs))


def code_cell(done: dict) -> str:
    """The code column: the commit, or each training part's ``update:commit`` (`?` for a part
    that predates the records) when the run was trained by more than one process."""
    parts = done.get("training_parts") or []
    if len(parts) > 1:
        return " ".join(f"`{p.get('from_update')}:{str(p.get('commit') or '?')[:7]}`"
                        for p in parts) + f", evaluated by `{str(done.get('commit', '?'))[:7]}`"
    return f"`{str(done.get('commit', '?'))[:7]}`"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--train", default=TRAIN, help="training preset (crowdrl.train.TRAIN_PRESETS)")
    sub = ap.add_subparsers(dest="cmd", required=True)
    sub.add_parser("status")
    fin = sub.add_parser("finished",
                         help="finished runs not in git yet: their folders and table rows")
    fin.add_argument("--docs", action="store_true",
                     help="also add their rows to docs/results.md and update its count")
    fin.add_argument("--how", default="", help="how they ran, for the rows' time cells "
                     "(e.g. 'two runs at once')")
    nxt = sub.add_parser("next")
    nxt.add_argument("--hours", type=float, required=True, help="wall time available")
    nxt.add_argument("--jobs", type=int, default=2, help="runs at once (one thread each)")
    nxt.add_argument("--launch", action="store_true", help="start the lanes in the background")
    nxt.add_argument("--here", action="store_true",
                     help="launch from this checkout as it is (default: a snapshot of HEAD)")
    args = ap.parse_args()
    if args.cmd == "next" and not (args.hours > 0 and args.jobs >= 1):
        ap.error(f"next: --hours must be > 0 and --jobs >= 1, got {args.hours} and {args.jobs}")
    from crowdrl.train import TRAIN_PRESETS

    if args.train not in TRAIN_PRESETS:
        ap.error(f"--train: unknown training preset {args.train!r}; valid: "
                 f"{sorted(TRAIN_PRESETS)}")
    runs = campaign(args.train)
    if args.cmd == "finished":
        todo = uncommitted(runs)
        # docs/results.md lists the campaign's runs; the tuning runs have their own summary
        rows = [table_row(r, args.how) for r in todo if r.grid not in TUNING]
        if not todo:
            print("every finished run is in git")
            return
        print("\n".join(rows))
        print("git add " + " ".join(str(r.dir.relative_to(ROOT)) for r in todo))
        if args.docs:
            docs = ROOT / "docs" / "results.md"
            done = core_done(runs)
            old = docs.read_text()
            try:
                added = len(unlisted_rows(old, rows))
                text = docs_with_rows(old, rows, done)
            except ValueError as e:
                ap.error(f"--docs: {e}")
            write_text_atomic(docs, text)
            print(f"{docs.relative_to(ROOT)}: {added} row(s) added, {done} runs done")
        return
    logs = results_root(GRIDS[0], args.train) / "logs"
    waiting = queued(logs)
    if args.cmd == "status":
        est = minutes(runs)
        for r in runs:
            st = "queued" if r.status in ("todo", "partial") and run_key(r) in waiting \
                else r.status
            print(f"{st:8s} {r.folder}/{r.name:28s} ~{est[est_key(r)]:.0f} min"
                  + (f" (train={r.train})" if r.train != args.train else ""))
        for label, group in (("the 66", core(runs)),
                             ("extras", [r for r in runs if r.grid in EXTRA]),
                             ("seeds 3-7", [r for r in runs if r.grid in SEEDS8]),
                             ("tuning", [r for r in runs if r.grid in TUNING]),
                             *((g, [r for r in runs if r.grid == g]) for g in BUDGET)):
            if not group:
                continue
            done = sum(r.status == "done" for r in group)
            left = sum(est[est_key(r)] * left_of(r) for r in group
                       if r.status != "done")
            print(f"{label}: {done}/{len(group)} done, ~{left / 60:.1f} run-hours left "
                  f"(~{left / 120:.1f} h of wall time two at a time)")
        return
    for r in runs:
        holder = lock_holder(r.dir / ".lock")
        if holder is not None and holder[0] != socket.gethostname():
            print(f"{r.dir / '.lock'} is held by process {holder[1]} on {holder[0]}: remove it "
                  "if that process is gone")
    lanes = next_part(runs, args.hours, args.jobs, waiting)
    if not lanes:
        print("nothing fits (or nothing left)")
        return
    cwd, env = ROOT, None
    if args.launch and not args.here:
        changed = unsnapshotted_changes()
        if changed:
            print(f"note: the snapshot is HEAD; {len(changed)} changed file(s) here are not in "
                  f"it ({', '.join(changed[:5])}{', ...' if len(changed) > 5 else ''})")
        cwd = snapshot(args.train)
        env = {**os.environ, "PYTHONPATH": str(cwd)}  # its crowdrl, not this checkout's
        print(f"lanes run the code of {cwd}")
    stamp = time.strftime("%Y%m%d-%H%M%S")  # a later launch beside running lanes gets its own logs
    for i, lane in enumerate(lanes):
        script = " ; ".join(r.command() for r in lane)  # a failed run does not stop the lane
        print(f"lane {i}: {', '.join(r.name for r in lane)}\n  {script}")
        if args.launch:
            logs.mkdir(parents=True, exist_ok=True)
            base = logs / f"lane{i}-{stamp}"
            write_text_atomic(base.with_suffix(".runs"), "".join(f"{run_key(r)}\n" for r in lane))
            with open(base.with_suffix(".log"), "ab") as log:
                lane_proc = subprocess.Popen(["bash", "-c", script], cwd=cwd, stdout=log,
                                             stderr=log, env=env, start_new_session=True)
            write_text_atomic(base.with_suffix(".pid"), f"{socket.gethostname()} {lane_proc.pid}")


if __name__ == "__main__":
    main()
