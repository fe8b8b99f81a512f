"""RigIO: the loop's view of the rig: pairing, calibration, bad frames, commands, bus state."""

import can
import pytest

from drivers import codec
from drivers.calibration import CHANNELS, from_mapping
from drivers.codec import Encoder, SensorSample, RigStatus, ValveStatus
from drivers.rig_io import RigIO
from drivers.unixbus import UnixCanBus
from bench.pipeline import ListBus


def _send(bus, fid, data):
    bus.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))


def test_complete_samples_paired_and_unwrapped(buses):
    rig, loop = buses
    io = RigIO(loop)
    enc = Encoder()
    n = 300                                  # > 2 wraps of the 7-bit sample counter
    for k in range(n):
        a, f = enc.sensor(SensorSample(k, 0.03 * k, 9.81, -9.81, 100.0 + k, 0.001 * (k % 300)))
        if k % 2:
            a, f = f, a                      # order within a sample does not matter
        _send(rig, *a)
        _send(rig, *f)
    res = io.poll()
    assert res.errors == [] and res.frames == 2 * n
    assert [s.index for s in res.samples] == list(range(n))
    assert [s.sample for s in res.samples] == [k % codec.SAMPLE_MODULO for k in range(n)]
    assert res.samples[-1].acc_mq == pytest.approx(0.03 * (n - 1))
    assert res.samples[-1].force == pytest.approx(100.0 + n - 1, abs=0.32)
    assert io.poll().samples == []           # drained


def test_lost_half_frame_is_dropped_not_mispaired(buses):
    rig, loop = buses
    io = RigIO(loop)
    enc = Encoder()
    frames = [enc.sensor(SensorSample(k, float(k), 0, 0, float(k), 0.0)) for k in range(10)]
    for k, (a, f) in enumerate(frames):
        _send(rig, *a)
        if k != 4:                           # SENSOR_FS of sample 4 lost
            _send(rig, *f)
    res = io.poll()
    assert [s.sample for s in res.samples] == [0, 1, 2, 3, 5, 6, 7, 8, 9]
    assert all(s.acc_mq == pytest.approx(s.force, abs=0.35) for s in res.samples)
    # the jump in SENSOR_FS' rolling counter is reported, the frame still used
    assert [e.kind for e in res.errors] == ["counter"]
    assert res.samples[4].index == 5
    for k in range(10, 20):                  # the orphan half is evicted eventually
        for fr in enc.sensor(SensorSample(k, 0, 0, 0, 0, 0)):
            _send(rig, *fr)
    io.poll()
    assert io.incomplete == 1


def test_calibration_applied_raw_kept(buses):
    rig, loop = buses
    chans = {n: {"gain": 1.0} for n in CHANNELS}
    chans["force"] = {"gain": 2.0, "offset": 5.0}
    io = RigIO(loop, calibration=from_mapping({"channels": chans}))
    for fr in Encoder().sensor(SensorSample(0, 9.81, 9.81, 9.81, 100.0, 0.05)):
        _send(rig, *fr)
    s = io.poll().latest
    assert s.force == 205.0 and s.raw.force == 100.0 and s.acc_mq == s.raw.acc_mq


def test_tare_at_rest_through_rigio(buses):
    rig, loop = buses
    io = RigIO(loop)
    enc = Encoder()
    for k in range(50):                       # held at rest, with sensor biases
        for fr in enc.sensor(SensorSample(k, 9.9, 9.7, 9.86, 14.0, 0.002)):
            _send(rig, *fr)
    rest = io.poll().samples
    g = 9.81                                  # the simulated rig's gravity
    io.tare(rest, g=g)
    for fr in enc.sensor(SensorSample(50, 9.9, 9.7, 9.86, 14.0 + 100.0, 0.052)):
        _send(rig, *fr)
    s = io.poll().latest
    assert (s.acc_mq, s.acc_ms, s.acc_mns) == pytest.approx((g, g, g), abs=1e-9)
    assert s.force == pytest.approx(100.0, abs=1e-6) and s.stroke == pytest.approx(0.05, abs=1e-6)
    assert s.raw.force == pytest.approx(114.0, abs=0.32)


