"""The health monitor: what a poll saw -> named faults, with the configured thresholds."""
import can
import pytest

from bench.config import validate
from bench.loop import CycleInfo
from bench.monitor import Monitor
from bench.state import FaultCode
from drivers import codec
from drivers.canerr import CtrlState
from drivers.codec import FrameError, ValveStatus
from drivers.rig_io import PollResult

FCFG = validate({})["faults"]


def _frames(*ids):
    return [can.Message(arbitration_id=i, data=bytes(8), is_extended_id=False) for i in ids]


def _mon():
    return Monitor(FCFG, loop_rate_hz=1000.0, sample_rate_hz=1000.0)


def codes(faults):
    return [(f.code, f.channel) for f in faults]


def test_healthy_cycles_raise_nothing():
    m = _mon()
    for k in range(50):
        res = PollResult(valve_status=ValveStatus(0.0, 0.0, 0, False, False) if k % 10 == 0
                         else None)
        assert m.check(k * 1e-3, k * 1e-3, res, _frames(codec.ID_SENSOR_ACC, codec.ID_SENSOR_FS,
                                                        codec.ID_VALVE_STATUS), k, True) == []


def test_bus_state():
    m = _mon()
    assert codes(m.check(0, 0, PollResult(bus_state=CtrlState.BUS_OFF), [], 0, False)) == \
        [(FaultCode.BUS_OFF, "bus")]
    assert codes(m.check(0, 0, PollResult(bus_state=CtrlState.PASSIVE), [], 0, False)) == \
        [(FaultCode.BUS_ERROR_PASSIVE, "bus")]
    assert m.check(0, 0, PollResult(bus_state=CtrlState.WARNING), [], 0, False) == []


def test_crc_errors_beyond_the_allowance():
    m = _mon()
    crc = FrameError("crc", codec.ID_SENSOR_FS, "bad crc")
    got = [m.check(k * 1e-3, 0, PollResult(errors=[crc]), [], k, True)
           for k in range(FCFG["crc_errors_max"] + 1)]
    assert all(g == [] for g in got[:-1])
    assert codes(got[-1]) == [(FaultCode.SENSOR_CRC, "SENSOR_FS")]


def test_stale_counter_needs_consecutive_repeats():
    m = _mon()
    stale = FrameError("counter", codec.ID_SENSOR_ACC, "counter 3 repeated")
    out = []
    for k in range(FCFG["stale_cycles"]):
        out += m.check(k * 1e-3, 0, PollResult(errors=[stale]), _frames(codec.ID_SENSOR_ACC), k,
                       True)
    assert codes(out) == [(FaultCode.SENSOR_STALE, "SENSOR_ACC")]


def test_lost_frames_and_dlc_and_range():
    m = _mon()
    jump = FrameError("counter", codec.ID_SENSOR_FS, "frames lost", frame=object())
    dlc = FrameError("dlc", codec.ID_SENSOR_ACC, "dlc 5")
    rng = FrameError("range", codec.ID_SENSOR_FS, "stroke out of range")
    got = m.check(0, 0, PollResult(errors=[jump, dlc, rng]), [], 0, True)
    assert codes(got) == [(FaultCode.SENSOR_COUNTER, "SENSOR_FS"),
                          (FaultCode.SENSOR_DLC, "SENSOR_ACC"),
                          (FaultCode.SENSOR_RANGE, "SENSOR_FS")]


def test_silence_after_the_timeout_only_for_a_channel_once_heard():
    m = _mon()
    assert m.check(0.0, 0, PollResult(), _frames(codec.ID_SENSOR_FS), 0, True) == []
    timeout = m.sensor_timeout_s
    assert timeout == pytest.approx(0.010)
    for k in range(1, 11):   # one check a period, as the loop runs
        assert m.check(k * 1e-3, 0, PollResult(), [], k, True) == [], k
    got = m.check(0.011, 0.3, PollResult(), [], 11, True)
    assert codes(got) == [(FaultCode.SENSOR_SILENT, "SENSOR_FS")]
    assert "no frame for" in got[0].message() and "t=+0.300 s" in got[0].message()
    assert m.away_s == 0.0


def _watch(m, t0, t1, frames=()):
    """One check a 1 ms period over [t0, t1): the faults found."""
    out = []
    for k in range(round(t0 * 1e3), round(t1 * 1e3)):
        out += m.check(k * 1e-3, k * 1e-3, PollResult(), _frames(*frames), k, False)
    return out


