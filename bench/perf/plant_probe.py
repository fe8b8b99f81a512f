"""The simulated plant node with time stamps on its frames, for the end-to-end latency figures.

    python -m bench.perf.plant_probe --bus unixcan:CHANNEL --out FILE [--seconds S] [--rig F]

Runs `sim_plant.node.PlantNode` in real time (as `sim-plant` does) with one tx hook and one rx
hook: every SENSOR_FS frame it sends and every VALVE_CMD frame it takes in are stamped with
CLOCK_MONOTONIC (shared by all processes of the machine). On SIGTERM or after S seconds it writes
`{"tx": [[ns, hex], ...], "rx": [[ns, hex], ...], "summary": {...}}` to FILE. In-process use:
`Probe(bus)`, `.start()`, `.stop() -> dict`.
"""
from __future__ import annotations

import argparse
import gc
import json
import os
import signal
import sys
import threading
import time

from drivers import codec
from drivers.bus import open_bus
from sim_plant.node import PlantNode, freeze_startup_heap

_mono = time.monotonic_ns


class Probe:
    def __init__(self, bus, drop: float = 0.4, rig: str | None = None):
        from sim_plant.rig import load_rig
        self.node = PlantNode(bus, load_rig(rig), drop_height=drop, actuator="semi-active")
        self.tx: list = []
        self.rx: list = []
        fs_id, cmd_id = codec.ID_SENSOR_FS, codec.ID_VALVE_CMD
        tx, rx = self.tx, self.rx

        def on_tx(m, node):
            if m.arbitration_id == fs_id:
                tx.append((_mono(), bytes(m.data)))
            return m

        def on_rx(m, node):
            if m.arbitration_id == cmd_id:
                rx.append((_mono(), bytes(m.data)))
            return m

        self.node.tx_hooks.append(on_tx)
        self.node.rx_hooks.append(on_rx)

    def start(self):
        self.node.start(lockstep=False)

    def stop(self) -> dict:
        self.node.stop()
        s = self.node.summary()
        return {"tx": self.tx, "rx": self.rx,
                "summary": {"ticks": s["ticks"], "overruns": s["overruns"],
                            "lateness_us": s["lateness_us"]}}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.perf.plant_probe")
    ap.add_argument("--bus", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--rig", default=None, help="rig file (its sensors' sample rate)")
    ap.add_argument("--priority", type=int, default=0, help="SCHED_FIFO priority (0 = normal)")
    a = ap.parse_args(argv)
    if a.priority > 0:
        try:   # before the node's thread starts: it inherits the policy
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(a.priority))
        except (OSError, AttributeError) as e:
            print(f"plant_probe: SCHED_FIFO {a.priority} not applied: {e}", file=sys.stderr)
    bus = open_bus(a.bus, role="rig")
    p = Probe(bus, rig=a.rig)
    done = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    freeze_startup_heap()
    # Unlike sim-plant, the probe allocates two stamps a millisecond: its collector ran ~6 times
    # a second, for up to 0.37 ms, in the plant's tick. The stamps hold no cycles and the run
    # is --seconds long: the collector is off for it.
    gc.disable()
    p.start()
    print("ready", flush=True)
    done.wait(a.seconds)
    out = p.stop()
    bus.shutdown()
    with open(a.out, "w") as f:
        json.dump({"tx": [(t, d.hex()) for t, d in out["tx"]],
                   "rx": [(t, d.hex()) for t, d in out["rx"]], "summary": out["summary"]}, f)
    return 0


if __name__ == "__main__":
    sys.exit(main())
