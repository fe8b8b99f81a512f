"""Nonlinear (multibody) model: linear limit, tyre table, damper law properties."""
import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from sim_plant.models import NonlinearDamperTyre, load_tire_table
from sim_plant.offline import run_drop
from sim_plant.rig import RigError, default_rig_path, load_rig
from sim_plant.sensors import SensorSuite

RIG = load_rig()


def _rig_with(tmp_path, nonlinear=None, table=None):
    doc = yaml.safe_load(default_rig_path().read_text())
    if nonlinear:
        doc["nonlinear"].update(nonlinear)
    if table is not None:
        (tmp_path / "tyre.csv").write_text(table)
        doc["nonlinear"]["tire_table"] = "tyre.csv"
    p = tmp_path / "rig.yaml"
    p.write_text(yaml.safe_dump(doc))
    return load_rig(p)


def _linear_table(kp, pressures=(1.0, 3.0)):
    rows = ["deflection_m," + ",".join(str(p) for p in pressures)]
    for d in np.linspace(0.0, 0.2, 5):
        rows.append(f"{d}," + ",".join(str(kp * d) for _ in pressures))
    return "\n".join(rows) + "\n"


def _linear_limit(tmp_path):
    return _rig_with(tmp_path, table=_linear_table(RIG.kp), nonlinear={
        "c_low_compression": RIG.cs_compression, "c_low_extension": RIG.cs_extension,
        "k_high_compression": 0.0, "k_high_extension": 0.0, "blowoff_force": 0.0,
        "friction_N": 0.0, "position_gain": 0.0})


@pytest.mark.parametrize("actuator", ["passive", "semi-active"])
def test_linear_limit_reproduces_the_linear_model(tmp_path, actuator):
    rig = _linear_limit(tmp_path)
    kw = dict(actuator=actuator, duration=1.0, sensors=SensorSuite(rig, perfect=True))
    lin = run_drop(rig, 0.4, model="linear", **kw)
    kw["sensors"] = SensorSuite(rig, perfect=True)
    nl = run_drop(rig, 0.4, model="nonlinear", **kw)
    for key in ("acc_mq", "stroke", "suspension_force", "tyre_force"):
        a, b = lin.traces[key], nl.traces[key]
        assert np.max(np.abs(a - b)) <= 1e-9 * max(1.0, np.max(np.abs(a))), key
    for key, val in lin.metrics.items():
        if isinstance(val, float) and key != "energy_residual_J":
            assert nl.metrics[key] == pytest.approx(val, rel=1e-9), key
        elif key != "energy_residual_J":
            assert nl.metrics[key] == val, key


def test_default_nonlinear_differs_but_lands():
    lin = run_drop(RIG, 0.4, model="linear", duration=1.0).metrics
    nl = run_drop(RIG, 0.4, model="nonlinear", duration=1.0).metrics
    # The paper: same shapes and levels, the multibody peaks somewhat higher.
    assert nl["first_peak_mq_mps2"] > lin["first_peak_mq_mps2"]
    assert nl["first_peak_mq_mps2"] < 1.3 * lin["first_peak_mq_mps2"]
    assert not nl["bounce"] and nl["max_stroke_m"] < RIG.stroke_max
    assert nl["energy_residual_J"] < 1e-3 * RIG.m_total * RIG.g * 0.4


def test_tyre_table_interpolates_between_pressures(tmp_path):
    table = ("deflection_m,1.0,3.0\n0,0,0\n0.01,1000,3000\n0.02,2500,6500\n")
    rig = _rig_with(tmp_path, table=table, nonlinear={"tire_pressure_bar": 1.5})
    el = NonlinearDamperTyre(rig)
    # 1.5 bar is a quarter of the way from 1 to 3 bar; 0.015 m halfway between nodes.
    assert el.tire(0.01) == pytest.approx(0.75 * 1000 + 0.25 * 3000)
    assert el.tire(0.015) == pytest.approx(0.5 * (1500.0 + 3500.0))
    assert el.tire(0.0) == 0.0 and el.tire(-0.01) == 0.0
    # Beyond the table: last segment's stiffness.
    assert el.tire(0.03) == pytest.approx(el.tire(0.02) + (el.tire(0.02) - el.tire(0.01)))
    # Energy is the integral of the force.
    d = np.linspace(0, 0.03, 3001)
    f = np.array([el.tire(x) for x in d])
    assert el.tire_energy(0.03) == pytest.approx(np.trapezoid(f, d), rel=1e-6)


@pytest.mark.parametrize("table,msg", [
    ("defl,1.0\n0,0\n0.01,100\n", "header must be deflection_m"),
    ("deflection_m,2.0\n0,0\n0.01,abc\n", "bad tyre table"),
    ("deflection_m,2.0\n0,0\n0.02,100\n0.01,200\n", "deflection must start at 0 and increase"),
    ("deflection_m,2.0\n0,0\n0.01,300\n0.02,200\n", "force must start at 0 and not decrease"),
])
def test_bad_tyre_tables(tmp_path, table, msg):
    p = tmp_path / "t.csv"
    p.write_text(table)
    with pytest.raises(RigError, match=msg) as e:
        load_tire_table(p)
    assert str(p) in str(e.value)


def test_pressure_outside_the_table(tmp_path):
    rig = _rig_with(tmp_path, nonlinear={"tire_pressure_bar": 9.0})
    with pytest.raises(RigError, match="nonlinear.tire_pressure_bar: 9 outside"):
        NonlinearDamperTyre(rig)


@settings(max_examples=200, deadline=None)
@given(st.floats(-5, 5), st.floats(-5, 5), st.floats(0.0, 0.3))
def test_damper_is_dissipative_and_monotone(v1, v2, s):
    el = NonlinearDamperTyre(RIG)
    f1, f2 = el.damper(s, v1), el.damper(s, v2)
    assert f1 * v1 >= 0.0
    if v1 < v2:
        assert f1 <= f2 + 1e-9


def test_blowoff_caps_the_force_continuously(tmp_path):
    rig = _rig_with(tmp_path, nonlinear={"blowoff_force": 3000.0, "blowoff_slope": 100.0,
                                         "friction_N": 0.0})
    el = NonlinearDamperTyre(rig)
    v = np.linspace(0.0, 6.0, 6001)
    f = np.array([el.damper(0.0, x) for x in v])
    assert np.max(np.diff(f)) < 20.0  # continuous on a 1 mm/s grid
    a = el.abo_c
    assert el.damper(0.0, a) == pytest.approx(3000.0)
    assert el.damper(0.0, a + 1.0) == pytest.approx(3100.0)


def test_position_term_raises_damping_with_stroke(tmp_path):
    rig = _rig_with(tmp_path, nonlinear={"position_gain": 2.0, "friction_N": 0.0})
    el = NonlinearDamperTyre(rig)
    assert el.damper(0.2, 1.0) == pytest.approx(1.4 * el.damper(0.0, 1.0))