def test_a_stall_of_the_loop_itself_is_not_the_sensors_silence():
    # sensors every ms to t = 0.1 s; then the host stops the loop (and the rig) for 12 ms, more
    # than the 10 ms timeout: the loop wakes first, sees no frame yet
    m = _mon()
    assert _watch(m, 0.0, 0.1, [codec.ID_SENSOR_FS, codec.ID_SENSOR_ACC]) == []
    assert m.check(0.112, 0.112, PollResult(), [], 112, False) == []
    assert m.away_s == pytest.approx(0.012)  # 99 -> 112 ms: one period was the loop's
    # the sensors back at the next cycle: nothing to report
    assert _watch(m, 0.113, 0.2, [codec.ID_SENSOR_FS, codec.ID_SENSOR_ACC]) == []
    # the same 12 ms without a frame while the loop watched is a silence, as before
    m = _mon()
    _watch(m, 0.0, 0.1, [codec.ID_SENSOR_FS, codec.ID_SENSOR_ACC])
    got = _watch(m, 0.1, 0.112)
    assert {(f.code, f.channel) for f in got} == {(FaultCode.SENSOR_SILENT, "SENSOR_FS"),
                                                  (FaultCode.SENSOR_SILENT, "SENSOR_ACC")}
    assert got[0].cycle == 110  # (the last frames at 99 ms: more than 10 ms at 110)


def test_the_loops_own_stall_while_controlling_counts_against_the_overrun_budget():
    # the sample-locked loop skips no deadline when the rig stalls with it (info.skipped 0):
    # the cycles it did not run count; with the clock (skipped given) they are not counted twice
    budget = FCFG["overrun_budget"]
    for skipped in (0, 14):
        m = _mon()
        info = CycleInfo(k=114, deadline=0.114, wake=0.114, skipped=skipped, dt=0.015)
        _watch(m, 0.0, 0.1, [codec.ID_SENSOR_FS, codec.ID_SENSOR_ACC])
        m.check(0.1, 0.1, PollResult(), _frames(codec.ID_SENSOR_FS), 100, True)
        assert m.check(0.115, 0.115, PollResult(), _frames(codec.ID_SENSOR_FS), 115, True,
                       info) == []
        assert m.late_in_control == 14
    # a longer one: the loop's fault, first of the cycle's (what the valve's watchdog then
    # reports is its consequence)
    m = _mon()
    _watch(m, 0.0, 0.1, [codec.ID_SENSOR_FS, codec.ID_SENSOR_ACC])
    m.check(0.1, 0.1, PollResult(), _frames(codec.ID_SENSOR_FS), 100, True)
    vs = ValveStatus(0.0, 0.0, 0, False, watchdog=True)
    got = m.check(0.101 + 1e-3 * (budget + 1), 0.13, PollResult(valve_status=vs),
                  _frames(codec.ID_SENSOR_FS), 130, True)
    assert got[0].code is FaultCode.OVERRUN_BUDGET and f"{budget + 1} missed" in got[0].detail
    valve = [f for f in got[1:] if f.code is FaultCode.VALVE_FAULT]
    assert valve and valve[0].detail == "fault bits 0x00, watchdog tripped"
    # not controlling: not counted
    m = _mon()
    _watch(m, 0.0, 0.1, [codec.ID_SENSOR_FS])
    assert m.check(0.2, 0.2, PollResult(), _frames(codec.ID_SENSOR_FS), 200, False) == []
    assert m.late_in_control == 0


def test_a_stall_longer_than_the_sample_counter_spans_is_a_silence_at_once():
    # 1 kHz: a silence past 61 ms could hide the 7-bit counter's wrap, watched or not
    from bench.sample_counter import max_timeout_cycles
    span = max_timeout_cycles(1000.0, 1000.0) * 1e-3
    m = _mon()
    _watch(m, 0.0, 0.1, [codec.ID_SENSOR_FS, codec.ID_SENSOR_ACC])
    assert m.check(0.099 + span - 5e-4, 0.1, PollResult(), [], 160, False) == []
    m = _mon()
    _watch(m, 0.0, 0.1, [codec.ID_SENSOR_FS, codec.ID_SENSOR_ACC])
    got = m.check(0.1 + span, 0.1, PollResult(), [], 161, False)
    assert {(f.code, f.channel) for f in got} == {(FaultCode.SENSOR_SILENT, "SENSOR_FS"),
                                                  (FaultCode.SENSOR_SILENT, "SENSOR_ACC")}


