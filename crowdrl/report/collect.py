"""Find the run directories under a results folder and load them, tolerating broken ones.

A run directory (written by ``crowdrl.run``) holds ``config.yaml``, ``progress.csv``,
``curve.csv``, ``checkpoint_evals.csv``, ``eval.json``, ``episodes.csv`` and, last,
``COMPLETE``. `collect_runs` returns one `Run` per directory that holds any of them, with a
``status``:

* ``"complete"``: ``COMPLETE`` and a valid ``eval.json``; the run enters the tables.
* ``"partial"``: no ``COMPLETE`` (still training or interrupted); only its curves are used.
* ``"corrupted"``: an unreadable or invalid ``config.yaml``, ``eval.json`` or ``COMPLETE``, or
  a duplicate of another run; excluded from the tables (its curves are still used if readable).

A run's method is its key under the naming in force (`crowdrl.report.naming`): with the
paper's (`crowdrl.experiment.report`) its *variant key* (``gst``, ``gst+sfgst``, ...), so a
variant gets its own table row and label; with the default `naming.PLAIN` its whole record.
``checkpoint_evals.csv`` (one 500-case test per kept checkpoint) is optional: older runs lack it.

``reasons`` says why a run is partial or corrupted; ``warnings`` lists problems that do not
exclude it (e.g. an unreadable ``episodes.csv``). Nothing here raises on a bad run.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd
import yaml

from crowdrl.report.naming import current_naming

RUN_FILES = ("config.yaml", "COMPLETE", "eval.json", "curve.csv", "checkpoint_evals.csv",
             "progress.csv", "episodes.csv")
SKIP_DIRS = {"checkpoints", "__pycache__"}
EVAL_SCHEMA_VERSION = 1
EVAL_REQUIRED = ("SR", "NT", "PL", "ITR")
EVAL_FRACTIONS = ("SR", "CR", "TR")
EVAL_NUMERIC = ("SR", "CR", "TR", "NT", "PL", "PL_ref", "ITR", "SD", "PL_success", "min_dist",
                "SPL")
CURVE_METRICS = ("SR", "CR", "TR", "NT", "PL", "ITR", "SD")
CHECKPOINT_FILE = "checkpoint_evals.csv"
EPISODE_GIF = "episode.gif"  # a single run's rendered test case 0 (crowdrl.experiment.execute)

# the paper's order and labels of rewards and human models (Tables I-II, Fig. 8); the methods'
# come from the naming in force (crowdrl.report.naming)
REWARD_LABELS = {"liu": "Without TGRF ([13], CN++ constants)",
                 "liu_fork": "Without TGRF ([13], TGRF-fork constants)",
                 "tgrf": "With TGRF (Ours)", "dsrnn": "DS-RNN [17]",
                 "scan": "SCAN [16]", "camrl": "CAM-RL [31]"}
HUMAN_LABELS = {"orca": "ORCA", "sf": "SF"}
PAPER_NUM_HUMANS = 20  # the paper's crowd (Tables I-II, Fig. 8); the demo budget uses 6
TABLE_NUMBERS = {"orca": "I", "sf": "II"}


def _order(known: dict[str, Any] | tuple[str, ...], name: str) -> tuple[int, str]:
    keys = list(known)
    return (keys.index(name), name) if name in keys else (len(keys), name)


def method_key(method: dict[str, Any], humans: str) -> str:
    """The report's key of a ``config.yaml`` method record of a run with the human model
    ``humans``, under the naming in force (the paper's: its variant key, ``gst``,
    ``gst+sfgst``); the bare name for a record the naming cannot key."""
    try:
        return current_naming().key(method, humans)
    except (ValueError, KeyError, TypeError):
        return str(method["name"])


def method_order(key: str) -> tuple[int, int, str]:
    """Sort key: the naming's method order (a variant right after its method), unknown last."""
    return (_order(current_naming().order, key.split("+")[0])[0], key.count("+"), key)


def humans_order(name: str) -> tuple[int, str]:
    """Sort key: orca, sf, then unknown human models."""
    return _order(HUMAN_LABELS, name)


def reward_order(name: str) -> tuple[int, str]:
    """Sort key: liu, liu_fork (Without TGRF), tgrf, dsrnn, scan, camrl, then unknown."""
    return _order(REWARD_LABELS, name)


