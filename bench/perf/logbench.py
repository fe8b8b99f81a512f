"""Section 6: MCAP logging. Writer throughput, and what the writer thread costs the loop.

The records are a bench-run cycle's: /can/rx (two sensor frames), /sensors, /controller (a real
control stack's internals), /timing, queued with `McapLog.log_many` as (converter, args) pairs, the
conversion to JSON happening on the writer thread (bench.run's converters).

- throughput: `cycles` cycle batches queued at once, then `close()`: records/s and MB/s to disk.
- stall: the bench's FixedRateLoop at 1 kHz for `seconds` twice in a row, as DropRun runs it (its
  spin cap and busy budget), first building the batch and dropping it (reference), then building
  it and enqueuing it, the log written as DropRun writes it: drained in the loop's slack, a backlog
  by the writer thread in the sleep share the loop lends it (sys.setswitchinterval 0.2 ms, as
  bench.run sets it): lateness p99/max with the log against without, and the longest enqueue.
  Dropped records are counted.
- stall_live: the same with the live view on (bench-run --live): the log tees every record written
  to a LiveView (decimated to 100 Hz per topic, its Foxglove server in its own process), with one
  viewer subscribed to every channel (a `websockets` client process); what the viewer received.
"""
from __future__ import annotations

import os
import sys
import tempfile
import time

import can

from controller.types import Command, Measurement
from drivers import codec

from ..loop import RealtimeSession, RealtimeSettings
from ..mcap_log import McapLog
from .stats import pcts, ratio


def _cycle_records(k: int, frames, internals: dict):
    from ..run.records import controller_record, frames_record, sensor_record
    t = k * 1e-3
    m = Measurement(t, 9.8, 9.8, 9.8, 10.0, 0.001)
    c = Command(20.0, 0.0, True, 1, 0.0)
    return [("/can/rx", t, (frames_record, (t, k, frames, None))),
            ("/sensors", t, (sensor_record, (m, k, k))),
            ("/controller", t, (controller_record, (m, c, internals, k, k, "control"))),
            ("/timing", t, {"t": t, "cycle": k, "lateness_us": 1.0, "compute_us": 30.0,
                            "skipped": 0, "log_dropped": 0})]


def _fixtures():
    enc = codec.Encoder()
    s = codec.SensorSample(1, 9.81, 9.81, 9.81, 100.0, 0.01)
    frames = [can.Message(arbitration_id=i, data=d, is_extended_id=False, timestamp=1.0)
              for i, d in enc.sensor(s)]
    from controller.registry import make_stack
    from sim_plant.rig import load_rig

    from ..offline import plant_model_from_rig
    stack = make_stack("smc", "active", None, plant_model_from_rig(load_rig()))
    return frames, dict(stack.internals)


def throughput(cycles: int = 20_000) -> dict:
    frames, internals = _fixtures()
    d = tempfile.mkdtemp(prefix="bench-perf-")
    path = os.path.join(d, "tp.mcap")
    try:
        log = McapLog(path, queue_size=cycles + 10)
        t0 = time.perf_counter()
        for k in range(cycles):
            log.log_many(_cycle_records(k, frames, internals))
        t_q = time.perf_counter() - t0
        st = log.close()
        wall = time.perf_counter() - t0
        size = os.path.getsize(path)
    finally:
        try:
            os.remove(path)
            os.rmdir(d)
        except OSError:
            pass
    return {"cycles": cycles, "records": st["written"], "dropped": st["dropped"],
            "wall_s": wall, "enqueue_s": t_q, "records_per_s": st["written"] / wall,
            "cycles_per_s": cycles / wall, "MB_per_s": size / wall / 1e6,
            "bytes_per_cycle": size / cycles, "error": st["error"]}


def _viewer(port: int):
    """A Foxglove client subscribed to every channel, in its own process (None without the
    `websockets` package: the live variant then runs with nobody watching, and says so)."""
    import importlib.util
    import subprocess
    if importlib.util.find_spec("websockets") is None:
        return None
    return subprocess.Popen([sys.executable, "-m", "bench.perf.ws_client", str(port)],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)


def stall(seconds: float = 3.0, rate_hz: float = 1000.0, priority: int = 0,
          live: bool = False) -> dict:
    """`live`: the log tees to a LiveView (bench-run --live: its server on 127.0.0.1, a free
    port, one viewer subscribed to everything) during the logged run."""
    view = viewer = None
    if live:
        from ..live import LiveView
        view = LiveView("127.0.0.1", 0)
        viewer = _viewer(view.port)
        if viewer is not None and not view.wait_for_client(30.0):
            viewer.kill()
            viewer = None
    try:
        out = _stall(seconds, rate_hz, priority, view)
    finally:
        if view is not None:
            out_live = view.close()
    if view is not None:
        seen = None
        if viewer is not None:
            try:
                import json
                seen = json.loads(viewer.communicate(timeout=30)[0].strip().splitlines()[-1])
            except Exception as e:  # (a viewer that died: figures still stand)
                seen = {"error": f"{type(e).__name__}: {e}"}
        out["live"] = {**out_live, "viewer": seen}
    return out


def _stall(seconds: float, rate_hz: float, priority: int, tee) -> dict:
    frames, internals = _fixtures()
    n = int(seconds * rate_hz)
    d = tempfile.mkdtemp(prefix="bench-perf-")
    path = os.path.join(d, "stall.mcap")
    old = sys.getswitchinterval()
    sys.setswitchinterval(min(old, 2e-4))
    enq: list = []
    rts = RealtimeSession(RealtimeSettings(priority=priority))
    try:
        rts.__enter__()
        from ..run import log_pacing, realtime_loop
        ref = realtime_loop(rate_hz)
        ref.run(lambda info: _cycle_records(info.k, frames, internals) is not None, max_cycles=n)
        # the writer just below a real-time loop, as bench.run sets it
        log = McapLog(path, queue_size=50_000, thread_priority=max(0, priority - 1), tee=tee)
        loop = realtime_loop(rate_hz)
        now = time.perf_counter

        def cycle(info):
            b = _cycle_records(info.k, frames, internals)
            t0 = now()
            log.log_many(b)
            enq.append(now() - t0)
            return True
        loop.run(cycle, max_cycles=n, **log_pacing(log))
        log.unpace()
        st = log.close()
    finally:
        rts.__exit__(None, None, None)
        sys.setswitchinterval(old)
        try:
            os.remove(path)
            os.rmdir(d)
        except OSError:
            pass
    a, b = pcts(ref.stats.lateness_s), pcts(loop.stats.lateness_s)
    return {"rate_hz": rate_hz, "cycles": n, "priority": priority, "warnings": rts.warnings,
            "lateness_without_writer_us": a, "lateness_with_writer_us": b,
            "missed_without": ref.stats.missed, "missed_with": loop.stats.missed,
            "p99_ratio": ratio(b["p99"], a["p99"]),
            "max_added_us": b["max"] - a["max"],
            "enqueue_us": pcts(enq), "written": st["written"], "dropped": st["dropped"],
            "tee_dropped": st.get("tee_dropped")}


def run(seconds: float = 3.0, cycles: int = 20_000, priority: int = 0) -> dict:
    return {"throughput": throughput(cycles), "stall": stall(seconds, priority=priority),
            "stall_live": stall(seconds, priority=priority, live=True)}
