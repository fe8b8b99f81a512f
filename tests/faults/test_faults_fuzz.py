"""Fuzzing the edges (hypothesis): arbitrary wire bytes through the decoders and the whole
frames -> RigIO -> pipeline -> control stack -> VALVE_CMD path never raise and never produce a
NaN or out-of-limit valve command; arbitrary sample values (NaN, inf, huge) into every stack
likewise; mutated log files give a LogData or a one-line LogError, never another exception."""
import math

import can
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from bench.mcap_read import LogError, read_log
from bench.offline import plant_model_from_rig, valve_params_from_rig
from bench.pipeline import ListBus, Pipeline
from bench.replay import load_run
from controller.registry import make_stack
from controller.types import Measurement
from drivers import codec
from drivers.canerr import error_frame_for_state, CtrlState
from drivers.rig_io import RigIO
from sim_plant.rig import load_rig

RIG = load_rig()
I_MAX = RIG.valve.i_max_mA
MODEL = plant_model_from_rig(RIG)
VALVE = valve_params_from_rig(RIG)
FUZZ = settings(max_examples=100, deadline=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])

ids = st.one_of(st.sampled_from(sorted(codec.ID.values())), st.integers(0, 0x7FF))


def _limits_ok(obj) -> bool:
    """Every numeric field of a decoded frame is finite and inside its DBC range."""
    fl = next(f for f in codec.LAYOUT.values() if f.cls is type(obj))
    for s in fl.signals[2:]:
        if s.field is None:
            continue
        v = getattr(obj, s.field)
        v = float(v)
        if not (math.isfinite(v) and s.minimum - 1e-9 <= v <= s.maximum + 1e-9):
            return False
    return True


@FUZZ
@given(fid=ids, data=st.binary(min_size=0, max_size=12))
def test_decoder_never_raises_and_values_stay_in_range(fid, data):
    dec = codec.Decoder()
    r = dec.decode(fid, data)
    if type(r) is codec.FrameError:
        assert r.kind in ("unknown_id", "dlc", "crc", "range", "counter")
        assert sum(dec.errors.values()) == 1
    else:
        assert len(data) == 8 and _limits_ok(r)
    r2 = codec.decode(fid, data)  # the stateless API agrees on what is an error
    assert (type(r2) is codec.FrameError) == (type(r) is codec.FrameError)


@FUZZ
@given(fid=st.sampled_from(sorted(codec.ID.values())), data=st.binary(min_size=8, max_size=8))
def test_resealed_garbage_is_a_frame_within_range_or_a_range_error(fid, data):
    """With a valid CRC (a sender bug, not line noise) anything decodes into range or is
    refused as `range`: a valid CRC never smuggles an out-of-range value in."""
    r = codec.decode(fid, codec.reseal(fid, data))
    if type(r) is codec.FrameError:
        assert r.kind == "range"
    else:
        assert _limits_ok(r)


def _sensor_pair(enc, k, vals):
    s = codec.SensorSample(k, *vals)
    return [can.Message(arbitration_id=f, data=d, is_extended_id=False)
            for f, d in enc.sensor(s)]


frame = st.one_of(
    st.tuples(st.just("raw"), ids, st.binary(min_size=0, max_size=8), st.booleans(),
              st.booleans()),
    st.tuples(st.just("sealed"), st.sampled_from(sorted(codec.ID.values())),
              st.binary(min_size=8, max_size=8), st.just(False), st.just(False)),
    st.tuples(st.just("sample"), st.integers(0, 127),
              st.lists(st.floats(allow_nan=True, allow_infinity=True, width=32), min_size=5,
                       max_size=5), st.just(False), st.just(False)),
    st.tuples(st.just("error"), st.sampled_from(list(CtrlState)), st.just(b""), st.just(False),
              st.just(False)),
    st.tuples(st.just("release"), st.just(0), st.just(b""), st.just(False), st.just(False)),
)


@FUZZ
@given(polls=st.lists(st.lists(frame, max_size=8), min_size=1, max_size=25),
       name=st.sampled_from(["passive", "pid-ms", "pid-mq", "smc"]))