def in_paper_order(df: pd.DataFrame) -> pd.DataFrame:
    """``df`` (with ``humans``, ``reward`` and ``method`` columns) sorted as the paper's tables:
    by human model, then reward, then method; a fresh index."""
    key = [(humans_order(h), reward_order(r), method_order(m))
           for h, r, m in zip(df["humans"], df["reward"], df["method"], strict=True)]
    return df.iloc[sorted(range(len(df)), key=key.__getitem__)].reset_index(drop=True)


def method_label(key: str) -> str:
    """The label of a method key under the naming in force (the paper's: its label, with a
    variant's options in brackets; the key itself if unknown)."""
    return current_naming().label(key)


def reward_label(name: str, reconstruction: bool = False) -> str:
    """The paper's label of a reward, with ``" (reconstruction)"`` for reconstructed rewards."""
    label = REWARD_LABELS.get(name, name)
    return f"{label} (reconstruction)" if reconstruction else label


def humans_label(name: str) -> str:
    return HUMAN_LABELS.get(name, name)


class LoadError(Exception):
    """A run file that is missing, unreadable or invalid (the message is the reason)."""


@dataclass
class Run:
    """One run directory as found on disk."""

    path: Path
    rel: str  # path relative to the results folder (how the report names it)
    status: str = "corrupted"  # "complete" | "partial" | "corrupted"
    reasons: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    config: dict[str, Any] | None = None
    sweep: str = ""
    method: str = ""
    reward: str = ""
    reconstruction: bool = False
    humans: str = ""
    num_humans: int = PAPER_NUM_HUMANS  # env.num_humans: the crowd size
    seed: int = -1
    summary: dict[str, Any] | None = None  # eval.json
    marker: dict[str, Any] | None = None  # COMPLETE
    curve: pd.DataFrame | None = None
    checkpoints: pd.DataFrame | None = None  # checkpoint_evals.csv, sorted by update
    episodes: pd.DataFrame | None = None
    progress: pd.DataFrame | None = None

    @property
    def identified(self) -> bool:
        """Whether the config was readable (method, reward, humans and seed are known)."""
        return self.config is not None

    @property
    def group(self) -> tuple[str, str, str, bool, str]:
        """``(sweep, humans, reward, reconstruction, method)``: the seeds of one table row."""
        return (self.sweep, self.humans, self.reward, self.reconstruction, self.method)


# ---------------------------------------------------------------------------- discovery
def find_run_dirs(root: Path, exclude: tuple[Path, ...] = ()) -> list[Path]:
    """Every directory under ``root`` (``root`` included) holding one of `RUN_FILES`, sorted.

    Hidden folders, ``checkpoints/`` and the folders in ``exclude`` (e.g. the report's own
    output) are not searched; symlinked folders are not followed.
    """
    skip = {p.resolve() for p in exclude}
    found = []
    for dirpath, dirnames, filenames in os.walk(root):
        here = Path(dirpath)
        dirnames[:] = sorted(d for d in dirnames if not d.startswith(".") and d not in SKIP_DIRS
                             and (here / d).resolve() not in skip)
        if any(f in filenames for f in RUN_FILES):
            found.append(here)
    return sorted(found)


# ---------------------------------------------------------------------------- loaders
def _read_text(path: Path) -> str:
    try:
        return path.read_text()
    except FileNotFoundError:
        raise LoadError(f"{path.name} missing") from None
    except (OSError, UnicodeDecodeError) as e:
        raise LoadError(f"{path.name}: unreadable ({e})") from None


def _short(e: Exception) -> str:
    return " ".join(str(e).split())[:160]


def load_json(path: Path) -> dict[str, Any]:
    """A JSON object from ``path``; `LoadError` if missing, unparseable or not an object."""
    try:
        data = json.loads(_read_text(path))
    except json.JSONDecodeError as e:
        raise LoadError(f"{path.name}: unparseable JSON ({_short(e)})") from None
    if not isinstance(data, dict):
        raise LoadError(f"{path.name}: not a JSON object")
    return data


def load_yaml(path: Path) -> dict[str, Any]:
    """A YAML mapping from ``path``; `LoadError` if missing, unparseable or not a mapping."""
    try:
        data = yaml.safe_load(_read_text(path))
    except yaml.YAMLError as e:
        raise LoadError(f"{path.name}: unparseable YAML ({_short(e)})") from None
    if not isinstance(data, dict):
        raise LoadError(f"{path.name}: not a YAML mapping")
    return data


