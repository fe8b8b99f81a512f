"""Fixed-rate loop on absolute deadlines, overrun accounting and timing statistics.

Deadline k is `t0 + k * period` (the integer form of `next += period`: no accumulated float drift).
A cycle that wakes a full period or more late skips the deadlines it missed (counted in `missed`)
instead of running them back to back: a control law fed stale data in a burst is worse than one
fed fresh data late.

Busy budget (`sleep_share`): the loop sleeps at least that share of each period on average, right
after each cycle (before the idle work and the spin-wait, which get what is left). The sleep is
asked shorter by the sleeps' usual wake-up lag, by at most half the share: a 50 us sleep at 5 kHz
lasted 78 us here, the 28 us out of the next cycle's margin. A late cycle (one that left less
than the share plus the share's recent wake-up overshoot before the next deadline) skips it only
while earlier cycles slept more than their share (credit, at most SLEEP_CREDIT_S; else it sleeps
it even past the deadline). The kernel stops SCHED_FIFO threads that use more than
sched_rt_runtime_us of each second (950 ms of 1 s: 50 ms without a single deadline); a share of
every period slept keeps the loop's thread well below that at any rate.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import gc
import math
import os
from dataclasses import dataclass, field
from typing import Callable

import numpy as np


SLEEP_CREDIT_S = 5e-3  # sleep beyond the share that late cycles may spend (per second: ~0.5 %)
OVERSHOOT_DECAY = 0.999  # the share's overshoot estimate: the largest recent one, decaying
LAG_GAIN = 0.05  # the sleeps' usual wake-up lag: a running mean (asked that much shorter)


@dataclass
class CycleInfo:
    k: int  # deadline index (time = t0 + k * period): gaps in k are skipped deadlines
    deadline: float  # scheduled time of this cycle, clock seconds
    wake: float  # when the loop actually woke
    skipped: int  # deadlines skipped just before this cycle
    dt: float  # time since the previous executed cycle's deadline (period * (1 + skipped))

    @property
    def lateness(self) -> float:
        return self.wake - self.deadline


def pct_us(xs, q):
    """Percentile q of a list of seconds, in microseconds; None for an empty list."""
    return float(np.percentile(xs, q) * 1e6) if xs else None


@dataclass
class LoopStats:
    rate_hz: float
    cycles: int = 0
    missed: int = 0  # deadlines skipped
    overruns: int = 0  # cycles that finished after the next deadline
    lateness_s: list = field(default_factory=list, repr=False)
    compute_s: list = field(default_factory=list, repr=False)

    def summary(self, upto: int | None = None) -> dict:
        """The `loop` object of bench-run --json (microseconds); lateness and compute over the
        first `upto` cycles when given (a sample-locked loop after a fault: a silenced channel,
        not the host, sets its pace there)."""
        lat, comp = self.lateness_s[:upto], self.compute_s[:upto]
        half = 0.5 / self.rate_hz
        return {
            "rate_hz": self.rate_hz,
            "cycles": self.cycles,
            "missed": self.missed,
            "overruns": self.overruns,
            # woke half a period or more after the deadline (sample trigger: its watchdog)
            "late_cycles": int(np.count_nonzero(np.asarray(lat) >= half)) if lat else 0,
            "lateness_p50_us": pct_us(lat, 50),
            "lateness_p99_us": pct_us(lat, 99),
            "lateness_p999_us": pct_us(lat, 99.9),
            "lateness_p9999_us": pct_us(lat, 99.99),
            "lateness_max_us": float(max(lat) * 1e6) if lat else None,
            "compute_p50_us": pct_us(comp, 50),
            "compute_p99_us": pct_us(comp, 99),
            "compute_max_us": float(max(comp) * 1e6) if comp else None,
        }


class FixedRateLoop:
    """Runs `cycle(info) -> bool` at `rate_hz` on `clock` until it returns False.

    The loop does no I/O itself; the cycle callback drains frames, computes and sends.
    """

    def __init__(self, clock, rate_hz: float, sleep_share: float = 0.0, trigger=None):
        if not (0.0 <= sleep_share < 1.0):
            raise ValueError(f"sleep_share must be in [0, 1), got {sleep_share!r}")
        if not (isinstance(rate_hz, (int, float)) and math.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f"rate_hz must be a positive number, got {rate_hz!r}")
        self.clock = clock
        self.rate_hz = float(rate_hz)
        self.period = 1.0 / self.rate_hz
        self.min_sleep = sleep_share * self.period
        self.stats = LoopStats(rate_hz=self.rate_hz)
        # None: deadlines on the clock; else bench.trigger.SampleTrigger: the cycle starts on
        # a complete sample, the clock is its watchdog
        self.trigger = trigger
        self._stop = False
        self.next_k = 0

    def stop(self) -> None:
        """Ask the loop to end after the current cycle (signal handlers use this)."""
        self._stop = True

    def run(self, cycle: Callable[[CycleInfo], bool], max_cycles: int | None = None,
            k0: int = 0, idle: Callable[[float], None] | None = None,
            lend: Callable[[float], None] | None = None) -> LoopStats:
        """`k0`: resume the deadline numbering after a pause (the first deadline is one period
        from now either way); statistics accumulate over calls. `idle(next_deadline)` runs after
        each cycle's timing is taken and the sleep share, before the wait: work for the slack (the
        log writer), which must return before the deadline (clock time) it is given.
        `lend(wake_at)`: called before the sleep share with its end (the log's writer thread
        may write meanwhile)."""
        clock, period, st = self.clock, self.period, self.stats
        min_sleep = self.min_sleep
        credit = over = lag = 0.0
        spin = getattr(clock, "spin_s", 0.0)
        self._stop = False
        k = k0
        t0 = clock.now() + period - k0 * period
        trig = self.trigger
        if trig is not None:
            trig.start(t0, k0)
        due = (lambda k: t0 + k * period) if trig is None else trig.expected
        until = due if trig is None else trig.watch  # the slack's end: watching from there
        prev_k = -1
        while not self._stop and (max_cycles is None or st.cycles < max_cycles):
            deadline = due(k)
            if min_sleep:  # the wait's real sleep (not its spin): credit for late cycles
                credit = min(SLEEP_CREDIT_S, credit + max(0.0, deadline - clock.now() - spin))
            if trig is not None:
                k_now, deadline, wake = trig.wait(k)
                skipped = k_now - k
                k = k_now
            else:
                wake = clock.sleep_until(deadline)
                skipped = 0
                if wake - deadline >= period:
                    # Woke past later deadlines: run the most recent one, count the rest missed.
                    k_now = int((wake - t0) / period)
                    skipped = k_now - k
                    k = k_now
                    deadline = t0 + k * period
            st.missed += skipped
            info = CycleInfo(k=k, deadline=deadline, wake=wake, skipped=skipped,
                             dt=period * (k - prev_k) if prev_k >= 0 else period)
            st.lateness_s.append(wake - deadline)
            keep = cycle(info)
            done = clock.now()
            st.compute_s.append(done - wake)
            st.cycles += 1
            if done > deadline + period:
                st.overruns += 1
            prev_k = k
            k += 1
            self.next_k = k
            if keep is False:
                break
            nxt = until(k)
            if min_sleep:
                # The share first, right after the cycle: its wake-up overshoot then costs the
                # slack, not the deadline. A cycle that left less than it, with the sleeps'
                # recent overshoot, skips it on credit (at 5 kHz a 50 us share overshoots by
                # 13-29 us here: slept with less room, it wakes past the deadline).
                if nxt - done < min_sleep + over and credit >= min_sleep:
                    credit -= min_sleep
                else:
                    if lend is not None:
                        lend(done + min_sleep)
                    ask = min_sleep - lag  # (lag <= half the share: its samples are clipped)
                    clock.sleep(ask)
                    slept = clock.now() - done
                    # clipped at half the share: the ask's floor, and one long preemption does
                    # not hold the ask there for tens of cycles
                    lag = max(0.0, lag + LAG_GAIN * (min(slept - ask, 0.5 * min_sleep) - lag))
                    o = slept - min_sleep
                    over = o if o > over else over * OVERSHOOT_DECAY
            if idle is not None:
                idle(nxt)
        return st


# --- real-time knobs: each is optional and only warned about when it cannot be applied ---------

MCL_CURRENT, MCL_FUTURE = 1, 2


@dataclass
class RealtimeSettings:
    priority: int = 0  # SCHED_FIFO priority, 0 = leave the default scheduler
    cpus: tuple = ()  # CPU affinity, empty = any
    mlockall: bool = False
    gc_freeze: bool = True


class RealtimeSession:
    """Applies the real-time settings for the duration of a run and restores them after.

    `warnings` lists one line per knob that could not be applied (the run goes on without it).
    """

    def __init__(self, settings: RealtimeSettings):
        self.s = settings
        self.warnings: list[str] = []
        self._old_sched = None
        self._old_affinity = None
        self._gc_was_enabled = gc.isenabled()

    def __enter__(self):
        s = self.s
        if s.cpus:
            try:
                self._old_affinity = os.sched_getaffinity(0)
                os.sched_setaffinity(0, set(s.cpus))
            except (OSError, AttributeError, ValueError) as e:
                self.warnings.append(f"CPU affinity {list(s.cpus)} not applied: {e}")
        if s.priority:
            try:
                self._old_sched = (os.sched_getscheduler(0), os.sched_getparam(0))
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(s.priority))
            except (OSError, AttributeError) as e:
                self._old_sched = None
                self.warnings.append(f"SCHED_FIFO priority {s.priority} not applied: {e} "
                                     "(needs CAP_SYS_NICE or an rtprio limit)")
        if s.mlockall:
            try:
                libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
                if libc.mlockall(MCL_CURRENT | MCL_FUTURE) != 0:
                    err = ctypes.get_errno()
                    self.warnings.append(f"mlockall not applied: {os.strerror(err)} "
                                         "(needs CAP_IPC_LOCK or a memlock limit)")
            except (OSError, AttributeError) as e:
                self.warnings.append(f"mlockall not applied: {e}")
        if s.gc_freeze:
            # A full collection now, then no collector pauses inside the loop.
            gc.collect()
            gc.freeze()
            gc.disable()
        return self

    def __exit__(self, *exc):
        if self.s.gc_freeze:
            gc.unfreeze()
            if self._gc_was_enabled:
                gc.enable()
        if self._old_sched is not None:
            try:
                os.sched_setscheduler(0, self._old_sched[0], self._old_sched[1])
            except OSError:
                pass
        if self._old_affinity is not None:
            try:
                os.sched_setaffinity(0, self._old_affinity)
            except OSError:
                pass
        return False
