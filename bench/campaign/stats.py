"""The campaign statistics (scipy.stats), each a small function tested on fixed numbers.

- `describe(x)`: n, mean, SD (n - 1), the 95 % Student t interval of the mean, and the BCa
  bootstrap interval of the mean (`scipy.stats.bootstrap`, 9999 resamples, a fixed seed: the
  same data give the same interval on every machine and every run).
- `welch(a, b)`: Welch's unequal-variance t-test (`scipy.stats.ttest_ind_from_stats(...,
  equal_var=False)`, what `ttest_ind(equal_var=False)` computes, on the variances below),
  difference of means a - b and its Welch-Satterthwaite degrees of freedom.
- `holm(p)`: Holm's step-down adjusted p-values over a family (the comparisons of a report that
  have a p-value: m counts those).
- `hedges_g(a, b)`: Cohen's d on the pooled SD with Hedges' small-sample correction
  J = 1 - 3 / (4 (n_a + n_b) - 9).
Degenerate samples (n < 2, zero spread) give None where a figure is undefined, never a NaN.
Zero spread is identical values (offline drops without noise repeat bit for bit), whose variance
is exactly 0 here: numpy's comes out ~1e-28 from n = 5 (the mean is rounded), which made t and g
of two constant groups ~1e15 instead of undefined. With one group constant, Welch's t (on the
other group's variance alone, df = n - 1) and g (pooled SD) are defined and kept.
"""
from __future__ import annotations

import math

import numpy as np
from scipy import stats

BOOTSTRAP_SEED = 20240473  # fixed: reports are reproducible
BOOTSTRAP_RESAMPLES = 9999
LEVEL = 0.95


def _f(v) -> float | None:
    return None if v is None or not math.isfinite(float(v)) else float(v)


def identical(x) -> bool:
    """Every value the same: no spread (the report says so beside its comparisons)."""
    x = np.asarray(x, float)
    return x.size > 0 and float(np.ptp(x)) == 0.0


def _var(x: np.ndarray) -> float:
    """Sample variance (n - 1), exactly 0.0 for identical values."""
    return 0.0 if identical(x) else float(x.var(ddof=1))


def t_interval(x, level: float = LEVEL) -> list | None:
    x = np.asarray(x, float)
    n = x.size
    if n < 2:
        return None
    m, s = float(x.mean()), math.sqrt(_var(x))
    half = stats.t.ppf(0.5 + level / 2, n - 1) * s / math.sqrt(n)
    return [float(m - half), float(m + half)]


def bca_interval(x, level: float = LEVEL, seed: int = BOOTSTRAP_SEED,
                 n_resamples: int = BOOTSTRAP_RESAMPLES) -> list | None:
    x = np.asarray(x, float)
    if x.size < 3 or float(np.ptp(x)) == 0.0:
        return None  # BCa needs a jackknife spread
    res = stats.bootstrap((x,), np.mean, confidence_level=level, method="BCa",
                          n_resamples=n_resamples, rng=np.random.default_rng(seed))
    lo, hi = _f(res.confidence_interval.low), _f(res.confidence_interval.high)
    return None if lo is None or hi is None else [lo, hi]


def describe(x, seed: int = BOOTSTRAP_SEED) -> dict:
    x = np.asarray([v for v in x if v is not None], float)
    n = int(x.size)
    return {"n": n, "mean": float(x.mean()) if n else None,
            "sd": math.sqrt(_var(x)) if n >= 2 else None,
            "ci95_t": t_interval(x), "ci95_bca": bca_interval(x, seed=seed)}


def welch(a, b) -> dict:
    """a against b: {"difference", "t", "df", "p"} (None where undefined)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    out = {"difference": float(a.mean() - b.mean()) if a.size and b.size else None,
           "t": None, "df": None, "p": None}
    if a.size < 2 or b.size < 2:
        return out
    sa, sb = _var(a), _var(b)
    va, vb = sa / a.size, sb / b.size
    if va + vb == 0.0:
        return out  # no spread in either group: no standard error to test against
    # on the exact variances: ttest_ind recomputes them (rounding noise for a constant group)
    # and warns "precision loss" on stderr
    r = stats.ttest_ind_from_stats(float(a.mean()), math.sqrt(sa), a.size,
                                   float(b.mean()), math.sqrt(sb), b.size, equal_var=False)
    out["t"], out["p"] = _f(r.statistic), _f(r.pvalue)
    out["df"] = float((va + vb) ** 2 / (va ** 2 / (a.size - 1) + vb ** 2 / (b.size - 1)))
    return out


def holm(pvalues: list) -> list:
    """Holm-adjusted p-values, in the input order; None entries stay None (not in the family).
    Sorted ascending p_(1..m): adj_(i) = max_{j <= i} min(1, (m - j + 1) p_(j))."""
    idx = [i for i, p in enumerate(pvalues) if p is not None]
    m = len(idx)
    out: list = [None] * len(pvalues)
    running = 0.0
    for rank, i in enumerate(sorted(idx, key=lambda i: pvalues[i])):
        running = max(running, min(1.0, (m - rank) * pvalues[i]))
        out[i] = running
    return out


def hedges_g(a, b) -> float | None:
    a, b = np.asarray(a, float), np.asarray(b, float)
    na, nb = a.size, b.size
    if na < 2 or nb < 2:
        return None
    sp = math.sqrt(((na - 1) * _var(a) + (nb - 1) * _var(b)) / (na + nb - 2))
    if sp == 0.0:
        return None
    return float((a.mean() - b.mean()) / sp * (1.0 - 3.0 / (4.0 * (na + nb) - 9.0)))
