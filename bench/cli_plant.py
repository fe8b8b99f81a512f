"""sim-plant: the simulated drop test rig on a CAN bus (sim_plant.node.PlantNode).

    sim-plant [--bus unixcan:bench] [--rig FILE] [--drop 0.4] [--lockstep] [--rate HZ]
              [--seed N] [--perfect-sensors] [--duration S] [--model linear|nonlinear]
              [--actuator semi-active|active|passive] [--substeps N] [--watchdog-ms MS]
              [--fault NAME[:ARG][@t=T] ...]

Real time (or lockstep: one period per VALVE_CMD frame) until interrupted or `--duration`; prints
the node's summary as one JSON line at the end. `python -m bench.cli_plant` is the same. Bad
arguments, rig file or bus: one line on stderr, exit code 2.
"""
from __future__ import annotations

import json
import os
import signal
import sys
import threading

from .cli_common import (Parser, UsageError, add_actuator, add_bus, add_drop, add_rig, number,
                         run_cli)
from .schema import PLANT_ACTUATORS, PLANT_MODELS, SUBSTEPS


def build_parser() -> Parser:
    from sim_plant.node import DEFAULT_DROP_M
    p = Parser(prog="sim-plant", description="Simulated drop test rig on a CAN bus")
    add_bus(p, default="unixcan:bench")
    add_rig(p)
    add_drop(p, required=False, default=DEFAULT_DROP_M,
             limit="the rig's limit (a RIG_CMD with a height overrides it)")
    p.add_argument("--lockstep", action="store_true",
                   help="advance one period per VALVE_CMD frame instead of real time")
    p.add_argument("--rate", type=number(gt=0), default=None,
                   help="sensor rate in Hz (rig's)")
    p.add_argument("--seed", type=number(ge=0, integer=True), default=0,
                   help="sensor noise seed")
    p.add_argument("--perfect-sensors", action="store_true", help="no sensor noise/bias")
    p.add_argument("--duration", type=number(ge=0), default=0.0,
                   help="stop after this many seconds (0: until interrupted)")
    p.add_argument("--model", choices=PLANT_MODELS, default="linear")
    add_actuator(p, PLANT_ACTUATORS, default="semi-active")
    p.add_argument("--substeps", type=number(ge=SUBSTEPS[0], le=SUBSTEPS[1],
                                             integer=True), default=10,
                   help="RK4 substeps per period (10)")
    p.add_argument("--watchdog-ms", type=number(gt=0), default=20.0)
    p.add_argument("--command-delay", type=number(ge=0, le=0.1), default=0.0, metavar="S",
                   help="lockstep: a valve command acts this long after the sample before it "
                        "(real time: when it arrives)")
    p.add_argument("--clock-ppm", type=number(ge=-1e4, le=1e4), default=0.0, metavar="PPM",
                   help="real time: the sampling clock's error (a drifting rig clock)")
    p.add_argument("--fault", action="append", default=[], metavar="NAME[@t=T]",
                   help="inject a fault (see sim_plant.node.FAULTS)")
    return p


def _faults(specs: list[str]) -> list[tuple]:
    from sim_plant.faults import parse_fault
    from sim_plant.node import FAULTS  # filled from sim_plant.faults at import
    out = []
    for spec in specs:
        try:
            name, t_at, arg = parse_fault(spec)
        except ValueError as e:
            raise UsageError(str(e)) from None
        if name not in FAULTS:
            raise UsageError(f"--fault: unknown fault {name!r} (available: "
                             f"{', '.join(sorted(FAULTS)) or 'none'})")
        out.append((FAULTS[name], name, t_at, arg))
    return out


def _open_bus(spec: str):
    import can

    from drivers.bus import open_bus, parse_bus_spec
    cfg = parse_bus_spec(spec)
    if cfg["interface"] == "unixcan":
        cfg["node"] = "plant"
    try:
        return open_bus(cfg, role="rig", where="--bus")
    except (can.CanError, OSError) as e:
        raise UsageError(f"--bus {spec}: cannot open: {e}") from None


def _run(argv) -> int:
    a = build_parser().parse_args(argv)
    from sim_plant.node import PlantNode, freeze_startup_heap
    from sim_plant.rig import load_rig
    rig = load_rig(a.rig)
    faults = _faults(a.fault)
    bus = _open_bus(a.bus)
    try:
        try:
            node = PlantNode(bus, rig, a.drop, model=a.model, actuator=a.actuator,
                             rate_hz=a.rate, seed=a.seed, perfect_sensors=a.perfect_sensors,
                             substeps=a.substeps, watchdog_ms=a.watchdog_ms,
                             command_delay_s=a.command_delay, clock_ppm=a.clock_ppm)
        except ValueError as e:
            raise UsageError(str(e)) from None
        for install, name, t_at, arg in faults:
            try:
                install(node, t_at, arg)
            except ValueError as e:
                raise UsageError(f"--fault {name}: {e}") from None
        stop = threading.Event()
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: stop.set())
        _stop_with_parent(stop)
        mode = "lockstep" if a.lockstep else "real time"
        sys.stderr.write(f"sim-plant: rig {rig.name}, drop {node.h} m, {node.rate_hz:g} Hz "
                         f"{mode} on {a.bus}\n")
        duration = a.duration or None
        freeze_startup_heap()
        if a.lockstep:
            node.run_lockstep(duration, stop)
        else:
            node.run_realtime(duration, stop)
        print(json.dumps(node.summary()))
        return 0
    finally:
        bus.shutdown()


def _stop_with_parent(stop: threading.Event) -> None:
    """Stop when the process that started this one is gone (bench-run killed -9 must not leave
    its plant running): a re-parented process sees another parent pid."""
    ppid = os.getppid()
    if ppid <= 1:
        return  # started by init/systemd: nothing to outlive

    def watch():
        while not stop.wait(0.25):
            if os.getppid() != ppid:
                stop.set()
    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


def main(argv=None) -> int:
    return run_cli("sim-plant", _run, argv)


if __name__ == "__main__":
    sys.exit(main())
