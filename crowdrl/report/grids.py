"""Runs evaluated on a grid of test settings (``eval.grid``, `crowdrl.evaluate_grid`), and the
cross-evaluation of docs/analysis-plan.md section 3: trained with one crowd, tested with another.

`grid_frame` stacks every complete run's ``grid.csv`` into one table (one row per run x cell:
``cross_eval.csv``). Where the runs cross a training human model with a ``humans`` test axis,
`cross_effects` computes per test setting the plan's three effects (SR points) with a stratified
bootstrap over runs (resampled within each (reward, training model) cell):

* ``E_test``: the mean over runs of SR(test ORCA) - SR(test SF), within each run;
* ``E_train``: the reward-stratified difference, trained under ORCA minus under SF, of each
  run's mean SR over both test models;
* ``M``: matched (test model = training model) minus mismatched, averaged over rewards;
* ``D = |E_train| - |E_test|``, whose 95% percentile interval gives the verdict of the primary
  setting (circular crossing, invisible robot).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import pandas as pd

from crowdrl.report.stats import stratified_welch

GRID_FILE = "grid.csv"
TEST_HUMANS = "test_humans"  # the grid's ``humans`` axis (the run's own is ``humans``)
MODELS = ("orca", "sf")
PRIMARY = {"scenario": "circle_crossing", "env.robot_visible": False}
N_BOOT, BOOT_SEED = 10_000, 0
RUNS_PER_CELL = 3  # the plan's design: 3 seeds per (reward, training model)
TRAIN_MORE, TEST_MORE, NEITHER = ("training model matters more", "test model matters more",
                                  "neither shown larger")
HUMAN_COSTS = ("human_delay", "human_extra_path", "human_closest")


def grid_frame(runs: Sequence) -> pd.DataFrame:
    """One row per (complete run with a ``grid.csv``) x cell: the run's identity (``run``,
    ``method``, ``reward``, ``humans`` = trained with, ``seed``), then the cell's axes (the
    ``humans`` axis as `TEST_HUMANS`) and metrics."""
    frames = []
    for r in runs:
        path = r.path / GRID_FILE
        if r.status != "complete" or not path.exists():
            continue
        g = pd.read_csv(path).rename(columns={"humans": TEST_HUMANS})
        ident = {"run": r.rel, "method": r.method, "reward": r.reward, "humans": r.humans,
                 "seed": r.seed}
        frames.append(g.assign(**ident)[[*ident, *g.columns]])
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()


def _settings(frame: pd.DataFrame) -> list[str]:
    """The grid axes other than the test human model (a test setting = one value of each)."""
    ident = {"run", "method", "reward", "humans", "seed", TEST_HUMANS}
    axes = []
    for c in frame.columns:
        if c in ident:
            continue
        if c in ("SR", "num_cases") or c.startswith("SR_"):
            break
        axes.append(c)
    return axes


def is_cross_design(frame: pd.DataFrame) -> bool:
    """Whether the runs were trained under both human models and tested under both."""
    return (not frame.empty and TEST_HUMANS in frame
            and set(MODELS) <= set(frame["humans"]) and set(MODELS) <= set(frame[TEST_HUMANS]))


def _cells(sub: pd.DataFrame) -> dict[tuple[str, str], np.ndarray]:
    """Per (reward, training model): its runs' ``[n, 2]`` SR in points (test ORCA, test SF)."""
    wide = sub.pivot_table(index=["reward", "humans", "run"], columns=TEST_HUMANS, values="SR")
    wide = wide.dropna(subset=list(MODELS))
    return {(w, h): 100.0 * g[list(MODELS)].to_numpy()
            for (w, h), g in wide.groupby(level=["reward", "humans"])}


