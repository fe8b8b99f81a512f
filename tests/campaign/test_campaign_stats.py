"""Campaign statistics against hand computations on fixed numbers (independent arithmetic: the
t quantile from a table, the Welch p-value by integrating Student's density with Simpson)."""
import math
import warnings

import pytest

from bench.campaign.stats import bca_interval, describe, hedges_g, holm, t_interval, welch

A = [10.0, 12.0, 14.0, 16.0, 18.0]   # mean 14, squared deviations 16+4+0+4+16 = 40, var 10
B = [20.0, 21.0, 23.0, 26.0, 30.0]   # mean 24, squared deviations 16+9+1+4+36 = 66, var 16.5
T975_DF4 = 2.776445105               # Student t, 97.5 %, 4 degrees of freedom (table)


def _student_two_sided_p(t, df, upper=400.0, n=400_000):
    """2 * integral of Student's density from |t| to upper (the tail beyond is < 1e-15)."""
    c = math.gamma((df + 1) / 2) / (math.sqrt(df * math.pi) * math.gamma(df / 2))

    def pdf(x):
        return c * (1 + x * x / df) ** (-(df + 1) / 2)
    a = abs(t)
    h = (upper - a) / n
    s = pdf(a) + pdf(upper) + sum((4 if k % 2 else 2) * pdf(a + k * h) for k in range(1, n))
    return 2 * s * h / 3


def test_mean_sd_and_t_interval_by_hand():
    d = describe(A)
    assert d["n"] == 5 and d["mean"] == 14.0
    assert d["sd"] == pytest.approx(math.sqrt(10.0), rel=1e-12)
    half = T975_DF4 * math.sqrt(10.0) / math.sqrt(5)       # 3.92648...
    assert d["ci95_t"] == pytest.approx([14.0 - half, 14.0 + half], rel=1e-9)
    assert t_interval([3.0]) is None and describe([])["mean"] is None


def test_welch_by_hand():
    w = welch(A, B)
    se2 = 10.0 / 5 + 16.5 / 5                               # 5.3
    t = (14.0 - 24.0) / math.sqrt(se2)                      # -4.3437
    df = se2 ** 2 / ((10.0 / 5) ** 2 / 4 + (16.5 / 5) ** 2 / 4)  # 28.09 / 3.7225 = 7.546
    assert w["difference"] == -10.0
    assert w["t"] == pytest.approx(t, rel=1e-12)
    assert w["df"] == pytest.approx(df, rel=1e-12)
    assert w["p"] == pytest.approx(_student_two_sided_p(t, df), rel=1e-6)
    assert 0.001 < w["p"] < 0.01
    assert welch([1.0, 1.0], [2.0, 2.0])["p"] is None      # no spread: undefined, not NaN


def test_holm_by_hand():
    # sorted: 0.005*4 = 0.02, 0.01*3 = 0.03, 0.03*2 = 0.06, 0.04*1 = 0.04 -> 0.06 (monotone)
    assert holm([0.01, 0.04, 0.03, 0.005]) == pytest.approx([0.03, 0.06, 0.06, 0.02])
    assert holm([0.5, 0.6]) == [1.0, 1.0]                   # capped at 1
    assert holm([0.02, None, 0.04]) == pytest.approx([0.04, None, 0.04])  # None: not in family
    assert holm([]) == []


def test_hedges_g_by_hand():
    sp = math.sqrt((4 * 10.0 + 4 * 16.5) / 8)               # sqrt(13.25)
    j = 1 - 3 / (4 * 10 - 9)                                # 1 - 3/31
    assert hedges_g(A, B) == pytest.approx((14.0 - 24.0) / sp * j, rel=1e-12)
    assert hedges_g(B, A) == pytest.approx(-hedges_g(A, B))


def test_bca_interval_contains_the_mean_and_is_reproducible():
    x = [47.1, 46.2, 48.9, 45.5, 47.7, 46.8, 49.3, 46.0, 47.4, 48.1, 45.9, 47.0]
    ci = bca_interval(x)
    mean = sum(x) / len(x)
    assert ci[0] < mean < ci[1]
    assert bca_interval(x) == ci                            # the fixed seed
    assert bca_interval(x, seed=1) != ci                    # ... is what fixes it
    lo, hi = t_interval(x)
    assert abs(ci[0] - lo) < 0.5 * (hi - lo) and abs(ci[1] - hi) < 0.5 * (hi - lo)
    assert bca_interval([5.0, 5.0, 5.0]) is None


FLAT = [56.20186833803419] * 5  # identical drops; numpy's variance of them is 6e-29, not 0


def test_identical_values_have_no_spread():
    assert describe(FLAT)["sd"] == 0.0
    assert describe(FLAT)["ci95_t"] == pytest.approx([FLAT[0], FLAT[0]], rel=1e-15)
    w = welch([v - 12.0 for v in FLAT], FLAT)
    assert w["difference"] == pytest.approx(-12.0)
    assert (w["t"], w["df"], w["p"]) == (None, None, None)  # was t ~ -1e15
    assert hedges_g([v - 12.0 for v in FLAT], FLAT) is None


def test_welch_and_g_with_one_constant_group_by_hand():
    """One group without spread: the standard error is the other's alone, df = n_a - 1 = 4;
    g on the pooled SD. Defined, so kept, and no scipy warning on stderr."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # scipy's "Precision loss ... moment calculation"
        w = welch(A, FLAT)
        g = hedges_g(A, FLAT)
    diff = 14.0 - FLAT[0]
    t = diff / math.sqrt(10.0 / 5)
    assert w["difference"] == pytest.approx(diff, rel=1e-12)
    assert w["t"] == pytest.approx(t, rel=1e-12) and w["df"] == 4.0
    # df 4 in closed form (Abramowitz & Stegun 26.7.4): p = 1 - sin th (1 + cos^2 th / 2),
    # th = atan(|t| / 2); Simpson to 400 would miss the tail's 2e-10 of 7.5e-6
    th = math.atan(abs(t) / 2)
    assert w["p"] == pytest.approx(1 - math.sin(th) * (1 + math.cos(th) ** 2 / 2), rel=1e-6)
    sp = math.sqrt(4 * 10.0 / 8)
    assert g == pytest.approx(diff / sp * (1 - 3 / 31), rel=1e-12)
