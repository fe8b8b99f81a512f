"""State estimator: tare, integration from release, LVDT fusion."""
import math

import numpy as np
import pytest

from controller.estimator import StateEstimator
from controller.types import Measurement

G = 9.81
T = 1e-3


def _m(t, aq, as_, an, stroke, valid=True):
    return Measurement(t, aq, as_, an, 0.0, stroke, valid)


def test_tare_removes_the_accelerometer_biases_and_stroke_offset():
    est = StateEstimator(G)
    rng = np.random.default_rng(0)
    rest = [_m(0.0, G + 0.3 + 0.01 * rng.standard_normal(), G - 0.2, G + 0.05, 0.002)
            for _ in range(400)]
    assert est.tare(rest) == 400
    assert abs(est.bias_q - 0.3) < 3e-3 and abs(est.bias_s + 0.2) < 1e-12
    assert abs(est.stroke0 - 0.002) < 1e-12
    # free fall after release: biased readings integrate to the true free-fall trajectory
    est.release(0.0)
    for k in range(1, 287):
        est.step(_m(k * T, 0.3, -0.2, 0.05, 0.002), T)
    t = 286 * T
    x = est.x
    assert abs(x[1] + 0.5 * G * t * t) < 2e-3     # ms fell g t^2 / 2
    assert abs(x[4] + G * t) < 0.02
    assert abs(x[0] - x[1]) < 1e-4 and abs(x[2] - x[1]) < 1e-6  # tare noise only


def test_tare_with_no_valid_sample_is_an_error():
    with pytest.raises(ValueError, match="tare"):
        StateEstimator().tare([_m(0, G, G, G, 0.0, valid=False)])


def test_nothing_moves_before_release():
    est = StateEstimator(G)
    est.step(_m(0.0, 0.0, 0.0, 0.0, 0.1), T)
    assert est.x == (0.0,) * 6


def test_lvdt_fusion_corrects_a_biased_unsprung_accelerometer():
    # true motion: stroke s(t) = 0.1 (1 - cos(w t)); the mns accelerometer carries a 2 m/s^2
    # error the tare did not see. The double integral alone would drift 2 * t^2 / 2; the fusion
    # with the LVDT keeps stroke and v_rel right.
    est = StateEstimator(G, crossover_hz=30.0)
    est.release(0.0)
    w = 2 * math.pi * 5.0
    err_s = err_v = 0.0
    for k in range(1, 600):
        t = k * T
        s = 0.1 * (1 - math.cos(w * t))
        arel = 0.1 * w * w * math.cos(w * t)
        est.step(_m(t, G, G, G + arel + 2.0, s), T)
        if t > 0.2:
            err_s = max(err_s, abs(est.stroke - s))
            err_v = max(err_v, abs(est.v_rel - 0.1 * w * math.sin(w * t)))
    assert err_s < 2e-3
    assert err_v < 0.05
    # and the drift it corrects is large
    assert 0.5 * 2.0 * 0.6 ** 2 > 100 * err_s


def test_invalid_samples_hold_the_last_acceleration_without_lvdt_correction():
    est = StateEstimator(G)
    est.release(0.0)
    for k in range(1, 101):
        est.step(_m(k * T, 0.0, 0.0, 0.0, 0.0), T)
    v = est.x[4]
    for k in range(101, 111):
        est.step(_m(k * T, float("nan"), 5.0, 5.0, 99.0, valid=False), T)
    assert abs(est.x[4] - (v - 10 * T * G)) < 1e-9  # kept integrating free fall
    assert abs(est.stroke) < 1e-9                    # the 99 m "stroke" was ignored
