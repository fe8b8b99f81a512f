"""The sample-locked cycle (`loop.trigger: sample`): the loop wakes when a sample is complete.

The rig samples on its own clock; a loop on the host's clock meets each sample at a phase that
depends on when the two started (up to a period of waiting, issue 18). With `SampleTrigger` the
cycle starts when both sensor frames of the next sample index are in (`RigIO.poll`'s pairing),
so the law runs one transport + wake-up after the sample, whatever the phase. The deadline clock
stays as the watchdog: a sample not complete `wait_share` of a period after its expected arrival
(and a period after the last wake at the earliest, so that a rig which lost time is still waited
for and locked again) is *late* (counted); the cycle then runs without it (the last command goes out again, the
monitor's sensor-silence fault comes after `faults.sensor_timeout_cycles` as with the clock).

`PhaseLock` follows the rig's clock: a least-squares line through (sample index, arrival) with
exponential forgetting (window `window_s`) gives the rig's period as the host measures it (a
drifting rig clock is followed: `drift_ppm`), and the expected arrival of the next index, set on
the early edge of the arrivals (their 5 % quantile above the line), so that lateness = wake -
expected arrival is what the rig's send jitter, the transport and our wake-up add over the best
case (the analogue of cyclictest's wake-up latency). Samples found complete when the wait began
(the loop was late, their arrival is unknown) and outliers (a quarter period off the line) do
not move it; a run of outliers (the rig's clock jumped) restarts it.

Slots: cycle k serves sample index `k + offset` (the offset is set by the first sample, and again
on resume), so `k * period` stays the rig's time base; samples that never come make k jump
(`skipped`, counted as missed, as skipped deadlines are with the clock). A late sample starts a
cycle as soon as it is complete; the slots then run one ahead of the indices (the watchdog's
cycle took one): the offset follows.

Lockstep has no trigger: the plant produces a slot's sample when it gets the slot's command, so
every lockstep cycle already starts with its sample complete (the loop runs exactly as with
`clock`, on simulated time: deterministic).
"""
from __future__ import annotations

import select

from .loop import pct_us

QUANTILE = 0.05  # the early edge of the arrivals that sets the expected arrival
OUTLIER_SHARE = 0.25  # arrivals this share of a period off the line do not move it
RESTART_AFTER = 8  # consecutive outliers: the rig's clock jumped, start again
# points before the period is reported (a short line predicts the next arrival well, but its
# slope is no measurement: 20 us of jitter over 200 samples at 1 kHz is ~25 ppm)
REPORT_AFTER = 200


class PhaseLock:
    """The rig's sample period and phase from (index, arrival time) pairs."""

    def __init__(self, period: float, window: int):
        self.nominal = float(period)
        self.window = max(2, int(window))
        self.measured: float | None = None  # the period, once REPORT_AFTER points (kept on reset)
        self.reset()

    def reset(self) -> None:
        self.n = 0  # points fitted
        self.mn = self.mt = 0.0  # weighted means of index and time
        self.cnn = self.cnt = 0.0  # weighted (co)variances
        self.edge = 0.0  # QUANTILE of the arrivals above the line
        self.outliers = 0  # consecutive
        self.rejected = 0  # in all

    @property
    def period(self) -> float:
        """The rig's period as the host's clock measures it (the nominal one until measured)."""
        if self.n < 3 or self.cnn <= 0.0:
            return self.nominal
        return self.cnt / self.cnn

    @property
    def drift_ppm(self) -> float | None:
        """The measured period's error against the nominal (None before REPORT_AFTER points)."""
        m = self.measured
        return None if m is None else (m / self.nominal - 1.0) * 1e6

    def line(self, index: float) -> float:
        return self.mt + self.period * (index - self.mn)

    def expected(self, index: float) -> float | None:
        """When sample `index` is expected to be complete (None before the first sample)."""
        if self.n == 0:
            return None
        return self.line(index) + self.edge

    def update(self, index: int, t: float) -> None:
        if self.n >= 16:
            r = t - self.line(index)
            if abs(r - self.edge) > OUTLIER_SHARE * self.nominal:
                self.rejected += 1
                self.outliers += 1
                if self.outliers >= RESTART_AFTER:
                    self.reset()
                return
            self.outliers = 0
            # stochastic-approximation quantile of the residuals (steps of 1 % of a period)
            self.edge += 0.01 * self.nominal * (QUANTILE - (1.0 if r < self.edge else 0.0))
        self.n += 1
        a = max(1.0 / self.n, 1.0 / self.window)
        dn, dt = index - self.mn, t - self.mt
        self.mn += a * dn
        self.mt += a * dt
        self.cnn = (1.0 - a) * (self.cnn + a * dn * dn)
        self.cnt = (1.0 - a) * (self.cnt + a * dn * dt)
        if self.n >= REPORT_AFTER:
            self.measured = self.period


