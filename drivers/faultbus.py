"""FaultBus: a python-can bus wrapper that injects faults on the loop's side of a real bus object.

    bus = FaultBus(open_bus(cfg), [("bus-off", 0.3, None)], rate_hz=1000)

What the wrapper can do that the plant node cannot: the loop's *own* CAN controller changing
state (error-passive, bus-off: the matching SocketCAN error frame is queued for `recv`, and
while bus-off `send` raises `can.CanOperationError` and nothing is received), and a CPU hog that
stalls the loop's thread inside the driver call. It wraps any bus (virtual, unixcan, socketcan),
so the same injection runs against the simulated plant and the real rig.

Time: `t` is the rig's time since release, counted in the SENSOR_FS frames received after the
rig's RIG_STATUS reporting the release (one per sample, in lockstep and in real time alike; the
loop's own cycle count would fall behind in an overrun): the fault with `@t=T` is active from the receive after
the plant's sample at `T`, in the same poll. Without `t` a fault is active at once.
"""
from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass

import can

from . import codec
from .canerr import CtrlState, error_frame_for_state

HOG_DEFAULT_MS = 3.0


@dataclass(frozen=True)
class BusFaultDef:
    name: str
    summary: str
    default: str | None


CATALOGUE: dict[str, BusFaultDef] = {d.name: d for d in (
    BusFaultDef("error-passive", "loop's CAN controller goes error-passive (error frame, bus "
                "state)", None),
    BusFaultDef("bus-off", "loop's CAN controller goes bus-off (error frame; send raises, "
                "nothing received)", None),
    BusFaultDef("cpu-hog", "the loop's thread is stalled MS ms per cycle inside the driver "
                "(an overrun storm)", f"{HOG_DEFAULT_MS:g}"),
)}


def check_fault(name: str, arg: str | None, t_at: float | None = None) -> None:
    """ValueError (one line) unless (name, arg, t) is a loop-side fault this wrapper knows."""
    if name not in CATALOGUE:
        raise ValueError(f"unknown bus fault {name!r} (available: {', '.join(CATALOGUE)})")
    if t_at is not None and not (math.isfinite(t_at) and t_at >= 0):
        raise ValueError(f"{name}: @t={t_at!r}: must be a time >= 0 s after release")
    if arg is None:
        return
    if CATALOGUE[name].default is None:
        raise ValueError(f"{name}: takes no argument, got {arg!r}")
    try:
        ms = float(arg)
    except ValueError:
        raise ValueError(f"{name}: expected milliseconds, got {arg!r}") from None
    if not (math.isfinite(ms) and 0 < ms <= 1000):
        raise ValueError(f"{name}: {arg} ms outside (0, 1000]")


class FaultBus:
    """Wraps `bus` (duck-typed like a python-can bus: recv/send/shutdown, the rest delegated);
    `faults` is a list of (name, t_at or None, arg or None)."""

    def __init__(self, bus: can.BusABC, faults, rate_hz: float, spin=None):
        self.bus = bus
        self.faults = []
        for name, t_at, arg in faults:
            check_fault(name, arg, t_at)
            self.faults.append((name, t_at, arg if arg is not None else CATALOGUE[name].default))
        if not (math.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f"rate_hz: must be > 0, got {rate_hz!r}")
        self.period = 1.0 / float(rate_hz)  # the rig's sample period
        self._spin = spin or _busy_wait  # the hog: injectable for tests of the wrapper itself
        self._clock = None
        self.channel_info = f"faultbus({getattr(bus, 'channel_info', '?')})"
        self.ctrl_state = CtrlState.ACTIVE
        self.samples_after_release: int | None = None  # None until the rig reports release
        self.activated: dict[str, int] = {}  # fault -> samples after release at activation
        self._pending: deque = deque()
        self._hog_due = False
        self.tx_refused = 0
        self.rx_lost = 0

    # --- time and activation ---------------------------------------------------------------
    @property
    def t(self) -> float | None:
        n = self.samples_after_release
        return None if n is None else n * self.period

    def _update(self) -> None:
        t = self.t
        for name, t_at, arg in self.faults:
            if name in self.activated:
                continue
            if t_at is None or (t is not None and t >= t_at - 1e-9):
                self.activated[name] = self.samples_after_release or 0
                if name == "error-passive" and self.ctrl_state is CtrlState.ACTIVE:
                    self._enter(CtrlState.PASSIVE)
                elif name == "bus-off":
                    self._enter(CtrlState.BUS_OFF)

    def _enter(self, state: CtrlState) -> None:
        self.ctrl_state = state
        self._pending.append(error_frame_for_state(state, time.time()))

    def attach_clock(self, clock) -> None:
        """The loop's clock: on a lockstep (simulated) clock the CPU hog takes simulated time
        (`clock.advance`), so the overrun storm is deterministic; on the wall clock it spins."""
        self._clock = clock

    def _hog(self, seconds: float) -> None:
        c = self._clock
        if c is not None and getattr(c, "lockstep", False):
            c.advance(seconds)
        else:
            self._spin(seconds)

    # --- python-can interface --------------------------------------------------------------
    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._update()
        if self.ctrl_state is CtrlState.BUS_OFF:
            self.tx_refused += 1
            raise can.CanOperationError("bus-off (injected): frame not sent")
        self.bus.send(msg, timeout)
        if msg.arbitration_id == codec.ID_VALVE_CMD:
            self._hog_due = True

    def recv(self, timeout: float | None = None) -> can.Message | None:
        self._update()
        if self._hog_due and "cpu-hog" in self.activated:
            self._hog_due = False  # once per cycle: the first receive after a command
            ms = float(next(a for n, _, a in self.faults if n == "cpu-hog"))
            self._hog(ms * 1e-3)
        if self._pending:
            return self._pending.popleft()
        if self.ctrl_state is CtrlState.BUS_OFF:
            # nothing reaches a bus-off controller: drain and discard what the bus holds
            while self.bus.recv(0.0) is not None:
                self.rx_lost += 1
            if timeout:
                time.sleep(min(timeout, 0.001))
            return None
        m = self.bus.recv(timeout)
        if m is None or m.is_error_frame:
            return m
        fid = m.arbitration_id
        if fid == codec.ID_SENSOR_FS and self.samples_after_release is not None:
            self.samples_after_release += 1
        elif fid == codec.ID_RIG_STATUS and self.samples_after_release is None:
            r = codec.decode(fid, bytes(m.data))  # the rig sends it before its first sample
            if type(r) is codec.RigStatus and r.released:
                self.samples_after_release = 0
        return m

    @property
    def state(self):
        return self.ctrl_state.bus_state

    def fileno(self):
        return self.bus.fileno()

    def shutdown(self) -> None:
        self.bus.shutdown()

    def __getattr__(self, name):
        return getattr(self.bus, name)


def _busy_wait(seconds: float) -> None:
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        pass
