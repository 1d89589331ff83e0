"""crowdrl.report.convergence: the late test-SR slope of each run and the trend of each row."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from crowdrl.report import convergence as V

# the method keys, labels and order below are the paper's (crowdrl.experiment.report)
pytestmark = pytest.mark.usefixtures("paper_names")


def _series(run: str, srs: list[float], method: str = "gst", reward: str = "tgrf"
            ) -> pd.DataFrame:
    """An 11-checkpoint series (every 48 updates of 3840 env-steps, as the cpu preset)."""
    u = 48 * np.arange(1, len(srs) + 1)
    return pd.DataFrame({"run": run, "sweep": "t", "humans": "orca", "reward": reward,
                         "reconstruction": False, "method": method, "seed": int(run[-1]),
                         "update": u, "frames": u * 3840, "SR": srs})


def test_late_slope_fits_the_last_checkpoints_in_points_per_tenth():
    # 11 checkpoints at 1/11 .. 11/11 of the budget; the last four (>= 65%) rise 3 points each
    srs = [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.70, 0.73, 0.76, 0.79]
    slope, n = V.late_slope(_series("r0", srs))
    assert n == 4
    assert slope == pytest.approx(3.0 / (10 / 11))  # 3 points per 1/11 of the budget
    assert math.isnan(V.late_slope(_series("r0", [0.2, 0.5]))[0])  # too few late points


def test_trend_verdicts():
    assert V.trend(0.5, 4.0, 3) == V.RISING
    assert V.trend(-4.0, -0.5, 3) == V.FALLING
    assert V.trend(-1.5, 1.9, 3) == V.FLAT
    assert V.trend(-3.0, 1.0, 3) == V.NO_TREND
    assert V.trend(math.nan, math.nan, 1) == V.NO_TREND
    # above 0 but within the flat band (SF TGRF Const vel at 2 M: +0.8 [0.4, 1.2]): flat
    assert V.trend(0.4, 1.2, 3) == V.FLAT


def test_convergence_frame_per_row_with_seed_ci():
    base = [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7]
    rising = [_series(f"g-s{s}", base + [0.70 + d * k for k in range(4)])
              for s, d in enumerate((0.03, 0.04, 0.05))]
    flat = [_series(f"c-s{s}", base + [0.80, 0.80 + e, 0.80, 0.80 - e], method="constvel")
            for s, e in enumerate((0.0, 0.01, 0.005))]
    conv = V.convergence_frame(pd.concat(rising + flat, ignore_index=True))
    by = conv.set_index("method")
    assert list(conv["method"]) == ["constvel", "gst"]  # the paper's method order
    assert by.loc["gst", "trend"] == V.RISING and by.loc["gst", "seeds"] == 3
    assert by.loc["gst", "slope"] == pytest.approx(4.0 * 1.1)
    assert by.loc["gst", "final_SR"] == pytest.approx(100 * np.mean([0.79, 0.82, 0.85]))
    assert by.loc["constvel", "trend"] == V.FLAT
    md = V.convergence_markdown(conv)
    assert "|  | With TGRF (Ours) | GST + HH Attn | 3 | 4 | 82.0 | +4.4 [1.7, 7.1] |" in md
    assert md.count("| ORCA |") == 1  # repeats of the humans column blanked
    assert not by["at_ceiling"].any() and "at its ceiling" not in md
    top = [_series(f"t-s{s}", base + [0.97, 0.975 + e, 0.98, 0.98 + e]) for s, e in
           enumerate((0.0, 0.005, 0.01))]
    high = V.convergence_frame(pd.concat(top, ignore_index=True))
    assert high["at_ceiling"].all() and "at its ceiling" in V.convergence_markdown(high)