def test_bad_frames_counted_never_raise(buses):
    rig, loop = buses
    io = RigIO(loop)
    enc = Encoder()
    fid, good = enc.encode(ValveStatus(20.0, 0.4, 1, True, False))
    _send(rig, fid, good)
    _send(rig, fid, good[:5])                                   # dlc
    _send(rig, fid, bytes([good[0] ^ 1]) + good[1:])            # crc
    _send(rig, 0x7AB, bytes(8))                                 # unknown id
    rig.send(can.Message(arbitration_id=codec.ID_SENSOR_ACC, data=bytes(8), is_extended_id=True))
    rig.send(can.Message(arbitration_id=codec.ID_SENSOR_ACC, is_remote_frame=True, dlc=8,
                         is_extended_id=False))
    _send(rig, fid, good)                                       # repeated counter
    fid2, st = enc.encode(RigStatus(codec.RIG_ARMED, False, armed=True, drop_height=0.4))
    _send(rig, fid2, st)
    res = io.poll()
    assert sorted(e.kind for e in res.errors) == ["counter", "crc", "dlc", "dlc", "unknown_id",
                                                  "unknown_id"]
    assert res.valve_status.spool == pytest.approx(0.4, abs=2.5e-4)
    assert set(io.last_seen) == {fid, fid2}          # bad frames do not count as seen
    assert res.rig_status.state == codec.RIG_ARMED and res.rig_status.armed
    st = io.stats
    assert st["errors"] == {"dlc": 2, "crc": 1, "unknown_id": 2, "counter": 1}
    assert st["errors_by_id"][f"0x{fid:03X}"] == {"dlc": 1, "crc": 1, "counter": 1}


def test_commands_on_the_wire(buses):
    rig, loop = buses
    io = RigIO(loop)
    dec = codec.Decoder()

    class Cmd:                                   # the controller's Command, duck-typed
        current_mA, force_N, enable, mode = 12.5, 0.0, True, 1

    assert io.send_valve(30.0, True, 1)
    assert io.send_valve(Cmd())
    assert io.send_valve(0.0, True, 2, force_N=-1500.0)
    assert io.send_valve(float("nan"), True, 1)  # garbage -> fail-safe frame
    assert io.release(0.4)
    got = [dec.decode(m.arbitration_id, m.data) for m in iter(lambda: rig.recv(0.1), None)]
    v = [g for g in got if isinstance(g, codec.ValveCommandFrame)]
    assert [(x.current_mA, x.enable, x.mode, x.force_N) for x in v] == [
        (30.0, True, 1, 0.0), (12.5, True, 1, 0.0), (0.0, True, 2, -1500.0), (0.0, False, 0, 0.0)]
    assert [x.tick for x in v] == [0, 1, 2, 3]
    r = [g for g in got if isinstance(g, codec.RigCommand)]
    assert r[0].command == codec.CMD_RELEASE and r[0].drop_height == pytest.approx(0.4, abs=2e-4)
    assert dec.errors == {} and io.nan_commands == 1
    with pytest.raises(ValueError, match="not one of"):
        io.send_rig_command("jump")


def test_bus_off_surfaced_and_send_fails_softly(ucan_dir):
    loop_bus = UnixCanBus("rio", node="loop")
    rig_bus = UnixCanBus("rio", node="rig")
    try:
        io = RigIO(loop_bus)
        loop_bus.set_state("error-passive")
        res = io.poll()
        assert res.bus_state.value == "error-passive" and len(res.error_frames) == 1
        loop_bus.set_state("bus-off")
        assert io.poll().bus_state.value == "bus-off"
        assert io.send_valve(10.0, True, 1) is False and io.tx_errors == 1
        loop_bus.set_state("error-active")
        assert io.poll().bus_state.value == "error-active"
        assert io.send_valve(10.0, True, 1) is True
        assert rig_bus.recv(1.0).arbitration_id == codec.ID_VALVE_CMD
    finally:
        loop_bus.shutdown()
        rig_bus.shutdown()