def _get(cfg: dict[str, Any], dotted: str) -> Any:
    node: Any = cfg
    for part in dotted.split("."):
        if not isinstance(node, dict) or node.get(part) is None:
            raise LoadError(f"config.yaml: missing key '{dotted}'")
        node = node[part]
    return node


def parse_config(cfg: dict[str, Any]) -> dict[str, Any]:
    """The identity of a run from its ``config.yaml``: method, reward, humans, seed, sweep and
    crowd size (``env.num_humans``, the paper's 20 when absent)."""
    out = {k: str(_get(cfg, d)) for k, d in (("method", "method.name"),
                                              ("reward", "reward.name"),
                                              ("humans", "humans.model"))}
    try:
        out["seed"] = int(_get(cfg, "seed"))
    except (TypeError, ValueError):
        raise LoadError(f"config.yaml: seed {cfg.get('seed')!r} is not an integer") from None
    out["method"] = method_key(cfg["method"], out["humans"])
    rec = cfg["reward"].get("is_reconstruction", False)
    if not isinstance(rec, bool):
        raise LoadError(f"config.yaml: reward.is_reconstruction {rec!r} is not a boolean")
    out["reconstruction"] = rec
    out["sweep"] = str(cfg.get("sweep") or "")
    n = (cfg.get("env") or {}).get("num_humans", PAPER_NUM_HUMANS)
    if isinstance(n, bool) or not isinstance(n, int):
        raise LoadError(f"config.yaml: env.num_humans {n!r} is not an integer")
    out["num_humans"] = n
    return out


def _number(v: Any) -> bool:
    return v is None or (isinstance(v, int | float) and not isinstance(v, bool))


def validate_summary(s: dict[str, Any]) -> dict[str, Any]:
    """Check an ``eval.json`` object (schema 1): required keys, numbers, fractions in [0, 1]."""
    version = s.get("schema_version", EVAL_SCHEMA_VERSION)
    if version != EVAL_SCHEMA_VERSION:
        raise LoadError(f"eval.json: unsupported schema_version {version!r} "
                        f"(this report reads {EVAL_SCHEMA_VERSION})")
    missing = [k for k in EVAL_REQUIRED if k not in s]
    if missing:
        raise LoadError(f"eval.json: missing key(s) {', '.join(missing)}")
    for k in EVAL_NUMERIC:
        if k in s and not _number(s[k]):
            raise LoadError(f"eval.json: {k} = {s[k]!r} is not a number")
    if s["SR"] is None or not math.isfinite(s["SR"]):
        raise LoadError("eval.json: SR is not a finite number")
    for k in EVAL_FRACTIONS:
        v = s.get(k)
        if v is not None and not 0.0 <= v <= 1.0:
            raise LoadError(f"eval.json: {k} = {v} is not a fraction in [0, 1]")
    return s


def read_csv(path: Path, required: tuple[str, ...] = ()) -> pd.DataFrame:
    """A CSV as a DataFrame (numeric-looking columns as numbers); `LoadError` if unreadable,
    empty or lacking a ``required`` column."""
    if not path.exists():
        raise LoadError(f"{path.name} missing")
    try:
        df = pd.read_csv(path)
    except pd.errors.EmptyDataError:
        raise LoadError(f"{path.name}: empty") from None
    except (OSError, UnicodeDecodeError, pd.errors.ParserError, ValueError) as e:
        raise LoadError(f"{path.name}: unparseable CSV ({_short(e)})") from None
    if df.empty:
        raise LoadError(f"{path.name}: no rows")
    missing = [c for c in required if c not in df.columns]
    if missing:
        raise LoadError(f"{path.name}: missing column(s) {', '.join(missing)}")
    for c in df.columns:
        if df[c].dtype == object:
            conv = pd.to_numeric(df[c], errors="coerce")
            if conv.notna().sum() == df[c].notna().sum():
                df[c] = conv
    return df


def _optional_csv(run: Run, name: str, required: tuple[str, ...] = ()) -> pd.DataFrame | None:
    path = run.path / name
    if not path.exists():
        return None
    try:
        return read_csv(path, required)
    except LoadError as e:
        run.warnings.append(str(e))
        return None


