"""Servo valve and active actuator: fail-safe, steady-state law, dynamics, dissipativity."""
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sim_plant.models import System
from sim_plant.rig import load_rig
from sim_plant.stepper import Plant
from sim_plant.valve import ActuatorCommand, ServoValve, steady_force, y_steady

RIG = load_rig()
VP = RIG.valve


def test_steady_state_law():
    assert y_steady(VP, 0.0) == 0.0 and y_steady(VP, VP.i_deadband_mA) == 0.0
    mid = 0.5 * (VP.i_deadband_mA + VP.i_sat_mA)
    assert y_steady(VP, mid) == pytest.approx(0.5)
    assert y_steady(VP, VP.i_sat_mA) == 1.0 and y_steady(VP, VP.i_max_mA) == 1.0
    v = 2.8
    expect = VP.K * v * v * (1 / VP.area_min_m2 ** 2 - 1 / VP.area_open_m2 ** 2)
    assert steady_force(VP, VP.i_sat_mA, v) == pytest.approx(expect)
    assert steady_force(VP, VP.i_sat_mA, -v) == pytest.approx(-expect)


def test_valve_range_spans_the_nominal_passive_force():
    v = 2.8  # impact speed at 0.4 m
    nominal = RIG.cs_compression * v
    base = RIG.cs(VP.base_xi_compression) * v
    closed = base + steady_force(VP, VP.i_sat_mA, v)
    assert base < nominal < closed


@settings(max_examples=200, deadline=None)
@given(st.floats(0, 60), st.floats(-5, 5), st.floats(0, 60))
def test_steady_force_is_dissipative_and_monotone(i, v, j):
    f = steady_force(VP, i, v)
    assert f * v >= 0.0
    lo, hi = sorted((i, j))
    assert abs(steady_force(VP, lo, v)) <= abs(steady_force(VP, hi, v)) + 1e-9


def test_zero_current_and_disabled_leave_the_passive_damper():
    sv = ServoValve(VP)
    assert sv.command(ActuatorCommand(current_mA=30.0, enable=False)) == 0.0
    assert sv.command(ActuatorCommand(current_mA=0.0, enable=True)) == 0.0
    assert sv.command(ActuatorCommand(current_mA=float("nan"), enable=True)) == 0.0
    sys = System(RIG, actuator="semi-active")
    x = (0.0, -0.05, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0)  # compressing at 1 m/s, spool open
    out = sys.outputs(x, i_eff=0.0)
    assert out["valve_force"] == 0.0
    assert out["damper_force"] == pytest.approx(RIG.cs(VP.base_xi_compression) * 1.0)


def test_hysteresis_separates_rising_and_falling():
    sv = ServoValve(VP)
    up = [sv.command(ActuatorCommand(current_mA=i, enable=True)) for i in (5, 10, 20)]
    down = sv.command(ActuatorCommand(current_mA=19.8, enable=True))
    assert up[-1] == pytest.approx(20 - VP.hysteresis_mA / 2)
    assert down == up[-1]  # inside the play band: no change
    assert sv.command(ActuatorCommand(current_mA=10, enable=True)) == pytest.approx(
        10 + VP.hysteresis_mA / 2)
    assert sv.command(ActuatorCommand(current_mA=1e3, enable=True)) == pytest.approx(
        VP.i_max_mA - VP.hysteresis_mA / 2)


def test_spool_second_order_response():
    p = Plant(RIG, 0.4, actuator="semi-active", held=True)  # mechanics frozen, spool moves
    target = y_steady(VP, 22.0)
    ys = []
    for _ in range(200):
        p.step(1e-3, ActuatorCommand(current_mA=22.0 + VP.hysteresis_mA / 2, enable=True))
        ys.append(p.truth.spool)
    ys = np.array(ys)
    assert ys[-1] == pytest.approx(target, rel=1e-3)
    # Damped 2nd order: overshoot of exp(-pi z / sqrt(1 - z^2)), rise within a few 1/bandwidth.
    z = VP.damping
    over = math.exp(-math.pi * z / math.sqrt(1 - z * z))
    assert ys.max() / target - 1 == pytest.approx(over, abs=0.01)
    t90 = (np.argmax(ys >= 0.9 * target) + 1) * 1e-3
    assert 0.2 / VP.bandwidth_hz < t90 < 2.0 / VP.bandwidth_hz
    # Fail-safe: command lost -> spool back open.
    for _ in range(200):
        p.step(1e-3, ActuatorCommand())
    assert p.truth.spool < 1e-3


@settings(max_examples=60, deadline=None)
@given(st.floats(-3, 3), st.floats(0, 1), st.floats(0, 60))
def test_valve_force_never_injects_energy(v, y, i):
    sys = System(RIG, actuator="semi-active")
    x = (0.0, -0.05, 0.0, 0.0, -v, 0.0, y, 0.0, 0.0)
    d = sys.deriv(x, i, 0.0)
    out = sys.outputs(x, i)
    assert out["valve_force"] * out["v_rel"] >= 0.0
    assert d[8] >= 0.0  # dissipated power


def test_active_force_is_limited_and_failsafe():
    p = Plant(RIG, 0.4, actuator="active")
    p.step(1e-3, ActuatorCommand(force_N=1e6, enable=True))
    assert p.truth.active_force == RIG.active_force_max
    p.step(1e-3, ActuatorCommand(force_N=-1e6, enable=True))
    assert p.truth.active_force == -RIG.active_force_max
    p.step(1e-3, ActuatorCommand(force_N=500.0, enable=False))
    assert p.truth.active_force == 0.0


def test_closing_the_valve_stiffens_the_landing():
    def stroke_max(cmd):
        p = Plant(RIG, 0.4, actuator="semi-active")
        m = 0.0
        for _ in range(600):
            p.step(1e-3, cmd)
            m = max(m, p.truth.stroke)
        return m
    open_ = stroke_max(ActuatorCommand())
    closed = stroke_max(ActuatorCommand(current_mA=VP.i_sat_mA + 1, enable=True))
    assert closed < open_ - 0.02
