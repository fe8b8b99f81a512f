"""drop_metrics on synthetic traces and on sources that lack some signals; bounce end to end."""
import dataclasses
import math

import numpy as np
import pytest

from sim_plant.metrics import METRIC_KEYS, double_bump_duration, drop_metrics
from sim_plant.offline import run_drop
from sim_plant.rig import load_rig

RIG = load_rig()
T = np.arange(0, 1.0, 1e-3)


def test_first_peak_window_is_one_upper_period():
    ti, fq = 0.3, 5.0
    a = np.zeros_like(T)
    a[(T > 0.35) & (T < 0.36)] = -40.0     # inside [ti, ti + 1/fq]: counts (absolute value)
    a[(T > 0.55)] = 100.0                   # after the window: ignored
    stroke = np.where(T >= ti, 0.01, 0.0)
    m = drop_metrics(T, a, stroke, f_q=fq, h=0.4, impact_time=ti)
    assert m["first_peak_mq_mps2"] == 40.0
    assert set(m) == set(METRIC_KEYS)


def test_impact_from_stroke_only_and_missing_signals_are_none():
    stroke = np.where(T >= 0.2855, 0.02, 0.0)
    m = drop_metrics(T, np.zeros_like(T), stroke, f_q=7.5, h=0.4)
    assert m["impact_time_s"] == pytest.approx(0.286)
    for k in ("bounce", "energy_residual_J", "impact_speed_mps", "peak_suspension_force_N",
              "double_bump_s"):
        assert m[k] is None, k


def test_no_impact():
    m = drop_metrics(T, np.zeros_like(T), np.zeros_like(T), np.zeros_like(T), f_q=7.5, h=0.4)
    assert m["impact_time_s"] is None and m["first_peak_mq_mps2"] is None


def test_impact_time_extrapolated_from_tyre_force():
    tc = 0.28557
    force = np.where(T > tc, 2.5e5 * 2.8 * (T - tc), 0.0)
    m = drop_metrics(T, np.zeros_like(T), np.zeros_like(T), force, f_q=7.5, h=0.4)
    assert m["impact_time_s"] == pytest.approx(tc, abs=1e-6)


def test_bounce_from_tyre_trace():
    force = np.where((T > 0.3) & ~((T > 0.5) & (T < 0.52)), 1000.0, 0.0)
    m = drop_metrics(T, np.zeros_like(T), np.zeros_like(T), force, f_q=7.5, h=0.4)
    assert m["bounce"] is True
    force2 = np.where(T > 0.3, 1000.0, 0.0)
    assert drop_metrics(T, np.zeros_like(T), np.zeros_like(T), force2, f_q=7.5,
                        h=0.4)["bounce"] is False


def test_double_bump_duration_on_a_synthetic_pulse():
    ti = 0.1
    bump = lambda t0, w, a: a * np.exp(-((T - t0) / w) ** 2)  # noqa: E731
    f = bump(0.13, 0.012, 5000) + bump(0.18, 0.015, 3500) + 900.0 * (T > ti)
    d = double_bump_duration(T, f, ti)
    # Analytic half-maximum crossing after the second bump (solved numerically on a fine grid).
    tf = np.linspace(0.18, 0.3, 120001)
    ff = (5000 * np.exp(-((tf - 0.13) / 0.012) ** 2) + 3500 * np.exp(-((tf - 0.18) / 0.015) ** 2)
          + 900.0)
    expect = tf[np.argmax(ff < 0.5 * f.max())] - ti
    assert d == pytest.approx(expect, abs=2e-4)
    # A single bump: the second one is below half maximum and does not extend the pulse.
    g = bump(0.13, 0.012, 5000) + bump(0.18, 0.015, 1000)
    assert double_bump_duration(T, g, ti) < 0.05


def test_bounce_end_to_end_both_integrators():
    # Very light compression damping and a stiff spring: the rig rebounds off the tyre.
    bouncy = dataclasses.replace(RIG, xi_compression=0.05, xi_extension=0.05)
    a = run_drop(bouncy, 0.4, integrator="rk4", duration=0.8)
    b = run_drop(bouncy, 0.4, integrator="rk23", duration=0.8)
    assert a.metrics["bounce"] is True and b.metrics["bounce"] is True
    assert not run_drop(RIG, 0.4, duration=0.8).metrics["bounce"]
    assert a.metrics["impact_time_s"] == pytest.approx(math.sqrt(0.8 / RIG.g), abs=1e-4)


def test_trace_length_mismatch_is_an_error():
    with pytest.raises(ValueError, match="equal length"):
        drop_metrics(T, T[:-1], T, f_q=7.5, h=0.4)
