"""What a drop returns (RunResult) and what refuses to start one (RunError)."""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path


class RunError(Exception):
    """A run that could not start (plant, bus, log path): one line for the operator."""


@dataclass
class RunResult:
    out_dir: Path
    log_path: Path
    metrics: dict
    loop: dict
    outcome: str  # ok | fault | interrupted
    faults: list
    warnings: list
    log_stats: dict
    truth: dict | None = None  # the simulated plant's summary (truth metrics), None on the rig
    interrupted: str | None = None
    rig_io: dict = field(default_factory=dict)
    traces: dict = field(default_factory=dict)
    rest: dict | None = None  # mean readings at rest (the tare), None before it
    log_records: int = 0  # written to the log
    log_dropped: int = 0  # dropped by a full log queue
    # what was run: law, actuator, loop rate (Hz), rig (its file, or name), its upper mode (Hz),
    # the free-fall speed at impact for the drop height (m/s)
    controller: str = ""
    actuator: str = ""
    rate_hz: float = 0.0
    rig: str = ""
    f_q_hz: float = 0.0
    free_fall_speed_mps: float = 0.0
