"""RigIO: the hardware interface the bench loop talks to (the rig or the plant node, same frames).

    io = RigIO(open_bus(cfg, role="loop"), calibration=load_calibration())
    res = io.poll()                  # never blocks, never raises on bad frames
    for s in res.samples: ...        # complete samples (both sensor frames), calibrated, oldest first
    io.send_valve(cmd.current_mA, cmd.enable, cmd.mode, cmd.force_N)   # or io.send_valve(cmd)
    io.release(0.4)

A sample is complete when SENSOR_ACC and SENSOR_FS with the same sample counter have arrived;
a half whose partner never comes is dropped (counted as `incomplete`). The sample counter
(mod SAMPLE_MODULO: 128, from the DBC) is unwrapped into a monotonic `index`; a frame whose sample
counter is up to half the modulus behind its own channel's last frame is an old frame (a replay),
so a gap of 64 or more lost samples is beyond it: the sensor-silence fault ends such a run
first, and the config refuses a `faults.sensor_timeout_cycles` that would not
(bench/sample_counter.py). A counter error after lost frames still delivers the (CRC-valid) frame;
a repeated (stale) frame is dropped; duplicated, replayed and out-of-order sensor frames are
reported and dropped (drivers/frame_order.py). A full transmit queue (ENOBUFS) is retried until
the cycle's deadline (`set_deadline`, drivers/tx_retry.py).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import can

from drivers import codec
from drivers.calibration import Calibration
from drivers.canerr import CtrlState, state_from_error_frame
from drivers.codec import (SAMPLE_MODULO, FrameError, RigCommand, RigStatus, SensorAcc,
                           SensorForceStroke, SensorSample, ValveStatus)
from drivers.frame_order import FrameOrder
from drivers.tx_retry import queue_full, retry_until

_HALF = SAMPLE_MODULO // 2  # a sample counter this far behind or less is old, not new
# A half waits for its partner while fewer than this many newer halves of its own channel came:
# with the other channel silent, a half kept longer paired, 128 samples on, with the returning
# channel's frame of the same 7-bit counter (a sample of two moments). (FrameOrder's late-frame
# window is 8 samples too.)
PAIR_WINDOW = 8
_NAMES = {codec.ID_SENSOR_ACC: "SENSOR_ACC", codec.ID_SENSOR_FS: "SENSOR_FS"}
_RIG_COMMANDS = {c.name.lower(): c for c in codec.RigCommandCode}  # "arm" -> ARM, ...


class _Decoder(codec.Decoder):
    """codec.Decoder that tells RigIO when its counters restart."""

    def __init__(self, on_reset):
        super().__init__()
        self._on_reset = on_reset

    def reset_counters(self) -> None:
        super().reset_counters()
        self._on_reset()


@dataclass(slots=True)
class PollResult:
    samples: list[SensorSample] = field(default_factory=list)
    valve_status: ValveStatus | None = None     # latest received during this poll
    rig_status: RigStatus | None = None         # latest received during this poll
    errors: list[FrameError] = field(default_factory=list)
    error_frames: list[can.Message] = field(default_factory=list)
    bus_state: CtrlState = CtrlState.ACTIVE
    frames: int = 0                             # frames drained
    tx_refused_run: int = 0                     # consecutive VALVE_CMD a full queue refused

    @property
    def latest(self) -> SensorSample | None:
        return self.samples[-1] if self.samples else None


class RigIO:
    def __init__(self, bus: can.BusABC, calibration: Calibration | None = None,
                 max_frames_per_poll: int = 10_000):
        self.bus = bus
        self.calibration = None if calibration is None or calibration.is_identity else calibration
        self.decoder = _Decoder(self._resync)
        self.encoder = codec.Encoder()
        self.max_frames = max_frames_per_poll
        self._acc: dict[int, tuple[SensorAcc, float]] = {}
        self._fs: dict[int, tuple[SensorForceStroke, float]] = {}
        self._last_sample: int | None = None
        self.order = FrameOrder()  # duplicated / replayed / out-of-order sensor frames
        # sensor ID -> the sample counter of its last frame used, on the stream now on the bus: a
        # frame not after its own channel's last is old (with the other channel silent, the
        # last complete sample falls behind and a healthy channel's frames would read as old)
        self._half_k: dict[int, int] = {}
        self._index = -1
        self.bus_state = CtrlState.ACTIVE
        self.latest_sample: SensorSample | None = None
        self.latest_valve_status: ValveStatus | None = None
        self.latest_rig_status: RigStatus | None = None
        self.last_seen: dict[int, float] = {}    # frame ID -> bus timestamp of its last good frame
        self.incomplete = 0
        self.samples_received = 0
        self.error_frames = 0
        self.tx_errors = 0
        self.tx_frames = 0
        self.tx_queue_full = 0    # ENOBUFS refusals (every attempt)
        self.tx_retried = 0       # frames sent on a retry
        self.tx_refused_run = 0   # consecutive VALVE_CMD refused by a full queue
        self._rig_pending: can.Message | None = None
        self._tx_clock = self._tx_deadline = None
        self.nan_commands = 0
        self._tick = 0

    # ---------------------------------------------------------------- rx
    def poll(self, timeout: float = 0.0) -> PollResult:
        """`timeout`: how long the first receive may wait for a frame (the sample-locked loop
        blocks here; 0 = never blocks)."""
        res = PollResult(bus_state=self.bus_state)
        recv = self.bus.recv
        dec = self.decoder.decode
        last_seen = self.last_seen
        acc_pending, fs_pending = self._acc, self._fs
        n = 0
        max_frames = self.max_frames
        order = self.order
        order.new_poll()
        ordered, expect = order.ids, order.expect  # the sensor IDs, their next E2E counter
        o_last, o_poll, poll_no = order.last, order.last_poll, order.poll
        half_k = self._half_k
        while n < max_frames:
            try:
                msg = recv(timeout if n == 0 else 0.0)
            except can.CanError as e:     # a read error is a bus problem, not a crash
                res.errors.append(self.decoder.count(FrameError("dlc", -1, f"recv failed: {e}")))
                break
            if msg is None:
                break
            n += 1
            if msg.is_error_frame or msg.is_extended_id or msg.is_remote_frame:
                self._not_data(msg, res)
                continue
            fid = msg.arbitration_id
            data = msg.data
            if fid in ordered and (len(data) < 2 or data[1] & 15 != expect.get(fid)) \
                    and self._not_new(fid, data, res):
                continue          # a duplicate, replayed or late sensor frame: not decoded
            r = dec(fid, data)
            t = type(r)
            jump = None
            if t is FrameError:
                res.errors.append(r)
                jump = len(res.errors) - 1
                r = r.frame           # frames lost before it: the frame itself is good
                if r is None:
                    continue
                t = type(r)
            ts = msg.timestamp
            last_seen[fid] = ts
            # a sample is complete when both halves with its counter are in (either order)
            if t is SensorAcc or t is SensorForceStroke:
                k = r.sample
                own = half_k.get(fid)
                if own is not None and (own - k) % SAMPLE_MODULO < _HALF:
                    self._replayed(fid, k, own, jump, res)
                    continue
                half_k[fid] = k
                if jump is None:  # = order.accepted(fid, data), inline (every sensor frame)
                    expect[fid] = (data[1] + 1) & 15
                    o_last[fid], o_poll[fid] = data, poll_no
                else:
                    order.accepted(fid, data, k, jump, self.samples_received)
            if t is SensorAcc:
                other = fs_pending.pop(k, None)
                if other is None:
                    if acc_pending:  # (the healthy stream: empty, each half paired)
                        self._evict_stale(acc_pending, k)
                    acc_pending[k] = (r, ts)
                    continue
                acc, fs = r, other[0]
            elif t is SensorForceStroke:
                k = r.sample
                other = acc_pending.pop(k, None)
                if other is None:
                    if fs_pending:
                        self._evict_stale(fs_pending, k)
                    fs_pending[k] = (r, ts)
                    continue
                acc, fs = other[0], r
            else:
                if t is ValveStatus:
                    res.valve_status = self.latest_valve_status = r
                elif t is RigStatus:
                    res.rig_status = self.latest_rig_status = r
                # VALVE_CMD / RIG_CMD from another loop on the bus: decoded (counted), ignored
                continue
            res.samples.append(self._complete(k, acc, fs, ts, other[1]))
        res.frames = n
        res.bus_state = self.bus_state
        res.tx_refused_run = self.tx_refused_run
        return res

    def _complete(self, k: int, acc, fs, ts: float, ts2: float) -> SensorSample:
        """Both halves of sample k: unwrap the counter, calibrate."""
        if self._last_sample is None:
            self._index = k
        else:
            self._index += (k - self._last_sample) % SAMPLE_MODULO
        self._last_sample = k
        if self._acc or self._fs:
            self._evict_older(k)
        s = SensorSample(k, acc.acc_mq, acc.acc_ms, acc.acc_mns, fs.force, fs.stroke,
                         fs.clipped, self._index, ts2 if ts2 > ts else ts)  # max(ts, ts2)
        if self.calibration is not None:
            s = self.calibration.apply(s)
        self.samples_received += 1
        self.latest_sample = s
        return s

    def _not_new(self, fid: int, data, res: PollResult) -> bool:
        """drivers/frame_order.py: True for a duplicate, replayed or late frame (reported)."""
        e = self.order.check(fid, data, res.errors, self._half_k.get(fid), self.samples_received)
        if e is None:
            return False
        self.decoder.count(e)
        if e not in res.errors:  # (a late frame may have taken its jump's place)
            res.errors.append(e)
        return True

    def _replayed(self, fid: int, k: int, own: int, jump: int | None, res: PollResult) -> None:
        """A frame not after its channel's last one used (sample counter `own`): a replay the
        bytes did not show (older than FrameOrder's history, or rebuilt)."""
        e = self.decoder.count(FrameError(
            "replay", fid, f"{_NAMES[fid]}: sample counter {k} not after {own} "
            "(counter rewound)"))
        if jump is None:
            res.errors.append(e)
        else:
            res.errors[jump] = e  # not frames lost: an old frame

    def _resync(self) -> None:
        """The decoder's counters restart (the loop paused, e.g. for the operator): what came
        before says nothing about the order of what comes now."""
        self.order.reset()
        self._half_k.clear()

    def _not_data(self, msg: can.Message, res: PollResult) -> None:
        """An error frame (bus state), an extended or a remote frame: none carries our data."""
        if msg.is_error_frame:
            self.error_frames += 1
            res.error_frames.append(msg)
            st = state_from_error_frame(msg)
            if st is not None:
                self.bus_state = st
        elif msg.is_extended_id:
            res.errors.append(self.decoder.count(FrameError(
                "unknown_id", msg.arbitration_id, f"extended id 0x{msg.arbitration_id:X}")))
        else:
            res.errors.append(self.decoder.count(FrameError(
                "dlc", msg.arbitration_id, "remote frame carries no data")))

    def _evict_older(self, k: int) -> None:
        # One sender sends both halves of sample k before any of k+1: once k is complete, an
        # older half still waiting has lost its partner.
        half = SAMPLE_MODULO // 2
        for pending in (self._acc, self._fs):
            for j in [j for j in pending if 0 < (k - j) % SAMPLE_MODULO < half]:
                del pending[j]
                self.incomplete += 1

    def _evict_stale(self, pending: dict, k: int) -> None:
        """A half with counter k goes pending: its channel's halves PAIR_WINDOW or more samples
        older (or of k's counter, 128 samples ago) have lost their partners."""
        for j in [j for j in pending if j == k or (k - j) % SAMPLE_MODULO >= PAIR_WINDOW]:
            del pending[j]
            self.incomplete += 1

    def tare(self, samples, channels=("acc_mq", "acc_ms", "acc_mns", "force", "stroke"),
             g: float = 9.80665):
        """Tare at rest: from now on `samples` (taken held at rest) read +g / 0 N / 0 m."""
        from drivers.calibration import Calibration
        base = self.calibration or Calibration.identity()
        self.calibration = base.tare(samples, channels, g=g)
        return self.calibration

    # ---------------------------------------------------------------- tx
    def set_deadline(self, clock, deadline: float) -> None:
        """Until when (on `clock`) this cycle's sends may retry a full transmit queue."""
        self._tx_clock, self._tx_deadline = clock, deadline

    def _transmit(self, msg: can.Message) -> bool:
        """Send; a full transmit queue (ENOBUFS) is retried until the cycle's deadline
        (drivers/tx_retry.py). Never raises: a refusal is counted and returns False."""
        try:
            self.bus.send(msg)
        except can.CanError as e:
            if not queue_full(e):
                self.tx_errors += 1   # e.g. bus-off: the loop decides, we do not raise
                return False
            self.tx_queue_full += 1
            sent, refused = retry_until(self.bus.send, msg, self._tx_clock, self._tx_deadline)
            self.tx_queue_full += refused
            if not sent:
                self.tx_errors += 1
                return False
            self.tx_retried += 1
        self.tx_frames += 1
        return True

    def _send(self, fid: int, data: bytes) -> bool:
        msg = can.Message(arbitration_id=fid, data=data, is_extended_id=False, check=False)
        full = self.tx_queue_full
        ok = self._transmit(msg)
        # a rig command the full queue refused goes before the next VALVE_CMD (an abort must
        # not be lost to a transient ENOBUFS); one pending at most: the latest
        self._rig_pending = None if ok or self.tx_queue_full == full else msg
        return ok

    def send_valve(self, current_mA, enable: bool | None = None, mode: int | None = None,
                   force_N: float = 0.0, tick: int | None = None) -> bool:
        """Send VALVE_CMD. Accepts (current_mA, enable, mode, force_N) or one command object with
        those attributes (controller.types.Command). A NaN/inf value sends fail-safe instead.
        Returns False if the bus refused the frame."""
        if enable is None and hasattr(current_mA, "current_mA"):
            cmd = current_mA
            current_mA, enable, mode = cmd.current_mA, cmd.enable, cmd.mode
            force_N = getattr(cmd, "force_N", 0.0)
        if mode is None:
            mode = 1 if enable else 0
        if not (math.isfinite(current_mA) and math.isfinite(force_N)):
            self.nan_commands += 1
            current_mA, enable, mode, force_N = 0.0, False, 0, 0.0
        if tick is None:
            tick = self._tick
        self._tick = (tick + 1) & 0xFFFF
        # = encoder.encode(ValveCommandFrame(...)) without the frame object (every cycle)
        fid, data = self.encoder.valve_command(current_mA, enable, mode, force_N, tick)
        if self._rig_pending is not None and self._transmit(self._rig_pending):
            self._rig_pending = None
        full = self.tx_queue_full
        if self._transmit(can.Message(arbitration_id=fid, data=data, is_extended_id=False,
                                      check=False)):
            self.tx_refused_run = 0
            return True
        if self.tx_queue_full != full:
            self.tx_refused_run += 1  # refused by a full queue until the deadline
        return False

    def send_rig_command(self, command: int | str, drop_height: float = 0.0) -> bool:
        """RIG_CMD: command is a codec.CMD_* value or one of arm, release, reset, abort, disarm."""
        if isinstance(command, str):
            if command not in _RIG_COMMANDS:
                raise ValueError(f"rig command {command!r} is not one of {', '.join(_RIG_COMMANDS)}")
            command = _RIG_COMMANDS[command]
        fid, data = self.encoder.encode(RigCommand(int(command), float(drop_height)))
        return self._send(fid, data)

    def arm(self, drop_height: float = 0.0) -> bool:
        return self.send_rig_command(codec.CMD_ARM, drop_height)

    def release(self, drop_height: float = 0.0) -> bool:
        return self.send_rig_command(codec.CMD_RELEASE, drop_height)

    def reset(self) -> bool:
        return self.send_rig_command(codec.CMD_RESET)

    def abort(self) -> bool:
        return self.send_rig_command(codec.CMD_ABORT)

    # ---------------------------------------------------------------- stats
    @property
    def stats(self) -> dict:
        return {"samples": self.samples_received, "incomplete": self.incomplete,
                "error_frames": self.error_frames, "tx_frames": self.tx_frames,
                "tx_errors": self.tx_errors, "tx_queue_full": self.tx_queue_full,
                "tx_retried": self.tx_retried, "nan_commands": self.nan_commands,
                "bus_state": self.bus_state.value, **self.decoder.summary()}

    def close(self) -> None:
        self.bus.shutdown()
