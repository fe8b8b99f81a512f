"""Registry, config validation, determinism, and property tests of every stack."""
import math

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bench.offline import plant_model_from_rig, valve_params_from_rig
from controller.registry import (NAMES, ConfigError, load_config, make_stack, validate_config)
from controller.types import FAILSAFE, MODE_ACTIVE, MODE_SEMI, Measurement
from controller.valve_inverse import OrificeValve
from sim_plant.rig import load_rig

RIG = load_rig()
MODEL = plant_model_from_rig(RIG)
VALVE = valve_params_from_rig(RIG)
G = RIG.g
T = 1e-3


def _stack(name, actuator="active", config=None):
    return make_stack(name, actuator, config, MODEL, VALVE if actuator == "semi-active" else None)


def _rest():
    return [Measurement(0.0, G, G, G, 0.0, 0.0)] * 50


def _drop_sequence(n=500):
    """A synthetic landing: free fall, then stroke and accelerations of a landing."""
    out = []
    for k in range(n):
        t = k * T
        tau = max(0.0, t - 0.286)
        s = min(0.25, 2.8 * tau - 0.5 * 30.0 * tau * tau) if tau > 0 else 0.0
        a = 0.0 if tau == 0 else G + 30.0 + 5.0 * math.sin(300 * t)
        out.append(Measurement(t, a * 0.9, a, a + (200.0 if tau < 0.05 and tau > 0 else 0.0),
                               1000.0, s))
    return out


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("actuator", ["active", "semi-active"])
def test_same_inputs_same_commands_bit_for_bit(name, actuator):
    seq = _drop_sequence()
    runs = []
    for _ in range(2):
        s = _stack(name, actuator)
        s.tare(_rest())
        s.release(0.0)
        runs.append([s.step(m, T) for m in seq])
    assert runs[0] == runs[1]
    # and reset() makes a used stack behave like a new one
    s.reset()
    s.release(0.0)
    assert [s.step(m, T) for m in seq] == runs[0]


@pytest.mark.parametrize("name", NAMES)
def test_failsafe_before_release_and_on_invalid_samples(name):
    s = _stack(name, "semi-active")
    s.tare(_rest())
    assert s.step(Measurement(0.0, G, G, G, 0.0, 0.0), T) == FAILSAFE
    s.release(0.0)
    seq = _drop_sequence(400)
    for m in seq[:350]:
        s.step(m, T)
    bad = Measurement(0.35, 1.0, 2.0, 3.0, 4.0, 0.1, valid=False)
    assert s.step(bad, T) == FAILSAFE


def test_laws_act_only_after_impact_and_the_window_hands_over():
    s = _stack("smc", "active")
    s.tare(_rest())
    s.release(0.0)
    seq = _drop_sequence(700)
    assert not s.impact and math.isnan(s.impact_time)
    cmds = [s.step(m, T) for m in seq]
    t_imp = s.internals["impact_time"]
    assert s.impact and s.internals["impact"] and s.impact_time == t_imp
    assert 0.286 <= t_imp < 0.292 and not s.internals["impact_fallback"]
    assert all(c.force_N == 0.0 for c, m in zip(cmds, seq) if m.t < t_imp)
    assert any(c.force_N != 0.0 for c, m in zip(cmds, seq) if t_imp < m.t < t_imp + 0.1)
    # one period of mq from the detection, then the hand-over's fade to passive
    end = t_imp + MODEL.period_q + validate_config({})["smc"]["handover_s"]
    assert all(c.force_N == 0.0 and c.mode == MODE_ACTIVE for c, m in zip(cmds, seq)
               if m.t > end + 1e-9)


def test_passive_on_the_active_actuator_is_the_failsafe():
    s = _stack("passive")
    s.release(0.0)
    assert all(s.step(m, T) == FAILSAFE for m in _drop_sequence(400))


