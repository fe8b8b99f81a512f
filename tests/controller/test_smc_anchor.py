"""The SMC anchored at the tyre's contact: the contact found online, the law waiting for its start,
the first peak no longer moved by the LVDT's noise, and the detection when no contact is seen."""
import math

import pytest

from bench.offline import make_control, plant_model_from_rig, valve_params_from_rig
from controller.registry import ConfigError, make_stack, validate_config
from controller.types import Measurement
from sim_plant.offline import run_drop
from sim_plant.rig import load_rig
from sim_plant.sensors import SensorSuite

RIG = load_rig(None)


def _drop(h, seed=0, config=None, log=None):
    out = []
    c = make_control("smc", "active", RIG, config, drop_height=h, stack_out=out, log=log)
    res = run_drop(RIG, h, control=c, actuator="active", sensors=SensorSuite(RIG, seed=seed))
    return out[0], res


@pytest.mark.parametrize("h", [0.171, 0.4, 0.76])
def test_contact_found_at_the_free_fall_time(h):
    # released at t = 0 with the tyre h above the ground: it touches at sqrt(2 h / g)
    stack, res = _drop(h)
    t_free = math.sqrt(2.0 * h / RIG.g)
    assert abs(stack.contact_time - t_free) < 60e-6
    # and the offline estimate from the whole trace (bench.run.metrics.contact) agrees
    assert abs(stack.contact_time - res.metrics["impact_time_s"]) < 60e-6


def test_first_peak_no_longer_moved_by_the_lvdt_noise():
    peaks = {a: [_drop(0.4, seed, {"smc": {"anchor": a}})[1].metrics["first_peak_mq_mps2"]
                 for seed in range(6)] for a in ("contact", "detection")}
    spread = {a: max(v) - min(v) for a, v in peaks.items()}
    assert spread["detection"] > 5.0, peaks  # the bimodal law the anchor replaces
    assert spread["contact"] < 1.0, peaks


def test_law_waits_for_its_start_then_tracks():
    log = []
    delay = 0.008
    stack, _ = _drop(0.4, config={"smc": {"anchor": "contact", "anchor_delay_s": delay}},
                     log=log)
    start = stack.contact_time + delay
    after = [r for r in log if r["impact"]]
    assert after and after[0]["t"] < start  # detected before the start: the law waits
    waiting = [r for r in after if r["t"] < start]
    assert waiting and all(r["u_law"] == 0.0 and r["x2d"] == 0.0 for r in waiting)
    first = next(r for r in after if r["t"] >= start)
    assert first["x2d"] != 0.0 and first["u_law"] != 0.0


def _synthetic(ring=(), stuck=False):
    """A landing at 0.286 s as the stack sees it. `ring`: the unsprung accelerometer rings at the
    release (m/s^2 above free fall on the first samples), as a hook's release can make it;
    `stuck`: it reads free fall throughout."""
    out = []
    for k in range(400):
        t = k * 1e-3
        tau = max(0.0, t - 0.286)
        stroke = 2.8 * tau - 15.0 * tau * tau if tau > 0 else 0.0
        a = 0.0 if tau == 0 else RIG.g + 30.0
        an = 0.0 if tau == 0 or stuck else 50.0e3 * tau
        if k < len(ring):
            an = ring[k]
        out.append(Measurement(t, a, a, an, 1000.0, stroke))
    return out


def _synthetic_run(smc, seq):
    s = make_stack("smc", "active", {"smc": smc}, plant_model_from_rig(RIG),
                   valve_params_from_rig(RIG))
    s.tare([Measurement(-k * 1e-3, RIG.g, RIG.g, RIG.g, 0.0, 0.0) for k in range(50)])
    s.release(0.0)
    return s, [s.step(m, 1e-3) for m in seq]


def test_no_contact_seen_starts_at_the_detection():
    # the unsprung accelerometer stuck at its free-fall reading: no contact, the stroke detects
    # and the trajectory starts there, as with anchor: detection
    runs = {}
    for anchor in ("contact", "detection"):
        s, runs[anchor] = _synthetic_run({"anchor": anchor, "anchor_delay_s": 0.008},
                                         _synthetic(stuck=True))
        assert math.isnan(s.contact_time) and not math.isnan(s.impact_time)
    assert runs["contact"] == runs["detection"]


def test_a_release_that_rings_is_not_the_contact():
    runs = []
    for ring in ((), (0.0, 15.0, 12.0, 8.0, 4.0), (0.0, 15.0, 12.0, 8.0, 4.0) + (5.0,) * 20):
        s, cmds = _synthetic_run({"anchor_delay_s": 0.008}, _synthetic(ring))
        runs.append(cmds)
        assert abs(s.contact_time - 0.286) < 1e-9  # the tyre's ramp from 0.286, not the ring
    # the ringing (even one past the anchor's delay) changes no command
    assert runs[1] == runs[0] and runs[2] == runs[0]


@pytest.mark.parametrize("smc, says", [
    ({"anchor": "sideways"}, "smc.anchor: expected one of"),
    ({"anchor_delay_s": -0.001}, "smc.anchor_delay_s: must be")])
def test_bad_anchor_config_named(smc, says):
    with pytest.raises(ConfigError, match=says):
        validate_config({"smc": smc})
