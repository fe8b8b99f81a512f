"""Offline closed loop: integrators agree, control callback timing and ZOH, sensors."""
import math

import numpy as np
import pytest

from sim_plant.offline import run_drop
from sim_plant.rig import load_rig
from sim_plant.sensors import SensorSuite
from sim_plant.valve import ActuatorCommand

RIG = load_rig()


def _valve_law(t, reading, truth):
    # A crude semi-active law: close the valve for a while after the stroke becomes positive.
    if reading.stroke > 0.005 and t < 0.36:
        return ActuatorCommand(current_mA=35.0, enable=True)
    return ActuatorCommand()


def _active_law(t, reading, truth):
    # Skyhook-like force from the true state (sim only): oppose the sprung mass's speed.
    return ActuatorCommand(force_N=-800.0 * truth.x[4] if truth.contact else 0.0, enable=True)


@pytest.mark.parametrize("actuator,control", [
    ("passive", None),
    ("semi-active", _valve_law),
    ("active", _active_law),
])
def test_rk23_and_rk4_agree_on_first_peak(actuator, control):
    kw = dict(actuator=actuator, control=control, sensors=SensorSuite(RIG, perfect=True))
    a = run_drop(RIG, 0.4, integrator="rk4", rate_hz=1000, substeps=10, **kw).metrics
    kw["sensors"] = SensorSuite(RIG, perfect=True)
    b = run_drop(RIG, 0.4, integrator="rk23", **kw).metrics
    assert a["first_peak_mq_mps2"] == pytest.approx(b["first_peak_mq_mps2"], rel=5e-3)
    assert a["max_stroke_m"] == pytest.approx(b["max_stroke_m"], rel=5e-3)
    assert a["impact_time_s"] == pytest.approx(b["impact_time_s"], abs=1e-5)
    assert a["bounce"] == b["bounce"]
    for m in (a, b):
        assert m["energy_residual_J"] < 1e-3 * RIG.m_total * RIG.g * 0.4


def test_control_changes_the_result():
    passive = run_drop(RIG, 0.4, actuator="semi-active").metrics
    closed = run_drop(RIG, 0.4, actuator="semi-active", control=_valve_law).metrics
    assert closed["max_stroke_m"] < passive["max_stroke_m"] - 0.01


def test_control_called_at_rate_with_zoh():
    calls = []

    def ctl(t, reading, truth):
        calls.append((t, truth.t, truth.i_eff_mA))
        # Alternate the command every tick: the plant must apply each for exactly one tick.
        return ActuatorCommand(current_mA=30.0 if len(calls) % 2 else 10.0, enable=True)

    r = run_drop(RIG, 0.4, actuator="semi-active", control=ctl, rate_hz=500, duration=0.1)
    t = np.array([c[0] for c in calls])
    assert len(calls) == 51 and np.allclose(np.diff(t), 1 / 500)
    assert [c[0] for c in calls] == [c[1] for c in calls]  # the truth is stamped with the tick
    assert np.allclose(t, np.arange(51) / 500, rtol=0, atol=1e-15)
    # The command of tick k is what the valve acts on during tick k (seen at tick k+1).
    half = RIG.valve.hysteresis_mA / 2
    assert calls[1][2] == pytest.approx(30.0 - half) and calls[2][2] == pytest.approx(10.0 + half)
    assert np.array_equal(r.traces["current_mA"][:4], [30.0, 10.0, 30.0, 10.0])


def test_sensor_readings_in_free_fall_and_reproducible():
    seen = []
    ctl = lambda t, rd, tr: (seen.append(rd), ActuatorCommand())[1]  # noqa: E731
    run_drop(RIG, 0.4, control=ctl, duration=0.2, sensors=SensorSuite(RIG, seed=3))
    acc = np.array([[r.acc_mq, r.acc_ms, r.acc_mns] for r in seen[1:]])
    spec = RIG.sensors.accelerometer
    sigma = spec.noise_density * math.sqrt(RIG.sensors.sample_rate_hz / 2)
    # Free fall: specific force 0 (+ bias, noise), never +g.
    assert abs(acc.mean() - spec.bias) < 4 * sigma / math.sqrt(acc.size) + spec.resolution
    assert np.all(np.abs(acc) < 0.5)
    again = []
    ctl2 = lambda t, rd, tr: (again.append(rd), ActuatorCommand())[1]  # noqa: E731
    run_drop(RIG, 0.4, control=ctl2, duration=0.2, sensors=SensorSuite(RIG, seed=3))
    assert again == seen


def test_tare_samples_built_once_per_process_are_a_fresh_build():
    """The seeded tare of bench.offline is cached: equal to building it again, a new list each
    call (a caller may mutate it), and keyed on everything it depends on."""
    from bench import offline as bo
    a = bo.tare_samples(RIG, 0.4)
    b = bo.tare_samples(RIG, 0.4)
    assert a == b == bo._tare_samples(RIG, 0.4, 200, 12345, False) and a is not b
    b.clear()
    assert bo.tare_samples(RIG, 0.4) == a and len(a) == 200
    assert bo.tare_samples(RIG, 0.4, seed=1) != a and bo.tare_samples(RIG, 0.4, perfect=True) != a


