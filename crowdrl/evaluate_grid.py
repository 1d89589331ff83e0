"""One trained policy evaluated on every cell of a grid of test settings.

``python -m crowdrl.evaluate POLICY --grid scenario=a,b humans=orca,sf env.num_humans=10,20``:
each axis is ``scenario`` (the env's scenario), ``humans`` (the human model) or ``env.<field>``
(any `SimConfig` field); every combination is one cell, evaluated on the same test cases with
:func:`crowdrl.evaluate.evaluate`. The table has per cell SR / CR / NT / PL / ITR, each with a
Student-t 95% CI over the test cases (SR and CR: over the 0/1 outcomes; NT over the successful
episodes), and the heatmap shows SR per cell.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import pandas as pd

from crowdrl.sim.outcome import Outcome

GRID_METRICS = ("SR", "CR", "NT", "PL", "ITR")


def parse_value(text: str) -> Any:
    """A grid value: int, float, true / false, else the string."""
    low = text.lower()
    if low in ("true", "false"):
        return low == "true"
    for cast in (int, float):
        try:
            return cast(text)
        except ValueError:
            pass
    return text


def parse_grid(items: Sequence[str]) -> dict[str, list[Any]]:
    """``["scenario=a,b", "env.num_humans=10,20"]`` -> ``{axis: values}`` (in the given order)."""
    from crowdrl.sim.config import SimConfig

    fields = set(SimConfig.__dataclass_fields__)
    grid: dict[str, list[Any]] = {}
    for item in items:
        axis, sep, values = item.partition("=")
        if not sep or not values or axis in grid:
            raise ValueError(f"--grid {item!r}: expected a new AXIS=v1,v2,...")
        if axis not in ("scenario", "humans") and not (
                axis.startswith("env.") and axis[4:] in fields):
            raise ValueError(f"--grid axis {axis!r} is not scenario, humans or env.<SimConfig "
                             "field>")
        grid[axis] = [parse_value(v) for v in values.split(",") if v]
    if not grid:
        raise ValueError("--grid needs at least one AXIS=v1,v2,...")
    return grid


def grid_cells(grid: dict[str, list[Any]]) -> list[dict[str, Any]]:
    """Every combination of the axes' values, the last axis varying fastest."""
    return [dict(zip(grid, combo, strict=True)) for combo in itertools.product(*grid.values())]


def cell_overrides(cell: dict[str, Any], env_overrides: dict[str, Any] | None) -> dict[str, Any]:
    """The `RunSpec` overrides of one cell (``humans``, ``env_overrides``), on top of the
    policy's own ``env_overrides``."""
    env = dict(env_overrides or {})
    out: dict[str, Any] = {}
    for axis, value in cell.items():
        if axis == "humans":
            out["humans"] = value
        else:
            env["scenario" if axis == "scenario" else axis[4:]] = value
    out["env_overrides"] = env
    return out


def _with_ci(name: str, x: Any) -> dict[str, float]:
    from crowdrl.report.stats import t_ci

    a = pd.Series(x, dtype=float).dropna().to_numpy()
    lo, hi = t_ci(a)
    return {name: float(a.mean()) if a.size else math.nan, f"{name}_lo": lo, f"{name}_hi": hi}


# what the robot costs the humans (crowdrl.evaluate's per-episode columns), where measured
HUMAN_METRICS = ("human_delay", "human_extra_path", "human_closest")


def cell_row(episodes: pd.DataFrame) -> dict[str, float]:
    """SR / CR / CR_obstacle / TR / NT / PL / ITR of one cell's ``episodes.csv`` table, each
    with its CI over the test cases, and the human-side costs (`HUMAN_METRICS`, CIs over the
    episodes that count them) where the table has them."""
    o = episodes["outcome"]
    ok = o == int(Outcome.GOAL)
    row = {**_with_ci("SR", ok.astype(float)),
           **_with_ci("CR", (o == int(Outcome.COLLISION)).astype(float)),
           **_with_ci("CR_obstacle", (o == int(Outcome.COLLISION_OBSTACLE)).astype(float)),
           **_with_ci("TR", (o == int(Outcome.TIMEOUT)).astype(float)),
           **_with_ci("NT", episodes["nav_time"][ok]), **_with_ci("PL", episodes["path_length"]),
           **_with_ci("ITR", episodes["itr"])}
    for m in HUMAN_METRICS:
        if m in episodes:
            row.update(_with_ci(m, episodes[m]))
    return {**row, "num_cases": len(episodes)}


