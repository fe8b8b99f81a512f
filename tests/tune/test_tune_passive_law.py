"""The stroke-dependent passive law (suspension.position_gain) bench-tune passive-law tunes."""
import pytest

from bench.tune.targets import apply_rig, make_target
from sim_plant.models import LinearDamperTyre
from sim_plant.offline import run_drop
from sim_plant.rig import RigError, load_rig

RIG = load_rig()


def test_optional_key_default_zero_and_validated(tmp_path):
    assert RIG.position_gain == 0.0
    f = tmp_path / "r.yaml"
    f.write_text("masses: {mq: 20.0, ms: 80.0, mns: 15.0}\nupper: {f_q: 7.5, xi: 0.03}\n"
                 "suspension: {ks: 16000.0, xi_compression: 0.3, xi_extension: 0.9, "
                 "stroke_max: 0.3, position_gain: 2.0}\ntire: {kp: 250000.0}\n")
    assert load_rig(f).position_gain == 2.0
    f.write_text(f.read_text().replace("position_gain: 2.0", "position_gain: fast"))
    with pytest.raises(RigError, match="suspension.position_gain"):
        load_rig(f)


def test_damper_force_grows_with_stroke_and_stays_dissipative():
    el = LinearDamperTyre(apply_rig(RIG, {"suspension.position_gain": 2.0}), 0.3, 0.9)
    assert el.damper(0.2, 1.0) == pytest.approx(1.4 * el.damper(0.0, 1.0))
    assert el.damper(0.2, -1.0) == pytest.approx(1.4 * el.damper(0.0, -1.0))
    assert el.damper(-1.0, 1.0) == 0.0  # never below zero (max(0, 1 + g s))


def test_drop_with_the_stroke_term_conserves_energy_and_uses_less_stroke():
    soft = apply_rig(RIG, {"suspension.xi_compression": 0.3})
    graded = apply_rig(soft, {"suspension.position_gain": 10.0})
    a = run_drop(soft, 0.682, duration=1.0).metrics
    b = run_drop(graded, 0.682, duration=1.0).metrics
    assert b["max_stroke_m"] < a["max_stroke_m"]
    assert b["energy_residual_J"] < 1e-3 * RIG.g * RIG.m_total * 0.682


def test_passive_law_target_maps_to_rig_keys():
    t = make_target("passive-law")
    rig_over, cfg_over = t.overrides([0.4, 0.8, 5.0])
    assert cfg_over == {} and rig_over == {"suspension.xi_compression": 0.4,
                                           "suspension.xi_extension": 0.8,
                                           "suspension.position_gain": 5.0}
