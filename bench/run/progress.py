"""The run's mutable state from cycle to cycle, and the decoded traces it keeps for the metrics."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class Progress:
    cycle: int = 0  # the current loop cycle
    t_loop: float = 0.0  # its time, s since the loop started
    released_at: float | None = None  # t_loop of the release
    first_fault_cycle: int | None = None
    # sample-locked: Cycle._counts() at the last complete sample (before any fault), and at the
    # first fault (the last sample's): (timed cycles, *counts of the COUNTED summary keys)
    samples_at_last: tuple | None = None
    samples_at_fault: tuple | None = None
    faults_shown: int = 0  # faults already given to the status line
    # preflight: what the window saw
    samples_pre: int = 0
    errors_pre: int = 0
    error_kinds: dict = field(default_factory=dict)  # FrameError kind -> count
    echo_ok: bool = False  # the valve echoed the test current
    echo_seen: float | None = None  # the last current it reported
    vs_count: int = 0  # VALVE_STATUS frames
    rs_count: int = 0  # RIG_STATUS frames
    # arm, release, control
    armed_at: int | None = None  # cycle of the arm command
    confirm_pending: bool = False  # the operator is still to confirm the release
    ask: bool = False  # leave the loop after this cycle to ask the operator
    impact_t: float | None = None
    # steadiness after release: the longest wait for a sample, in cycles
    last_sample_k: int | None = None
    max_gap: int = 0
    log_error_reported: bool = False


COUNTED = ("late_samples", "lost_samples", "overruns", "missed")
TRACE_KEYS = ("t", "acc_mq", "acc_ms", "acc_mns", "force", "stroke", "current", "cycle")


class Traces:
    """The decoded samples and the commands, one entry per control step (RunResult.traces)."""

    def __init__(self):
        self.cols = {k: [] for k in TRACE_KEYS}

    def add(self, m, current_mA: float, cycle: int) -> None:
        c = self.cols
        c["t"].append(m.t)
        c["acc_mq"].append(m.acc_mq)
        c["acc_ms"].append(m.acc_ms)
        c["acc_mns"].append(m.acc_mns)
        c["force"].append(m.force)
        c["stroke"].append(m.stroke)
        c["current"].append(current_mA)
        c["cycle"].append(cycle)

    def arrays(self) -> dict:
        return {k: np.asarray(v) for k, v in self.cols.items()}
