"""Clocks for the fixed-rate loop: the wall clock (real time) or simulated time (lockstep).

Both expose `now()` (seconds, monotonic) and `sleep_until(deadline) -> wake time`. The loop only
talks to this interface, so the same loop code runs in real time on the rig and deterministically
in tests.
"""
from __future__ import annotations

import time


class WallClock:
    """Monotonic wall clock. `sleep_until` sleeps to `spin_s` before the deadline, then spins.

    Kernel sleeps overshoot by 50-100 us (more under load); spinning the last part trades a little
    CPU for a wake-up within a few microseconds of the deadline.
    """

    lockstep = False

    def __init__(self, spin_s: float = 200e-6):
        if not spin_s >= 0:
            raise ValueError(f"spin_s must be >= 0, got {spin_s!r}")
        self.spin_s = float(spin_s)
        self._now = time.perf_counter

    def now(self) -> float:
        return self._now()

    def sleep(self, dt: float) -> None:
        """A real sleep (no spin): the loop's busy budget."""
        time.sleep(dt)

    def from_bus(self, ts: float) -> float:
        """A bus time stamp (python-can's: epoch seconds, `time.time()`'s clock) on this
        clock, through the two clocks' offset now (read each time: the wall clock may be slewed)."""
        return ts - time.time() + self._now()

    def sleep_until(self, deadline: float) -> float:
        now = self._now()
        coarse = deadline - now - self.spin_s
        if coarse > 0:
            time.sleep(coarse)
        now = self._now()
        while now < deadline:
            now = self._now()
        return now


class LockstepClock:
    """Simulated time: sleeping jumps straight to the deadline; nothing waits.

    `advance(dt)` lets a test (or a fault injector) simulate a cycle that took `dt` of compute
    time, so overrun handling is testable deterministically.
    """

    lockstep = True

    def __init__(self, t0: float = 0.0):
        self._t = float(t0)

    def now(self) -> float:
        return self._t

    def advance(self, dt: float) -> None:
        if dt < 0:
            raise ValueError("time does not run backwards")
        self._t += dt

    def sleep(self, dt: float) -> None:
        pass  # (the busy budget is a wall-clock matter: simulated time has no CPU to spare)

    def sleep_until(self, deadline: float) -> float:
        if deadline > self._t:
            self._t = deadline
        return self._t
