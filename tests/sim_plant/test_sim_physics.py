"""Physics invariants of the simulated rig (linear model, fixed-step stepper)."""
import dataclasses
import math

import numpy as np
import pytest

from sim_plant.metrics import drop_metrics
from sim_plant.models import (System, contact_state_matrix, rest_state, upper_state_matrix)
from sim_plant.rig import load_rig
from sim_plant.stepper import Plant
from sim_plant.valve import ActuatorCommand

RIG = load_rig()


def _drop(h, duration=1.5, actuator="passive", cmd=ActuatorCommand(), rig=RIG, substeps=10):
    p = Plant(rig, h, actuator=actuator, substeps=substeps)
    rows = []
    for _ in range(int(round(duration * 1000))):
        p.step(1e-3, cmd)
        tr = p.truth
        rows.append((tr.t, tr.acc[0], tr.stroke, tr.tyre_force, tr.suspension_force,
                     tr.energy_residual_J))
    return p, np.array(rows)


@pytest.mark.parametrize("h", [0.1, 0.4, 0.76])
def test_free_fall_impact_time_and_speed(h):
    p = Plant(RIG, h)
    while p.truth.impact_time is None:
        tr = p.truth
        # Rigid fall: no spring moves before contact, every mass falls at -g.
        assert abs(tr.x[0] - tr.x[1]) < 1e-12 and abs(tr.x[1] - tr.x[2]) < 1e-12
        if tr.t > 0:
            assert tr.acc == pytest.approx((-RIG.g,) * 3, abs=1e-9)
        p.step(1e-3)
    assert abs(p.truth.impact_time - math.sqrt(2 * h / RIG.g)) < 1e-4
    assert p.truth.impact_speed == pytest.approx(math.sqrt(2 * RIG.g * h), rel=1e-3)


def test_impact_from_traces_matches_plant():
    p, tr = _drop(0.4, duration=0.5)
    m = drop_metrics(tr[:, 0], tr[:, 1], tr[:, 2], tr[:, 3], f_q=RIG.f_q, h=0.4)
    assert abs(m["impact_time_s"] - math.sqrt(0.8 / RIG.g)) < 1e-4


def test_static_deflections_are_mg_over_k():
    x = rest_state(RIG)
    d = RIG.static_deflections()
    assert x[1] - x[0] == pytest.approx(RIG.mq * RIG.g / RIG.kq)          # upper spring
    assert x[2] - x[1] == pytest.approx((RIG.mq + RIG.ms) * RIG.g / RIG.ks)  # suspension stroke
    assert -x[2] == pytest.approx(RIG.m_total * RIG.g / RIG.kp)             # tyre
    out = System(RIG).outputs(x)
    assert out["acc"] == pytest.approx((0.0, 0.0, 0.0), abs=1e-9)
    assert out["stroke"] == pytest.approx(d["suspension"])
    assert out["tyre_force"] == pytest.approx(RIG.m_total * RIG.g)


def test_truth_fields_from_first_principles():
    """A semi-active plant deep in the end stop, valve partly closed, tyre compressed: every truth
    field against the force laws written out here; the truth is a real frozen Truth."""
    from sim_plant.models import valve_force
    from sim_plant.stepper import Truth
    p = Plant(RIG, 0.4, actuator="semi-active")
    x = (-0.02 - RIG.stroke_max - 0.31, -0.02 - RIG.stroke_max - 0.01, -0.02, 0.3, -1.1, 0.4,
         0.6, 0.0, 12.5)
    p.set_state(x, t=0.7)
    p.step(0.0, ActuatorCommand(current_mA=20.0, enable=True))  # sets the valve current only
    tr = p.truth
    s, v = x[2] - x[1], x[5] - x[4]
    cs = RIG.cs(RIG.valve.base_xi_compression)  # v > 0: compression, the valve's base setting
    fd = cs * v + valve_force(RIG.valve, 0.6, v)
    pen = s - RIG.stroke_max
    fes = max(0.0, RIG.endstop_k * pen + RIG.endstop_c * v)
    fq = RIG.kq * (x[1] - x[0]) + RIG.cq * (x[4] - x[3])
    assert (tr.t, tr.x, tr.stroke, tr.v_rel, tr.spool) == (0.7, x[:6], s, v, 0.6)
    assert tr.damper_force == pytest.approx(fd, rel=1e-12)
    assert tr.suspension_force == pytest.approx(RIG.ks * s + fd + fes, rel=1e-12)
    assert tr.tyre_force == pytest.approx(RIG.kp * 0.02, rel=1e-12)
    assert (tr.contact, tr.endstop, tr.held) == (True, True, False)
    assert tr.acc[0] == pytest.approx(fq / RIG.mq - RIG.g, rel=1e-12)
    assert tr.acc[1] == pytest.approx((RIG.ks * s + fd + fes - fq) / RIG.ms - RIG.g, rel=1e-12)
    assert tr.acc[2] == pytest.approx((RIG.kp * 0.02 - RIG.ks * s - fd - fes) / RIG.mns - RIG.g,
                                      rel=1e-12)
    e = (0.5 * (RIG.mq * x[3] ** 2 + RIG.ms * x[4] ** 2 + RIG.mns * x[5] ** 2)
         + RIG.g * (RIG.mq * x[0] + RIG.ms * x[1] + RIG.mns * x[2])
         + 0.5 * (RIG.kq * (x[1] - x[0]) ** 2 + RIG.ks * s * s + RIG.kp * 0.02 ** 2
                  + RIG.endstop_k * pen * pen) + 12.5)
    assert tr.energy_residual_J == pytest.approx(e - RIG.m_total * RIG.g * 0.4, rel=1e-12)
    assert tr.i_eff_mA == p.valve.i_eff > 0.0 and tr.dissipated_J == 12.5
    # A dataclass like any other: comparable, replaceable, frozen.
    assert tr == Truth(**dataclasses.asdict(tr)) and dataclasses.replace(tr, t=1.0).t == 1.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        tr.t = 0.0


