"""Intact frames that are not new (duplicated, replayed, out of order) and a transmit queue that
refuses frames (ENOBUFS): what RigIO reports, what the monitor names, what the FaultBus injects.
The end-to-end rows (a drop, the safe state within 3 cycles, the FAULT line, the log to the end
of the drop) are in tests/test_faults_catalogue.py."""
import errno

import can
import pytest

from bench.clock import LockstepClock
from bench.config import validate
from bench.monitor import Monitor
from bench.state import FaultCode
from drivers import codec
from drivers.codec import Encoder, SensorSample
from drivers.faultbus import FaultBus
from drivers.rig_io import PAIR_WINDOW, RigIO
from drivers.tx_retry import preflight_warnings, queue_full, retry_until, txqueuelen_warning
from fakebus import ListBus

FCFG = validate({})["faults"]


def _msgs(enc, k):
    return [can.Message(arbitration_id=fid, data=data, is_extended_id=False)
            for fid, data in enc.sensor(SensorSample(k, 9.8, 9.8, 9.8, 0.0, 0.0))]


def _stream(n):
    enc = Encoder()
    return [_msgs(enc, k) for k in range(n)]


def _poll(io, bus, *msgs):
    bus.feed(*msgs)
    return io.poll()


def test_a_frame_received_twice_in_a_poll_is_a_duplicate_and_not_used():
    s, bus = _stream(4), ListBus()
    io = RigIO(bus)
    _poll(io, bus, *s[0])
    acc, fs = s[1]
    r = _poll(io, bus, acc, acc, fs)
    assert [e.kind for e in r.errors] == ["duplicate"] and len(r.samples) == 1
    f = Monitor(FCFG, 1000.0, 1000.0).check(0.0, 0.3, r, [], 1, True)
    assert [(x.code, x.channel) for x in f] == [(FaultCode.SENSOR_DUPLICATE, "SENSOR_ACC")]
    r = _poll(io, bus, *s[2])                      # the stream goes on: no counter error
    assert not r.errors and [x.sample for x in r.samples] == [2]


def test_a_repeat_alone_in_its_poll_is_still_the_frozen_counter():
    s, bus = _stream(3), ListBus()
    io = RigIO(bus)
    _poll(io, bus, *s[0])
    r = _poll(io, bus, s[0][0])
    assert [(e.kind, e.frame) for e in r.errors] == [("counter", None)]


def test_an_earlier_frame_received_again_is_a_replay_and_the_stream_goes_on():
    s, bus = _stream(10), ListBus()
    io = RigIO(bus)
    for k in range(6):
        _poll(io, bus, *s[k])
    r = _poll(io, bus, s[2][1], *s[6])             # SENSOR_FS of sample 2, intact, again
    assert [e.kind for e in r.errors] == ["replay"] and [x.sample for x in r.samples] == [6]
    r = _poll(io, bus, *s[7])
    assert not r.errors                             # the decoder never saw the replay
    m = Monitor(FCFG, 1000.0, 1000.0)
    bus2 = ListBus()
    io2 = RigIO(bus2)
    for k in range(6):
        _poll(io2, bus2, *s[k])
    f = m.check(0.0, 0.3, _poll(io2, bus2, s[2][1]), [], 7, True)
    assert [(x.code, x.channel) for x in f] == [(FaultCode.SENSOR_REPLAY, "SENSOR_FS")]
    assert f[0].message().startswith("FAULT SENSOR_REPLAY [SENSOR_FS]") and \
        "\n" not in f[0].message()


def test_a_replay_older_than_the_history_shows_by_its_sample_counter():
    s, bus = _stream(40), ListBus()
    io = RigIO(bus)
    for k in range(36):
        _poll(io, bus, *s[k])
    # 32 frames back: the same E2E counter (mod 16), so the decoder takes it in sequence
    r = _poll(io, bus, s[4][0])
    assert [e.kind for e in r.errors] == ["replay"] and not r.samples
    assert "sample counter 4 not after 35" in r.errors[0].detail


