"""The fault catalogue end to end (docs/reliability.md is the same cases, `bench-reliability`):
a real drop with one fault injected mid-control through `faults.inject`; everything asserted is
read back from the run's MCAP log: the named code, one FAULT line, the first fail-safe VALVE_CMD
on the bus within 3 cycles of the detection (and every later one fail-safe), the valve driven by
the law just before, the abort to the rig, a complete log, and bench-replay bit for bit."""
import pytest

from bench import reliability as R

pytestmark = pytest.mark.faults


@pytest.mark.parametrize("case", R.CASES, ids=[c.spec for c in R.CASES])
def test_fault_is_caught_fails_safe_and_is_logged(case, tmp_path):
    row = R.run_case(case, tmp_path)
    # (a real-time row may measure that another fault is the right first one: row.why)
    assert row.code == case.expect or row.alt_expected, (row.message, row.problems)
    assert row.event_logged and row.message.startswith(f"FAULT {row.code}") \
        and "\n" not in row.message
    assert row.log_complete
    if case.before_release:
        assert not row.released          # preflight refused: nothing moved
        assert row.replay_mismatches == 0
        return
    assert row.was_enabled               # the law drove the valve until the fault
    # a real-time row's bound may follow the host's starvation measured in the run (row.why)
    assert row.detected_after is not None and 0 <= row.detected_after <= row.detect_bound
    if case.bus_off:
        # nothing can be sent: the rig's own command watchdog (20 ms on its clock, however late
        # its thread runs) fails the valve safe
        assert row.watchdog_ok, row.watchdog
    else:
        assert row.failsafe_after_detection is not None
        assert row.failsafe_after_detection <= row.failsafe_bound
        assert row.all_failsafe_after and row.valve_cmd == "mode 0, enable 0, 0 mA"
        assert row.abort_sent
        # and the simulated valve really is passive within a few ticks of the fault's frame
        if row.rig_valve_failsafe_after is not None:
            assert row.rig_valve_failsafe_after <= row.detect_bound + R.SAFE_CYCLES + 1
    assert row.replay_rc == 0 and row.replay_bit_exact
    assert row.ok, row.problems


def test_analysis_sees_a_run_without_fault_as_such(tmp_path):
    """The analysis must be able to fail: on a healthy run it finds no fault and no switch."""
    from bench.config import validate
    from bench.run import DropRun
    cfg = validate(R.BASE_CFG, "healthy")
    res = DropRun(cfg, R.DROP_M, R.CONTROLLER, "semi-active", tmp_path / "ok", lockstep=True,
                  rate_hz=R.RATE_HZ).execute()
    a = R.analyse(res.log_path, R.T_FAULT)
    assert a["fault"] is None and a["detect_cycle"] is None
    assert a["was_enabled"] and a["log_complete"]
    case = R.Case("none", "x@t=0.3", "SENSOR_CRC", "nothing")
    row = R.Row("none", "x", "nothing", "lockstep", "SENSOR_CRC")
    row.log_complete, row.replay_rc, row.replay_bit_exact = True, 0, True
    R.judge(row, case)
    assert not row.ok and any("expected SENSOR_CRC" in p for p in row.problems)