@pytest.mark.parametrize("name", ["passive", "pid-mq", "smc"])
def test_semi_active_valve_is_preset_not_chasing_noise_before_impact(name):
    # in free fall v_rel is sensor noise around 0: the inverse must not chase it
    import random
    rnd = random.Random(1)
    s = _stack(name, "semi-active", {"semi_active": {"compensate_hysteresis": False}})
    s.release(0.0)
    cur = []
    for k in range(200):  # 0.2 s of free fall: stroke noise of a few 0.1 mm, no contact
        m = Measurement(k * T, rnd.gauss(0, 0.05), rnd.gauss(0, 0.05), rnd.gauss(0, 0.05),
                        rnd.gauss(0, 2.0), rnd.gauss(0, 2e-4), True)
        c = s.step(m, T)
        assert not s.internals["impact"]
        cur.append(c.current_mA)
    settled = cur[20:]  # past the driver's slew from 0 to the preset
    assert max(settled) - min(settled) < 1e-9
    vp = s.cfg["semi_active"]["preset_speed_mps"]
    want = (MODEL.cs_compression - MODEL.cs_base_compression) * vp
    assert OrificeValve(VALVE).force(settled[-1], vp) == pytest.approx(want, rel=0.02)


def test_semi_active_passive_emulates_the_nominal_damper():
    s = _stack("passive", "semi-active", {"semi_active": {"compensate_hysteresis": False}})
    s.release(0.0)
    valve = OrificeValve(VALVE)
    n = 0
    for m in _drop_sequence(400):
        c = s.step(m, T)
        v = s.internals["v_rel_hat"]
        # the regularised region near v = 0 aside, and before impact (the spool is preset)
        if abs(v) > 0.3 and s.internals["impact"]:
            dc = (MODEL.cs_compression - MODEL.cs_base_compression if v > 0 else
                  MODEL.cs_extension - MODEL.cs_base_extension)
            want = math.copysign(min(abs(dc * v), valve.f_closed(v)), v)
            assert c.mode == MODE_SEMI
            assert c.reachable == (abs(dc * v) <= valve.f_closed(v))
            assert abs(valve.force(c.current_mA, v) - want) <= 0.02 * abs(want) + 1e-9
            n += 1
    assert n > 50


# ---- config ---------------------------------------------------------------------------------
@pytest.mark.parametrize("cfg,msg", [
    ({"pid-ms": {"kpp": 1.0}}, "pid-ms.kpp: unknown key"),
    ({"pidms": {}}, "pidms: unknown key"),
    ({"pid-mq": {"ti": float("inf")}}, None),  # no integral: accepted
    ({"smc": {"lambda": "fast"}}, "smc.lambda: expected a number"),
    ({"smc": {"lambda": 0.0}}, "smc.lambda: must be > 0"),
    ({"smc": {"mode": "sometimes"}}, "smc.mode: expected one of windowed, always"),
    ({"smc": {"use_f5": 1}}, "smc.use_f5: expected true or false"),
    ({"impact": {"debounce": 2.5}}, "impact.debounce: expected an integer"),
    ({"active": {"force_max_N": float("inf")}}, "active.force_max_N: must be finite"),
    ({"semi_active": {"slew_mA_per_s": -1}}, "semi_active.slew_mA_per_s: must be > 0"),
    ({"impact": {"hysteresis_m": 0.01}}, "impact.hysteresis_m"),
    ([1, 2], "expected a mapping"),
])
def test_bad_config_one_line_naming_the_key(cfg, msg):
    if msg is None:
        assert validate_config(cfg)["pid-mq"]["ti"] == float("inf")
        return
    with pytest.raises(ConfigError, match=msg) as e:
        validate_config(cfg)
    assert "\n" not in str(e.value)


def test_config_file_errors_name_the_file(tmp_path):
    p = tmp_path / "c.yaml"
    p.write_text("smc: {k: [1}\n")
    with pytest.raises(ConfigError, match="c.yaml: line 1: invalid YAML"):
        load_config(p)
    p.write_text("smc: {k: 3.0}\npid-mq: {kp: -5}\n")
    cfg = load_config(p)
    assert cfg["smc"]["k"] == 3.0 and cfg["pid-mq"]["kp"] == -5 and cfg["pid-ms"]["kp"] > 0
    with pytest.raises(ConfigError, match="missing.yaml"):
        load_config(tmp_path / "missing.yaml")


def test_a_bench_config_given_as_a_controller_config_is_named(tmp_path):
    # bench-sim / bench-tune --config with bench-run's file: where its controller config is
    p = tmp_path / "bench.yaml"
    p.write_text("bus: {interface: unixcan}\ncontroller:\n  pid-mq: {kp: 1.0}\n")
    with pytest.raises(ConfigError, match="bench.yaml: bus: unknown key: not a controller config, "
                       "none of its keys is one \\(a bench config\\? its `controller:` section"):
        load_config(p)
    p.write_text("bus: {interface: unixcan}\nsmc: {k: 3.0}\n")  # one key of its own: a typo'd one
    with pytest.raises(ConfigError, match="bench.yaml: bus: unknown key \\(known: impact"):
        load_config(p)


