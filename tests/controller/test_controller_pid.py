"""The paper's PID (eq. 8): Tustin discretisation against scipy, limits, anti-windup, reset, start."""
import math

import numpy as np
import pytest
from scipy import signal

from controller.pid import PID


def _tf(kp, ti, td, a):
    """Continuous H(p) = Kp (1 + 1/(Ti p) + Td p/(a Td p + 1)) as num/den (descending powers)."""
    # common denominator Ti p (a Td p + 1)
    num = kp * np.polyadd(np.polyadd(np.polymul([ti, 0.0], [a * td, 1.0]), [a * td, 1.0]),
                          np.polymul([ti, 0.0], [td, 0.0]))
    den = np.polymul([ti, 0.0], [a * td, 1.0])
    return num, den


def _run(pid, e, T):
    return np.array([pid.step(float(x), T) for x in e])


@pytest.mark.parametrize("kp,ti,td,a", [(2.0, 0.05, 0.01, 0.1), (80.0, 0.1, 0.0, 0.1),
                                        (160.0, 0.1, 0.04, 0.1), (1.0, 0.5, 0.2, 0.25)])
@pytest.mark.parametrize("kind", ["step", "sine"])
def test_matches_scipy_bilinear_discretisation(kp, ti, td, a, kind):
    T = 1e-3
    n = 800
    t = np.arange(n) * T
    e = np.ones(n) if kind == "step" else np.sin(2 * np.pi * 7.5 * t) + 0.3 * np.sin(2 * np.pi * 60 * t)
    if td == 0.0:
        num, den = [kp * ti, kp], [ti, 0.0]
    else:
        num, den = _tf(kp, ti, td, a)
    numd, dend, _ = signal.cont2discrete((num, den), T, method="bilinear")
    _, yd = signal.dlsim((np.squeeze(numd), dend, T), e)
    pid = PID(kp, ti, td, a)
    pid.start(0.0, 0.0)  # zero initial conditions, as dlsim
    y = _run(pid, e, T)
    assert np.max(np.abs(y - yd[:, 0])) <= 1e-9 * max(1.0, np.max(np.abs(yd)))


def test_tustin_tracks_the_continuous_step_response():
    # the discretisation is close to the analytic continuous response at 1 kHz
    kp, ti, td, a, T = 3.0, 0.05, 0.02, 0.1, 1e-3
    n = 300
    t = np.arange(n) * T
    pid = PID(kp, ti, td, a)
    pid.start(0.0, 0.0)
    y = _run(pid, np.ones(n), T)
    # analytic: Kp (1 + t/Ti + exp(-t/(a Td))/a) for t > 0
    ya = kp * (1 + t / ti + np.exp(-t / (a * td)) / a)
    assert np.max(np.abs(y[5:] - ya[5:])) < 0.02 * np.max(np.abs(ya))


def test_proportional_only_and_no_integral_with_infinite_ti():
    pid = PID(4.0)
    assert [pid.step(x, 1e-3) for x in (0.5, -1.0, 2.0)] == [2.0, -4.0, 8.0]


def test_output_limits_hold():
    pid = PID(10.0, 0.01, u_min=-3.0, u_max=5.0)
    out = [pid.step(1.0, 1e-3) for _ in range(100)]
    assert max(out) == 5.0
    out = [pid.step(-1.0, 1e-3) for _ in range(400)]
    assert min(out) == -3.0


def _recovery_steps(pid, n_sat=500):
    for _ in range(n_sat):
        pid.step(1.0, 1e-3)  # far into the upper limit
    for k in range(2000):
        if pid.step(-0.2, 1e-3) < 1.0:
            return k
    return 2000


def test_anti_windup_recovers_at_once_after_saturation():
    k_aw = _recovery_steps(PID(1.0, 0.01, u_min=-1.0, u_max=1.0))
    # a plain integrator (no limit on it) winds up: integral ~ 0.5 s * 1/Ti = 50 to unwind
    naive = {"i": 0.0}

    def naive_step(e):
        naive["i"] += 1e-3 / 0.01 * e
        return min(1.0, max(-1.0, e + naive["i"]))

    for _ in range(500):
        naive_step(1.0)
    k_naive = next(k for k in range(100000) if naive_step(-0.2) < 1.0)
    assert k_aw <= 2
    assert k_naive > 100 * max(k_aw, 1)


def test_moving_limits_are_respected_and_do_not_wind_up():
    pid = PID(2.0, 0.02)
    for k in range(300):
        hi = 0.5 + 0.4 * math.sin(k / 20.0)
        u = pid.step(1.0, 1e-3, 0.0, hi)
        assert 0.0 <= u <= hi
    assert pid.integ <= 1.0


def test_reset_restores_initial_behaviour():
    pid = PID(2.0, 0.05, 0.01, 0.1, -10, 10)
    first = [pid.step(x, 1e-3) for x in (1.0, 0.3, -0.2, 0.7)]
    pid.reset()
    again = [pid.step(x, 1e-3) for x in (1.0, 0.3, -0.2, 0.7)]
    assert first == again


def test_bumpless_start_gives_the_requested_first_output_and_no_derivative_kick():
    pid = PID(50.0, 0.1, 0.02, 0.1)
    pid.start(3.0, 0.0)
    u0 = pid.step(3.0, 1e-3)
    assert abs(u0 - 50.0 * 1e-3 / 0.1 * 3.0) < 1e-9  # only the integral increment moves it
    # without the bumpless start the first output carries Kp e and the derivative kick
    raw = PID(50.0, 0.1, 0.02, 0.1)
    raw.start(0.0, 0.0)
    assert abs(raw.step(3.0, 1e-3)) > 100.0


@pytest.mark.parametrize("kw,key", [({"kp": float("nan")}, "kp"), ({"kp": 1, "ti": 0.0}, "ti"),
                                    ({"kp": 1, "td": -1.0}, "td"),
                                    ({"kp": 1, "td": 0.1, "a": 0.0}, "a")])
def test_bad_parameters_name_the_parameter(kw, key):
    with pytest.raises(ValueError, match=f"pid.{key}"):
        PID(**kw)


def test_bad_period_rejected():
    with pytest.raises(ValueError, match="period"):
        PID(1.0).step(1.0, 0.0)