def check_grid_layout(spec: Any, grid: dict[str, list[Any]], *,
                      any_crowd_size: bool = False) -> None:
    """Every cell's observation has the layout of ``spec``'s policy (`RunSpec`: the predictor
    horizon, and the crowd size unless the net runs on any, ``any_crowd_size``: HH Attn), else
    a ValueError naming the cell. Needs no env and no weights, so a run checks its
    ``eval.grid`` before training."""
    import dataclasses

    from crowdrl.experiment import observation_layout
    from crowdrl.policies.common import reads_layout

    want = observation_layout(spec)
    for cell in grid_cells(grid):
        over = cell_overrides(cell, spec.env_overrides)
        got = observation_layout(dataclasses.replace(spec, **over))
        if not reads_layout(want, got, any_crowd_size):
            raise ValueError(f"grid cell {cell}: the policy reads {want[0]} humans x {want[1]} "
                             f"edge columns, this cell gives {got[0]} x {got[1]}")


def evaluate_grid(policy: Any, grid: dict[str, list[Any]], *,
                  evaluate_cell: Callable[[Callable[[int], Any]], pd.DataFrame]) -> pd.DataFrame:
    """The grid table: one row per cell (its axis values, then :func:`cell_row`).

    ``policy`` is a `crowdrl.policy.LoadedPolicy`; ``evaluate_cell(make_env)`` returns the
    cell's per-case table (``evaluate(...).episodes``). A cell whose observation the policy
    cannot read (e.g. another ``env.num_humans`` than a DS-RNN policy was trained with; HH Attn
    runs on any crowd size) is a ValueError naming the cell, raised before any cell runs.
    """
    cells = [(cell, cell_overrides(cell, policy.spec.env_overrides)) for cell in grid_cells(grid)]
    for cell, over in cells:  # every cell's env is valid for the policy before any runs
        try:
            policy.check_layout(policy.make_env(1, **over).reset())
        except ValueError as e:
            raise ValueError(f"grid cell {cell}: {e}") from None
    rows = []
    for cell, over in cells:
        episodes = evaluate_cell(lambda n, over=over: policy.make_env(n, **over))
        rows.append({**cell, **cell_row(episodes)})
    return pd.DataFrame(rows)


def run_grid(policy: Any, grid: dict[str, list[Any]], *, num_cases: int, batch_size: int,
             device: str = "cpu", case_offset: int = 0, progress: bool = False) -> pd.DataFrame:
    """:func:`evaluate_grid` with :func:`crowdrl.evaluate.evaluate` on ``num_cases`` test cases
    per cell (from ``case_offset``): the grid table."""
    from crowdrl.evaluate import evaluate

    def cell(make_env: Callable[[int], Any]) -> pd.DataFrame:
        return evaluate(policy.step, make_env, num_cases=num_cases,
                        batch_size=min(batch_size, num_cases), case_offset=case_offset,
                        device=device, progress=progress).episodes

    return evaluate_grid(policy, grid, evaluate_cell=cell)


def write_grid(table: pd.DataFrame, axes: Sequence[str], out: str | Path) -> None:
    """``grid.csv`` (atomically) and its SR heatmap ``grid_sr.png`` in the folder ``out``."""
    from crowdrl.io import write_text_atomic

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    write_text_atomic(out / "grid.csv", table.to_csv(index=False))
    heatmap(table, list(axes), out / "grid_sr.png")


def heatmap(table: pd.DataFrame, axes: Sequence[str], path: str | Path,
            metric: str = "SR") -> Path:
    """Draw ``metric`` per cell: the last axis across, the other axes' combinations down."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    col = axes[-1]
    rows = list(axes[:-1])
    label = (table[rows].astype(str).agg(", ".join, axis=1) if rows
             else pd.Series([metric] * len(table)))
    wide = table.assign(_row=label.to_numpy()).pivot_table(
        index="_row", columns=col, values=metric, sort=False)
    fig, ax = plt.subplots(figsize=(1.2 + 1.1 * wide.shape[1], 1.0 + 0.45 * wide.shape[0]))
    im = ax.imshow(wide.to_numpy(), vmin=0.0, vmax=1.0 if metric in ("SR", "CR") else None,
                   cmap="viridis", aspect="auto")
    ax.set_xticks(range(wide.shape[1]), [str(c) for c in wide.columns])
    ax.set_yticks(range(wide.shape[0]), list(wide.index))
    ax.set_xlabel(col)
    ax.set_ylabel(", ".join(rows))
    for (i, j), v in pd.DataFrame(wide.to_numpy()).stack().items():
        ax.text(j, i, f"{v:.2f}", ha="center", va="center", color="w", fontsize=8)
    fig.colorbar(im, ax=ax, label=metric)
    fig.tight_layout()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out
