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

import errno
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
    choices: tuple = ()  # a named argument (a channel) instead of milliseconds


_CHANNELS = {"acc": codec.ID_SENSOR_ACC, "fs": codec.ID_SENSOR_FS}
REPLAY_BACK = 5        # `replay`: the frame this many frames of its ID back
TX_FULL_DEFAULT = 5    # `tx-full`: VALVE_CMD frames (cycles) refused


CATALOGUE: dict[str, BusFaultDef] = {d.name: d for d in (
    BusFaultDef("error-passive", "loop's CAN controller goes error-passive (error frame, bus "
                "state)", None),
    BusFaultDef("bus-off", "loop's CAN controller goes bus-off (error frame; send raises, "
                "nothing received)", None),
    BusFaultDef("cpu-hog", "the loop's thread is stalled MS ms per cycle inside the driver "
                "(an overrun storm)", f"{HOG_DEFAULT_MS:g}"),
    BusFaultDef("duplicate", "every frame of a sensor channel (acc|fs) is received twice",
                "acc", tuple(_CHANNELS)),
    BusFaultDef("replay", f"once: a sensor frame (acc|fs) from {REPLAY_BACK} frames back is "
                "received again, intact (valid CRC, old counter)", "acc", tuple(_CHANNELS)),
    BusFaultDef("reorder", "once: two consecutive frames of a sensor channel (acc|fs) are "
                "received swapped", "acc", tuple(_CHANNELS)),
    BusFaultDef("tx-full", "the transmit queue is full through N of the loop's VALVE_CMD "
                "frames (and their retries): every send raises ENOBUFS", f"{TX_FULL_DEFAULT:d}"),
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
    if CATALOGUE[name].choices:
        if arg not in CATALOGUE[name].choices:
            raise ValueError(f"{name}: argument {arg!r} is not one of "
                             f"{', '.join(CATALOGUE[name].choices)}")
        return
    if name == "tx-full":
        if not (arg.isdigit() and 1 <= int(arg) <= 100_000):
            raise ValueError(f"{name}: expected a number of frames 1..100000, got {arg!r}")
        return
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
        self.frames = _FrameFaults(self)  # duplicate / replay / reorder on receive
        self._tx_last = b""
        self._tx_full_frames = 0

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
        if self._queue_full(msg):
            self.tx_refused += 1
            raise can.CanOperationError("transmit queue full (injected)", errno.ENOBUFS)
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
        return self.frames.next(self._inner_recv(timeout))

    def _inner_recv(self, timeout: float | None) -> can.Message | None:
        """The wrapped bus's next frame; the rig's time counts in the frames as they arrive."""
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

    def _arg(self, name: str) -> str:
        return next(a for n, _, a in self.faults if n == name)

    def _queue_full(self, msg: can.Message) -> bool:
        """Full through N VALVE_CMD frames: counted in frames, not in time, so the row is the
        same on a loaded host (a retry of the same frame is not a new one)."""
        if "tx-full" not in self.activated:
            return False
        if msg.arbitration_id == codec.ID_VALVE_CMD and bytes(msg.data) != self._tx_last:
            self._tx_last = bytes(msg.data)
            self._tx_full_frames += 1
        return self._tx_full_frames <= int(self._arg("tx-full"))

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


class _FrameFaults:
    """The receive side's frame faults of a FaultBus, applied to each frame it receives:
    `duplicate` queues a copy, `replay` once queues the frame REPLAY_BACK frames back of the same
    ID, `reorder` once holds a frame and lets it follow the next one of its ID."""

    def __init__(self, fb: FaultBus):
        self.fb = fb
        self.wanted = {n: _CHANNELS[a] for n, _, a in fb.faults if n in _FRAME_FAULTS}
        self.history: dict[int, deque] = {fid: deque(maxlen=REPLAY_BACK)
                                          for fid in set(self.wanted.values())}
        self.done: set = set()
        self.held: can.Message | None = None

    def next(self, m):
        if not self.wanted or m is None or m.is_error_frame:
            return m
        fb, fid = self.fb, m.arbitration_id
        hist = self.history.get(fid)
        if hist is None:
            return m
        for name, want in self.wanted.items():
            if want != fid or name not in fb.activated or name in self.done:
                continue
            if name == "duplicate":
                fb._pending.append(_copy(m))
            elif name == "replay" and len(hist) == hist.maxlen:
                fb._pending.append(_copy(hist[0]))
                self.done.add(name)
            elif name == "reorder":
                if self.held is None:
                    self.held = m  # it comes after the next frame of its ID
                    hist.append(m)
                    return self.next(fb._inner_recv(0.0))
                fb._pending.append(self.held)
                self.done.add(name)
        hist.append(m)
        return m


_FRAME_FAULTS = ("duplicate", "replay", "reorder")


def _copy(m: can.Message) -> can.Message:
    return can.Message(timestamp=m.timestamp, arbitration_id=m.arbitration_id,
                       data=bytes(m.data), is_extended_id=m.is_extended_id, check=False)
