"""The 7-bit sample counter and the sensor-silence timeout: a timeout that would let the counter
jump half its range (where RigIO reads a frame as replayed, and 128 as none lost) before the
silence fault is refused by the config; at the boundary the frames after a silence still unwrap
to the right sample index."""
import can
import pytest

from bench import sample_counter
from bench.config import ConfigError, validate
from bench.monitor import Monitor
from bench.state import FaultCode
from drivers.codec import SAMPLE_MODULO, Encoder, SensorSample
from drivers.rig_io import PollResult, RigIO
from fakebus import ListBus


def _frames(enc, k):
    return [can.Message(arbitration_id=f, data=d, is_extended_id=False)
            for f, d in enc.sensor(SensorSample(k, 9.8, 9.8, 9.8, 0.0, 0.0))]


def test_the_default_timeouts_are_well_inside():
    for n in (3, 10):  # the lab's and the shared host's default
        assert sample_counter.jump_after_silence(n, 1000.0, 1000.0) < sample_counter.LIMIT


def test_refused_one_past_the_boundary_with_one_line():
    n = sample_counter.max_timeout_cycles(1000.0, 1000.0)
    assert n == 61  # 61 + 1 cycles of silence + 1: a jump of 63 < 64
    validate({"faults": {"sensor_timeout_cycles": n}})
    with pytest.raises(ConfigError) as e:
        validate({"faults": {"sensor_timeout_cycles": n + 1}})
    msg = str(e.value)
    assert "\n" not in msg and "faults.sensor_timeout_cycles: 62" in msg and "at most 61" in msg


def test_the_bound_follows_the_rates():
    # faster sensors than the loop: more samples per silent cycle
    assert sample_counter.max_timeout_cycles(1000.0, 2000.0) == 30
    cfg = validate({})
    cfg["faults"]["sensor_timeout_cycles"] = 31
    assert "at most 30" in sample_counter.check(cfg, "x.yaml", fs_hz=2000.0)
    cfg["faults"]["sensor_timeout_cycles"] = 30
    assert sample_counter.check(cfg, "x.yaml", fs_hz=2000.0) is None


def test_the_monitor_fires_when_the_formula_says():
    """Independent of the formula: a lockstep silence through the monitor, cycle by cycle."""
    n = 7
    m = Monitor(validate({"faults": {"sensor_timeout_cycles": n}})["faults"], 1000.0, 1000.0)
    seen = [can.Message(arbitration_id=i, data=bytes(8), is_extended_id=False)
            for i in (0x100, 0x101, 0x120)]
    m.check(0.0, 0.0, PollResult(), seen, 0, True)
    fired = next(c for c in range(1, 100) if any(
        f.code is FaultCode.SENSOR_SILENT
        for f in m.check(c * 1e-3, 0.0, PollResult(), [], c, True)))
    lost = fired                      # one sample per cycle from the last one heard
    assert lost + 1 == sample_counter.jump_after_silence(n, 1000.0, 1000.0)


@pytest.mark.parametrize("jump,ok", [(sample_counter.LIMIT - 1, True),
                                     (sample_counter.LIMIT, False),
                                     (sample_counter.LIMIT + 1, False)])
def test_rigio_unwraps_the_largest_allowed_jump_and_not_one_more(jump, ok):
    enc, bus = Encoder(), ListBus()
    io = RigIO(bus)
    for k in range(3):
        bus.q += _frames(enc, k)
    io.poll()
    for k in range(3, 2 + jump):      # lost: encoded (counters move on), never delivered
        _frames(enc, k)
    bus.q += _frames(enc, 2 + jump)
    r = io.poll()
    if ok:
        assert [s.index for s in r.samples] == [2 + jump]
    else:  # from half the range on it reads as an old frame (or a repeat): not as new data
        assert not r.samples and {e.kind for e in r.errors} <= {"replay", "counter"}
    assert SAMPLE_MODULO == 128