def test_a_rig_file_given_as_a_controller_config_is_named():
    # it shares `active:` with a controller config: it got the generic "name: unknown key"
    from sim_plant.rig import default_rig_path
    with pytest.raises(ConfigError, match=r"default.yaml: name: unknown key: not a controller "
                       r"config, \d+ of its \d+ keys are not a controller config's \(a rig "
                       r"file\? give it as --rig"):
        load_config(default_rig_path())


def test_make_stack_rejects_unknown_names_and_missing_parts():
    with pytest.raises(ConfigError, match="unknown name 'lqr'"):
        make_stack("lqr", "active", None, MODEL)
    with pytest.raises(ConfigError, match="actuator"):
        make_stack("smc", "hydraulic", None, MODEL)
    with pytest.raises(ConfigError, match="valve"):
        make_stack("smc", "semi-active", None, MODEL, None)
    with pytest.raises(ValueError, match="ms: missing key"):
        make_stack("smc", "active", None, {"mq": 1.0})


def test_table_valve_model_is_selectable():
    s = _stack("pid-mq", "semi-active", {"semi_active": {"valve_model": "table"}})
    s.release(0.0)
    cmds = [s.step(m, T) for m in _drop_sequence(400)]
    assert any(c.current_mA > 0 for c in cmds)


# ---- properties -----------------------------------------------------------------------------
finite = st.floats(allow_nan=False, allow_infinity=False)
sample = st.tuples(finite, finite, finite, finite, finite, st.booleans())


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("actuator", ["active", "semi-active"])
@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(samples=st.lists(sample, min_size=1, max_size=60),
       dt=st.floats(min_value=1e-4, max_value=2e-2))
def test_no_nan_and_no_out_of_limit_output_for_any_finite_input(name, actuator, samples, dt):
    s = _stack(name, actuator)
    s.release(0.0)
    fmax = s.fmax
    valve = s.valve
    for k, (aq, as_, an, f, st_, ok) in enumerate(samples):
        c = s.step(Measurement(k * dt, aq, as_, an, f, st_, ok), dt)
        for v in (c.current_mA, c.force_N, c.target_force_N):
            assert math.isfinite(v)
        if actuator == "active":
            assert abs(c.force_N) <= fmax and c.current_mA == 0.0
        else:
            assert 0.0 <= c.current_mA <= VALVE.i_max_mA
            v = s.internals["v_rel_hat"]
            if c.enable and math.isfinite(v):
                assert c.force_N * v >= 0.0                    # dissipative
                assert abs(c.force_N) <= valve.f_closed(v) * (1 + 1e-12) + 1e-9


def test_active_relief_is_bounded_by_the_nominal_damper_force_at_impact_speed():
    s = _stack("pid-mq", "active", {"pid-mq": {"kp": 1e5}})  # a law that always saturates
    s.tare(_rest())
    s.release(0.0)
    cmds = [s.step(m, T) for m in _drop_sequence(400)]
    v_imp = G * s.internals["impact_time"]  # free-fall speed at the detected impact
    bound = s.cfg["active"]["relief_fraction"] * MODEL.cs_compression * v_imp
    assert bound < s.fmax  # this synthetic drop is a low one: the bound is what limits
    assert min(c.force_N for c in cmds) >= -bound * 1.01  # v_imp estimated a sample later
    assert min(c.force_N for c in cmds) < -0.9 * bound


def test_handover_fades_the_force_to_zero():
    s = _stack("smc", "active", {"smc": {"handover_s": 0.05}})
    s.tare(_rest())
    s.release(0.0)
    seq = _drop_sequence(700)
    cmds = [s.step(m, T) for m in seq]
    end = s.internals["impact_time"] + MODEL.period_q
    after = [(m.t, c.force_N) for c, m in zip(cmds, seq) if end < m.t]
    assert any(f != 0.0 for t, f in after if t < end + 0.05)
    assert all(f == 0.0 for t, f in after if t >= end + 0.05)
    # the fade envelope: |u| no larger than the law's limit times the remaining fraction
    for t, f in after:
        if t < end + 0.05:
            assert abs(f) <= s.fmax * (1 - (t - end) / 0.05) + 1e-6


