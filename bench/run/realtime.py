"""The real-time loop as a drop paces it: spin cap, busy budget, the log written in the slack."""
from __future__ import annotations

import os

from ..clock import WallClock
from ..config import load_config
from ..loop import FixedRateLoop
from ..mcap_log import McapLog

# A SCHED_FIFO loop that spins most of its period is ~100 % busy, and the kernel's RT throttling
# (sched_rt_runtime_us 950000 of 1000000) then stops it for 50 ms every second (5 % of the
# deadlines at once; seen at 5 kHz with the 200 us spin): the spin-wait leaves at least this
# much of each period to the cycle, the log and a real sleep (no effect up to 2 kHz).
SPIN_RESERVE_S = 150e-6
# Busy budget: the loop sleeps at least this share of every period (before the log's drain and
# the spin, which get what is left), so its SCHED_FIFO thread stays well below the RT throttle
# (95 % of a CPU) at any rate: at 5 kHz a log drained to the deadline and a spin kept it near
# 100 % (throttled 50 ms/s).
SLEEP_SHARE = 0.25
LOG_GUARD_S = 25e-6  # the log writing in the slack ends this long before the next deadline


def realtime_loop(rate_hz: float, spin_us: float | None = None) -> FixedRateLoop:
    """The real-time loop as DropRun paces it (bench-perf times its figures on the same one):
    the wall clock's spin-wait (`spin_us`, None: bench/default.yaml's loop.spin_us) capped to
    leave SPIN_RESERVE_S of each period, busy budget SLEEP_SHARE."""
    if spin_us is None:
        spin_us = load_config(None)["loop"]["spin_us"]
    spin = min(spin_us * 1e-6, max(0.0, 1.0 / rate_hz - SPIN_RESERVE_S))
    return FixedRateLoop(WallClock(spin), rate_hz, SLEEP_SHARE)


def log_pacing(log: McapLog) -> dict:
    """`FixedRateLoop.run`'s `idle` and `lend` for a real-time loop writing `log`: drained in each
    cycle's slack up to LOG_GUARD_S before the next deadline, what that leaves written by the
    writer thread in the sleep share the loop lends it."""
    drain = log.drain

    def idle(deadline):
        drain(deadline - LOG_GUARD_S)
    return {"idle": idle, "lend": log.lend}


def set_fifo(pid: int, priority: int) -> None:
    """SCHED_FIFO for every thread of process `pid` (sched_setscheduler(pid) sets one thread:
    threads started before keep their policy). Raises OSError if refused."""
    try:
        tids = [int(t) for t in os.listdir(f"/proc/{pid}/task")]
    except OSError:
        tids = [pid]
    for tid in tids or [pid]:
        try:
            os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
        except ProcessLookupError:
            pass  # (a thread that just ended)
