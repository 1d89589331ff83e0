"""Statistics of the report: pure numpy functions over per-seed scores.

* ``mean_std``: mean and sample standard deviation (``ddof=1``) across seeds.
* ``mean_pstd``: mean and population standard deviation (``ddof=0``): the paper's Mean(σ)
  convention (its published cells only fit ddof 0; fidelity audit §4a).
* ``t_ci`` / ``student_t_ppf``: Student-t confidence interval of a mean (small seed counts).
* ``bootstrap_ci``: percentile bootstrap confidence interval of any statistic.
* ``iqm`` / ``stratified_bootstrap_iqm``: interquartile mean and its stratified-bootstrap CI
  (Agarwal et al. 2021, "Deep RL at the edge of the statistical precipice", the ``rliable``
  estimators, reimplemented here).
* ``probability_of_improvement`` (+ ``_ci``, ``average_probability_of_improvement``): the
  Mann-Whitney ``P(X > Y) + 0.5 P(X = Y)`` of two sets of seeds.
* ``stratified_welch``, ``tost_p``, ``holm`` (with ``t_sf`` / ``t_quantile`` / ``betainc`` for
  real degrees of freedom): the estimator, equivalence test and multiplicity control of the
  pre-registered analysis (docs/analysis-plan.md).

NaNs are dropped from every input. Every resampling function takes a ``seed`` and draws from its
own ``numpy.random.Generator``, so results are reproducible.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

Stat = Callable[..., np.ndarray | float]


def _clean(x: Sequence[float] | np.ndarray) -> np.ndarray:
    """``x`` as a flat float64 array without NaNs."""
    a = np.asarray(x, dtype=np.float64).ravel()
    return a[~np.isnan(a)]


def mean_std(x: Sequence[float] | np.ndarray) -> tuple[float, float]:
    """Mean and sample standard deviation (``ddof=1``); std is NaN with fewer than 2 values."""
    a = _clean(x)
    if a.size == 0:
        return math.nan, math.nan
    std = float(a.std(ddof=1)) if a.size > 1 else math.nan
    return float(a.mean()), std


def mean_pstd(x: Sequence[float] | np.ndarray) -> tuple[float, float]:
    """Mean and population standard deviation (``ddof=0``); std is 0 for one value.

    The paper's Mean(σ) of SR: Σx and Σx² of its cells are integral only with ddof 0.
    """
    a = _clean(x)
    if a.size == 0:
        return math.nan, math.nan
    return float(a.mean()), float(a.std(ddof=0))


def _t_cdf(t: float, df: int, points: int = 4001) -> float:
    """Student-t CDF at ``t >= 0`` by Simpson integration of the density from 0 to ``t``."""
    logc = math.lgamma((df + 1) / 2) - math.lgamma(df / 2) - 0.5 * math.log(df * math.pi)
    u = np.linspace(0.0, t, points)
    pdf = np.exp(logc - (df + 1) / 2 * np.log1p(u * u / df))
    w = np.ones(points)
    w[1:-1:2], w[2:-1:2] = 4.0, 2.0
    return 0.5 + float((w * pdf).sum() * (t / (points - 1)) / 3.0)


def student_t_ppf(q: float, df: int) -> float:
    """Quantile ``q`` (in (0.5, 1)) of Student's t with ``df`` degrees of freedom (numpy only:
    bisection on a numerically integrated CDF, accurate to ~1e-6)."""
    if not 0.5 < q < 1.0 or df < 1:
        raise ValueError(f"need 0.5 < q < 1 and df >= 1, got q={q}, df={df}")
    lo, hi = 0.0, 1.0
    while _t_cdf(hi, df) < q:
        lo, hi = hi, 2.0 * hi
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if _t_cdf(mid, df) < q else (lo, mid)
    return 0.5 * (lo + hi)


def t_ci(x: Sequence[float] | np.ndarray, alpha: float = 0.05) -> tuple[float, float]:
    """Student-t ``(1 - alpha)`` CI of the mean: ``mean ± t(1 - alpha/2, n-1) s / sqrt(n)``
    with the sample std (ddof 1). ``(nan, nan)`` with fewer than 2 values.

    Used for the seed statistic: with 2-5 seeds a percentile bootstrap has only a handful of
    distinct resample means and is far too narrow; the t interval is honest about n.
    """
    a = _clean(x)
    if a.size < 2:
        return math.nan, math.nan
    half = student_t_ppf(1 - alpha / 2, a.size - 1) * float(a.std(ddof=1)) / math.sqrt(a.size)
    return float(a.mean()) - half, float(a.mean()) + half


def trimmed_mean(a: np.ndarray, proportion: float = 0.25, axis: int = -1) -> np.ndarray:
    """Mean after cutting ``floor(proportion * n)`` values from each end along ``axis``.

    The convention of ``scipy.stats.trim_mean`` (used by ``rliable``).
    """
    a = np.sort(np.asarray(a, dtype=np.float64), axis=axis)
    n = a.shape[axis]
    k = int(proportion * n)
    return np.take(a, np.arange(k, n - k), axis=axis).mean(axis=axis)


def iqm(x: Sequence[float] | np.ndarray) -> float:
    """Interquartile mean: the mean of the middle half (25 % trimmed from each end).

    ``floor(n / 4)`` values are cut from each end (so ``[1..8]`` gives ``mean(3, 4, 5, 6)``; for
    ``n < 4`` it is the plain mean). NaN for an empty input.
    """
    a = _clean(x)
    return float(trimmed_mean(a)) if a.size else math.nan


def _apply(stat: Stat, samples: np.ndarray) -> np.ndarray:
    """``stat`` of every row of ``samples`` (vectorised when ``stat`` takes ``axis``)."""
    try:
        out = np.asarray(stat(samples, axis=1), dtype=np.float64)
        if out.shape == (samples.shape[0],):
            return out
    except TypeError:
        pass
    return np.array([float(stat(row)) for row in samples])


def _percentiles(values: np.ndarray, alpha: float) -> tuple[float, float]:
    lo, hi = np.percentile(values, [100 * alpha / 2, 100 * (1 - alpha / 2)])
    return float(lo), float(hi)


def bootstrap_ci(
    x: Sequence[float] | np.ndarray,
    stat: Stat = np.mean,
    n: int = 10000,
    alpha: float = 0.05,
    seed: int = 0,
) -> tuple[float, float]:
    """Percentile bootstrap ``(1 - alpha)`` CI of ``stat(x)``: ``n`` resamples with replacement.

    ``(nan, nan)`` for an empty input; a single value gives the degenerate ``(x, x)``.
    """
    a = _clean(x)
    if a.size == 0:
        return math.nan, math.nan
    rng = np.random.default_rng(seed)
    samples = a[rng.integers(0, a.size, size=(int(n), a.size))]
    return _percentiles(_apply(stat, samples), alpha)


def stratified_bootstrap_iqm(
    groups: Sequence[Sequence[float] | np.ndarray],
    n: int = 10000,
    alpha: float = 0.05,
    seed: int = 0,
) -> tuple[float, float, float]:
    """IQM of all scores pooled over ``groups`` and its stratified-bootstrap CI.

    Each group (stratum, e.g. one method's seeds) is resampled with replacement within itself,
    keeping its size, as ``rliable`` does over tasks. Returns ``(iqm, lo, hi)``; NaNs when
    every group is empty.
    """
    gs = [g for g in (_clean(g) for g in groups) if g.size]
    if not gs:
        return math.nan, math.nan, math.nan
    rng = np.random.default_rng(seed)
    point = iqm(np.concatenate(gs))
    samples = np.concatenate([g[rng.integers(0, g.size, size=(int(n), g.size))] for g in gs],
                             axis=1)
    lo, hi = _percentiles(trimmed_mean(samples, axis=1), alpha)
    return point, lo, hi


def _poi_matrix(xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
    """Row-wise ``P(X > Y) + 0.5 P(X = Y)`` of ``[B, nx]`` and ``[B, ny]`` samples."""
    gt = (xs[:, :, None] > ys[:, None, :]).mean(axis=(1, 2))
    eq = (xs[:, :, None] == ys[:, None, :]).mean(axis=(1, 2))
    return gt + 0.5 * eq


def probability_of_improvement(
    x: Sequence[float] | np.ndarray, y: Sequence[float] | np.ndarray
) -> float:
    """``P(X > Y) + 0.5 P(X = Y)`` over all pairs of a value of ``x`` and one of ``y``.

    The Mann-Whitney U statistic divided by ``len(x) * len(y)``: 1 when every ``x`` beats every
    ``y``, 0.5 for identical samples, 0 when dominated. NaN if either is empty.
    """
    a, b = _clean(x), _clean(y)
    if a.size == 0 or b.size == 0:
        return math.nan
    return float(_poi_matrix(a[None], b[None])[0])


def probability_of_improvement_ci(
    x: Sequence[float] | np.ndarray,
    y: Sequence[float] | np.ndarray,
    n: int = 10000,
    alpha: float = 0.05,
    seed: int = 0,
) -> tuple[float, float, float]:
    """``(P(X > Y), lo, hi)``: the point estimate and a percentile bootstrap CI that resamples
    ``x`` and ``y`` independently, each with replacement."""
    return average_probability_of_improvement([(x, y)], n=n, alpha=alpha, seed=seed)


def average_probability_of_improvement(
    pairs: Sequence[tuple[Sequence[float] | np.ndarray, Sequence[float] | np.ndarray]],
    n: int = 10000,
    alpha: float = 0.05,
    seed: int = 0,
) -> tuple[float, float, float]:
    """Mean over strata (e.g. methods) of ``P(X_k > Y_k)``, with a stratified-bootstrap CI.

    ``pairs``: one ``(x_k, y_k)`` per stratum; strata where either side is empty are skipped.
    Returns ``(estimate, lo, hi)``, NaNs when no stratum is usable.
    """
    ps = [(a, b) for a, b in ((_clean(a), _clean(b)) for a, b in pairs) if a.size and b.size]
    if not ps:
        return math.nan, math.nan, math.nan
    rng = np.random.default_rng(seed)
    point = float(np.mean([_poi_matrix(a[None], b[None])[0] for a, b in ps]))
    boot = np.zeros(int(n))
    for a, b in ps:
        xs = a[rng.integers(0, a.size, size=(int(n), a.size))]
        ys = b[rng.integers(0, b.size, size=(int(n), b.size))]
        boot += _poi_matrix(xs, ys)
    lo, hi = _percentiles(boot / len(ps), alpha)
    return point, lo, hi


# ------------------------------------------------------------- tests of the analysis plan
def _betacf(a: float, b: float, x: float) -> float:
    """Continued fraction of the regularised incomplete beta function (modified Lentz)."""
    tiny, qab, qap, qam = 1e-300, a + b, a + 1.0, a - 1.0
    c, d = 1.0, 1.0 - qab * x / qap
    d = 1.0 / (d if abs(d) > tiny else tiny)
    h = d
    for m in range(1, 400):
        for num in (m * (b - m) * x / ((qam + 2 * m) * (a + 2 * m)),
                    -(a + m) * (qab + m) * x / ((a + 2 * m) * (qap + 2 * m))):
            d = 1.0 + num * d
            d = 1.0 / (d if abs(d) > tiny else tiny)
            c = 1.0 + num / c
            c = c if abs(c) > tiny else tiny
            h *= d * c
        if abs(d * c - 1.0) < 1e-15:
            break
    return h


def betainc(a: float, b: float, x: float) -> float:
    """Regularised incomplete beta function ``I_x(a, b)`` (``a, b > 0``, ``0 <= x <= 1``)."""
    if x <= 0.0:
        return 0.0
    if x >= 1.0:
        return 1.0
    front = math.exp(math.lgamma(a + b) - math.lgamma(a) - math.lgamma(b)
                     + a * math.log(x) + b * math.log1p(-x))
    if x < (a + 1.0) / (a + b + 2.0):
        return front * _betacf(a, b, x) / a
    return 1.0 - front * _betacf(b, a, 1.0 - x) / b


def t_sf(t: float, df: float) -> float:
    """Upper tail ``P(T > t)`` of Student's t with ``df > 0`` (real) degrees of freedom."""
    if not math.isfinite(t):
        return 0.0 if t > 0 else 1.0
    tail = 0.5 * betainc(df / 2.0, 0.5, df / (df + t * t))
    return tail if t >= 0 else 1.0 - tail


def t_quantile(q: float, df: float) -> float:
    """Quantile ``q`` in (0.5, 1) of Student's t with real ``df > 0`` (bisection on `t_sf`)."""
    if not 0.5 < q < 1.0 or not df > 0:
        raise ValueError(f"need 0.5 < q < 1 and df > 0, got q={q}, df={df}")
    lo, hi = 0.0, 1.0
    while t_sf(hi, df) > 1.0 - q:
        lo, hi = hi, 2.0 * hi
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if t_sf(mid, df) > 1.0 - q else (lo, mid)
    return 0.5 * (lo + hi)


def stratified_welch(strata: Sequence[tuple[Sequence[float], Sequence[float]]],
                     alpha: float = 0.05) -> dict[str, float]:
    """The method-stratified Welch contrast of docs/analysis-plan.md: the unweighted mean over
    strata of ``mean(a_k) - mean(b_k)``, its SE, Welch-Satterthwaite df, the two-sided
    ``(1 - alpha)`` t-CI and p-value of H0: difference = 0.

    ``strata``: one ``(a_k, b_k)`` per stratum (seeds as the unit); strata with fewer than 2
    finite values on either side are left out (``strata`` in the result counts those used).
    NaNs throughout when none is usable or every variance is 0.
    """
    used = [(a, b) for a, b in ((_clean(a), _clean(b)) for a, b in strata)
            if a.size >= 2 and b.size >= 2]
    out = {"estimate": math.nan, "se": math.nan, "df": math.nan, "lo": math.nan,
           "hi": math.nan, "p": math.nan, "strata": float(len(used))}
    if not used:
        return out
    k = len(used)
    est = float(np.mean([a.mean() - b.mean() for a, b in used]))
    terms = [(float(x.var(ddof=1)) / x.size / k**2, x.size - 1) for a, b in used
             for x in (a, b)]
    var = sum(v for v, _ in terms)
    out["estimate"] = est
    if var <= 0:
        return out
    se = math.sqrt(var)
    df = float(var**2 / sum(v * v / n1 for v, n1 in terms if v > 0))
    half = t_quantile(1 - alpha / 2, df) * se
    out.update(se=se, df=df, lo=est - half, hi=est + half,
               p=float(min(1.0, 2.0 * t_sf(abs(est) / se, df))))
    return out


def welch_difference(a: dict[str, float], b: dict[str, float], margin: float,
                     alpha: float = 0.05) -> dict[str, float]:
    """The difference ``a - b`` of two independent Welch estimates (`stratified_welch` results,
    e.g. one contrast at two budgets): SE² = SE_a² + SE_b², Welch-Satterthwaite df from the two
    results' df, its two-sided ``(1 - alpha)`` t-CI, p of H0: 0 and the TOST p within
    ``±margin``. NaNs unless both have a finite estimate, SE and df."""
    keys = ("estimate", "lo", "hi", "p", "p_tost", "se", "df")
    if not all(math.isfinite(w.get(k, math.nan)) for w in (a, b) for k in ("estimate", "se",
                                                                           "df")):
        return dict.fromkeys(keys, math.nan)
    d = a["estimate"] - b["estimate"]
    va, vb = a["se"] ** 2, b["se"] ** 2
    se = math.sqrt(va + vb)
    df = (va + vb) ** 2 / (va**2 / a["df"] + vb**2 / b["df"])
    half = t_quantile(1 - alpha / 2, df) * se
    return {"estimate": d, "lo": d - half, "hi": d + half,
            "p": min(1.0, 2 * t_sf(abs(d) / se, df)), "p_tost": tost_p(d, se, df, margin),
            "se": se, "df": df}


def tost_p(estimate: float, se: float, df: float, margin: float) -> float:
    """Two one-sided tests of equivalence within ``±margin``: the larger one-sided p-value of
    H0: diff <= -margin and H0: diff >= +margin (NaN without an SE)."""
    if not (math.isfinite(estimate) and math.isfinite(se) and se > 0 and df > 0):
        return math.nan
    return max(t_sf((estimate + margin) / se, df), t_sf((margin - estimate) / se, df))


def holm(pvalues: Sequence[float]) -> list[float]:
    """Holm's step-down adjusted p-values (NaNs stay NaN and do not count in the family)."""
    p = np.asarray(pvalues, dtype=np.float64)
    out = np.full(p.shape, math.nan)
    idx = [i for i in np.argsort(p, kind="stable") if math.isfinite(p[i])]
    m, running = len(idx), 0.0
    for rank, i in enumerate(idx):
        running = max(running, min(1.0, (m - rank) * p[i]))
        out[i] = running
    return out.tolist()
