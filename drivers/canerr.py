"""CAN error frames in the SocketCAN encoding (linux/can/error.h), so every bus reports controller
state the same way: a real `can0`, `vcan0` (never has errors unless injected) and `unixcan`
(where they are simulated)."""
from __future__ import annotations

import enum

import can
from can import BusState


class CtrlState(str, enum.Enum):
    """CAN controller fault confinement state (python-can's BusState has no bus-off)."""
    ACTIVE = "error-active"
    WARNING = "error-warning"
    PASSIVE = "error-passive"
    BUS_OFF = "bus-off"

    @property
    def bus_state(self) -> BusState:
        """The nearest python-can BusState (ERROR for error-passive and bus-off)."""
        return BusState.ACTIVE if self in (CtrlState.ACTIVE, CtrlState.WARNING) else BusState.ERROR

    @classmethod
    def parse(cls, value) -> "CtrlState":
        if isinstance(value, cls):
            return value
        for s in cls:
            if value in (s.value, s.name, s.name.lower(), s.name.lower().replace("_", "-")):
                return s
        raise ValueError(f"unknown CAN controller state {value!r}; expected one of "
                         + ", ".join(s.value for s in cls))

# error classes (arbitration_id of an error frame)
CAN_ERR_TX_TIMEOUT = 0x001
CAN_ERR_LOSTARB = 0x002
CAN_ERR_CRTL = 0x004
CAN_ERR_PROT = 0x008
CAN_ERR_TRX = 0x010
CAN_ERR_ACK = 0x020
CAN_ERR_BUSOFF = 0x040
CAN_ERR_BUSERROR = 0x080
CAN_ERR_RESTARTED = 0x100
# data[1] for CAN_ERR_CRTL
CAN_ERR_CRTL_RX_OVERFLOW = 0x01
CAN_ERR_CRTL_TX_OVERFLOW = 0x02
CAN_ERR_CRTL_RX_WARNING = 0x04
CAN_ERR_CRTL_TX_WARNING = 0x08
CAN_ERR_CRTL_RX_PASSIVE = 0x10
CAN_ERR_CRTL_TX_PASSIVE = 0x20
CAN_ERR_CRTL_ACTIVE = 0x40


def error_frame_for_state(state: CtrlState, timestamp: float = 0.0) -> can.Message:
    """The error frame a SocketCAN controller emits on entering `state`."""
    data = bytearray(8)
    if state == CtrlState.BUS_OFF:
        eid = CAN_ERR_BUSOFF
    elif state == CtrlState.PASSIVE:
        eid = CAN_ERR_CRTL
        data[1] = CAN_ERR_CRTL_RX_PASSIVE | CAN_ERR_CRTL_TX_PASSIVE
    elif state == CtrlState.WARNING:
        eid = CAN_ERR_CRTL
        data[1] = CAN_ERR_CRTL_RX_WARNING | CAN_ERR_CRTL_TX_WARNING
    else:
        eid = CAN_ERR_RESTARTED | CAN_ERR_CRTL
        data[1] = CAN_ERR_CRTL_ACTIVE
    return can.Message(timestamp=timestamp, arbitration_id=eid, is_extended_id=False,
                       is_error_frame=True, dlc=8, data=bytes(data))


def state_from_error_frame(msg: can.Message) -> CtrlState | None:
    """The controller state an error frame announces, or None if it announces none
    (e.g. a single protocol error or lost arbitration)."""
    if not msg.is_error_frame:
        return None
    eid = msg.arbitration_id
    d1 = msg.data[1] if len(msg.data) > 1 else 0
    if eid & CAN_ERR_BUSOFF:
        return CtrlState.BUS_OFF
    if eid & CAN_ERR_CRTL:
        if d1 & (CAN_ERR_CRTL_RX_PASSIVE | CAN_ERR_CRTL_TX_PASSIVE):
            return CtrlState.PASSIVE
        if d1 & (CAN_ERR_CRTL_RX_WARNING | CAN_ERR_CRTL_TX_WARNING):
            return CtrlState.WARNING
        if d1 & CAN_ERR_CRTL_ACTIVE:
            return CtrlState.ACTIVE
    if eid & CAN_ERR_RESTARTED:
        return CtrlState.ACTIVE
    return None


def describe_error_frame(msg: can.Message) -> str:
    names = [n for bit, n in ((CAN_ERR_TX_TIMEOUT, "tx-timeout"), (CAN_ERR_LOSTARB, "lost-arb"),
                              (CAN_ERR_CRTL, "controller"), (CAN_ERR_PROT, "protocol"),
                              (CAN_ERR_TRX, "transceiver"), (CAN_ERR_ACK, "no-ack"),
                              (CAN_ERR_BUSOFF, "bus-off"), (CAN_ERR_BUSERROR, "bus-error"),
                              (CAN_ERR_RESTARTED, "restarted")) if msg.arbitration_id & bit]
    return "+".join(names) or "error"
