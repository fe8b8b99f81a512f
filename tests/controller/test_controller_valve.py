"""Valve inverse against sim_plant's valve (the truth), table inversion, semi-active clip, shaper."""
import math

import numpy as np
import pytest

from bench.offline import valve_params_from_rig
from controller.registry import default_table_path
from controller.semi_active import clip_active, clip_semi, semi_bounds
from controller.valve_inverse import (CurrentShaper, OrificeValve, TableValve, ValveModelError,
                                      ValveParams)
from sim_plant.rig import load_rig
from sim_plant.valve import ActuatorCommand, ServoValve, steady_force

RIG = load_rig()
VP = RIG.valve
SPEEDS = [0.05, 0.13, 0.4, 1.0, 1.7, 2.8, 3.9, -0.05, -0.6, -2.8]


def _targets(v, model):
    fc = model.f_closed(v)
    return [math.copysign(f * fc, v) for f in (0.003, 0.02, 0.1, 0.35, 0.7, 0.97)]


@pytest.mark.parametrize("kind", ["orifice", "table"])
def test_inverse_then_sim_plant_steady_state_within_2_percent(kind):
    p = valve_params_from_rig(RIG)
    model = OrificeValve(p) if kind == "orifice" else TableValve.from_csv(default_table_path(),
                                                                          i_max=p.i_max_mA)
    worst = 0.0
    for v in SPEEDS:
        for f in _targets(v, model):
            i, ok = model.current_for(f, v)
            assert ok
            f_true = steady_force(VP, i, v)  # the plant's law
            worst = max(worst, abs(f_true - f) / abs(f))
    assert worst < 0.02, worst


def test_forward_models_agree_with_sim_plant():
    p = valve_params_from_rig(RIG)
    orif = OrificeValve(p)
    table = TableValve.from_csv(default_table_path(), i_max=p.i_max_mA)
    for v in (0.07, 0.9, 2.8, -1.3):
        for i in (0.0, 3.9, 4.5, 10.0, 25.0, 39.0, 45.0):
            truth = steady_force(VP, i, v)
            assert abs(orif.force(i, v) - truth) <= 1e-9 * max(1.0, abs(truth))
            assert abs(table.force(i, v) - truth) <= 0.02 * abs(truth) + 0.5


def test_dead_band_is_jumped_and_zero_force_needs_no_current():
    m = OrificeValve(valve_params_from_rig(RIG))
    i, ok = m.current_for(1e-3, 1.0)
    assert ok and i > VP.i_deadband_mA
    assert m.current_for(0.0, 1.0) == (0.0, True)


def test_out_of_reach_targets_are_reported():
    m = OrificeValve(valve_params_from_rig(RIG))
    fc = m.f_closed(1.0)
    i, ok = m.current_for(1.5 * fc, 1.0)
    assert not ok and i <= VP.i_sat_mA + 1e-9
    assert m.current_for(-100.0, 1.0) == (0.0, False)  # cannot push against the motion
    # near v = 0 the inverse is regularised: finite current, flagged
    i, ok = m.current_for(5.0, 1e-6)
    assert math.isfinite(i) and 0.0 <= i <= VP.i_max_mA and not ok


def test_inverse_is_monotone_in_force():
    for model in (OrificeValve(valve_params_from_rig(RIG)),
                  TableValve.from_csv(default_table_path(), i_max=VP.i_max_mA)):
        fs = np.linspace(1.0, 0.99 * model.f_closed(2.0), 200)
        cur = [model.current_for(float(f), 2.0)[0] for f in fs]
        assert all(b >= a for a, b in zip(cur, cur[1:]))


def test_table_with_non_monotone_noise_is_inverted_on_its_envelope(tmp_path):
    p = tmp_path / "t.csv"
    p.write_text("current_mA,1,2\n0,0,0\n10,100,400\n20,90,380\n30,300,1200\n")
    t = TableValve.from_csv(p)
    cur = [t.current_for(f, 1.0)[0] for f in (50, 95, 100, 150, 299)]
    assert all(b >= a for a, b in zip(cur, cur[1:]))
    assert abs(t.current_for(100.0, 1.0)[0] - 10.0) < 1e-9


