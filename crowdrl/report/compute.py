"""What a results tree cost to compute: wall time and CPU-hours per run, per method, in all.

Read from each complete run's ``COMPLETE`` (written by ``crowdrl.run``):

* ``train_wall_s``: training, summed over the parts of a resumed run (each part counted up to
  its last checkpoint, so work lost to an interruption is not counted);
* ``series_eval_wall_s``: the checkpoint series' test evaluations;
* ``wall_s``: the last call, i.e. its part of the training plus the final and series evaluations;
* ``machine``: CPU model, torch threads and CUDA device; ``commit`` and ``native``: the code;
* ``training_parts``: which code trained which updates of a resumed run (see `parts_label`).

A run's total is ``max(wall_s, train_wall_s + series_eval_wall_s)``: the whole call when the
run was trained in one go, training plus series evaluations when it was resumed (the final
evaluation, well under a minute at 500 cases, is then left out). CPU-hours are the total times
the torch threads; a CUDA run counts GPU-hours instead. Wall times are as measured: runs that
shared a machine took longer than alone, which the tree does not record, so say how they ran
where you quote them.
"""

from __future__ import annotations

import math
from typing import Any

import pandas as pd

from crowdrl.report.collect import (
    ID_COLUMNS,
    Run,
    humans_label,
    humans_order,
    method_label,
    method_order,
    run_ids,
)
from crowdrl.report.tables import markdown_table

RUN_COLUMNS = ("commit", "training_parts", "native", "device", "cpu", "threads", "train_min",
               "series_min", "total_min", "cpu_hours", "gpu_hours")


def _seconds(marker: dict[str, Any], key: str) -> float:
    v = marker.get(key)
    return float(v) if isinstance(v, int | float) and not isinstance(v, bool) else math.nan


def native_label(native: Any) -> str:
    """The native backends a run used (those recorded as ``true``), comma-separated; ``none``
    if it used none, ``?`` if the run did not record them."""
    if not isinstance(native, dict):
        return "?"
    used = sorted(k for k, v in native.items() if v is True)
    return ",".join(used) or "none"


def _short(commit: Any) -> str:
    c = str(commit or "?")
    return c[:7] + ("+dirty" if c.endswith("+dirty") else "")


def parts_label(parts: Any) -> str:
    """``update:commit`` per training part, e.g. ``0:c4a59c7 67:6e0abce`` (``?``: a part whose
    checkpoint predates the records); ``?`` when the run did not record its parts."""
    if not isinstance(parts, list) or not parts:
        return "?"
    return " ".join(f"{p.get('from_update', '?')}:{_short(p.get('commit'))}"
                    for p in parts if isinstance(p, dict))


def run_compute(marker: dict[str, Any], device: str = "cpu") -> dict[str, Any]:
    """The compute record of one run from its ``COMPLETE`` object (NaN where it is silent)."""
    machine = marker.get("machine") if isinstance(marker.get("machine"), dict) else {}
    train = _seconds(marker, "train_wall_s")
    series = _seconds(marker, "series_eval_wall_s")
    wall = _seconds(marker, "wall_s")
    parts = train + (0.0 if math.isnan(series) else series)
    known = [v for v in (wall, parts) if not math.isnan(v)]
    total = max(known) if known else math.nan
    threads = machine.get("threads")
    threads = threads if isinstance(threads, int) and not isinstance(threads, bool) else None
    cuda = str(device).startswith("cuda")
    return {"commit": _short(marker.get("commit")),
            "training_parts": parts_label(marker.get("training_parts")),
            "native": native_label(marker.get("native", machine.get("native"))),
            "device": (machine.get("cuda") or device) if cuda else "cpu",
            "cpu": str(machine.get("cpu") or "?"), "threads": threads,
            "train_min": train / 60, "series_min": series / 60, "total_min": total / 60,
            "cpu_hours": math.nan if cuda or threads is None else total * threads / 3600,
            "gpu_hours": total / 3600 if cuda else math.nan}