from hypothesis import given, settings, strategies as st  # noqa: E402


@settings(max_examples=150, deadline=None)
@given(n=st.integers(1, 300), lost=st.sets(st.integers(0, 599), max_size=60),
       garbage=st.sets(st.integers(0, 599), max_size=20))
def test_property_pairing_never_mixes_samples(n, lost, garbage):
    enc = Encoder()
    frames = []
    for k in range(n):
        # channels encode k so that a wrong pairing is visible: acc_mq*10 == force/0.625*0.3
        for j, (fid, data) in enumerate(enc.sensor(SensorSample(k, (k % 1000) * 0.03, 0, 0,
                                                                (k % 1000) * 0.625, 0.0))):
            i = 2 * k + j
            if i in lost:
                continue
            if i in garbage:
                data = bytes([data[0] ^ 0x5A]) + data[1:]
            frames.append(can.Message(arbitration_id=fid, data=data, is_extended_id=False))
    io = RigIO(ListBus(frames))
    out = io.poll().samples
    delivered = [k for k in range(n) if not ({2 * k, 2 * k + 1} & (lost | garbage))]
    assert len(out) == len(delivered)
    for s, k in zip(out, delivered):
        assert s.sample == k % codec.SAMPLE_MODULO
        assert round(s.acc_mq / 0.03) == round(s.force / 0.625) == k % 1000
    # the unwrapped index is right as long as no gap reaches half the counter range
    gaps = [b - a for a, b in zip(delivered, delivered[1:])]
    if delivered and all(g < codec.SAMPLE_MODULO // 2 for g in gaps):
        assert [s.index - out[0].index for s in out] == [k - delivered[0] for k in delivered]


def test_a_calibrated_value_that_overflows_reaches_the_law_as_an_invalid_sample():
    # The finite check on the hot path (bench.pipeline, inline arithmetic instead of
    # math.isfinite per value) must still flag inf and NaN on any channel: the law then holds
    # the valve fail-safe for that tick instead of integrating garbage.
    import dataclasses
    import math

    from bench.offline import plant_model_from_rig, valve_params_from_rig
    from bench.pipeline import Pipeline, measurement
    from controller.registry import make_stack
    from controller.types import FAILSAFE
    from drivers.calibration import Calibration
    from sim_plant.rig import load_rig

    rig = load_rig()
    for ch in CHANNELS:
        cal = Calibration.identity()
        chans = dict(cal.channels)
        # finite coefficients whose result overflows to inf for every reading used here
        chans[ch] = dataclasses.replace(chans[ch], coeffs=(1.79e308, 1e308))
        bus = ListBus()
        io = RigIO(bus, calibration=Calibration(chans, "overflowing"))
        stack = make_stack("pid-mq", "semi-active", None, plant_model_from_rig(rig),
                           valve_params_from_rig(rig))
        pipe = Pipeline(stack, 1000.0, (0.4,) * 3)
        pipe.release()
        enc = Encoder()
        fid, data = enc.encode(RigStatus(codec.RIG_RELEASED, True))
        frames = [can.Message(arbitration_id=fid, data=data, is_extended_id=False)]
        steps = []
        for k in range(3):
            for f, d in enc.sensor(SensorSample(k, 9.0, 9.0, 9.0, 50.0, 0.01)):
                frames.append(can.Message(arbitration_id=f, data=d, is_extended_id=False))
            bus.frames.extend(frames)
            steps += pipe.observe(io.poll().samples, frames)
            frames = []
        assert len(steps) == 3, ch
        for s in steps:
            assert math.isinf(getattr(s.m, ch)) and s.m.valid is False, ch
            assert s.cmd == FAILSAFE, ch
            assert measurement(io.latest_sample, 0.0).valid is False
    # and NaN / finite through the function form
    s = SensorSample(0, 9.0, 9.0, 9.0, float("nan"), 0.0)
    assert measurement(s, 0.0).valid is False
    assert measurement(dataclasses.replace(s, force=-1e300), 0.0).valid is True
