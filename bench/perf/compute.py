"""Section 2: per-cycle compute budget of the loop's hot path, stage by stage, on a real drop.

A closed-loop offline drop (sim_plant, default rig) gives the sensor samples of every tick. They are
encoded into CAN frames once, then replayed cycle by cycle through the code the loop runs, as
`bench.run.DropRun`'s cycle runs it: `RigIO.poll` (decode + pairing, through the loop's `TapBus`)
-> `bench.pipeline.Pipeline.observe` (Measurement -> the control stack's `step`) ->
`RigIO.send_valve` (encode + send) -> the cycle's log records (/can/rx, /sensors, /controller,
/estimator, /can/tx, /timing with bench.run's converters, built lazily as the loop builds them) and
`McapLog.log_many` (enqueue). Paced on DropRun's own loop (`bench.run.realtime_loop`: the sleep
share right after each cycle, the log written in the slack up to `bench.run.LOG_GUARD_S` before
the next deadline, the rest lent to the writer thread, the capped spin of `loop.spin_us`). Inside
`step`, the control stack's own tick (`stack`: estimator, impact detector, law, valve inverse in
one compiled call, controller/compiled.py) is timed by wrapping the stack's `step`.
The whole cycle is timed too (one span, no inner timers: the inner wrappers add their own cost).
"""
from __future__ import annotations

import os
import sys
import tempfile
import time

import can

from controller.registry import NAMES
from drivers import codec
from drivers.rig_io import RigIO
from sim_plant.offline import run_drop
from sim_plant.rig import load_rig

from ..loop import RealtimeSession, RealtimeSettings
from ..mcap_log import McapLog
from ..offline import make_control, rig_stack, tare_samples
from ..pipeline import ListBus, Pipeline, TapBus
from .stats import pcts

_ns = time.perf_counter_ns


class _NullLog:
    def log_many(self, records) -> bool:
        return True


def _timed(fn, sink: list):
    def w(*a, **k):
        t0 = _ns()
        r = fn(*a, **k)
        sink.append(_ns() - t0)
        return r
    return w


_DROP = 0.4  # m: the drop replayed, and the height the stack is tared and released at


def drop_frames(drop: float = _DROP, duration: float = 1.5, rate_hz: float = 1000.0):
    """Per tick, the two sensor frames of a closed-loop (pid-mq, semi-active) offline drop."""
    rig = load_rig()
    ctl = make_control("pid-mq", "semi-active", rig, drop_height=drop, rate_hz=rate_hz)
    res = run_drop(rig, drop, control=ctl, actuator="semi-active", rate_hz=rate_hz,
                   duration=duration)
    tr = res.traces
    enc = codec.Encoder()
    ticks = []
    for k in range(len(tr["t"])):
        s = codec.SensorSample(k, float(tr["meas_acc_mq"][k]), float(tr["meas_acc_ms"][k]),
                               float(tr["meas_acc_mns"][k]), float(tr["meas_force"][k]),
                               float(tr["meas_stroke"][k]))
        ticks.append([can.Message(arbitration_id=i, data=d, is_extended_id=False,
                                  timestamp=k / rate_hz) for i, d in enc.sensor(s)])
    fid, data = codec.Encoder().encode(codec.RigStatus(codec.RIG_RELEASED, True))
    release = can.Message(arbitration_id=fid, data=data, is_extended_id=False)
    return rig, ticks, release


_STAGES = ("decode", "stack", "step", "encode_send", "log_enqueue", "cycle")


def _replay(rig, ticks, release, law: str, actuator: str, rate_hz: float, log,
            inner: bool, paced: bool, spin_us: float | None = None) -> dict:
    """One replay of the drop through the loop's path; `inner` wraps the stack's stages. `log`:
    an McapLog, drained in the slack when paced (as DropRun does), or _NullLog."""
    from ..run import log_pacing, realtime_loop
    stack = rig_stack(law, actuator, rig)
    stack.tare(tare_samples(rig, _DROP))
    pipe = Pipeline(stack, rate_hz, (_DROP,) * 3)
    feed = ListBus()  # (serves each cycle's frames; the poll drains them)
    bus = TapBus(feed)
    io = RigIO(bus)
    t = {k: [] for k in _STAGES}
    if inner:
        _time_stages(stack, t)
    pipe.release()
    # paced: DropRun's own loop (the spin cap, the sleep share, the log drained in the slack up
    # to LOG_GUARD_S before the next deadline and the rest lent to the writer thread)
    loop = realtime_loop(rate_hz, spin_us) if paced else None
    cycle = _cycle_fn(ticks, release, feed, bus, io, pipe, log, t, inner,
                      loop.clock if paced else None, rate_hz, law)
    if paced:
        pos = [0]

        def paced_cycle(info) -> bool:
            # one tick of the drop per executed deadline (a missed deadline replays no tick)
            cycle(pos[0], info.wake, info.deadline)
            pos[0] += 1
            return pos[0] < len(ticks)
        loop.run(paced_cycle, **log_pacing(log))
    else:
        for k in range(len(ticks)):
            cycle(k, 0.0, 0.0)
    return t