def test_implausible_samples_and_clock_faults_are_failsafe_and_counted():
    s, twin = _stack("smc", "active"), _stack("smc", "active")
    seq = _drop_sequence(330)
    for st_ in (s, twin):
        st_.tare(_rest())
        st_.release(0.0)
        for m in seq:
            st_.step(m, T)
    bad = [Measurement(0.33, G, 1e7, G, 0.0, 0.1), Measurement(0.331, G, G, G, 0.0, 50.0),
           Measurement(0.332, G, G, G, float("nan"), 0.1)]
    for m in bad:
        assert s.step(m, T) == FAILSAFE
        twin.step(Measurement(m.t, 0.0, 0.0, 0.0, 0.0, 0.0, valid=False), T)
    assert s.step(seq[-1], 0.0) == FAILSAFE and s.step(seq[-1], 5.0) == FAILSAFE
    assert s.internals["implausible"] == 5
    # handled exactly like samples flagged invalid: the estimate coasted, nothing integrated
    assert s.x == twin.x


def test_stroke_guard_forces_a_stop_before_the_guard():
    guard = 0.12
    s = _stack("pid-mq", "active", {"pid-mq": {"kp": 1e5}, "active": {"stroke_guard_m": guard}})
    free = _stack("pid-mq", "active", {"pid-mq": {"kp": 1e5}})
    for st_ in (s, free):
        st_.tare(_rest())
        st_.release(0.0)
    bound_hit = 0
    for m in _drop_sequence(360):
        c, c_free = s.step(m, T), free.step(m, T)
        v, stroke = s.internals["v_rel_hat"], s.internals["stroke_hat"]
        if s.internals["window"] and v > 0.0:
            rem = max(guard - stroke, 1e-3)
            f_pass = MODEL.ks * stroke + MODEL.cs_compression * v
            need = (MODEL.ms + MODEL.mq) * v * v / (2 * rem) - f_pass
            assert c.force_N >= min(need, s.fmax) - 1e-6
            if need > c_free.force_N + 1.0:
                bound_hit += 1
    assert bound_hit > 5  # the guard did override the law near the guard


@pytest.mark.parametrize("end_at_rest", [True, False])
def test_smc_hands_over_once_the_desired_trajectory_is_at_rest(end_at_rest):
    s = _stack("smc", "active", {"smc": {"travel_m": 0.05, "end_at_rest": end_at_rest}})
    s.tare(_rest())
    s.release(0.0)
    seq = _drop_sequence(500)
    cmds = [s.step(m, T) for m in seq]
    t_imp, ts = s.internals["impact_time"], s.smc_stop_time
    assert ts < MODEL.period_q
    fade = validate_config({})["smc"]["handover_s"]  # the hand-over's fade after the window
    between = [c.force_N for c, m in zip(cmds, seq)
               if t_imp + ts + fade + 2 * T < m.t < t_imp + 0.13]
    assert between
    if end_at_rest:
        assert all(f == 0.0 for f in between)
    else:
        assert any(f != 0.0 for f in between)


def test_measurement_and_command_stay_frozen_value_objects():
    # their __init__ is replaced by a faster one (controller.types._fast_init): the dataclass
    # behaviour replay and the logs rely on must not change with it
    import dataclasses
    import pickle

    from controller.types import Command
    m = Measurement(0.1, 1.0, 2.0, 3.0, 4.0, 5.0)
    assert m.valid is True and Measurement(0.1, 1.0, 2.0, 3.0, 4.0, 5.0, valid=False).valid is False
    c = Command(12.5, force_N=-3.0, mode=MODE_SEMI)
    assert (c.current_mA, c.force_N, c.enable, c.mode, c.target_force_N, c.reachable) == \
        (12.5, -3.0, False, MODE_SEMI, 0.0, True)
    assert Command() == FAILSAFE and hash(Command()) == hash(FAILSAFE)
    assert c != Command(12.5, -3.0, False, MODE_SEMI, 0.0, False)
    with pytest.raises(dataclasses.FrozenInstanceError):
        c.current_mA = 0.0
    with pytest.raises(TypeError):
        Command(1.0, bogus=2.0)
    with pytest.raises(TypeError):
        Measurement(0.1, 1.0)
    assert dataclasses.replace(c, enable=True) == Command(12.5, -3.0, True, MODE_SEMI)
    assert pickle.loads(pickle.dumps(m)) == m and pickle.loads(pickle.dumps(c)) == c
