"""crowdrl.report.stats on inputs with known answers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from crowdrl.report import stats as S
from crowdrl.report.stats import (
    average_probability_of_improvement,
    bootstrap_ci,
    iqm,
    mean_pstd,
    mean_std,
    probability_of_improvement,
    probability_of_improvement_ci,
    stratified_bootstrap_iqm,
    student_t_ppf,
    t_ci,
    trimmed_mean,
)

pytestmark = pytest.mark.usefixtures("paper_names")  # the paper's method keys and labels


def test_iqm_known_arrays():
    assert iqm(np.arange(1, 9)) == pytest.approx(4.5)  # mean(3, 4, 5, 6)
    assert iqm([8, 1, 7, 2, 6, 3, 5, 4]) == pytest.approx(4.5)  # order does not matter
    assert iqm([1, 2, 3, 100]) == pytest.approx(2.5)  # outliers cut: mean(2, 3)
    assert iqm([1.0, 2.0, 6.0]) == pytest.approx(3.0)  # n < 4: plain mean
    assert iqm([5.0]) == 5.0
    assert math.isnan(iqm([]))
    assert iqm([1, 2, np.nan, 3, 4]) == pytest.approx(2.5)  # NaNs dropped


def test_trimmed_mean_rowwise():
    a = np.array([np.arange(1, 9), np.arange(11, 19)], dtype=float)
    np.testing.assert_allclose(trimmed_mean(a, axis=1), [4.5, 14.5])


def test_mean_std_sample_std():
    m, s = mean_std([1.0, 2.0, 3.0, 4.0])
    assert m == pytest.approx(2.5)
    assert s == pytest.approx(np.std([1, 2, 3, 4], ddof=1))
    m, s = mean_std([0.7])
    assert m == 0.7 and math.isnan(s)
    assert all(math.isnan(v) for v in mean_std([]))


def test_mean_pstd_population_std():
    m, s = mean_pstd([60.0, 80.0, 85.0, 85.0, 75.0])
    assert m == pytest.approx(77.0)
    assert s == pytest.approx(np.sqrt(430 / 5))  # ddof 0, the paper's Mean(σ)
    assert s < mean_std([60.0, 80.0, 85.0, 85.0, 75.0])[1]  # not the sample std
    assert mean_pstd([0.7]) == (0.7, 0.0)
    assert all(math.isnan(v) for v in mean_pstd([]))


def test_student_t_ppf_known_values():
    for df, want in ((1, 12.706205), (2, 4.302653), (4, 2.776445), (10, 2.228139),
                     (30, 2.042272)):
        assert student_t_ppf(0.975, df) == pytest.approx(want, abs=1e-5)
    assert student_t_ppf(0.95, 5) == pytest.approx(2.015048, abs=1e-5)
    with pytest.raises(ValueError):
        student_t_ppf(0.3, 2)


def test_t_ci():
    x = [0.90, 0.92, 0.97]
    half = 4.302653 * np.std(x, ddof=1) / np.sqrt(3)
    assert t_ci(x) == pytest.approx((np.mean(x) - half, np.mean(x) + half), abs=1e-6)
    lo, hi = t_ci(x)
    assert hi - lo > max(x) - min(x)  # with 3 seeds the honest 95% CI is wider than the range
    assert all(math.isnan(v) for v in t_ci([0.5]))


def test_bootstrap_ci_contains_mean_and_narrows():
    rng = np.random.default_rng(1)
    small, large = rng.normal(0.5, 0.1, 10), rng.normal(0.5, 0.1, 1000)
    lo_s, hi_s = bootstrap_ci(small)
    lo_l, hi_l = bootstrap_ci(large)
    assert lo_s <= small.mean() <= hi_s
    assert lo_l <= large.mean() <= hi_l
    assert hi_l - lo_l < hi_s - lo_s
    # more confidence -> wider; deterministic for a seed
    lo90, hi90 = bootstrap_ci(small, alpha=0.1)
    assert hi90 - lo90 < hi_s - lo_s
    assert bootstrap_ci(small, seed=3) == bootstrap_ci(small, seed=3)


def test_bootstrap_ci_other_stats_and_edges():
    x = np.arange(20.0)
    lo, hi = bootstrap_ci(x, stat=np.median, n=2000)
    assert lo <= np.median(x) <= hi
    lo, hi = bootstrap_ci(x, stat=iqm, n=500)  # a stat without ``axis``
    assert lo <= iqm(x) <= hi
    assert bootstrap_ci([3.0]) == (3.0, 3.0)
    assert all(math.isnan(v) for v in bootstrap_ci([]))


def test_stratified_bootstrap_iqm():
    groups = [np.arange(1, 9, dtype=float), np.arange(1, 9, dtype=float) + 10]
    point, lo, hi = stratified_bootstrap_iqm(groups, n=2000)
    assert point == pytest.approx(iqm(np.concatenate(groups)))
    assert lo <= point <= hi
    # constant strata: no uncertainty
    assert stratified_bootstrap_iqm([[1.0, 1.0], [3.0, 3.0]], n=100) == (2.0, 2.0, 2.0)
    assert all(math.isnan(v) for v in stratified_bootstrap_iqm([[], []]))


def test_probability_of_improvement():
    assert probability_of_improvement([0.9, 0.95], [0.1, 0.2, 0.3]) == 1.0
    assert probability_of_improvement([0.1, 0.2], [0.9, 0.95]) == 0.0
    assert probability_of_improvement([0.5, 0.6, 0.7], [0.5, 0.6, 0.7]) == pytest.approx(0.5)
    assert probability_of_improvement([1.0], [1.0]) == 0.5
    # of the four pairs none wins and one ties: 0.5 / 4; reversed: (3 + 0.5) / 4
    assert probability_of_improvement([1.0, 2.0], [2.0, 3.0]) == pytest.approx(0.125)
    assert probability_of_improvement([2.0, 3.0], [1.0, 2.0]) == pytest.approx(0.875)
    assert math.isnan(probability_of_improvement([], [1.0]))


def test_probability_of_improvement_ci():
    p, lo, hi = probability_of_improvement_ci([0.9, 0.95, 0.97], [0.1, 0.2])
    assert (p, lo, hi) == (1.0, 1.0, 1.0)
    p, lo, hi = probability_of_improvement_ci([0.4, 0.6, 0.8], [0.3, 0.5, 0.7], n=2000)
    assert lo <= p <= hi and 0.0 <= lo and hi <= 1.0
    p, lo, hi = average_probability_of_improvement([([1.0], [0.0]), ([0.0], [1.0])], n=100)
    assert (p, lo, hi) == (0.5, 0.5, 0.5)
    assert all(math.isnan(v) for v in average_probability_of_improvement([([], [1.0])]))


def test_t_sf_closed_forms():
    from crowdrl.report.stats import t_quantile, t_sf

    for t in (0.0, 0.3, 1.0, 2.5, 12.0, -1.7):
        # df = 1 is the Cauchy distribution; df = 2 has a closed-form CDF
        assert t_sf(t, 1) == pytest.approx(0.5 - math.atan(t) / math.pi, abs=1e-12)
        assert t_sf(t, 2) == pytest.approx(0.5 - t / (2 * math.sqrt(2 + t * t)), abs=1e-12)
    assert t_sf(1.959963985, 1e7) == pytest.approx(0.025, abs=1e-7)  # the normal limit
    assert t_quantile(0.975, 2) == pytest.approx(4.302652730, abs=1e-8)
    assert t_quantile(0.975, 10) == pytest.approx(2.228138852, abs=1e-8)
    assert t_sf(t_quantile(0.95, 3.7), 3.7) == pytest.approx(0.05, abs=1e-10)  # real df


def test_stratified_welch_one_stratum_is_welch():
    from crowdrl.report.stats import stratified_welch

    a, b = [91.0, 93.0, 88.0, 95.0], [84.0, 80.0, 89.0]
    r = stratified_welch([(a, b)])
    va, vb = np.var(a, ddof=1) / 4, np.var(b, ddof=1) / 3
    df = (va + vb) ** 2 / (va**2 / 3 + vb**2 / 2)  # Welch-Satterthwaite by hand
    assert r["estimate"] == pytest.approx(np.mean(a) - np.mean(b))
    assert r["se"] == pytest.approx(math.sqrt(va + vb))
    assert r["df"] == pytest.approx(df)
    assert r["strata"] == 1
    # p against the module's other t distribution (Simpson integration of the density)
    from crowdrl.report.stats import _t_cdf

    t = r["estimate"] / r["se"]
    assert r["p"] == pytest.approx(2 * (1 - _t_cdf(t, df)), abs=1e-8)
    assert 0.05 < r["p"] < 0.1  # t = 2.47 on 3.3 df


def test_stratified_welch_pools_with_equal_weights():
    from crowdrl.report.stats import stratified_welch

    s1, s2 = ([1.0, 2.0, 3.0], [0.0, 1.0, 2.0]), ([10.0, 12.0], [4.0, 6.0, 8.0, 10.0])
    r = stratified_welch([s1, s2, ([5.0], [1.0, 2.0])])  # the last stratum is too small
    assert r["strata"] == 2
    assert r["estimate"] == pytest.approx((1.0 + (11.0 - 7.0)) / 2)
    var = (1 / 3 + 1 / 3 + 2 / 2 + (20 / 3) / 4) / 4
    assert r["se"] == pytest.approx(math.sqrt(var))
    assert r["lo"] < r["estimate"] < r["hi"]
    assert math.isnan(stratified_welch([([1.0], [2.0])])["estimate"])


def test_tost_and_holm():
    from crowdrl.report.stats import holm, t_sf, tost_p

    # a difference of 0 with SE 1: both one-sided tests are the tail at the margin
    assert tost_p(0.0, 1.0, 8.0, 3.0) == pytest.approx(t_sf(3.0, 8.0))
    assert tost_p(2.9, 1.0, 8.0, 3.0) > 0.4  # next to the margin: not equivalent
    assert math.isnan(tost_p(1.0, math.nan, 3.0, 3.0))
    assert holm([0.01, 0.04, 0.03]) == pytest.approx([0.03, 0.06, 0.06])
    out = holm([0.2, math.nan, 0.01])
    assert out[0] == pytest.approx(0.2) and math.isnan(out[1]) and out[2] == pytest.approx(0.02)


def test_welch_difference_of_two_independent_contrasts():
    a = {"estimate": 5.0, "se": 3.0, "df": 4.0}
    b = {"estimate": 1.0, "se": 4.0, "df": 6.0}
    w = S.welch_difference(a, b, margin=3.0)
    df = 25.0**2 / (81.0 / 4 + 256.0 / 6)  # Welch-Satterthwaite of the two variances
    assert w["estimate"] == 4.0 and w["se"] == 5.0 and w["df"] == pytest.approx(df)
    half = S.t_quantile(0.975, df) * 5.0
    assert (w["lo"], w["hi"]) == pytest.approx((4.0 - half, 4.0 + half))
    assert w["p"] == pytest.approx(2 * S.t_sf(0.8, df))
    assert w["p_tost"] == pytest.approx(S.tost_p(4.0, 5.0, df, 3.0))
    assert math.isnan(S.welch_difference(a, {"estimate": 1.0, "se": math.nan, "df": 3.0},
                                         3.0)["estimate"])