def _time_stages(stack, t: dict) -> None:
    """Time the stack's tick: its `step`, shadowed on the instance, appends to t["stack"]."""
    stack.step = _timed(stack.step, t["stack"])


def _cycle_fn(ticks, release, feed, bus, io, pipe, log, t: dict, inner: bool, clock,
              rate_hz: float, law: str):
    """-> cycle(k, wake, deadline): tick k through the loop's path, timed into `t` (the stages
    when `inner`, else the whole cycle); `clock` (paced) stamps the compute time logged."""
    from ..run.records import controller_record, estimator_record, frames_record, sensor_record
    period = 1.0 / rate_hz
    paced = clock is not None

    def cycle(k: int, wake: float, deadline: float) -> None:
        frames = ticks[k]
        feed.frames.extend(([release] + frames) if k == 0 else frames)
        t_loop = k * period
        c0 = _ns()
        res = io.poll()
        rx, _ = bus.take()
        c1 = _ns()
        steps = pipe.observe(res.samples, rx)
        c2 = _ns()
        cmd = pipe.last_cmd
        io.send_valve(cmd)
        c3 = _ns()
        # the cycle's records as DropRun builds them (converted in the slack, not here)
        batch = [("/can/rx", t_loop, (frames_record, (t_loop, k, rx, None)))]
        for s in steps:
            m = s.m
            batch.append(("/sensors", t_loop, (sensor_record, (m, k, s.index))))
            batch.append(("/controller", t_loop,
                          (controller_record, (m, s.cmd, s.internals, k, s.index, "control"))))
            batch.append(("/estimator", t_loop, (estimator_record, (m, s.internals, k))))
        _, tx = bus.take()
        batch.append(("/can/tx", t_loop, (frames_record, (t_loop, k, tx, cmd))))
        batch.append(("/timing", t_loop, {"t": t_loop, "cycle": k,
                                          "lateness_us": (wake - deadline) * 1e6,
                                          "compute_us": (clock.now() - wake) * 1e6 if paced
                                          else 0.0, "skipped": 0, "log_dropped": 0}))
        log.log_many(batch)
        c4 = _ns()
        if inner:
            t["decode"].append(c1 - c0)
            t["step"].append(c2 - c1)
            t["encode_send"].append(c3 - c2)
            t["log_enqueue"].append(c4 - c3)
        else:
            t["cycle"].append(c4 - c0)
        if not steps:
            raise RuntimeError(f"replay of {law}: tick {k} produced no control step")
    return cycle


def run(repeat: int = 1, duration: float = 1.5, rate_hz: float = 1000.0,
        laws=NAMES, actuators=("semi-active",), paced: bool = True, priority: int = 0) -> dict:
    """paced: each replay takes `duration` of wall time, cycles at the loop's deadlines (as in
    the loop: caches and the log writer see the idle time); else back to back (hot caches, the
    writer competes for the GIL all the time). 2 replays per stack and repeat."""
    rig, ticks, release = drop_frames(duration=duration, rate_hz=rate_hz)
    period_us = 1e6 / rate_hz
    # timer overhead: an empty wrapped call (each inner figure includes about this much)
    sink: list = []
    nop = _timed(lambda: None, sink)
    for _ in range(20_000):
        nop()
    overhead = pcts([x * 1e-9 for x in sink])
    out = {"rate_hz": rate_hz, "period_us": period_us, "ticks_per_drop": len(ticks),
           "repeat": repeat, "paced": paced, "priority": priority,
           "timer_overhead_us": overhead, "stacks": {}}
    d = tempfile.mkdtemp(prefix="bench-perf-")
    path = os.path.join(d, "compute.mcap")
    old_switch = sys.getswitchinterval()
    sys.setswitchinterval(min(old_switch, 2e-4))  # as bench.run does for the loop
    rts = RealtimeSession(RealtimeSettings(priority=priority))
    rts.__enter__()
    try:
        with McapLog(path, queue_size=len(ticks) * 2 * (repeat + 1),
                     thread_priority=max(0, priority - 1)) as log:
            for act in actuators:
                for law in laws:
                    acc = {}
                    for r in range(repeat):
                        for inner in (True, False):
                            t = _replay(rig, ticks, release, law, act, rate_hz, log, inner,
                                        paced)
                            for k, v in t.items():
                                acc.setdefault(k, []).extend(v)
                        if paced:
                            # same-run reference: back to back (hot caches, no idle time) and
                            # no writer thread (flooded, it would hold the GIL throughout)
                            t = _replay(rig, ticks, release, law, act, rate_hz, _NullLog(),
                                        False, False)
                            acc.setdefault("cycle_hot", []).extend(t["cycle"])
                    stages = {}
                    for k, v in acc.items():
                        if not v:
                            continue
                        p = pcts([x * 1e-9 for x in v])
                        p["share_p99"] = p["p99"] / period_us
                        stages[k] = p
                    out["stacks"][f"{law}/{act}"] = stages
    finally:
        rts.__exit__(None, None, None)
        sys.setswitchinterval(old_switch)
        try:
            os.remove(path)
            os.rmdir(d)
        except OSError:
            pass
    worst = max((s["cycle"]["p99"] for s in out["stacks"].values() if "cycle" in s), default=None)
    out["cycle_p99_worst_us"] = worst
    return out