def _effects(cells: dict[tuple[str, str], np.ndarray], rewards: list[str]) -> np.ndarray:
    """``[..., 4]`` = (E_test, E_train, M, D) from cell arrays ``[..., n, 2]``."""
    e_test, e_train, m = [], [], []
    for w in rewards:
        o, s = cells[w, "orca"], cells[w, "sf"]  # rows: runs trained under ORCA / SF
        mo, ms = o.mean(-2), s.mean(-2)  # [..., 2]: mean SR per test model
        e_test += [mo[..., 0] - mo[..., 1], ms[..., 0] - ms[..., 1]]
        e_train.append(mo.mean(-1) - ms.mean(-1))
        m.append((mo[..., 0] + ms[..., 1]) / 2 - (mo[..., 1] + ms[..., 0]) / 2)
    et, er, mm = (np.mean(x, axis=0) for x in (e_test, e_train, m))
    return np.stack([et, er, mm, np.abs(er) - np.abs(et)], -1)


def cross_effects(frame: pd.DataFrame, n_boot: int = N_BOOT, seed: int = BOOT_SEED
                  ) -> pd.DataFrame:
    """Per test setting: the plan's effects with 95% percentile intervals (bootstrap over runs
    within each (reward, training model) cell), the run counts and, for `PRIMARY`, the verdict
    (interim while a cell has fewer than `RUNS_PER_CELL` runs)."""
    if not is_cross_design(frame):
        return pd.DataFrame()
    axes = _settings(frame)
    rows = []
    for key, sub in (frame.groupby(axes, sort=False) if axes else [((), frame)]):
        key = key if isinstance(key, tuple) else (key,)
        setting = dict(zip(axes, key, strict=True))
        cells = _cells(sub)
        rewards = sorted({w for w, h in cells if (w, "orca") in cells and (w, "sf") in cells})
        if not rewards:
            continue
        cells = {k: v for k, v in cells.items() if k[0] in rewards}
        if min(len(v) for v in cells.values()) < 2:
            continue
        point = _effects(cells, rewards)
        rng = np.random.default_rng(seed)
        boot = _effects({k: v[rng.integers(0, len(v), (n_boot, len(v)))]
                         for k, v in cells.items()}, rewards)
        lo, hi = np.percentile(boot, [2.5, 97.5], axis=0)
        row = {**setting, "rewards": ",".join(rewards), "runs": sum(map(len, cells.values())),
               "min_runs_per_cell": min(map(len, cells.values()))}
        for i, name in enumerate(("E_test", "E_train", "M", "D")):
            row.update({name: point[i], f"{name}_lo": lo[i], f"{name}_hi": hi[i]})
        primary = all(setting.get(k, v) == v for k, v in PRIMARY.items())
        row["primary"] = primary
        row["verdict"] = _verdict(row["D_lo"], row["D_hi"]) if primary else ""
        row["interim"] = row["min_runs_per_cell"] < RUNS_PER_CELL
        rows.append(row)
    return pd.DataFrame(rows)


def _verdict(lo: float, hi: float) -> str:
    return TRAIN_MORE if lo > 0 else TEST_MORE if hi < 0 else NEITHER


def reward_differences(frame: pd.DataFrame, a: str = "tgrf", b: str = "liu") -> pd.DataFrame:
    """Per training model x test setting: SR(a) - SR(b) in points, Welch over runs (descriptive:
    does the reward's win travel to other crowds and scenes?)."""
    if frame.empty:
        return pd.DataFrame()
    keys = ["humans", *([TEST_HUMANS] if TEST_HUMANS in frame else []), *_settings(frame)]
    rows = []
    for key, sub in frame.groupby(keys, sort=False):
        xa = 100.0 * sub.loc[sub["reward"] == a, "SR"].to_numpy()
        xb = 100.0 * sub.loc[sub["reward"] == b, "SR"].to_numpy()
        if not (len(xa) and len(xb)):
            continue
        w = stratified_welch([(xa, xb)])
        rows.append({**dict(zip(keys, key, strict=True)), "n_a": len(xa), "n_b": len(xb),
                     "delta": float(xa.mean() - xb.mean()), "lo": w["lo"], "hi": w["hi"],
                     "p": w["p"]})
    return pd.DataFrame(rows)