def merge(into, res) -> None:
    """Fold one `RigIO.poll` result into another (samples oldest first, latest statuses)."""
    into.samples.extend(res.samples)
    into.errors.extend(res.errors)
    into.error_frames.extend(res.error_frames)
    if res.valve_status is not None:
        into.valve_status = res.valve_status
    if res.rig_status is not None:
        into.rig_status = res.rig_status
    into.bus_state = res.bus_state
    into.frames += res.frames


class SampleTrigger:
    """`FixedRateLoop(trigger=...)`: `expected(k)` and `wait(k) -> (k, deadline, wake)`; the
    cycle takes what the wait read with `take()` (instead of its own `RigIO.poll`)."""

    def __init__(self, io, clock, period: float, wait_share: float = 0.5,
                 window_s: float = 2.0):
        self.io, self.clock, self.period = io, clock, float(period)
        self.wait_s = wait_share * self.period
        self.guard = max(getattr(clock, "spin_s", 0.0), 0.1 * self.period)
        self.lock = PhaseLock(period, round(window_s / period))
        self.offset: int | None = None  # sample index of slot k: k + offset
        self.t0 = 0.0  # slot 0 on the host's clock before the first sample
        self.late = 0  # slots whose sample was not complete by the watchdog
        self.lost = 0  # sample indices never received complete
        self.last_index: int | None = None  # the newest sample index served
        self.last_wake = 0.0  # and when
        self.last_cycle = -1e300  # the last wake, with or without a sample
        self.started = -1e300  # when the loop started (or resumed)
        self.stale = 0  # consecutive waits that found their sample already complete
        self._arrival = None  # (index, time) for the lock, once the cycle is done
        self._res = None
        self._from_bus = getattr(clock, "from_bus", None)  # bus time stamps on this clock
        self.behind: list = []  # arrival - expected arrival: the rig's and transport's jitter
        try:  # python-can's virtual bus has no descriptor: its recv waits instead
            fd = io.bus.fileno()
            self._fd = fd if isinstance(fd, int) and fd >= 0 else None
        except (AttributeError, NotImplementedError, OSError, ValueError):
            self._fd = None

    def start(self, t0: float, k0: int) -> None:
        """`FixedRateLoop.run` starts (or resumes after a pause: the rig's counter may have
        wrapped meanwhile, so the slots and the lock start again)."""
        self.t0, self.started = t0, self.clock.now()
        if self.offset is not None:
            self.offset = self.last_index = self._arrival = None
            self.lock.reset()

    def expected(self, k: int) -> float:
        """When slot k's sample is expected: the lock's line; while it (re)acquires, a period
        per slot after the last sample served; before any, a period per slot from the start."""
        if self.offset is None:
            return self.t0 + k * self.period
        e = self.lock.expected(k + self.offset)
        return self.last_wake + (k + self.offset - self.last_index) * self.period \
            if e is None else e

    def watch(self, k: int) -> float:
        """When the loop must be watching the bus for slot k's sample: its idle work (the log)
        ends here, so that early samples are seen arriving (a lock fed only by the samples that
        came after the loop looked would drift late)."""
        self._fit()
        return self.expected(k) - self.guard

    def _fit(self) -> None:
        """The lock learns the last fresh arrival after the cycle, not between the sample and
        the command (that costs the law a few microseconds)."""
        if self._arrival is not None:
            self.lock.update(*self._arrival)
            self._arrival = None

    def take(self):
        res, self._res = self._res, None
        return res if res is not None else self.io.poll()

    def wait(self, k: int):
        """Until a new sample is complete (its index past the last one served), or the
        watchdog. Returns the slot the cycle serves, its deadline and the wake: the wake is when
        the read that completed the sample began, the deadline the sample's arrival (its frames'
        bus time stamp, when the clock can read it and it is plausible), else its expected
        arrival (never after the wake)."""
        clock, io = self.clock, self.io
        now = clock.now
        self._fit()
        expected = self.expected(k)
        # never sooner than a period after the last wake: a lock left behind by the rig (a
        # stall that cost the rig time) still sees the next sample arrive, and learns again
        watchdog = max(expected + self.wait_s, self.last_cycle + self.period)
        spin_from = expected - getattr(clock, "spin_s", 0.0)
        last = self.last_index
        t_read = now()
        early = t_read < expected  # the loop is on time: a sample complete now came early
        res = io.poll()
        fresh = False
        while True:
            newest = res.samples[-1].index if res.samples else None
            if newest is not None and (last is None or newest > last):
                break
            t = now()
            if t >= watchdog:
                newest = None
                break
            # on the bus until the spin phase, then polls that do not block
            if t < spin_from:
                t, more = self._block(min(spin_from, watchdog) - t)
            else:
                more = io.poll()
            if more.frames:
                merge(res, more)
                fresh = True
                t_read = t
        self._res = res
        if newest is None:
            self.last_cycle = wake = now()
            if self.offset is not None:
                self.late += 1
            return k, min(expected, wake), wake
        wake = t_read
        # a sample's arrival is believed between the last read's start (anything older was read
        # then; the loop's start, for the first) and now: else the stamps are on another clock
        lo, hi = max(self.last_cycle, self.started) - 1e-4, now() + 1e-4
        self.last_cycle = wake
        arrival = None
        for smp in res.samples:  # indices that never came complete (frames lost on the way)
            if last is not None and smp.index <= last:
                continue
            if arrival is None and self._from_bus is not None and smp.timestamp:
                # the first new sample's: the cycle was due when it was complete
                a = self._from_bus(smp.timestamp)
                arrival = a if lo <= a <= hi else None
            if last is not None and smp.index > last + 1:
                self.lost += smp.index - last - 1
            last = smp.index
        self.last_index, self.last_wake = newest, wake
        # the slot of this sample; after late samples (or a rig that lost time) the slots run
        # ahead of the indices: the mapping follows the rig
        k_new = k if self.offset is None else max(k, newest - self.offset)
        self.offset = newest - k_new
        if fresh:
            self._arrival = (newest, wake)
            self.stale = 0
        elif early:
            # complete before the expected arrival and before the loop looked: the lock is late
            # (one that only ever sees its samples after they came has lost them: start again)
            self.stale += 1
            if self.stale >= RESTART_AFTER:
                self.stale = 0
                self.lock.reset()
        exp = self.expected(k_new)
        if arrival is None:
            return k_new, min(exp, wake), wake
        self.behind.append(arrival - exp)
        return k_new, min(arrival, wake), wake

    def _block(self, timeout: float):
        """Wait for frames up to `timeout` (select on the bus's descriptor: microsecond
        timeouts, where unixcan's epoll rounds up to whole milliseconds), then read them.
        Returns (when the read began, what it read)."""
        if self._fd is not None:
            select.select((self._fd,), (), (), max(0.0, timeout))
            return self.clock.now(), self.io.poll()
        more = self.io.poll(max(0.0, timeout))  # (no descriptor: the read waits; after it)
        return self.clock.now(), more

    def jitter(self) -> dict:
        """The samples' arrivals against the lock's expected ones, us (the loop's lateness is
        its wake after the arrival; this is what the rig's clock and the transport add). At the
        run's end: percentiles of the whole run, not for the cycle's once-a-second event."""
        b = self.behind
        return {"arrival_vs_expected_p50_us": pct_us(b, 50),
                "arrival_vs_expected_p99_us": pct_us(b, 99)}

    def summary(self) -> dict:
        lk = self.lock
        return {"trigger": "sample", "late_samples": self.late, "lost_samples": self.lost,
                "rig_period_us": None if lk.measured is None else lk.measured * 1e6,
                "rig_drift_ppm": lk.drift_ppm,
                "phase_lock_points": lk.n, "phase_lock_rejected": lk.rejected}

    def event_text(self) -> str:
        s = self.summary()
        if s["rig_period_us"] is None:
            return f"phase lock: acquiring ({s['late_samples']} late samples)"
        return (f"phase lock: rig period {s['rig_period_us']:.3f} us "
                f"({s['rig_drift_ppm']:+.0f} ppm), {s['late_samples']} late samples")