def steps_per_update(cfg: dict[str, Any]) -> int | None:
    """``train.num_envs * train.rollout_len`` of a config (env-steps per update), if known."""
    train = cfg.get("train") or {}
    try:
        return int(train["num_envs"]) * int(train["rollout_len"])
    except (KeyError, TypeError, ValueError):
        return None


def check_checkpoints(df: pd.DataFrame, cfg: dict[str, Any]) -> pd.DataFrame:
    """A ``checkpoint_evals.csv`` frame sorted by update, with ``frames`` (update x env-steps per
    update) and ``cases`` (``eval.num_cases``) from the config when absent; `LoadError` if SR is
    not a fraction in [0, 1] or frames cannot be known."""
    df = df.sort_values("update", kind="stable").reset_index(drop=True)
    for k in EVAL_FRACTIONS:
        if k in df.columns:
            v = pd.to_numeric(df[k], errors="coerce")
            if k == "SR" and not v.notna().all():
                raise LoadError(f"{CHECKPOINT_FILE}: SR is not numeric on every row")
            if ((v < 0) | (v > 1)).any():
                raise LoadError(f"{CHECKPOINT_FILE}: {k} is not a fraction in [0, 1]")
    if "frames" not in df.columns:
        spu = steps_per_update(cfg)
        if spu is None:
            raise LoadError(f"{CHECKPOINT_FILE}: no 'frames' column and no train.num_envs / "
                            "rollout_len in config.yaml")
        df["frames"] = df["update"] * spu
    if "cases" not in df.columns:
        df["cases"] = (cfg.get("eval") or {}).get("num_cases", math.nan)
    return df


def _load_checkpoints(run: Run, cfg: dict[str, Any]) -> pd.DataFrame | None:
    df = _optional_csv(run, CHECKPOINT_FILE, ("update", "SR"))
    if df is None:
        return None
    try:
        return check_checkpoints(df, cfg)
    except LoadError as e:
        run.warnings.append(str(e))
        return None


def load_run(path: Path, root: Path) -> Run:
    """Load one run directory; never raises for a broken run (see ``status``/``reasons``)."""
    rel = path.relative_to(root).as_posix() if path != root else "."
    run = Run(path=path, rel=rel)
    try:
        cfg = load_yaml(path / "config.yaml")
        ident = parse_config(cfg)
    except LoadError as e:
        run.reasons.append(str(e))
        return run
    run.config = cfg
    for k, v in ident.items():
        setattr(run, k, v)
    if not run.sweep:  # older configs: the folder holding the run
        parent = Path(rel).parent.as_posix()
        run.sweep = "" if parent == "." else parent
    corrupted = False
    has_marker = (path / "COMPLETE").exists()
    if has_marker:
        try:
            run.marker = load_json(path / "COMPLETE")
        except LoadError as e:
            run.reasons.append(str(e))
            corrupted = True
    else:
        run.reasons.append("no COMPLETE marker (unfinished or interrupted run)")
    if has_marker or (path / "eval.json").exists():
        try:
            run.summary = validate_summary(load_json(path / "eval.json"))
        except LoadError as e:
            run.reasons.append(str(e))
            corrupted = True
    run.status = "corrupted" if corrupted else ("complete" if has_marker else "partial")
    if run.summary is not None:
        want = (cfg.get("eval") or {}).get("num_cases")
        got = run.summary.get("num_cases")
        if want is not None and got is not None and want != got:
            run.warnings.append(f"eval.json has {got} test cases, config.yaml asks {want}")
    run.curve = _optional_csv(run, "curve.csv", ("update",))
    if run.curve is not None and not {"episodes", "frames"} & set(run.curve.columns):
        run.warnings.append("curve.csv: no 'episodes' or 'frames' column")
        run.curve = None
    run.checkpoints = _load_checkpoints(run, cfg)
    run.episodes = _optional_csv(run, "episodes.csv")
    run.progress = _optional_csv(run, "progress.csv")
    return run


def mark_duplicates(runs: list[Run]) -> None:
    """Mark as corrupted every complete run repeating an earlier one's group and seed."""
    seen: dict[tuple[Any, ...], str] = {}
    for r in runs:
        if r.status != "complete":
            continue
        key = (*r.group, r.seed)
        if key in seen:
            r.status = "corrupted"
            r.reasons.append(f"duplicate of {seen[key]} (same sweep, humans, reward, method "
                             "and seed)")
        else:
            seen[key] = r.rel


