"""The simulated plant a drop runs against: in-process (lockstep, or a thread) or a sim-plant
process on the bus."""
from __future__ import annotations

import itertools
import json
import os
import signal
import subprocess
import sys

from drivers.bus import open_bus
from sim_plant.sensors import SensorSuite

from ..faults import Injection
from .realtime import set_fifo
from .result import RunError

# the sim-plant process: `python -m PLANT_MODULE` (bench-reliability finds the child by it)
PLANT_MODULE = "bench.cli_plant"

_RUN_IDS = itertools.count()


def bus_for_open(bus: dict) -> dict:
    """The `bus:` section minus what is the bench's own business (the DBC check), for
    drivers.bus.open_bus, which refuses keys it does not know."""
    return {k: v for k, v in bus.items() if k != "dbc"}


def restart_noise_at_release():
    """Lockstep only: restart the sensor noise sequence at release, as `bench-sim` draws it (its
    reading at t = 0 takes the first draw, so the first released tick here takes the second).
    Without this the noise realisation depends on how long preflight took, and lockstep could
    not be compared with bench-sim sample for sample."""
    done = False

    def hook(node):
        nonlocal done
        if not done and node.released:
            done = True
            s = node.sensors
            node.sensors = SensorSuite(node.rig, seed=s.seed, perfect=s.perfect)
            node.sensors.sample(node.plant.truth)
    return hook


class PlantHost:
    """Starts and stops the simulated plant (in-process or a sim-plant process)."""

    def __init__(self, cfg: dict, rig_path, drop: float, actuator: str, rate_hz: float,
                 lockstep: bool):
        self.cfg, self.node, self.proc = cfg, None, None
        pc = cfg["plant"]
        bus = bus_for_open(cfg["bus"])
        tag = f"{os.getpid()}-{next(_RUN_IDS)}"
        if lockstep or not pc["process"]:
            # In-process: a virtual bus of our own (unique channel: parallel runs stay apart).
            bus = {"interface": "virtual", "channel": f"dropbench-{tag}"}
        elif bus["interface"] == "unixcan":
            # a channel of its own (parallel runs stay apart); a socketcan channel is the
            # interface the user named (vcan0), shared with the plant as it is
            bus["channel"] = f"{bus['channel']}-{tag}"
        self.bus_cfg = bus
        self.lockstep = lockstep
        self.rig_path, self.drop, self.actuator = rig_path, drop, actuator
        self.rate_hz = rate_hz
        self._plant_bus = None
        self.setup = None
        self.warnings: list[str] = []

    def start(self, rig):
        pc = self.cfg["plant"]
        act = self.actuator
        if self.proc is None and self.node is None and (self.lockstep or not pc["process"]):
            from sim_plant.node import PlantNode
            self._plant_bus = open_bus(self.bus_cfg, role=None)
            self.node = PlantNode(self._plant_bus, rig, self.drop, model=pc["model"],
                                  actuator=act, rate_hz=self.rate_hz, seed=pc["seed"],
                                  perfect_sensors=pc["perfect_sensors"],
                                  substeps=pc["substeps"],
                                  command_delay_s=pc["command_delay_s"] if self.lockstep else 0.0,
                                  clock_ppm=pc["clock_ppm"])
            if self.setup is not None:
                self.setup(self.node)  # tests / fault injection: hooks on the node
            if self.lockstep:
                self.node.lockstep = True
                self.node.tick_hooks.insert(0, restart_noise_at_release())
            else:
                self.node.start(lockstep=False)
            return
        iface = self.bus_cfg["interface"]
        cmd = [sys.executable, "-m", PLANT_MODULE, "--bus",
               f"{iface}:{self.bus_cfg['channel']}", "--drop", repr(self.drop),
               "--actuator", act, "--model", pc["model"], "--seed", str(pc["seed"]),
               "--substeps", str(pc["substeps"]), "--clock-ppm", repr(pc["clock_ppm"]),
               # a bound on its life: if bench-run is killed -9 the plant does not run forever
               "--duration", repr(pc["startup_timeout_s"] + self.cfg["preflight"]["window_s"]
                                  + self.cfg["loop"]["duration_s"] + 60.0)]
        if self.rig_path:
            cmd += ["--rig", str(self.rig_path)]
        if pc["perfect_sensors"]:
            cmd.append("--perfect-sensors")
        cmd += Injection.from_specs(self.cfg["faults"]["inject"]).plant_args()
        try:
            self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                         text=True, start_new_session=True)
        except OSError as e:
            raise RunError(f"cannot start the plant process: {e}") from None

    def realtime(self) -> list:
        """SCHED_FIFO for the plant process, once it is heard: its start-up (imports, numba's
        compile when the cache is cold: seconds of CPU) at SCHED_FIFO ran into the RT throttle.
        Returns warnings."""
        pc = self.cfg["plant"]
        if self.proc is None or not pc["priority"]:
            return []
        try:
            set_fifo(self.proc.pid, pc["priority"])
        except (OSError, AttributeError) as e:
            return [f"plant SCHED_FIFO priority {pc['priority']} not applied: {e}"]
        return []

    def pump(self):
        """Lockstep: let the in-process node handle what the loop just sent (one tick)."""
        if self.node is not None and self.lockstep:
            self.node.poll_bus()

    def alive(self) -> bool:
        return self.proc is None or self.proc.poll() is None

    def stderr_tail(self) -> str:
        if self.proc is None or self.proc.poll() is None:
            return ""
        err = self.proc.stderr.read() if self.proc.stderr else ""
        lines = [ln for ln in err.strip().splitlines() if ln.strip()]
        return lines[-1] if lines else f"exit code {self.proc.returncode}"

    def stop(self) -> dict | None:
        """Stop the plant; returns its summary (truth metrics) when it gives one."""
        if self.node is not None:
            if not self.lockstep:
                self.node.stop()
            summary = self.node.summary()
            self._plant_bus.shutdown()
            self.node = None
            return summary
        if self.proc is not None:
            p, self.proc = self.proc, None
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
            try:
                out, _ = p.communicate(timeout=5)
            except subprocess.TimeoutExpired:
                p.kill()
                out, _ = p.communicate()
            for line in reversed((out or "").strip().splitlines()):
                try:
                    return json.loads(line)
                except ValueError:
                    continue
        return None
