"""crowdrl.report.primary: the pre-registered primary contrasts and their four-way verdicts."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from crowdrl.report import primary as P
from crowdrl.report.stats import holm, stratified_welch

pytestmark = pytest.mark.usefixtures("paper_names")  # the paper's method keys and labels


def _runs(groups: dict[tuple[str, str, str], list[float]], itr: float = 3.0) -> pd.DataFrame:
    """Summary rows: per (humans, reward, method) one run per SR value (seeds 0..n-1), final
    SR as a fraction, ITR fixed, the checkpoint mean = 100 SR - 10."""
    rows = []
    for (h, r, m), srs in groups.items():
        for seed, sr in enumerate(srs):
            rows.append({"run": f"c/table/{m}-{r}-{h}-s{seed}", "humans": h, "reward": r,
                         "method": m, "seed": seed, "reconstruction": r in ("scan", "camrl"),
                         "SR": sr / 100, "ITR": itr, "ckpt_SR_mean": sr - 10.0,
                         "num_humans": 20, "campaign": "c"})
    return pd.DataFrame(rows)


def _row(rows: pd.DataFrame, cid: str) -> pd.Series:
    return rows.set_index("id").loc[cid]


def test_claim1_is_the_stratified_welch_of_its_strata_with_holm():
    tg = {"constvel": [92, 90, 94], "gst": [93, 91, 92], "truth": [95, 94, 93]}
    liu = {"constvel": [84, 80, 86], "gst": [82, 79, 85], "truth": [88, 84, 86]}
    fork = {"constvel": [92, 93, 91], "gst": [94, 92, 93]}
    g = {**{("orca", "tgrf", m): v for m, v in tg.items()},
         **{("orca", "liu", m): v for m, v in liu.items()},
         **{("orca", "liu_fork", m): v for m, v in fork.items()}}
    rows = P.contrast_rows(_runs(g), campaign="c")
    a = _row(rows, "1a")
    ref = stratified_welch([(tg[m], liu[m]) for m in ("constvel", "gst", "truth")])
    assert a["estimate"] == pytest.approx(ref["estimate"])
    assert (a["lo"], a["hi"], a["p"]) == pytest.approx((ref["lo"], ref["hi"], ref["p"]))
    b = _row(rows, "1b")
    # Holm within claim 1's family (1a, 1b here: no SF runs)
    assert [a["p_holm"], b["p_holm"]] == pytest.approx(holm([a["p"], b["p"]]))
    assert a["verdict"] == P.REPRODUCED and a["strata"].count("3/3") == 3
    assert not a["complete"]  # Const vel and GST are Tier-1 groups: 8 seeds planned
    assert "1c" not in set(rows["id"])  # no SF runs: no row
    # the paper's difference: the mean over strata of its Mean(σ) cells
    assert a["paper"] == pytest.approx(np.mean([87.909 - 65.0, 94.091 - 77.1, 84.909 - 5.545]))


def test_equivalent_unclear_and_not_reproduced():
    rng = np.random.default_rng(0)
    level = {("orca", r, m): list(90 + rng.normal(0, 0.5, 8)) for r in ("tgrf", "liu_fork")
             for m in ("constvel", "gst")}
    worse = {("orca", "liu", m): [97.0, 98.0, 97.5, 98.5, 97.0, 98.0, 97.5, 98.5]
             for m in ("constvel", "gst")}
    rows = P.contrast_rows(_runs({**level, **worse}), campaign="c")
    b = _row(rows, "1b")
    assert b["verdict"] == P.EQUIVALENT and b["p_tost_holm"] < 0.05 and b["complete"]
    assert _row(rows, "1a")["verdict"] == P.NOT_REPRODUCED
    noisy = {("orca", "tgrf", "gst"): [95, 60, 90], ("orca", "liu_fork", "gst"): [70, 92, 85]}
    assert _row(P.contrast_rows(_runs(noisy), campaign="c"), "1b")["verdict"] == P.UNCLEAR


def test_claim3_against_the_threshold_and_claim4_sign():
    g = {("orca", "liu", "truth"): [5.0, 6.0, 4.0], ("orca", "tgrf", "truth"): [90, 91, 92]}
    rows = P.contrast_rows(_runs(g), campaign="c")
    c3 = _row(rows, "3a")
    assert c3["estimate"] == pytest.approx(20.0 - 5.0)
    assert c3["verdict"] == P.REPRODUCED and c3["complete"]
    assert c3["paper"] == pytest.approx(20.0 - 5.545)
    high = _runs({("orca", "liu", "truth"): [80.0, 85.0, 90.0]})
    assert _row(P.contrast_rows(high, campaign="c"), "3a")["verdict"] == P.NOT_REPRODUCED
    # claim 4: [13]'s ITR minus TGRF's, so a lower ITR with TGRF is > 0
    s = pd.concat([_runs({("sf", "tgrf", "gst"): [98, 97, 99]}, itr=2.0),
                   _runs({("sf", "liu", "gst"): [90, 91, 92]}, itr=4.0)])
    s.loc[s["reward"] == "liu", "ITR"] += [0.1, -0.1, 0.0]
    s.loc[s["reward"] == "tgrf", "ITR"] += [0.05, 0.0, -0.05]
    c4 = _row(P.contrast_rows(s, campaign="c"), "4c")
    assert c4["estimate"] == pytest.approx(2.0)


def test_primary_frame_keeps_the_paper_crowd_and_labels_interim():
    g = {("orca", "tgrf", "gst"): [92, 91, 93], ("orca", "liu", "gst"): [80, 82, 84]}
    s = _runs(g)
    small = s.assign(num_humans=6, campaign="d")
    rows = P.primary_frame(pd.concat([s, small]))
    assert set(rows["campaign"]) == {"c"}  # the 6-human campaign is not judged
    md = P.primary_markdown(rows)
    assert "**Interim**" in md and "*(interim)*" in md
    assert math.isfinite(_row(rows, "5a")["estimate"])  # learning-curve area: ckpt means
    assert _row(rows, "5a")["estimate"] == pytest.approx(10.0)
    assert P.primary_markdown(P.primary_frame(s.iloc[0:0])).startswith("No primary contrast")


def test_sensitivity_rows_never_enter_the_primary_families():
    """The SF-trained GST and per-CPU-model rows are their own families: the primary rows'
    Holm p-values are those of the primary contrasts alone."""
    g = {("sf", r, m): v for (r, m), v in {
        ("tgrf", "constvel"): [97, 98, 99], ("liu", "constvel"): [88, 89, 90],
        ("tgrf", "gst"): [98, 99, 98.5], ("liu", "gst"): [92, 91, 93],
        ("tgrf", P.SFGST): [98, 98, 98.5], ("liu", P.SFGST): [94, 95, 89]}.items()}
    s = _runs(g)
    s["cpu"] = ["AMD EPYC" if seed < 2 else "Intel Xeon" for seed in s["seed"]]
    rows = P.primary_frame(s)
    ids = set(rows["id"])
    assert {"1c", "1c~sfgst", "4c~sfgst", "1c@AMD EPYC"} <= ids
    assert "1c@Intel Xeon" not in ids  # one seed per arm on the Xeon: no contrast
    main = P.primary_only(rows).set_index("id")
    # primary claim-1 family here: 1c alone (no ORCA runs), so Holm leaves its p unchanged
    assert main.loc["1c", "p_holm"] == pytest.approx(main.loc["1c", "p"])
    sf = rows.set_index("id").loc["1c~sfgst"]
    ref = stratified_welch([(g[("sf", "tgrf", m)], g[("sf", "liu", m)])
                            for m in ("constvel", P.SFGST)])
    assert sf["estimate"] == pytest.approx(ref["estimate"])
    md = P.primary_markdown(rows)
    assert md.index("Sensitivity analyses") < md.index("| 1c~sfgst |")