def collect_runs(root: Path, exclude: tuple[Path, ...] = ()) -> list[Run]:
    """Load every run under ``root`` (sorted by path); duplicates are marked corrupted."""
    runs = [load_run(p, root) for p in find_run_dirs(root, exclude)]
    mark_duplicates(runs)
    return runs


# ---------------------------------------------------------------------------- frames
ID_COLUMNS = ("run", "sweep", "humans", "reward", "reconstruction", "method", "seed", "status")


def run_ids(r: Run) -> dict[str, Any]:
    """A run's identity columns (`ID_COLUMNS`)."""
    return {"run": r.rel, "sweep": r.sweep, "humans": r.humans, "reward": r.reward,
            "reconstruction": r.reconstruction, "method": r.method, "seed": r.seed,
            "status": r.status}


def summary_frame(runs: list[Run]) -> pd.DataFrame:
    """One row per complete run: its identity and the ``eval.json`` metrics (NaN for null)."""
    rows = []
    for r in runs:
        if r.status != "complete" or r.summary is None:
            continue
        s = r.summary
        row = run_ids(r)
        row["num_cases"] = s.get("num_cases")
        row["num_humans"] = r.num_humans
        for k in EVAL_NUMERIC:
            v = s.get(k)
            row[k] = math.nan if v is None else float(v)
        rows.append(row)
    cols = [*ID_COLUMNS, "num_cases", "num_humans", *EVAL_NUMERIC]
    return pd.DataFrame(rows, columns=cols)


def _stacked(runs: list[Run], attr: str) -> pd.DataFrame:
    parts = []
    for r in runs:
        df = getattr(r, attr)
        if not r.identified or df is None:
            continue
        df = df.copy()
        for k, v in run_ids(r).items():
            df[k] = v
        parts.append(df)
    if not parts:
        return pd.DataFrame(columns=list(ID_COLUMNS))
    return pd.concat(parts, ignore_index=True, sort=False)


def curve_frame(runs: list[Run]) -> pd.DataFrame:
    """All readable learning curves (any status), stacked with the run identity columns."""
    return _stacked(runs, "curve")


def checkpoint_frame(runs: list[Run]) -> pd.DataFrame:
    """The checkpoint evaluations of the complete runs, stacked with the run identity columns."""
    return _stacked([r for r in runs if r.status == "complete"], "checkpoints")


def _curve_cases(r: Run) -> float:
    """Test cases of a ``curve.csv`` evaluation: ``train.eval_cases`` of the config, if set."""
    v = ((r.config or {}).get("train") or {}).get("eval_cases")
    return float(v) if isinstance(v, int | float) and not isinstance(v, bool) else math.nan


def learning_frame(runs: list[Run]) -> pd.DataFrame:
    """Fig. 8's data: per readable run (any status) its ``checkpoint_evals.csv`` when it has one,
    else its ``curve.csv``; stacked with the identity columns, ``source`` (the file) and
    ``cases`` (test cases per evaluation, NaN if unknown)."""
    parts = []
    for r in runs:
        if not r.identified:
            continue
        if r.checkpoints is not None:
            df, src = r.checkpoints.copy(), CHECKPOINT_FILE
            df["cases"] = pd.to_numeric(df["cases"], errors="coerce")
        elif r.curve is not None:
            df, src = r.curve.copy(), "curve.csv"
            df["cases"] = _curve_cases(r)
            if "frames" not in df.columns:
                spu = steps_per_update(r.config or {})
                if spu is None:
                    continue
                df["frames"] = df["update"] * spu
        else:
            continue
        df["source"] = src
        for k, v in run_ids(r).items():
            df[k] = v
        parts.append(df)
    if not parts:
        return pd.DataFrame(columns=[*ID_COLUMNS, "source", "cases", "update", "frames"])
    return pd.concat(parts, ignore_index=True, sort=False)


def episodes_frame(runs: list[Run]) -> pd.DataFrame:
    """All per-episode tables of complete runs, stacked with the run identity columns."""
    return _stacked([r for r in runs if r.status == "complete"], "episodes")


def progress_frame(runs: list[Run]) -> pd.DataFrame:
    """All readable training logs (any status), stacked with the run identity columns."""
    return _stacked(runs, "progress")