def test_a_silence_that_outlasts_the_loops_stall_is_still_found():
    # the sensors die at 0.1 s and the loop stalls 12 ms: once back, it faults after the
    # timeout it watched (not never, not at once)
    m = _mon()
    _watch(m, 0.0, 0.1, [codec.ID_SENSOR_FS, codec.ID_SENSOR_ACC])
    assert m.check(0.112, 0.112, PollResult(), [], 112, False) == []
    got = _watch(m, 0.113, 0.2)
    assert got and got[0].code is FaultCode.SENSOR_SILENT
    assert got[0].cycle == 122   # 99 ms + 1 ms watched before the stall, > 10 ms after it
    assert got[0].detail == ("no frame for 11.0 ms while the loop watched, 12.0 ms more while it "
                             "did not run itself (the 7-bit sample counter spans 61 ms)")


def test_valve_watchdog_and_rig_estop():
    m = _mon()
    vs = ValveStatus(0.0, 0.0, 0, False, True, codec.FAULT_WATCHDOG)
    rs = codec.RigStatus(codec.RIG_ESTOP, True, estop=True, fault_code=5)
    got = m.check(0, 0, PollResult(valve_status=vs, rig_status=rs), [], 0, True)
    assert codes(got) == [(FaultCode.VALVE_FAULT, "VALVE_STATUS"),
                          (FaultCode.RIG_FAULT, "RIG_STATUS")]


def test_overrun_budget_counts_only_while_controlling():
    m = _mon()
    budget = FCFG["overrun_budget"]
    late = CycleInfo(k=0, deadline=0.0, wake=0.0, skipped=budget + 1, dt=0.0)
    assert m.check(0, 0, PollResult(), [], 0, False, late) == []  # preflight: not counted
    got = m.check(0, 0, PollResult(), [], 1, True, late)
    assert codes(got) == [(FaultCode.OVERRUN_BUDGET, "loop")]


def test_faults_carry_the_reported_bits_and_rig_code():
    m = _mon()
    vs = ValveStatus(0.0, 0.0, 0, False, True, codec.FAULT_OPEN_COIL)
    rs = codec.RigStatus(codec.RIG_FAULT, False, fault_code=codec.RigFaultCode.WATCHDOG)
    v, r = m.check(0, 0, PollResult(valve_status=vs, rig_status=rs), [], 0, True)
    assert v.bits == codec.FAULT_OPEN_COIL | codec.FAULT_WATCHDOG  # the Watchdog signal too
    assert r.rig_code == codec.RigFaultCode.WATCHDOG and r.bits == 0


def _after_abort(m, vs=None, rs=None, k=0):
    return m.supervise(k * 1e-3, 0, PollResult(valve_status=vs, rig_status=rs), [], k, True)


def test_our_abort_reported_back_is_expected_once_and_nothing_else_is():
    forced = ValveStatus(0.0, 0.0, 0, False, False, codec.FAULT_FORCED_FAILSAFE)
    aborted = codec.RigStatus(codec.RIG_FAULT, False, fault_code=codec.RigFaultCode.ABORTED)
    m = _mon()
    # before the abort the same reports are faults
    assert [f.expected for f in _after_abort(m, forced, aborted)] == [False, False]
    m = _mon()
    m.aborted = True
    got = _after_abort(m, forced, aborted)
    assert codes(got) == [(FaultCode.VALVE_FAULT, "VALVE_STATUS"),
                          (FaultCode.RIG_FAULT, "RIG_STATUS")] and all(f.expected for f in got)
    assert _after_abort(m, forced, aborted, 1) == []  # confirmed once per code
    # decided on the values, not the text: fault code 30 reads "fault code 30", the E-stop and
    # the watchdog on top of the forced fail-safe are faults of their own
    m = _mon()
    m.aborted = True
    other = codec.RigStatus(codec.RIG_FAULT, False, fault_code=30)
    estop = codec.RigStatus(codec.RIG_ESTOP, False, estop=True,
                            fault_code=codec.RigFaultCode.ESTOP)
    wd = ValveStatus(0.0, 0.0, 0, False, True, codec.FAULT_FORCED_FAILSAFE)
    assert [f.expected for f in _after_abort(m, wd, other)] == [False, False]
    assert [f.expected for f in _after_abort(m, None, estop, 1)] == [False]


def test_supervise_runs_the_rules_after_the_checks():
    from drivers.codec import SensorSample
    m = _mon()
    s = SensorSample(0, 9.8, 9.8, 9.8, 0.0, 0.0, clipped=int(codec.ClippedBits.FORCE))
    got = m.supervise(0, 0, PollResult(samples=[s]), [], 0, True)
    assert codes(got) == [(FaultCode.SENSOR_RANGE, "force")]
    assert m.check(0, 0, PollResult(samples=[s]), [], 1, True) == []  # the rule, not check
