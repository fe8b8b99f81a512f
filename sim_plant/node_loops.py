"""How the plant node is run: the real-time loop (fixed rate on absolute deadlines, frames taken
as they arrive between ticks), the lockstep loop (a tick per VALVE_CMD frame), the background
thread, and how late the real-time ticks started.

`NodeLoops` is a part of `sim_plant.node.PlantNode` (a mixin: the node's state is set up in its
`__init__`; `handle` and `tick` are the node's).
"""
from __future__ import annotations

import select
import threading
import time

import can
import numpy as np


def bus_fileno(bus) -> int | None:
    """The bus's file descriptor to wait on, or None (python-can's virtual bus has none)."""
    try:
        fd = bus.fileno()
    except (AttributeError, NotImplementedError, OSError, ValueError):
        return None
    return fd if isinstance(fd, int) and fd >= 0 else None


class NodeLoops:
    """PlantNode's serving loops."""

    def poll_bus(self, max_frames: int = 1000) -> int:
        n = 0
        while n < max_frames:
            try:
                m = self.bus.recv(0.0)
            except can.CanError:
                break
            if m is None:
                break
            self.handle(m)
            n += 1
        return n

    def run_lockstep(self, duration: float | None = None, stop: threading.Event | None = None,
                     idle_status_s: float = 0.1) -> None:
        """Serve the bus in lockstep until `duration` of plant ticks or `stop`. While no command
        comes, RIG_STATUS is still sent every `idle_status_s` of wall time (a heartbeat)."""
        self.lockstep = True
        stop = stop or self._stop
        self.publish_rig_status()
        last_hb = time.monotonic()
        while not stop.is_set():
            if duration is not None and self.ticks * self.dt >= duration - 1e-12:
                break
            try:
                m = self.bus.recv(0.02)
            except can.CanError:
                m = None
                time.sleep(0.02)
            if m is not None:
                self.handle(m)
            now = time.monotonic()
            if now - last_hb >= idle_status_s:
                last_hb = now
                with self._lock:
                    self.publish_rig_status()

    def run_realtime(self, duration: float | None = None, stop: threading.Event | None = None,
                     max_catch_up: int = 5) -> None:
        """Fixed-rate loop at `rate_hz` (its clock off by `clock_ppm`) on absolute deadlines;
        between ticks the node waits on the bus and takes each frame when it arrives (a valve
        command then acts from the substep of its arrival). Late ticks run back to back (the
        physics keeps real time) up to `max_catch_up` periods, beyond that time is dropped and
        counted in `overruns`."""
        self.lockstep = False
        stop = stop or self._stop
        self._last_valid_cmd = self.clock()
        self.publish_rig_status()
        fileno = bus_fileno(self.bus)
        period = self.period
        t0 = time.perf_counter()
        next_t = t0
        while not stop.is_set():
            now = time.perf_counter()
            if duration is not None and now - t0 >= duration:
                break
            late = now - next_t
            self._late.append(late)
            if len(self._late) > 100_000:
                del self._late[:50_000]
            self.poll_bus()  # what came while the last tick ran
            self.tick(next_t - period)  # the span [next_t - period, next_t]
            next_t += period
            self._serve_until(next_t, fileno)
            if time.perf_counter() - next_t > max_catch_up * period:
                self.overruns += 1
                next_t = time.perf_counter()

    def _serve_until(self, deadline: float, fileno) -> None:
        """Take frames as they arrive until `deadline` (select: microsecond timeouts, where
        epoll's are whole milliseconds; a bus without a file descriptor: its own recv)."""
        now = time.perf_counter
        while True:
            rem = deadline - now()
            if rem <= 0.0:
                return
            if fileno is None:
                try:
                    m = self.bus.recv(rem)
                except can.CanError:
                    m = None
                    time.sleep(rem)
                if m is not None:
                    self.handle(m)
            elif select.select((fileno,), (), (), rem)[0]:
                self.poll_bus()

    def start(self, lockstep: bool = False, duration: float | None = None) -> None:
        """Run in a background thread (real time or lockstep) until `stop()`."""
        self._stop.clear()
        target = self.run_lockstep if lockstep else self.run_realtime
        self._thread = threading.Thread(target=target, kwargs={"duration": duration},
                                        name="sim-plant", daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 2.0) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
            self._thread = None

    def lateness_us(self) -> dict | None:
        """Real-time mode: how late ticks started against their deadlines (p50/p99/max, us)."""
        if not self._late:
            return None
        a = np.array(self._late) * 1e6
        return {"n": int(a.size), "p50": float(np.percentile(a, 50)),
                "p99": float(np.percentile(a, 99)), "max": float(a.max())}