def test_one_channel_silent_past_half_the_counter_range_leaves_the_other_new():
    # SENSOR_ACC stops after sample 10; SENSOR_FS goes on for 100 more samples (its counters
    # pass the last complete sample's by more than half of 128): its frames are new, not replays
    s, bus = _stream(120), ListBus()
    io = RigIO(bus)
    for k in range(11):
        _poll(io, bus, *s[k])
    kinds = [e.kind for k in range(11, 111) for e in _poll(io, bus, s[k][1]).errors]
    assert kinds == [] and io.samples_received == 11
    for old in (s[100][1], s[7][0]):                 # old frames of either still read as old
        assert [e.kind for e in _poll(io, bus, old).errors] == ["replay"]


def test_a_channel_back_after_a_long_silence_pairs_with_its_own_moment():
    # SENSOR_ACC silent for 139 samples: SENSOR_FS's halves waited for ever, and the returning
    # ACC of sample 150 paired with the FS of sample 22 (the same 7-bit counter, 128 samples
    # earlier): a sample of two moments. Each sample's force here is 5 N its index. (Past the
    # silence fault, which a run has long raised: what the log holds after it.)
    enc = Encoder()
    s = [[can.Message(arbitration_id=fid, data=data, is_extended_id=False)
          for fid, data in enc.sensor(SensorSample(k, 9.8, 9.8, 9.8, 5.0 * k, 0.0))]
         for k in range(220)]
    bus = ListBus()
    io = RigIO(bus)
    for k in range(11):
        _poll(io, bus, *s[k])
    for k in range(11, 150):
        _poll(io, bus, s[k][1])
    assert io.incomplete >= 139 - PAIR_WINDOW and len(io._fs) <= PAIR_WINDOW
    got = [x for k in range(150, 153) for x in _poll(io, bus, *s[k]).samples]
    assert [x.force for x in got] == [750.0, 755.0, 760.0]


def test_frames_swapped_in_one_poll_are_out_of_order_not_frames_lost():
    s, bus = _stream(6), ListBus()
    io = RigIO(bus)
    for k in range(3):
        _poll(io, bus, *s[k])
    r = _poll(io, bus, s[3][1], s[4][0], s[3][0], s[4][1])   # ACC 4 before ACC 3
    assert [e.kind for e in r.errors] == ["order"]           # the jump error replaced
    f = Monitor(FCFG, 1000.0, 1000.0).check(0.0, 0.3, r, [], 4, True)
    assert [x.code for x in f] == [FaultCode.SENSOR_ORDER]
    assert [x.sample for x in r.samples] == [4]               # the late one is not used
    assert not _poll(io, bus, *s[5]).errors


def test_a_real_loss_is_still_frames_lost():
    s, bus = _stream(6), ListBus()
    io = RigIO(bus)
    for k in range(3):
        _poll(io, bus, *s[k])
    r = _poll(io, bus, *s[4])                                  # sample 3 never comes
    assert [e.kind for e in r.errors] == ["counter", "counter"]
    assert {x.code for x in Monitor(FCFG, 1000.0, 1000.0).check(0.0, 0.3, r, [], 4, True)} \
        == {FaultCode.SENSOR_COUNTER}


def test_after_a_resync_the_old_order_says_nothing():
    s, bus = _stream(80), ListBus()
    io = RigIO(bus)
    for k in range(5):
        _poll(io, bus, *s[k])
    io.decoder.reset_counters()                               # e.g. the operator's pause
    r = _poll(io, bus, *s[70])                                # 65 samples on: far "behind"
    assert not r.errors and [x.sample for x in r.samples] == [70]


@pytest.mark.parametrize("fault,kind", [("duplicate", "duplicate"), ("replay", "replay"),
                                        ("reorder", "order")])
def test_the_faultbus_injects_them(fault, kind):
    s, inner = _stream(12), ListBus()
    fb = FaultBus(inner, [(fault, 0.004, "acc")], 1000.0)    # after 4 samples of the drop
    io = RigIO(fb)
    fid, data = codec.encode(codec.RigStatus(codec.RIG_RELEASED, True))
    kinds = [[e.kind for e in _poll(io, inner, can.Message(arbitration_id=fid, data=data,
                                                            is_extended_id=False)).errors]]
    for k in range(12):
        kinds.append([e.kind for e in _poll(io, inner, *s[k]).errors])
    assert not any(kinds[:5])                                  # nothing before t
    found = [k for ks in kinds for k in ks]
    assert found == [kind] if fault != "duplicate" else (set(found) == {kind}
                                                         and len(found) == 12 - 4)


