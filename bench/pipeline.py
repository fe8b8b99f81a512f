"""Frames -> samples -> Measurement -> control stack -> Command: the one path bench-run and
bench-replay share, so a replay of the logged frames reproduces the commands bit for bit.

The law runs on sample arrival, not on the loop tick: every new complete sample is one `step`, with
`dt` from the sample counter (not the wall clock), and the run time of a sample is its counter
distance from the first sample after release. Several samples in one poll are all stepped (the
estimator integrates each); the last command is the one sent.
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from collections.abc import Mapping

from controller.types import FAILSAFE, Command, Measurement
from drivers import codec


class ListBus:
    """A python-can-like bus serving a list of frames (replay, tests) and recording sends."""

    def __init__(self, frames=()):
        self.frames: deque = deque(frames)
        self.sent: list = []

    def recv(self, timeout=None):
        return self.frames.popleft() if self.frames else None

    def send(self, msg, timeout=None):
        self.sent.append(msg)

    def shutdown(self):
        pass


class TapBus:
    """Wraps a python-can bus and keeps, in order, the frames received and sent since the last
    `take()` (the loop logs them per cycle; replay feeds them back)."""

    def __init__(self, bus):
        self.bus = bus
        self.rx: list = []
        self.tx: list = []

    def recv(self, timeout=None):
        m = self.bus.recv(timeout)
        if m is not None:
            self.rx.append(m)
        return m

    def send(self, msg, timeout=None):
        self.bus.send(msg, timeout)  # raises on failure: RigIO counts it, we do not log it
        self.tx.append(msg)

    def take(self):
        rx, tx = self.rx, self.tx
        self.rx, self.tx = [], []
        return rx, tx

    def shutdown(self):
        self.bus.shutdown()

    def __getattr__(self, name):
        return getattr(self.bus, name)


_STROKE_CLIPPED = 16  # SENSOR_FS.Clipped bit of the stroke: the LVDT's reading is not valid


def measurement(s, t: float) -> Measurement:
    a, b, c, f, z = s.acc_mq, s.acc_ms, s.acc_mns, s.force, s.stroke
    # valid iff every value is finite: x - x is 0.0 for a finite x, NaN for inf or NaN (and NaN
    # spreads through the sum); no generator and no calls on the loop's hot path. A stroke the
    # sender flagged is not a stroke: the law decides whether it can go on without (lvdt_ok)
    return Measurement(t, a, b, c, f, z, (a - a) + (b - b) + (c - c) + (f - f) + (z - z) == 0.0,
                       not s.clipped & _STROKE_CLIPPED)


def released_in(frames) -> int | None:
    """Index among the sensor samples completed in `frames` at which the rig reported release
    (a RIG_STATUS with Released=1), or None. The plant/rig sends that status before the first
    sample of the released rig; samples before it in the same poll are still of the hanging rig."""
    n_fs = 0
    for m in frames:
        fid = m.arbitration_id
        if fid == codec.ID_SENSOR_FS:
            n_fs += 1
        elif fid == codec.ID_RIG_STATUS:
            r = codec.decode(fid, bytes(m.data))
            if type(r) is codec.RigStatus and r.released:
                return n_fs
    return None


def tare_count(window_s: float, sample_rate_hz: float) -> int:
    """Samples of the hanging rig the tare averages: the last half of the preflight window (the
    loop's and the replay's pipeline must keep the same, or the replay is not bit exact)."""
    return max(1, int(window_s * sample_rate_hz * 0.5))


@dataclass(slots=True)
class Step:
    m: Measurement
    cmd: Command
    internals: Mapping  # the stack's internals after this step (ControlStack.snapshot)
    index: int  # sample index


class Pipeline:
    """Owns the control stack's time base. Call `observe(res, frames)` every cycle; `release()` at
    the release cycle (steps the law once on the last sample of the hanging rig, t = 0)."""

    def __init__(self, stack, sample_rate_hz: float, z0: tuple, tare_n: int = 200):
        self.stack = stack
        self.fs = float(sample_rate_hz)
        self.z0 = tuple(z0)
        self.pre: deque = deque(maxlen=tare_n)  # samples of the hanging rig (tare, top-out)
        self.released = False  # release() called
        self.rig_released = False  # the rig confirmed release
        self.idx_rel: int | None = None
        self.t_last = 0.0
        self.last_cmd: Command = FAILSAFE
        self.latest = None

    def tare(self) -> int:
        return self.stack.tare([measurement(s, 0.0) for s in self.pre])

    def release(self) -> Step | None:
        """Release at t = 0 on the last sample of the hanging rig (as the offline run does)."""
        self.released = True
        self.stack.release(0.0, self.z0)
        if self.latest is None:
            return None
        m = measurement(self.latest, 0.0)
        cmd = self.stack.step(m, 1.0 / self.fs)
        self.t_last = 0.0
        self.last_cmd = cmd
        return Step(m, cmd, self.stack.snapshot(), self.latest.index)

    def observe(self, samples, frames) -> list[Step]:
        """New samples of this cycle -> the steps of the law (none before release)."""
        if not samples and (self.rig_released or not self.released):
            return []  # (a poll with the release status but no sample still marks the release)
        steps = []
        post = samples
        if not self.rig_released:
            k = released_in(frames) if self.released else None
            if k is None:
                self.pre.extend(samples)
                if samples:
                    self.latest = samples[-1]
                return []
            self.pre.extend(samples[:k])
            post = samples[k:]
            self.rig_released = True
        if self.idx_rel is None:  # first sample of the released rig: maybe only in the next poll
            if not post:
                return []
            self.idx_rel = post[0].index - 1
        st = self.stack
        step, snapshot = st.step, st.snapshot
        idx_rel, fs = self.idx_rel, self.fs
        for s in post:
            t = (s.index - idx_rel) / fs
            dt = t - self.t_last
            if not dt > 0:
                continue  # repeated sample index: nothing new
            a, b, c, f, z = s.acc_mq, s.acc_ms, s.acc_mns, s.force, s.stroke
            # = measurement(s, t), inline (every sample)
            ok = (a - a) + (b - b) + (c - c) + (f - f) + (z - z) == 0.0
            m = Measurement(t, a, b, c, f, z, ok, not s.clipped & _STROKE_CLIPPED)
            cmd = step(m, dt)
            self.t_last = t
            self.last_cmd = cmd
            steps.append(Step(m, cmd, snapshot(), s.index))
        self.latest = post[-1]
        return steps
