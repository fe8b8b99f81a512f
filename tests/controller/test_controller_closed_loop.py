"""Closed loop on the default rig at 0.4 m, 1 kHz ZOH, sensor models + estimator (issue 3 claims).

One 0.6 s drop per case: the impact is at 0.286 s and the first-peak window is one period of mq
(0.133 s) after it; the rebound, where a bounce would happen, is inside 0.6 s too.
"""
from dataclasses import replace
from pathlib import Path

import pytest

from bench.offline import make_control
from controller.registry import load_config
from sim_plant.offline import run_drop
from sim_plant.rig import load_rig

RIG = load_rig()
H = 0.4
DUR = 0.6
TUNED = Path(__file__).resolve().parents[2] / "controller" / "tuned"


def _peak(law, actuator, plant_actuator, rig=RIG, config=None):
    ctl = None if law is None else make_control(law, actuator, rig, config, drop_height=H)
    m = run_drop(rig, H, control=ctl, actuator=plant_actuator, duration=DUR).metrics
    assert not m["bounce"], (law, actuator)
    assert m["max_stroke_m"] < 0.3, (law, actuator, m["max_stroke_m"])
    return m["first_peak_mq_mps2"]


def _tuned(name):
    return load_config(TUNED / f"{name}.yaml")


@pytest.fixture(scope="module")
def passive():
    return _peak(None, "active", "passive")


def test_active_laws_order_as_in_the_paper(passive):
    # the paper's laws are tuned at its drop: pid-mq and smc with the gains tuned at 0.4 m;
    # pid-ms has no such file, its default gains are tuned for the envelope's worst case
    p_ms = _peak("pid-ms", "active", "active")
    p_mq = _peak("pid-mq", "active", "active", config=_tuned("pid-mq-active-0.4m"))
    p_smc = _peak("smc", "active", "active", config=_tuned("smc-active-0.4m"))
    # each law cuts the first peak; PID on ms is the weakest, SMC the strongest
    assert p_ms < 0.95 * passive
    assert p_mq < 0.95 * p_ms
    assert p_smc < p_mq


def test_semi_active_valve_beside_the_stiff_damper_has_little_authority(passive):
    stiff = replace(RIG, valve=replace(RIG.valve, base_xi_compression=RIG.xi_compression,
                                       base_xi_extension=RIG.xi_extension))
    p = _peak("pid-mq", "semi-active", "semi-active", stiff)
    assert abs(p - passive) < 0.03 * passive


def test_semi_active_soft_base_tracking_nominal_plus_pid_cuts_the_peak(passive):
    p_emulated = _peak("passive", "semi-active", "semi-active")
    p_pid = _peak("pid-mq", "semi-active", "semi-active")
    # the valve makes the soft base behave as the nominal damper ...
    assert abs(p_emulated - passive) < 0.05 * passive
    # ... and the PID target on top of it cuts the first peak clearly
    assert p_pid < 0.85 * passive


def test_closed_loop_is_reproducible_bit_for_bit():
    runs = []
    for _ in range(2):
        ctl = make_control("smc", "semi-active", RIG, drop_height=H)
        tr = run_drop(RIG, H, control=ctl, actuator="semi-active", duration=0.45).traces
        runs.append((tr["current_mA"].tobytes(), tr["acc_mq"].tobytes()))
    assert runs[0] == runs[1]