def compute_frame(runs: list[Run]) -> pd.DataFrame:
    """One row per complete run: its identity and `run_compute` of its ``COMPLETE``."""
    rows = [{**run_ids(r), **run_compute(r.marker, str((r.config or {}).get("device", "cpu")))}
            for r in runs if r.status == "complete" and r.marker is not None]
    return pd.DataFrame(rows, columns=[*ID_COLUMNS, *RUN_COLUMNS])


def _machine_labels(frame: pd.DataFrame) -> pd.Series:
    """Per run: ``<CPU model> x <threads> thr``, or the CUDA device a run used."""
    return pd.Series([f"{c} x {'?' if pd.isna(t) else int(t)} thr" if d == "cpu" else str(d)
                      for c, t, d in zip(frame["cpu"], frame["threads"], frame["device"],
                                         strict=True)], index=frame.index, dtype=object)


def _row(g: pd.DataFrame, humans: str, method: str, native: str) -> dict[str, Any]:
    """One row of `compute_table` from the runs ``g`` (with their ``machine`` labels)."""
    return {"humans": humans, "method": method, "native": native, "runs": len(g),
            "train_min_mean": g["train_min"].mean(), "train_min_min": g["train_min"].min(),
            "train_min_max": g["train_min"].max(), "series_min_mean": g["series_min"].mean(),
            "total_min_mean": g["total_min"].mean(),
            "cpu_hours": g["cpu_hours"].sum(min_count=1),
            "gpu_hours": g["gpu_hours"].sum(min_count=1),
            "machines": "; ".join(sorted(set(g["machine"])))}


def compute_table(frame: pd.DataFrame) -> pd.DataFrame:
    """Per humans x method x native backends (the code's arithmetic) x machine (CPU models run
    ~1.5x apart): runs, minutes per run (training mean and range, series evaluation, total)
    and the summed CPU- / GPU-hours; the last row (humans ``all``) sums the whole tree."""
    if frame.empty:
        return pd.DataFrame()
    keyed = frame.assign(machine=_machine_labels(frame))
    rows = []
    for (h, m, n, _), g in sorted(keyed.groupby(["humans", "method", "native", "machine"]),
                                  key=lambda kv: (humans_order(kv[0][0]),
                                                  method_order(kv[0][1]), kv[0][2], kv[0][3])):
        rows.append(_row(g, h, m, n))
    rows.append(_row(keyed, "all", "all", "all"))
    return pd.DataFrame(rows)


def _minutes(v: float) -> str:
    return "–" if pd.isna(v) else f"{v:.1f}"


def _hours(v: float) -> str:
    return "–" if pd.isna(v) else f"{v:.2f}"


def compute_markdown(table: pd.DataFrame) -> str:
    """The Markdown of `compute_table` (repeats of the humans column blanked)."""
    if table.empty:
        return "No complete runs with a `COMPLETE` record.\n"
    shown = pd.DataFrame({
        "Humans": ["all" if h == "all" else humans_label(h) for h in table["humans"]],
        "Method": ["all runs" if m == "all" else method_label(m) for m in table["method"]],
        "native backends": table["native"].where(table["native"] != "all", ""),
        "runs": table["runs"].astype(int),
        "training (min per run)": [
            f"{_minutes(a)} [{_minutes(lo)}–{_minutes(hi)}]" if n > 1 else _minutes(a)
            for a, lo, hi, n in zip(table["train_min_mean"], table["train_min_min"],
                                    table["train_min_max"], table["runs"], strict=True)],
        "series evaluation (min per run)": [_minutes(v) for v in table["series_min_mean"]],
        "total (min per run)": [_minutes(v) for v in table["total_min_mean"]],
        "CPU-hours": [_hours(v) for v in table["cpu_hours"]],
        "GPU-hours": [_hours(v) for v in table["gpu_hours"]],
        "machines": table["machines"]})
    if shown["GPU-hours"].eq("–").all():
        shown = shown.drop(columns="GPU-hours")
    return markdown_table(shown, "Humans")