def test_traces_and_metrics_shape():
    r = run_drop(RIG, 0.4, duration=0.6)
    assert len(r.traces["t"]) == 601 and r.traces["t"][-1] == pytest.approx(0.6)
    assert r.traces["contact"].dtype == bool
    assert r.metrics["impact_time_s"] == pytest.approx(math.sqrt(0.8 / RIG.g), abs=1e-4)


def test_bad_arguments():
    with pytest.raises(ValueError, match="integrator"):
        run_drop(RIG, 0.4, integrator="euler")
    with pytest.raises(ValueError, match="drop_height"):
        run_drop(RIG, -0.1)


@pytest.mark.parametrize("name,act,cfg,sub,model,delay", [
    ("pid-mq", "semi-active", None, 2, "linear", 0.0),
    ("pid-mq", "semi-active", {"pid-mq": {"kp": 2.0}}, 10, "linear", 0.0),
    ("smc", "active", None, 2, "linear", 0.0),
    ("passive", "semi-active", None, 2, "linear", 0.0),
    ("smc", "semi-active", None, 2, "nonlinear", 0.0),
    # a command that takes over within its tick: substep 3 of 10, 1 of 2, 1 of 10
    ("pid-mq", "semi-active", None, 10, "linear", 0.00035),
    ("smc", "active", None, 2, "linear", 0.0006),
    ("smc", "semi-active", None, 10, "nonlinear", 0.00015),
])
def test_fast_loop_is_the_truth_loop_bit_for_bit(name, act, cfg, sub, model, delay):
    """A control carrying `step_values` (make_control without ideal_state) runs in run_drop's
    compiled-tick loop; wrapped in a plain callback it runs the Truth / SensorReading loop: every
    trace, command, internals value, metric and the plant's and the sensors' end state agree
    (with a command delay too: the fast loop's split ticks against Plant.step's)."""
    from bench.offline import make_control
    from sim_plant import offline

    runs = []
    for fast in (True, False):
        log, cmds, plants, sens = [], [], [], SensorSuite(RIG, seed=3)
        ctl = make_control(name, act, RIG, config=cfg, drop_height=0.4, log=log)
        sv = ctl.step_values

        def values(*a):
            c = sv(*a)
            cmds.append((c.current_mA, c.force_N, c.enable))
            return c

        def wrapped(t, rd, tr):
            c = ctl(t, rd, tr)
            cmds.append((c.current_mA, c.force_N, c.enable))
            return c
        if fast:
            wrapped.step_values = values
        real = offline.Plant

        def plant(*a, **k):
            plants.append(real(*a, **k))
            return plants[-1]
        offline.Plant = plant
        try:
            res = run_drop(RIG, 0.4, model=model, control=wrapped, actuator=act, substeps=sub,
                           sensors=sens, command_delay_s=delay)
        finally:
            offline.Plant = real
        p = plants[0]
        runs.append((res, cmds, repr(log), repr(sorted(res.metrics.items())), p.x, p.t, p.i_eff, p.u,
                     p.valve.i_eff, repr(p.truth), sens._next, sens._noise))
    (a, *ra), (b, *rb) = runs
    for k in a.traces:
        assert a.traces[k].dtype == b.traces[k].dtype
        assert np.array_equal(a.traces[k], b.traces[k], equal_nan=True), k
    assert ra == rb


def test_a_delayed_command_acts_from_its_substep():
    from bench.offline import make_control
    runs = {d: run_drop(RIG, 0.4, actuator="semi-active", control=make_control(
        "smc", "semi-active", RIG, drop_height=0.4), command_delay_s=d)
        for d in (0.0, 0.00005, 0.0001, 0.0005)}
    # under one substep (0.1 ms of 1 ms / 10): the tick's start, as 0
    a, b = runs[0.0].traces, runs[0.00005].traces
    assert all(np.array_equal(a[k], b[k]) for k in a)
    # later: the same drop until the law's first command matters, then apart, and the later the
    # command the further (the valve's force, hence ms's acceleration, lags)
    d1 = np.abs(runs[0.0001].traces["acc_ms"] - a["acc_ms"]).max()
    d5 = np.abs(runs[0.0005].traces["acc_ms"] - a["acc_ms"]).max()
    assert 0 < d1 < d5
    for bad in (-1e-4, 0.001, 0.002):
        with pytest.raises(ValueError, match="command_delay_s"):
            run_drop(RIG, 0.4, command_delay_s=bad)
    with pytest.raises(ValueError, match="rk4"):
        run_drop(RIG, 0.4, integrator="rk23", command_delay_s=1e-4)


def test_fast_loop_passive_without_control():
    res = run_drop(RIG, 0.4, actuator="semi-active", substeps=2)
    ref = run_drop(RIG, 0.4, actuator="semi-active", substeps=2,
                   control=lambda t, rd, tr: ActuatorCommand())
    for k in res.traces:
        assert np.array_equal(res.traces[k], ref.traces[k]), k
    assert repr(res.metrics) == repr(ref.metrics)
