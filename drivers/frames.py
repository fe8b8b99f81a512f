"""The typed frames the codec decodes to and encodes from (one dataclass per DBC message, SI
units), and FrameError for a frame that fails a check. The enumerations their integer fields
take are drivers.codec's (the DBC's VAL_ tables)."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any


@dataclass(slots=True)
class SensorAcc:
    """SENSOR_ACC: accelerometers (specific force, m/s^2: 0 in free fall, +g at rest)."""
    sample: int
    acc_mq: float
    acc_ms: float
    acc_mns: float
    counter: int = 0


@dataclass(slots=True)
class SensorForceStroke:
    """SENSOR_FS: damper force (N, + pushes ms up) and LVDT stroke (m, + in compression)."""
    sample: int
    force: float
    stroke: float
    clipped: int = 0
    counter: int = 0


@dataclass(slots=True)
class SensorSample:
    """One complete sensor sample (both frames of one sample counter), SI.

    `raw` keeps the values as they came off the wire when calibration has been applied."""
    sample: int
    acc_mq: float
    acc_ms: float
    acc_mns: float
    force: float
    stroke: float
    clipped: int = 0          # bit per channel: 0 acc_mq, 1 acc_ms, 2 acc_mns, 3 force, 4 stroke
    index: int = 0            # sample counter unwrapped by RigIO (monotonic)
    timestamp: float = 0.0    # bus receive time of the later of the two frames
    raw: "SensorSample | None" = None


@dataclass(slots=True)
class ValveCommandFrame:
    current_mA: float
    enable: bool
    mode: int                 # 0 fail-safe, 1 semi-active current, 2 active force (sim only)
    force_N: float = 0.0
    tick: int = 0
    counter: int = 0


@dataclass(slots=True)
class ValveStatus:
    current_mA: float
    spool: float
    mode: int
    enable: bool
    watchdog: bool
    faults: int = 0
    cmd_errors: int = 0
    counter: int = 0


@dataclass(slots=True)
class RigStatus:
    state: int                # RigState
    released: bool
    estop: bool = False
    armed: bool = False
    interlock_ok: bool = True
    drop_height: float = 0.0
    time_since_release: float = 0.0
    fault_code: int = 0       # RigFaultCode
    counter: int = 0


@dataclass(slots=True)
class RigCommand:
    command: int              # RigCommandCode
    drop_height: float = 0.0  # 0 = the rig's configured height
    counter: int = 0


ERROR_KINDS = ("dlc", "crc", "counter", "unknown_id", "range")


@dataclass(slots=True)
class FrameError:
    """A frame that failed a check. For kind 'counter' after frames were lost, the CRC-valid
    decoded frame is in `frame`, so the caller can still use it."""
    kind: str
    frame_id: int
    detail: str
    frame: Any = None

    def __str__(self) -> str:
        return f"{self.kind} error on 0x{self.frame_id:03X}: {self.detail}"