def human_cost_table(frame: pd.DataFrame) -> pd.DataFrame:
    """What the robot costs the humans where it is visible: per reward x training model x test
    setting, the mean over runs of each cost (``human_*``) with the runs' range."""
    if frame.empty or not set(HUMAN_COSTS) & set(frame.columns):
        return pd.DataFrame()
    vis = frame[frame["env.robot_visible"]] if "env.robot_visible" in frame else frame
    keys = ["reward", "humans", *([TEST_HUMANS] if TEST_HUMANS in frame else []),
            *[a for a in _settings(frame) if a != "env.robot_visible"]]
    costs = [c for c in HUMAN_COSTS if c in frame]
    out = vis.groupby(keys, sort=False)[costs].agg(["mean", "min", "max"])
    out.columns = [f"{c}_{s}" for c, s in out.columns]
    return out.reset_index()


def _fmt(x: float, lo: float, hi: float) -> str:
    return "–" if math.isnan(x) else f"{x:+.1f} [{lo:+.1f}, {hi:+.1f}]"


def effects_markdown(effects: pd.DataFrame) -> str:
    """The effects table: one row per test setting, the primary one first, with the verdict."""
    if effects.empty:
        return "No cross design (runs trained under ORCA and SF, each tested under both).\n"
    axes = [c for c in effects.columns if c not in _EFFECT_COLUMNS]
    ordered = pd.concat([effects[effects["primary"]], effects[~effects["primary"]]])
    head = [*axes, "runs", "E_test", "E_train", "M", "D", "verdict"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for _, r in ordered.iterrows():
        verdict = r["verdict"] + (" (interim)" if r["verdict"] and r["interim"] else "")
        cells = [*(str(r[a]) for a in axes), str(int(r["runs"])),
                 *(_fmt(r[n], r[f"{n}_lo"], r[f"{n}_hi"]) for n in ("E_test", "E_train", "M",
                                                                      "D")),
                 f"**{verdict}**" if verdict else ""]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


_EFFECT_COLUMNS = {"rewards", "runs", "min_runs_per_cell", "primary", "verdict", "interim",
                   *(f"{n}{s}" for n in ("E_test", "E_train", "M", "D")
                     for s in ("", "_lo", "_hi"))}


def cross_figure(frame: pd.DataFrame):
    """SR per training x test model: one panel per reward (rows) x scenario (columns), robot
    invisible; per training model the seeds' mean with its range, per test model."""
    import matplotlib.pyplot as plt

    sub = frame[~frame["env.robot_visible"]] if "env.robot_visible" in frame else frame
    scenarios = list(dict.fromkeys(sub["scenario"])) if "scenario" in sub else [""]
    rewards = sorted(set(sub["reward"]))
    fig, axes = plt.subplots(len(rewards), len(scenarios), squeeze=False, sharey=True,
                             figsize=(2.2 * len(scenarios) + 0.6, 2.2 * len(rewards) + 0.4))
    for i, w in enumerate(rewards):
        for j, sc in enumerate(scenarios):
            ax = axes[i][j]
            cell = sub[(sub["reward"] == w) & ((sub["scenario"] == sc) if sc else True)]
            for k, h in enumerate(MODELS):
                g = cell[cell["humans"] == h].groupby(TEST_HUMANS)["SR"]
                mean, lo, hi = (g.mean().reindex(list(MODELS)), g.min().reindex(list(MODELS)),
                                g.max().reindex(list(MODELS)))
                x = np.arange(len(MODELS)) + (k - 0.5) * 0.15
                err = np.clip([mean - lo, hi - mean], 0.0, None)  # rounding: never < 0
                ax.errorbar(x, mean, yerr=err, fmt="o-", capsize=3,
                            label=f"trained {h.upper()}")
            ax.set_xticks(range(len(MODELS)), [f"test {m.upper()}" for m in MODELS])
            ax.set_ylim(0, 1.02)
            if i == 0:
                ax.set_title(sc.replace("_", " "), fontsize=9)
            if j == 0:
                ax.set_ylabel(f"{w}: test SR")
    axes[0][0].legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    return fig
