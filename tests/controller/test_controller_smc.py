"""Sliding mode controller: desired trajectory design, sliding on a model, limits, reset."""
import math

import numpy as np
import pytest

from controller.model import PlantModel
from controller.smc import SlidingMode, design_trajectory

MODEL = PlantModel(mq=20.0, ms=80.0, mns=15.0, kq=20.0 * (2 * math.pi * 7.5) ** 2, cq=56.5,
                   ks=16000.0, cs_compression=1357.6, cs_extension=2036.4, kp=250000.0,
                   stroke_max=0.3)


@pytest.mark.parametrize("v0,a0,travel,ramp", [(-2.8, -9.81, 0.26, 0.09), (-2.8, 0.0, 0.2, 0.03),
                                               (-3.9, -2.0, 0.28, 0.05), (-1.0, 5.0, 0.1, 0.2)])
def test_trajectory_travels_the_budget_and_ends_at_rest(v0, a0, travel, ramp):
    ac, ts = design_trajectory(v0, a0, travel, ramp)
    smc = SlidingMode(MODEL, ramp_s=ramp, travel_m=travel)
    smc.start(1.0, v0, a0)
    x_end, v_end, a_end = smc.desired(ts + 1.0)
    assert abs((1.0 - x_end) - travel) < 1e-6
    assert v_end == 0.0 and a_end == 0.0
    # continuous position and speed, acceleration ramped from a0 (no step at impact)
    taus = np.linspace(0.0, ts, 2001)
    prof = np.array([smc.desired(t) for t in taus])
    assert np.max(np.abs(np.diff(prof[:, 0]))) < 0.01 and np.max(np.abs(np.diff(prof[:, 1]))) < 0.05
    assert abs(prof[1, 2] - a0) < abs(ac - a0) * 0.01
    # consistency: the speed is the derivative of the position
    dx = np.gradient(prof[:, 0], taus)
    assert np.max(np.abs(dx[1:-1] - prof[1:-1, 1])) < 1e-3 * abs(v0) + 1e-3


def test_trajectory_uses_more_deceleration_for_less_travel():
    a_long, _ = design_trajectory(-2.8, -9.81, 0.28, 0.05)
    a_short, _ = design_trajectory(-2.8, -9.81, 0.15, 0.05)
    assert a_short > a_long > 2.8 ** 2 / (2 * 0.28)


def _simulate_ms_on_model(smc, n=300, T=1e-3, disturbance=0.0):
    """ms alone with mq on its spring, the suspension replaced by the law's model terms: the
    plant is the f5 model itself plus a force disturbance; checks the sliding behaviour."""
    m = MODEL
    x = [0.0, 0.0, 0.0, -2.8, -2.8, -2.8]
    smc.start(0.0, -2.8, -m.g)
    err = []
    for k in range(n):
        tau = k * T
        stroke, vrel = 0.0, 0.0
        u = smc.step(tau, tuple(x), stroke, vrel)
        fq = m.kq * (x[0] - x[1]) + m.cq * (x[3] - x[4])  # upper spring+damper force on ms, up
        a_s = (fq + u + disturbance) / m.ms - m.g
        a_q = -fq / m.mq - m.g
        x[3] += a_q * T
        x[4] += a_s * T
        x[0] += x[3] * T
        x[1] += x[4] * T
        err.append(x[1] - smc.x2d)
    return np.array(err)


def test_tracks_the_desired_trajectory_on_its_model():
    smc = SlidingMode(MODEL, lam=50.0, k=10.0, phi=0.1, ramp_s=0.09, travel_m=0.26)
    err = _simulate_ms_on_model(smc)
    # the first samples carry the one-step lag of the explicit simulation (v T = 2.8 mm)
    assert np.max(np.abs(err)) < 3e-3
    assert np.max(np.abs(err[200:])) < 1e-4  # converged on the sliding surface


def test_reaching_term_rejects_a_constant_disturbance():
    e_k0 = _simulate_ms_on_model(SlidingMode(MODEL, lam=20.0, k=0.0, phi=0.1), disturbance=-800.0)
    e_k = _simulate_ms_on_model(SlidingMode(MODEL, lam=20.0, k=30.0, phi=0.05), disturbance=-800.0)
    # with k = 0 the equivalent control alone is blind to the disturbance
    assert np.max(np.abs(e_k[-50:])) < 0.5 * np.max(np.abs(e_k0[-50:]))


def test_output_limits_and_boundary_layer():
    smc = SlidingMode(MODEL, u_min=-3000.0, u_max=3000.0)
    smc.start(0.0, -2.8, -9.81)
    x = (0.5, 0.5, 0.5, 5.0, 5.0, 5.0)  # far above the surface
    assert smc.step(0.01, x, 0.0, 0.0) == -3000.0
    assert smc.step(0.01, x, 0.0, 0.0, lo=-100.0, hi=50.0) == -100.0
    # inside the boundary layer the switching term is linear in s (no chattering sign jump)
    smc2 = SlidingMode(MODEL, lam=10.0, k=10.0, phi=1.0, use_f5=False)
    smc2.start(0.0, -2.8, 0.0)
    xd, vd, ad = smc2.desired(0.02)
    u1 = smc2.step(0.02, (0, xd, 0, 0, vd + 0.01, 0), 0.0, 0.0)
    u2 = smc2.step(0.02, (0, xd, 0, 0, vd - 0.01, 0), 0.0, 0.0)
    assert abs((u1 + u2) / 2 - MODEL.ms * ad) < 1e-9
    assert abs(u1 - u2) < MODEL.ms * (10.0 * 0.02 + 10.0 * 0.02 / 1.0) + 1e-9


def test_reset_then_same_inputs_same_outputs():
    smc = SlidingMode(MODEL)
    e1 = _simulate_ms_on_model(smc, n=50)
    smc.reset()
    assert not smc.started
    e2 = _simulate_ms_on_model(smc, n=50)
    assert np.array_equal(e1, e2)


@pytest.mark.parametrize("kw,key", [({"lam": 0.0}, "lambda"), ({"phi": -1.0}, "phi"),
                                    ({"k": float("inf")}, "k"), ({"travel_m": 0.0}, "travel_m")])
def test_bad_parameters_name_the_key(kw, key):
    with pytest.raises(ValueError, match=f"smc.{key}"):
        SlidingMode(MODEL, **kw)