def test_any_wire_traffic_gives_a_valid_valve_command(polls, name):
    """The loop's path from received bytes to the VALVE_CMD it sends, fed anything."""
    stack = make_stack(name, "semi-active", {}, MODEL, VALVE)
    enc = codec.Encoder()
    bus = ListBus([])
    io = RigIO(bus)
    pipe = Pipeline(stack, 1000.0, (0.4,) * 3, tare_n=5)
    released = False
    for i, poll in enumerate(polls):
        msgs = []
        for kind, a, b, ext, rtr in poll:
            if kind == "raw":
                msgs.append(can.Message(arbitration_id=a, data=b, is_extended_id=ext,
                                        is_remote_frame=rtr, check=False))
            elif kind == "sealed":
                msgs.append(can.Message(arbitration_id=a, data=codec.reseal(a, b),
                                        is_extended_id=False))
            elif kind == "sample":
                msgs += _sensor_pair(enc, a, b)
            elif kind == "error":
                msgs.append(error_frame_for_state(a))
            else:
                st_ = codec.RigStatus(codec.RIG_RELEASED, True, False, False, True, 0.4, 0.0, 0)
                msgs.append(can.Message(arbitration_id=codec.ID_RIG_STATUS,
                                        data=enc.encode(st_)[1], is_extended_id=False))
        bus.frames.extend(msgs)
        res = io.poll()
        for s in res.samples:  # integers on the wire: a sample is always finite
            assert all(math.isfinite(v) for v in (s.acc_mq, s.acc_ms, s.acc_mns, s.force,
                                                  s.stroke))
        if i == len(polls) // 3 and not released:
            pipe.release()
            released = True
        for step in pipe.observe(res.samples, msgs):
            c = step.cmd
            assert math.isfinite(c.current_mA) and 0.0 <= c.current_mA <= I_MAX
            assert math.isfinite(c.force_N) and c.mode in (0, 1)
            assert c.enable or c.current_mA == 0.0
        c = pipe.last_cmd
        fid, data = codec.encode(codec.ValveCommandFrame(c.current_mA, c.enable, c.mode,
                                                         c.force_N, i))
        back = codec.decode(fid, data)
        assert type(back) is codec.ValveCommandFrame and abs(back.current_mA - c.current_mA) \
            <= 0.05


value = st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                  st.floats(-1e3, 1e3), st.sampled_from([0.0, 9.81, -1e308, 1e308]))


@FUZZ
@given(name=st.sampled_from(["passive", "pid-ms", "pid-mq", "smc"]),
       actuator=st.sampled_from(["semi-active", "active"]),
       samples=st.lists(st.tuples(value, value, value, value, value), min_size=1, max_size=40),
       dts=st.lists(st.one_of(st.just(1e-3), st.floats(1e-6, 0.1), st.sampled_from(
           [0.0, -1e-3, math.nan, math.inf])), min_size=1, max_size=40))
def test_any_samples_and_clock_give_a_bounded_command(name, actuator, samples, dts):
    stack = make_stack(name, actuator, {}, MODEL, VALVE if actuator == "semi-active" else None)
    stack.release(0.0)
    f_max = 3000.0  # controller defaults: active.force_max_N
    for i, vals in enumerate(samples):
        dt = dts[i % len(dts)]
        m = Measurement(i * 1e-3, *vals, valid=all(math.isfinite(v) for v in vals))
        c = stack.step(m, dt)
        assert math.isfinite(c.current_mA) and math.isfinite(c.force_N)
        assert 0.0 <= c.current_mA <= I_MAX
        if actuator == "active":  # (semi-active: force_N is what the current aims at)
            assert abs(c.force_N) <= f_max
        assert c.mode in (0, 1, 2)
        if not m.valid:
            assert not c.enable and c.current_mA == 0.0 and c.force_N == 0.0


@pytest.fixture(scope="module")
def small_log(tmp_path_factory):
    from bench import cli_run
    d = tmp_path_factory.mktemp("fuzzlog")
    cfg = d / "cfg.yaml"
    cfg.write_text("loop:\n  duration_s: 0.15\npreflight:\n  window_s: 0.05\n")
    assert cli_run.main(["--drop", "0.1", "--lockstep", "--config", str(cfg), "--out",
                         str(d / "run"), "--json"]) == 0
    return (d / "run" / "log.mcap").read_bytes()


@settings(max_examples=120, deadline=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_mutated_logs_read_or_fail_with_a_log_error(small_log, tmp_path, data):
    blob = bytearray(small_log)
    for _ in range(data.draw(st.integers(1, 6))):
        op = data.draw(st.sampled_from(["flip", "cut", "insert", "zero"]))
        i = data.draw(st.integers(0, max(0, len(blob) - 1)))
        if op == "flip":
            blob[i] ^= data.draw(st.integers(1, 255))
        elif op == "cut":
            del blob[i:]
        elif op == "insert":
            blob[i:i] = data.draw(st.binary(min_size=1, max_size=16))
        else:
            blob[i:i + 8] = bytes(8)
        if not blob:
            break
    p = tmp_path / "m.mcap"
    p.write_bytes(bytes(blob))
    for reader in (read_log, load_run):
        try:
            reader(str(p))
        except LogError as e:
            assert "\n" not in str(e) and str(p) in str(e)
