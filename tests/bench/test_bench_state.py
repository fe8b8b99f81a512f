"""Run state machine: the nominal path, illegal transitions, latched faults."""
import pytest

from bench.state import Fault, FaultCode, RunState, RunStateMachine, TransitionError

NOMINAL = [RunState.PREFLIGHT, RunState.ARMED, RunState.RELEASED, RunState.CONTROL,
           RunState.SETTLED, RunState.DONE]


def test_nominal_path_and_valve_enable():
    events = []
    sm = RunStateMachine(listener=lambda kind, p: events.append((kind, p["to"])))
    enabled = []
    for i, s in enumerate(NOMINAL):
        sm.to(s, t=float(i))
        enabled.append(sm.valve_enabled)
    assert sm.visited() == [RunState.IDLE] + NOMINAL
    # the valve is only driven in preflight (test current) and after release
    assert enabled == [True, False, True, True, False, False]
    assert [e[1] for e in events] == [s.value for s in NOMINAL]


@pytest.mark.parametrize("src,dst", [(RunState.IDLE, RunState.ARMED),
                                     (RunState.PREFLIGHT, RunState.RELEASED),
                                     (RunState.ARMED, RunState.CONTROL)])
def test_skipping_a_state_is_illegal(src, dst):
    sm = RunStateMachine()
    for s in NOMINAL[:NOMINAL.index(src) + 1] if src is not RunState.IDLE else []:
        sm.to(s, 0.0)
    with pytest.raises(TransitionError, match="illegal transition"):
        sm.to(dst, 0.0)


@pytest.mark.parametrize("at", NOMINAL[:-1])
def test_fault_latches_from_any_state_and_disables_the_valve(at):
    sm = RunStateMachine()
    for s in NOMINAL[:NOMINAL.index(at) + 1]:
        sm.to(s, 0.0)
    assert sm.fault(Fault(FaultCode.SENSOR_SILENT, 0.3, channel="SENSOR_ACC", cycle=300))
    assert sm.state is RunState.FAULT and not sm.valve_enabled
    # a second fault is recorded, the first stays latched
    assert not sm.fault(Fault(FaultCode.BUS_OFF, 0.4))
    assert sm.first_fault.code is FaultCode.SENSOR_SILENT and len(sm.faults) == 2
    for s in NOMINAL[:-1]:
        with pytest.raises(TransitionError):
            sm.to(s, 0.5)
    sm.to(RunState.DONE, 0.6)
    assert sm.state is RunState.DONE and not sm.valve_enabled


def test_fault_message_is_one_line_with_what_where_when():
    m = Fault(FaultCode.SENSOR_CRC, 0.05, channel="SENSOR_FS", detail="3 bad frames").message()
    assert "\n" not in m
    assert m.startswith("FAULT SENSOR_CRC [SENSOR_FS] at t=+0.050 s after release")
    assert "3 bad frames" in m
    m = Fault(FaultCode.TARE, 0.2, before_release=True).message()
    assert "0.200 s into the run, before release" in m


def test_fault_cannot_be_entered_by_to():
    with pytest.raises(TransitionError):
        RunStateMachine().to(RunState.FAULT, 0.0)