@pytest.mark.parametrize("text,msg", [
    ("current_mA,1,2\n0,0,0\n", "at least 2 rows"),
    ("current_mA,x,2\n0,0,0\n1,1,1\n", "row 1"),
    ("current_mA,1,2\n0,0,0\n1,1\n", "row 3: expected 3 fields"),
    ("current_mA,1,2\n0,0,0\n1,1,abc\n", "row 3: not a number"),
    ("current_mA,1,2\n5,0,0\n1,1,1\n", "strictly ascending"),
    ("current_mA,1,2\n0,0,0\n1,-1,1\n", "force must be finite and >= 0"),
])
def test_bad_tables_get_one_line_errors(tmp_path, text, msg):
    p = tmp_path / "bad.csv"
    p.write_text(text)
    with pytest.raises(ValveModelError, match=msg) as e:
        TableValve.from_csv(p)
    assert "\n" not in str(e.value) and str(p) in str(e.value)


def test_missing_table_file_is_named(tmp_path):
    with pytest.raises(ValveModelError, match="nope.csv"):
        TableValve.from_csv(tmp_path / "nope.csv")


def test_valve_params_from_mapping_names_the_key():
    d = {k: getattr(VP, k) for k in ("i_deadband_mA", "i_sat_mA", "i_max_mA", "hysteresis_mA",
                                     "piston_area_m2", "area_open_m2", "area_min_m2",
                                     "rho_kg_m3", "cd")}
    assert ValveParams.from_mapping(d) == valve_params_from_rig(RIG)
    with pytest.raises(ValveModelError, match="area_min_m2"):
        ValveParams.from_mapping({**d, "area_min_m2": 1.0})
    with pytest.raises(ValveModelError, match="cd: missing"):
        ValveParams.from_mapping({k: v for k, v in d.items() if k != "cd"})


def test_shaper_limits_and_slew():
    s = CurrentShaper(4.0, 50.0, slew_mA_per_s=10000.0, hysteresis_mA=0.0)
    out = [s.step(40.0, 1e-3) for _ in range(6)]
    # the dead band is jumped at once, then 10 mA per ms above it
    assert out[:4] == [14.0, 24.0, 34.0, 40.0]
    assert s.step(1e9, 1e-3) == 50.0
    assert s.step(float("nan"), 1e-3) == 0.0
    assert s.step(-3.0, 1e-3) == 0.0


def test_hysteresis_compensation_gives_the_wanted_effective_current_in_the_plant_valve():
    p = valve_params_from_rig(RIG)
    s = CurrentShaper(p.i_deadband_mA, p.i_max_mA, math.inf, p.hysteresis_mA, True)
    plain = CurrentShaper(p.i_deadband_mA, p.i_max_mA, math.inf, p.hysteresis_mA, False)
    truth, truth_plain = ServoValve(VP), ServoValve(VP)
    err = err_plain = 0.0
    for want in (10.0, 20.0, 15.0, 15.0, 8.0, 30.0, 12.0):
        i_eff = truth.command(ActuatorCommand(s.step(want, 1e-3), 0.0, True))
        i_eff_p = truth_plain.command(ActuatorCommand(plain.step(want, 1e-3), 0.0, True))
        err = max(err, abs(i_eff - want))
        err_plain = max(err_plain, abs(i_eff_p - want))
    assert err < 1e-9
    assert err_plain >= 0.5 * VP.hysteresis_mA - 1e-9


def test_semi_active_clip_is_dissipative_and_bounded():
    assert clip_semi(500.0, 1.0, 300.0) == (300.0, False)
    assert clip_semi(200.0, 1.0, 300.0) == (200.0, True)
    assert clip_semi(-200.0, 1.0, 300.0) == (0.0, False)   # would push ms down in compression
    assert clip_semi(-200.0, -1.0, 300.0) == (-200.0, True)
    assert clip_semi(200.0, -1.0, 300.0) == (0.0, False)
    assert clip_semi(10.0, 0.0, 0.0) == (0.0, False)
    assert semi_bounds(2.0, 50.0) == (0.0, 50.0) and semi_bounds(-2.0, 50.0) == (-50.0, 0.0)
    assert clip_active(5000.0, 3000.0) == (3000.0, False)
    assert clip_active(-5000.0, 3000.0) == (-3000.0, False)
    assert clip_active(float("nan"), 3000.0) == (0.0, False)
