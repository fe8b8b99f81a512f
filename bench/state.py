"""Run state machine and fault codes.

IDLE -> PREFLIGHT -> ARMED -> RELEASED -> CONTROL (impact detected) -> SETTLED -> DONE,
and FAULT from any state but DONE. FAULT is latched: the only way out is DONE (the run ends with the
valve in fail-safe). `valve_enabled` says whether the loop may command the valve at all; everything
else gets the fail-safe command (current 0, enable off: the passive damper alone).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum
from typing import Callable


class RunState(str, Enum):
    IDLE = "IDLE"
    PREFLIGHT = "PREFLIGHT"
    ARMED = "ARMED"
    RELEASED = "RELEASED"
    CONTROL = "IMPACT/CONTROL"
    SETTLED = "SETTLED"
    DONE = "DONE"
    FAULT = "FAULT"


_NEXT = {
    RunState.IDLE: {RunState.PREFLIGHT},
    RunState.PREFLIGHT: {RunState.ARMED},
    RunState.ARMED: {RunState.RELEASED},
    RunState.RELEASED: {RunState.CONTROL, RunState.SETTLED},  # SETTLED: the drop ended, no impact
    RunState.CONTROL: {RunState.SETTLED},
    RunState.SETTLED: {RunState.DONE},
    RunState.FAULT: {RunState.DONE},
    RunState.DONE: set(),
}

# The valve may be driven (test current in preflight, the law after release); fail-safe elsewhere.
VALVE_ENABLED_STATES = {RunState.PREFLIGHT, RunState.RELEASED, RunState.CONTROL}


class FaultCode(str, Enum):
    """Named fault codes. The value is the operator-facing description."""
    ABORT = "operator abort (signal)"
    BUS_DOWN = "CAN bus not available"
    BUS_ERROR_PASSIVE = "CAN controller error-passive"
    BUS_OFF = "CAN controller bus-off"
    SENSOR_SILENT = "sensor channel silent"
    SENSOR_RATE = "sensor channel below its rate"
    SENSOR_STALE = "sensor counter frozen (stale data)"
    SENSOR_COUNTER = "sensor counter jumped (frames lost)"
    SENSOR_CRC = "sensor frame CRC errors"
    SENSOR_DLC = "sensor frame with wrong DLC"
    SENSOR_RANGE = "sensor value out of range or not finite"
    UNKNOWN_IDS = "burst of unknown CAN IDs"
    TARE = "tare outside limits"
    NOT_TOP_OUT = "stroke not at top-out before release"
    VALVE_ECHO = "valve did not echo the test current"
    VALVE_SILENT = "valve status silent"
    VALVE_FAULT = "valve reports a fault"
    DROP_HEIGHT = "drop height outside the rig's limit"
    LOG_PATH = "log path not writable"
    LOG_WRITE = "log writer failed"
    OVERRUN_BUDGET = "too many late cycles while controlling"
    COMMAND_INVALID = "controller produced an invalid command"
    CONTROLLER_ERROR = "controller raised an error"
    RIG_FAULT = "rig reports a fault or E-stop"
    RIG_NOT_READY = "rig did not reach the expected state"
    PLANT_LOST = "no frames from the rig/plant"
    SENSOR_DUPLICATE = "sensor frame duplicated"
    SENSOR_REPLAY = "sensor frame replayed (counter rewound)"
    SENSOR_ORDER = "sensor frames out of order"
    TX_REFUSED = "VALVE_CMD refused by the bus in consecutive cycles (transmit queue full)"


@dataclass(frozen=True)
class Fault:
    """A fault: what (code), where (channel), when, the reported values as fields. `detail` is
    the operator's text only: nothing decides on it."""
    code: FaultCode
    t: float  # s since release, or since the run started when `before_release`
    channel: str = ""
    detail: str = ""
    cycle: int = -1
    before_release: bool = False
    bits: int = 0  # VALVE_FAULT: VALVE_STATUS.Faults (codec.ValveFaultBits), WATCHDOG also set
    # when its Watchdog signal is
    rig_code: int = 0  # RIG_FAULT: RIG_STATUS.FaultCode (codec.RigFaultCode)
    expected: bool = False  # the rig's report of our own abort: confirms the fail-safe

    def message(self) -> str:
        """One operator line: what, which channel, when."""
        where = f" [{self.channel}]" if self.channel else ""
        extra = f": {self.detail}" if self.detail else ""
        when = (f"{self.t:.3f} s into the run, before release" if self.before_release
                else f"t={self.t:+.3f} s after release")
        return f"FAULT {self.code.name}{where} at {when}: {self.code.value}{extra}"

    def as_dict(self) -> dict:
        return {"code": self.code.name, "t": self.t, "channel": self.channel,
                "detail": self.detail, "cycle": self.cycle,
                "before_release": self.before_release, "bits": self.bits,
                "message": self.message()}


class TransitionError(RuntimeError):
    pass


@dataclass
class Transition:
    t: float
    src: RunState
    dst: RunState
    reason: str


@dataclass
class RunStateMachine:
    state: RunState = RunState.IDLE
    history: list = field(default_factory=list)
    faults: list = field(default_factory=list)  # every fault raised (the first one latched)
    listener: Callable[[str, dict], None] | None = None  # (kind, payload) for the event log

    def to(self, dst: RunState, t: float, reason: str = "") -> None:
        if dst is RunState.FAULT:
            raise TransitionError("use fault() to enter FAULT")
        if dst not in _NEXT[self.state]:
            raise TransitionError(f"illegal transition {self.state.value} -> {dst.value}")
        self._move(dst, t, reason)

    def fault(self, f: Fault) -> bool:
        """Latch FAULT (unless DONE). Returns True for the first fault, False for later ones."""
        first = not self.faults
        self.faults.append(f)
        if self.listener:
            self.listener("fault", f.as_dict())
        if self.state not in (RunState.FAULT, RunState.DONE):
            self._move(RunState.FAULT, f.t, f.code.name)
        return first

    def _move(self, dst: RunState, t: float, reason: str) -> None:
        tr = Transition(t, self.state, dst, reason)
        self.history.append(tr)
        self.state = dst
        if self.listener:
            self.listener("state", {"t": t, "from": tr.src.value, "to": dst.value,
                                    "reason": reason})

    @property
    def faulted(self) -> bool:
        return bool(self.faults)

    @property
    def first_fault(self) -> Fault | None:
        return self.faults[0] if self.faults else None

    @property
    def valve_enabled(self) -> bool:
        return self.state in VALVE_ENABLED_STATES and not self.faults

    def visited(self) -> list:
        return [RunState.IDLE] + [tr.dst for tr in self.history]