def test_enobufs_is_retried_until_the_deadline_on_the_cycles_clock():
    bus, clock = ListBus(), LockstepClock()
    io = RigIO(bus)
    bus.refuse = 3
    io.set_deadline(clock, 1e-3)
    assert io.send_valve(10.0, True, 1) and len(bus.sent) == 1
    assert io.tx_queue_full == 3 and io.tx_retried == 1 and io.tx_refused_run == 0
    assert 0 < clock.now() < 1e-3                             # the retries took (simulated) time
    bus.refuse = 10 ** 6                                       # full for good
    t0 = clock.now()
    io.set_deadline(clock, t0 + 1e-3)
    assert not io.send_valve(10.0, True, 1)
    assert clock.now() <= t0 + 1e-3 and io.tx_refused_run == 1


def test_consecutive_refused_cycles_are_a_fault_after_the_configured_number():
    bus, clock = ListBus(), LockstepClock()
    io = RigIO(bus)
    m = Monitor(FCFG, 1000.0, 1000.0)
    bus.refuse = 10 ** 6
    found = []
    for k in range(5):
        bus.feed()
        res = io.poll()
        found.append([f.code for f in m.check(clock.now(), 0.3, res, [], k, True)])
        io.set_deadline(clock, clock.now() + 1e-3)
        io.send_valve(10.0, True, 1)
        clock.sleep_until(clock.now() + 1e-3)
    n = FCFG["tx_refusals_max"]
    assert found[:n + 1] == [[]] * (n + 1) and found[n + 1] == [FaultCode.TX_REFUSED]


def test_a_refused_abort_goes_out_before_the_next_valve_command():
    bus = ListBus()
    io = RigIO(bus)
    bus.refuse = 1
    assert not io.abort()                                       # no deadline: no retry
    assert io.send_valve(0.0, False, 0)
    assert [m.arbitration_id for m in bus.sent] == [codec.ID_RIG_CMD, codec.ID_VALVE_CMD]


def test_only_a_full_queue_is_retried():
    clock = LockstepClock()
    assert queue_full(can.CanOperationError("x", errno.ENOBUFS))
    e = can.CanOperationError("wrapped")
    e.__cause__ = OSError(errno.ENOBUFS, "No buffer space available")
    assert queue_full(e)
    assert not queue_full(can.CanOperationError("bus-off (injected): frame not sent"))

    def off(msg):
        raise can.CanOperationError("bus-off")
    assert retry_until(off, None, clock, 1e-3) == (False, 0) and clock.now() < 1e-4


@pytest.mark.parametrize("qlen,warned", [(10, True), (99, True), (100, False), (128, False)])
def test_a_short_socketcan_tx_queue_is_warned_at_preflight(tmp_path, qlen, warned):
    (tmp_path / "can0").mkdir()
    (tmp_path / "can0" / "tx_queue_len").write_text(f"{qlen}\n")
    w = preflight_warnings({"interface": "socketcan", "channel": "can0"}, str(tmp_path))
    assert bool(w) is warned
    if warned:
        assert w[0].count("\n") == 0 and f"txqueuelen {qlen} < 100" in w[0]
    assert preflight_warnings({"interface": "unixcan", "channel": "can0"}, str(tmp_path)) == []
    assert txqueuelen_warning("nope", str(tmp_path)) is None   # unreadable: no guess


@pytest.mark.parametrize("spec,msg", [("duplicate:xyz", "not one of acc, fs"),
                                      ("tx-full:0", "number of frames"),
                                      ("tx-full:1.5", "number of frames"),
                                      ("reorder:stroke", "not one of acc, fs")])
def test_bad_arguments_of_the_new_bus_faults_are_one_line(spec, msg):
    from bench.config import ConfigError
    with pytest.raises(ConfigError) as e:
        validate({"faults": {"inject": [spec]}}, "cfg.yaml")
    assert "\n" not in str(e.value) and msg in str(e.value) and "faults.inject[0]" in str(e.value)
