"""crowdrl.report.budget: the decision rules of the budget and profile experiments."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from crowdrl.report import budget as B
from crowdrl.report.stats import stratified_welch

pytestmark = pytest.mark.usefixtures("paper_names")  # the paper's method keys and labels


def _summary(groups: dict[tuple[str, str, str], list[float]]) -> pd.DataFrame:
    """Summary rows: per (campaign, reward, method) one ORCA run per final SR (%)."""
    rows = [{"run": f"{c}/table1/{m}-{r}-orca-s{i}", "campaign": c, "humans": "orca",
             "reward": r, "method": m, "seed": i, "SR": sr / 100}
            for (c, r, m), srs in groups.items() for i, sr in enumerate(srs)]
    return pd.DataFrame(rows)


def test_budget_rows_change_and_survival():
    two = {(B.CPU, "tgrf", "constvel"): [92, 90, 94, 91, 93, 92, 90, 94],
           (B.CPU, "liu", "constvel"): [84, 80, 86, 83, 82, 85, 81, 84],
           (B.CPU, "liu_fork", "constvel"): [92, 93, 91, 92, 93, 94, 91, 92]}
    eight = {(B.LONG, "tgrf", "constvel"): [95.0, 96.0, 95.5],
             (B.LONG, "liu", "constvel"): [95.5, 95.0, 96.5],  # the gap closed at 8 M
             (B.LONG, "liu_fork", "constvel"): [95.0, 96.5, 95.5]}
    s = _summary({**two, **eight})
    ck = pd.DataFrame({"run": [f"{B.LONG}/table1/constvel-tgrf-orca-s{i}" for i in range(3)],
                       "frames": B.TWO_M, "SR": [0.80, 0.82, 0.84]})
    b = B.budget_frame(s, ck).set_index("reading")
    liu = b.loc["liu"]
    ref = stratified_welch([(eight[(B.LONG, "tgrf", "constvel")],
                             eight[(B.LONG, "liu", "constvel")])])
    assert liu["delta_8m"] == pytest.approx(ref["estimate"])
    assert liu["delta_2m"] == pytest.approx(np.mean(two[(B.CPU, "tgrf", "constvel")])
                                            - np.mean(two[(B.CPU, "liu", "constvel")]))
    assert liu["change"] == pytest.approx(liu["delta_8m"] - liu["delta_2m"])
    assert liu["verdict_2m"] == B.REPRODUCED and not liu["survives"]
    assert liu["budget"] == B.BUDGET_DEPENDENT and liu["change_hi"] < 0  # the gap narrowed
    assert liu["inner_2m_tgrf"] == pytest.approx(82.0) and math.isnan(liu["inner_2m_other"])
    assert liu["n_8m"] == "3/3" and liu["n_2m"] == "8/8"
    assert b.loc["liu_fork", "budget"] in (B.BUDGET_STABLE, B.UNCLEAR)
    md = B.budget_markdown(b.reset_index(), {})
    assert "| `liu` | 3/3 |" in md and "budget-dependent" in md
    assert B.budget_frame(_summary(two)).empty  # no 8 M runs: no rows


def _profile(liu: list[list[float]], tgrf: list[list[float]]) -> tuple[pd.DataFrame, ...]:
    """Paper-profile Truth runs with 10 checkpoints each (every 0.2 M env-steps)."""
    rows, ck = [], []
    for reward, series in (("liu", liu), ("tgrf", tgrf)):
        for i, sr in enumerate(series):
            run = f"{B.PROFILE}/table1/truth-{reward}-orca-s{i}"
            rows.append({"run": run, "campaign": B.PROFILE, "humans": "orca",
                         "reward": reward, "method": "truth", "seed": i, "SR": sr[-1]})
            ck += [{"run": run, "frames": 200_160 * (k + 1), "SR": v} for k, v in
                   enumerate(sr)]
    return pd.DataFrame(rows), pd.DataFrame(ck)


def test_profile_verdicts():
    low = [[0.05] * 10, [0.06] * 10, [0.04] * 10]
    high = [[0.1] * 4 + [0.8] * 6, [0.1] * 4 + [0.85] * 6, [0.1] * 4 + [0.82] * 6]
    v = B.profile_verdict(*_profile(low, high))
    # the window: checkpoints from 0.96 M env-steps (the 5th, at 1.0 M, on): 6 of 10
    assert v["liu_mean"] == pytest.approx(5.0) and v["tgrf_mean"] == pytest.approx(82.333, 1e-3)
    assert v["verdict"] == B.REPRODUCED
    assert B.profile_verdict(*_profile(high, high))["verdict"] == B.NOT_REPRODUCED
    assert B.profile_verdict(*_profile(low, low))["verdict"] == B.NEITHER
    assert "Collapse: **reproduced**" in B.budget_markdown(pd.DataFrame(), v)
    assert B.profile_verdict(*_profile(low, high)[:1], pd.DataFrame()) == {}


def test_figures_draw_every_arm_and_every_run():
    from crowdrl.report.stats import t_ci

    # 8 M runs with checkpoints every 2 M, 2 M twins with checkpoints every 1 M
    s = _summary({(B.LONG, "tgrf", "constvel"): [95, 96, 97],
                  (B.LONG, "liu", "constvel"): [90, 91, 92],
                  (B.CPU, "tgrf", "constvel"): [92, 90, 94]})
    ck = []
    for r in s.itertuples():
        step = 2_000_000 if r.campaign == B.LONG else 1_000_000
        ck += [{"run": r.run, "frames": step * (k + 1), "SR": r.SR * (k + 1) / 4}
               for k in range(4 if r.campaign == B.LONG else 2)]
    ck = pd.DataFrame(ck)
    band = B._band(B._curves(s, ck, B.LONG, "constvel", "tgrf"))
    assert list(band["frames"]) == [2e6, 4e6, 6e6, 8e6] and (band["n"] == 3).all()
    last = 100 * np.array([0.95, 0.96, 0.97])
    assert band["mean"].iloc[-1] == pytest.approx(96.0)
    assert (band["lo"].iloc[-1], band["hi"].iloc[-1]) == pytest.approx(t_ci(last))
    fig = B.budget_figure(s, ck)
    labels = [ln.get_label() for ln in fig.axes[0].get_lines()]
    assert labels[:3] == ["tgrf 8 M (n = 3)", "tgrf 2 M (n = 3)", "liu 8 M (n = 3)"]
    assert B.budget_figure(s[s["campaign"] == B.CPU], ck) is None
    low = [[0.05] * 10, [0.06] * 10, [0.04] * 10]
    prof = B.profile_figure(*_profile(low, low))
    assert len(prof.axes[0].get_lines()) == 6 + 2  # every run, the 20% line, the window
    assert B.profile_figure(s, ck) is None