@pytest.mark.parametrize("actuator", ["passive", "semi-active", "active"])
def test_rig_at_rest_stays_at_rest(actuator):
    p = Plant(RIG, 0.4, actuator=actuator)
    x0 = rest_state(RIG)
    p.set_state(x0)
    for _ in range(500):
        p.step(1e-3)
    assert p.x[:3] == pytest.approx(x0[:3], abs=1e-9)
    assert max(abs(v) for v in p.x[3:6]) < 1e-9


def test_held_rig_does_not_move_and_release_restarts_time():
    p = Plant(RIG, 0.4, held=True)
    for _ in range(100):
        p.step(1e-3)
    assert p.truth.t == 0.0 and p.x[:3] == (0.4, 0.4, 0.4)
    assert p.truth.acc == (0.0, 0.0, 0.0)  # held: accelerometers read +g
    p.release()
    p.step(1e-3)
    assert p.truth.t == pytest.approx(1e-3)
    assert p.x[2] == pytest.approx(0.4 - 0.5 * RIG.g * 1e-6, rel=1e-9)


@pytest.mark.parametrize("h,actuator,cmd", [
    (0.4, "passive", ActuatorCommand()),
    (0.76, "passive", ActuatorCommand()),
    (0.4, "semi-active", ActuatorCommand(current_mA=25.0, enable=True)),
    (0.4, "active", ActuatorCommand(force_N=-800.0, enable=True)),
])
def test_energy_balance(h, actuator, cmd):
    p, tr = _drop(h, actuator=actuator, cmd=cmd)
    mgh = RIG.m_total * RIG.g * h
    assert np.max(np.abs(tr[:, 5])) < 1e-3 * mgh
    # Something was actually dissipated (the rig settles): most of m g h plus the settling drop.
    assert p.truth.dissipated_J > 0.5 * mgh


def test_endstop_energy_and_report():
    soft = dataclasses.replace(RIG, xi_compression=0.1, ks=4000.0)
    p, tr = _drop(0.76, duration=0.8, rig=soft)
    assert p.truth.endstop_hit
    assert tr[:, 2].max() > soft.stroke_max
    assert np.max(np.abs(tr[:, 5])) < 1e-3 * soft.m_total * soft.g * 0.76


def test_upper_eigenfrequency_matches_configuration():
    lam = np.linalg.eigvals(upper_state_matrix(RIG))
    wn = abs(lam[0])
    assert wn / (2 * math.pi) == pytest.approx(7.5, rel=1e-9)
    assert -lam[0].real / wn == pytest.approx(0.03, rel=1e-9)
    # The coupled 3-mass system: the mode dominated by mq tends to f_q as ms, mns -> infinity.
    heavy = dataclasses.replace(RIG, ms=1e7, mns=1e7)
    lam6 = np.linalg.eigvals(contact_state_matrix(heavy))
    freqs = sorted(abs(l) / (2 * math.pi) for l in lam6 if l.imag > 0)
    assert any(abs(f - heavy.f_q) < 1e-3 * heavy.f_q for f in freqs)


def test_default_rig_meets_the_papers_facts():
    p, tr = _drop(0.4)
    m = drop_metrics(tr[:, 0], tr[:, 1], tr[:, 2], tr[:, 3], f_q=RIG.f_q, h=0.4,
                     suspension_force=tr[:, 4], impact_time=p.truth.impact_time)
    assert RIG.kp == 250_000.0 and RIG.f_q == pytest.approx(7.5)
    assert m["bounce"] is False and not p.truth.bounced
    assert m["max_stroke_m"] < 0.3 and not p.truth.endstop_hit
    assert 0.10 < m["double_bump_s"] < 0.16
    # Semi-active rig, valve open (fail-safe): softer base setting still lands without bounce.
    p2, tr2 = _drop(0.4, actuator="semi-active")
    assert not p2.truth.bounced and tr2[:, 2].max() < 0.3


def test_substep_convergence():
    _, a = _drop(0.4, duration=0.5, substeps=10)
    _, b = _drop(0.4, duration=0.5, substeps=40)
    assert np.max(np.abs(a[:, 1] - b[:, 1])) < 1e-3 * np.max(np.abs(b[:, 1]))
