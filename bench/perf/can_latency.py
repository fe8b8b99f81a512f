"""Latency and codec speed figures for docs/can.md.

    python -m bench.perf.can_latency [--n 5000] [--rate 1000]

- unixcan: one-way send -> recv latency between two OS processes (the sender puts
  time.monotonic_ns() in the payload; CLOCK_MONOTONIC is shared by all processes), frames sent at
  `--rate` like the loop's ticks; the receiver polls with recv(timeout=0.01).
- virtual: same between two threads of one process (python-can's in-process bus).
- codec: encode / decode time per frame (the loop's hot path).
Prints p50 / p99 / max in microseconds.
"""
from __future__ import annotations

import multiprocessing as mp
import os
import shutil
import sys
import tempfile
import threading
import time
import timeit

import can

from ..cli_common import Parser, number, run_cli


def _pct(xs, q):
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(q * len(xs)))]


def _fmt(name, lat_ns):
    us = [x / 1000 for x in lat_ns]
    return (f"{name:<22} n={len(us):<6} p50 {_pct(us, .5):7.1f} us   p99 {_pct(us, .99):7.1f} us"
            f"   max {max(us):8.1f} us")


def _receiver(make_bus, n, out, ready):
    bus = make_bus()
    ready.set()
    lat = []
    end = time.monotonic() + 60
    while len(lat) < n and time.monotonic() < end:
        m = bus.recv(0.01)
        if m is not None and m.arbitration_id == 0x100:
            lat.append(time.monotonic_ns() - int.from_bytes(m.data, "little"))
    bus.shutdown()
    out.put(lat) if hasattr(out, "put") else out.extend(lat)


def _unix_bus():
    from drivers.unixbus import UnixCanBus
    return UnixCanBus("latency", node="rx")


def _send_loop(bus, n, rate):
    period = 1.0 / rate
    nxt = time.perf_counter()
    for _ in range(n):
        bus.send(can.Message(arbitration_id=0x100, data=time.monotonic_ns().to_bytes(8, "little"),
                             is_extended_id=False))
        nxt += period
        d = nxt - time.perf_counter()
        if d > 0:
            time.sleep(d)


def measure_unixcan(n: int, rate: float) -> list[int]:
    from drivers.unixbus import UnixCanBus
    d = tempfile.mkdtemp(prefix="ucanlat", dir="/tmp")
    old = os.environ.get("DROPBENCH_UNIXCAN_DIR")
    os.environ["DROPBENCH_UNIXCAN_DIR"] = d          # inherited by the spawned receiver
    try:
        ctx = mp.get_context("spawn")
        q, ready = ctx.Queue(), ctx.Event()
        p = ctx.Process(target=_receiver, args=(_unix_bus, n, q, ready))
        p.start()
        ready.wait(30)
        tx = UnixCanBus("latency", node="tx")
        time.sleep(0.05)
        _send_loop(tx, n, rate)
        lat = q.get(timeout=60)
        p.join(10)
        tx.shutdown()
        return lat
    finally:
        if old is None:
            os.environ.pop("DROPBENCH_UNIXCAN_DIR", None)
        else:
            os.environ["DROPBENCH_UNIXCAN_DIR"] = old
        shutil.rmtree(d, ignore_errors=True)


def measure_virtual(n: int, rate: float) -> list[int]:
    out: list[int] = []
    ready = threading.Event()
    th = threading.Thread(target=_receiver,
                          args=(lambda: can.Bus(interface="virtual", channel="lat"), n, out, ready))
    th.start()
    ready.wait(10)
    tx = can.Bus(interface="virtual", channel="lat")
    _send_loop(tx, n, rate)
    th.join(60)
    tx.shutdown()
    return out


def _rig_io_poll_cost(n: int = 20_000) -> float:
    """poll() draining one complete sample (2 frames) from a unixcan peer, minus the sending."""
    from drivers import codec
    from drivers.rig_io import RigIO
    from drivers.unixbus import UnixCanBus
    tx, rx = UnixCanBus(f"pollcost-{os.getpid()}", node="tx"), \
        UnixCanBus(f"pollcost-{os.getpid()}", node="rx")
    io = RigIO(rx)
    enc = codec.Encoder()
    s = codec.SensorSample(1, 9.81, 9.81, 9.81, 1.0, 0.0)
    total = 0.0
    got = 0
    for k in range(n):
        s.sample = k
        for i, d in enc.sensor(s):
            tx.send(can.Message(arbitration_id=i, data=d, is_extended_id=False))
        t0 = time.perf_counter()
        got += len(io.poll().samples)
        total += time.perf_counter() - t0
    if got != n or io.decoder.errors:
        raise RuntimeError(f"poll cost run lost samples: {got}/{n}, {dict(io.decoder.errors)}")
    tx.shutdown()
    rx.shutdown()
    return total / n * 1e6


def codec_speed(n: int = 50_000) -> dict[str, float]:
    from drivers import codec
    enc, dec = codec.Encoder(), codec.Decoder()
    s = codec.SensorSample(1, 9.81, 9.81, 9.81, 1234.0, 0.1)
    (ia, da), (_, _) = enc.sensor(s)
    v = codec.ValveCommandFrame(20.0, True, 1)
    rig_io = _rig_io_poll_cost()
    return {
        "RigIO poll, 1 sample": rig_io,
        "decode SENSOR_ACC": timeit.timeit(lambda: dec.decode(ia, da), number=n) / n * 1e6,
        "encode sensor pair": timeit.timeit(lambda: enc.sensor(s), number=n) / n * 1e6,
        "encode VALVE_CMD": timeit.timeit(lambda: enc.encode(v), number=n) / n * 1e6,
    }


def main(argv=None) -> int:
    return run_cli("can_latency", _main, argv)


def _main(argv) -> int:
    ap = Parser(prog="python -m bench.perf.can_latency")
    ap.add_argument("--n", type=number(ge=1, integer=True), default=5000)
    ap.add_argument("--rate", type=number(gt=0), default=1000.0)
    a = ap.parse_args(argv)
    print(f"python {sys.version.split()[0]}, {os.cpu_count()} CPUs, {a.n} frames at {a.rate:g} Hz")
    print(_fmt("unixcan (2 processes)", measure_unixcan(a.n, a.rate)))
    print(_fmt("virtual (2 threads)", measure_virtual(a.n, a.rate)))
    for k, v in codec_speed().items():
        print(f"{k:<22} {v:6.2f} us/frame")
    return 0


if __name__ == "__main__":
    sys.exit(main())
