"""One drop test: plant hosting, preflight, arm, release, control, settle, log, metrics.

    result = DropRun(cfg, drop=0.4, controller="pid-mq", ...).execute()

The same loop drives the real rig (lab config: socketcan, no plant) and the simulated plant:
- real time: the plant node runs as its own process (`sim-plant`) on the unixcan bus, so the
  physics does not compete with the loop for the GIL;
- lockstep: the plant node runs in-process on a `virtual` bus and advances one control period per
  VALVE_CMD frame, pumped synchronously after each send; the loop runs on simulated time. The run
  is then deterministic and equals the offline `bench-sim` up to the frames' quantisation.
"""
from __future__ import annotations

import itertools
import json
import math
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from controller.registry import make_stack
from controller.types import FAILSAFE, MODE_SEMI, Command
from drivers import codec
from drivers.bus import open_bus
from drivers.calibration import load_calibration
from drivers.canerr import CtrlState
from drivers.rig_io import RigIO
from drivers.tx_retry import preflight_warnings
from sim_plant.metrics import drop_metrics
from sim_plant.rig import load_rig
from sim_plant.sensors import SensorSuite

from .clock import LockstepClock, WallClock
from .config import load_config
from .degraded import fault_rules
from .faults import Injection
from .loop import FixedRateLoop, RealtimeSession, RealtimeSettings
from .mcap_log import McapLog
from .monitor import Monitor
from .offline import plant_model_from_rig, valve_params_from_rig
from .pipeline import Pipeline, TapBus
from .state import Fault, FaultCode, RunState, RunStateMachine

FC_ABORTED = 3  # RIG_STATUS.FaultCode after an abort command (sim_plant.node / the rig)

VERSION = "0.1.0"
_RUN_IDS = itertools.count()
ECHO_START = 0.25  # fraction of the preflight window after which the test current is sent
ARM_TIMEOUT_S = 0.5
END_CYCLES_AFTER_FAULT = 3  # fail-safe frames sent before a pre-release fault ends the run
# A SCHED_FIFO loop that spins most of its period is ~100 % busy, and the kernel's RT throttling
# (sched_rt_runtime_us 950000 of 1000000) then stops it for 50 ms every second (5 % of the
# deadlines at once; seen at 5 kHz with the 200 us spin): the spin-wait leaves at least this
# much of each period to the cycle, the log and a real sleep (no effect up to 2 kHz).
SPIN_RESERVE_S = 150e-6
# Busy budget: the loop sleeps at least this share of every period (before the log's drain and
# the spin, which get what is left), so its SCHED_FIFO thread stays well below the RT throttle
# (95 % of a CPU) at any rate: at 5 kHz a log drained to the deadline and a spin kept it near
# 100 % (throttled 50 ms/s).
SLEEP_SHARE = 0.25
LOG_GUARD_S = 25e-6  # the log writing in the slack ends this long before the next deadline


def realtime_loop(rate_hz: float, spin_us: float | None = None) -> FixedRateLoop:
    """The real-time loop as DropRun paces it (bench-perf times its figures on the same one):
    the wall clock's spin-wait (`spin_us`, None: bench/default.yaml's loop.spin_us) capped to
    leave SPIN_RESERVE_S of each period, busy budget SLEEP_SHARE."""
    if spin_us is None:
        spin_us = load_config(None)["loop"]["spin_us"]
    spin = min(spin_us * 1e-6, max(0.0, 1.0 / rate_hz - SPIN_RESERVE_S))
    return FixedRateLoop(WallClock(spin), rate_hz, SLEEP_SHARE)


def log_pacing(log: McapLog) -> dict:
    """`FixedRateLoop.run`'s `idle` and `lend` for a real-time loop writing `log`: drained in each
    cycle's slack up to LOG_GUARD_S before the next deadline, what that leaves written by the
    writer thread in the sleep share the loop lends it."""
    drain = log.drain

    def idle(deadline):
        drain(deadline - LOG_GUARD_S)
    return {"idle": idle, "lend": log.lend}


class RunError(Exception):
    """A run that could not start (plant, bus, log path): one line for the operator."""


def _bus_for_open(bus: dict) -> dict:
    """The `bus:` section minus what is the bench's own business (the DBC check), for
    drivers.bus.open_bus, which refuses keys it does not know."""
    return {k: v for k, v in bus.items() if k != "dbc"}


def _frames_json(frames) -> list:
    return [{"ts": float(m.timestamp), "id": m.arbitration_id, "dlc": m.dlc,
             "data": bytes(m.data).hex()} for m in frames]


def _frames_record(a) -> dict:
    t, k, frames, cmd = a
    out = {"t": t, "cycle": k, "frames": _frames_json(frames)}
    if cmd is not None:
        out["sent"] = {"current_mA": cmd.current_mA, "force_N": cmd.force_N,
                       "enable": cmd.enable, "mode": cmd.mode}
    return out


def _sensor_json(a) -> dict:
    m, k, index = a
    return {"t": m.t, "cycle": k, "index": index, "acc_mq": m.acc_mq, "acc_ms": m.acc_ms,
            "acc_mns": m.acc_mns, "force": m.force, "stroke": m.stroke, "valid": m.valid}


def _controller_json(a) -> dict:
    m, c, internals, k, index, state = a
    return {"t": m.t, "cycle": k, "index": index, "state": state, "current_mA": c.current_mA,
            "force_N": c.force_N, "enable": c.enable, "mode": c.mode,
            "target_force_N": c.target_force_N, "reachable": c.reachable,
            "internals": _jsonable(internals)}


def _estimator_json(a) -> dict:
    m, it, k = a
    out = {"t": m.t, "cycle": k}
    for key in _ESTIMATOR_KEYS:
        v = it.get(key)
        out[key] = float(v) if isinstance(v, (int, float)) and math.isfinite(v) else None
    return out


# the estimated state x1..x6 (Zq, Zms, Zmns, dZq, dZms, dZmns), stroke and its rate
_ESTIMATOR_KEYS = ("x1", "x2", "x3", "x4", "x5", "x6", "stroke_hat", "v_rel_hat")


def _valve_json(a) -> dict:
    t, k, vs = a
    return {"t": t, "cycle": k, "current_mA": vs.current_mA, "spool": vs.spool, "mode": vs.mode,
            "enable": vs.enable, "watchdog": vs.watchdog, "faults": vs.faults}


def _jsonable(d: dict) -> dict:
    out = {}
    for k, v in d.items():
        t = type(v)
        if t is bool or t is int or t is str or v is None:
            out[k] = v
        elif t is float:
            out[k] = v if v - v == 0.0 else None if v != v else str(v)  # finite, nan, +-inf
        elif isinstance(v, float):  # float subclasses (np.float64)
            out[k] = v if math.isfinite(v) else None if math.isnan(v) else str(v)
        else:
            out[k] = v if isinstance(v, (bool, int, str)) else float(v)
    return out


@dataclass
class RunResult:
    out_dir: Path
    log_path: Path
    metrics: dict
    loop: dict
    outcome: str  # ok | fault | interrupted
    faults: list
    warnings: list
    log_stats: dict
    truth: dict | None = None
    interrupted: str | None = None
    rig_io: dict = field(default_factory=dict)
    traces: dict = field(default_factory=dict)


def _restart_noise_at_release():
    """Lockstep only: restart the sensor noise sequence at release, as `bench-sim` draws it (its
    reading at t = 0 takes the first draw, so the first released tick here takes the second).
    Without this the noise realisation depends on how long preflight took, and lockstep could
    not be compared with bench-sim sample for sample."""
    done = [False]

    def hook(node):
        if not done[0] and node.released:
            done[0] = True
            s = node.sensors
            node.sensors = SensorSuite(node.rig, seed=s.seed, perfect=s.perfect)
            node.sensors.sample(node.plant.truth)
    return hook


def set_fifo(pid: int, priority: int) -> None:
    """SCHED_FIFO for every thread of process `pid` (sched_setscheduler(pid) sets one thread:
    threads started before keep their policy). Raises OSError if refused."""
    try:
        tids = [int(t) for t in os.listdir(f"/proc/{pid}/task")]
    except OSError:
        tids = [pid]
    for tid in tids or [pid]:
        try:
            os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
        except ProcessLookupError:
            pass  # (a thread that just ended)


class _PlantHost:
    """Starts and stops the simulated plant (in-process or a sim-plant process)."""

    def __init__(self, cfg: dict, rig_path, drop: float, actuator: str, rate_hz: float,
                 lockstep: bool):
        self.cfg, self.node, self.proc = cfg, None, None
        pc = cfg["plant"]
        bus = _bus_for_open(cfg["bus"])
        tag = f"{os.getpid()}-{next(_RUN_IDS)}"
        if lockstep or not pc["process"]:
            # In-process: a virtual bus of our own (unique channel: parallel runs stay apart).
            bus = {"interface": "virtual", "channel": f"dropbench-{tag}"}
        else:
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
                                  substeps=pc["substeps"])
            if self.setup is not None:
                self.setup(self.node)  # tests / fault injection: hooks on the node
            if self.lockstep:
                self.node.lockstep = True
                self.node.tick_hooks.insert(0, _restart_noise_at_release())
            else:
                self.node.start(lockstep=False)
            return
        iface = self.bus_cfg["interface"]
        cmd = [sys.executable, "-m", "sim_plant.node", "--bus",
               f"{iface}:{self.bus_cfg['channel']}", "--drop", repr(self.drop),
               "--actuator", act, "--model", pc["model"], "--seed", str(pc["seed"]),
               "--substeps", str(pc["substeps"]),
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


class DropRun:
    def __init__(self, cfg: dict, drop: float, controller: str, actuator: str,
                 out_dir: str | os.PathLike, lockstep: bool = False, rate_hz: float | None = None,
                 confirm=None, status=None, rig_file: str | None = None, plant_setup=None):
        self.cfg = cfg
        self.drop = float(drop)
        self.controller = controller
        self.actuator = actuator
        self.lockstep = bool(lockstep)
        self.rate_hz = float(rate_hz or cfg["loop"]["rate_hz"])
        self.out_dir = Path(out_dir)
        self.confirm = confirm  # callable(prompt) -> bool, None = no confirmation
        self.status = status  # callable(line, final=False) for the status line, or None
        self.plant_setup = plant_setup  # callable(PlantNode): in-process plants only
        self.injection = Injection.from_specs(cfg["faults"]["inject"])  # bench/faults.py
        if self.injection.plant:
            self.plant_setup = lambda node, user=plant_setup: (
                self.injection.install_plant(node), user and user(node))
        plant_rig = (cfg["plant"] or {}).get("rig")
        self.rig_path = rig_file or cfg["rig"] or plant_rig
        self.rig = load_rig(self.rig_path)
        self.sm = RunStateMachine(listener=self._on_event)
        self.log: McapLog | None = None
        self.warnings: list[str] = []
        self._interrupted: str | None = None
        self._t_loop = 0.0
        self._released_at: float | None = None
        self._cycle = 0
        self._aborted = False
        self._fault_keys: dict = {}

    # ------------------------------------------------------------------ events
    def _on_event(self, kind: str, payload: dict) -> None:
        if self.log is None:
            return
        if kind == "state":
            self.log.log("/state", self._t_loop, {**payload, "cycle": self._cycle})
        else:
            self.log.log("/events", self._t_loop, {"t": payload.get("t", self._t_loop),
                                                   "kind": kind, "code": payload.get("code", ""),
                                                   "channel": payload.get("channel", ""),
                                                   "message": payload.get("message", ""),
                                                   "cycle": self._cycle})

    def event(self, kind: str, message: str, **extra) -> None:
        if self.log is not None:
            self.log.log("/events", self._t_loop, {"t": self._t_loop, "kind": kind, "code": "",
                                                   "channel": "", "message": message,
                                                   "cycle": self._cycle, **extra})

    def _run_t(self) -> tuple[float, bool]:
        if self._released_at is None:
            return self._t_loop, False
        return self._t_loop - self._released_at, True

    def fault(self, code: FaultCode, channel: str = "", detail: str = "") -> None:
        t, rel = self._run_t()
        self.raise_fault(Fault(code, t, channel, detail, self._cycle, not rel))

    def raise_fault(self, f: Fault) -> None:
        """Each (code, channel) is reported once; repeats are counted. What our own abort makes
        the rig report (forced fail-safe) confirms the fail-safe: an event, not a new fault."""
        if self._aborted and (
                (f.code is FaultCode.RIG_FAULT and f"fault code {FC_ABORTED}" in f.detail)
                or (f.code is FaultCode.VALVE_FAULT and f.detail.startswith("fault bits 0x20")
                    and "watchdog" not in f.detail)):
            key = ("confirmed", f.code)
            if key not in self._fault_keys:
                self._fault_keys[key] = 0
                self.event("failsafe_confirmed", f"{f.channel}: {f.detail}")
            return
        key = (f.code, f.channel)
        if key in self._fault_keys:
            self._fault_keys[key] += 1
            return
        self._fault_keys[key] = 1
        self.sm.fault(f)

    def interrupt(self, signame: str) -> None:
        self._interrupted = signame

    # ------------------------------------------------------------------ metadata
    def _metadata(self, cal) -> dict:
        cfg = {k: v for k, v in self.cfg.items() if not k.startswith("_")}
        rig_text = ""
        if self.rig.source and os.path.exists(self.rig.source):
            rig_text = Path(self.rig.source).read_text()
        return {
            "dropbench": {"version": VERSION, "python": sys.version.split()[0]},
            "run": {"drop_height_m": repr(self.drop), "controller": self.controller,
                    "actuator": self.actuator, "lockstep": str(self.lockstep).lower(),
                    "rate_hz": repr(self.rate_hz), "sample_rate_hz": repr(self.fs),
                    "config_file": self.cfg.get("_source", ""),
                    "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())},
            "config": {"json": json.dumps(cfg, sort_keys=True)},
            "rig": {"name": self.rig.name, "source": str(self.rig.source or ""),
                    "yaml": rig_text, "f_q_hz": repr(self.rig.f_q)},
            "calibration": {"source": cal.source, "json": json.dumps(cal.to_mapping())},
        }

    # ------------------------------------------------------------------ the run
    def execute(self) -> RunResult:
        cfg, sm = self.cfg, self.sm
        lc = cfg["loop"]
        if not 0 < self.drop <= min(cfg["preflight"]["max_drop_m"], self.rig.drop_max):
            raise RunError(f"drop height {self.drop:g} m outside (0, "
                           f"{min(cfg['preflight']['max_drop_m'], self.rig.drop_max):g}] m")
        simulated = cfg["plant"] is not None
        self.fs = self.rate_hz if self.lockstep else self.rig.sensors.sample_rate_hz
        if self.lockstep and not simulated:
            raise RunError("--lockstep needs the simulated plant (config has plant: null)")
        cal = load_calibration(cfg["calibration"])
        # log path writable: refused before anything moves
        try:
            self.out_dir.mkdir(parents=True, exist_ok=True)
            log_path = self.out_dir / "log.mcap"
            self.log = McapLog(str(log_path), metadata=self._metadata(cal),
                               queue_size=cfg["log"]["queue_size"],
                               flush_s=cfg["log"]["flush_ms"] * 1e-3,
                               thread_priority=0 if self.lockstep else
                               max(0, cfg["realtime"]["priority"] - 1))
        except OSError as e:
            raise RunError(f"log path {self.out_dir}: not writable: "
                           f"{e.strerror or e}") from None
        plant = None
        bus = None
        try:
            if simulated:
                plant = _PlantHost(cfg, self.rig_path, self.drop, self.actuator, self.fs,
                                   self.lockstep)
                plant.setup = self.plant_setup
                bus_cfg = plant.bus_cfg
            else:
                bus_cfg = _bus_for_open(cfg["bus"])
            try:
                raw = open_bus(bus_cfg, role="loop" if bus_cfg["interface"] != "virtual"
                               else None, where=cfg.get("_source", "config") + ": bus")
            except Exception as e:  # python-can raises several types for a missing device
                raise RunError(f"bus {bus_cfg['interface']}:{bus_cfg['channel']} not available: "
                               f"{e}") from None
            bus = TapBus(self.injection.wrap_bus(raw, self.rate_hz))
            self.warnings.extend(preflight_warnings(bus_cfg))  # SocketCAN txqueuelen < 100
            if plant is not None:
                plant.start(self.rig)
                self.warnings.extend(plant.warnings)
            io = RigIO(bus, calibration=cal)
            return self._drive(io, bus, plant, log_path)
        except RunError as e:
            self.event("refused", str(e))  # the log says why nothing happened
            raise
        finally:
            truth = None
            if plant is not None:
                try:
                    truth = plant.stop()
                except Exception as e:  # never lose the log over the plant's shutdown
                    self.warnings.append(f"plant stop: {e}")
            self._truth = truth
            if getattr(self, "_result", None) is not None and truth is not None:
                # late plant ticks (real time): its physics ran behind the clock
                self._result.loop["plant_overruns"] = truth.get("overruns")
            if bus is not None:
                bus.shutdown()
            if self.log is not None:
                self.log.close()
                # the writer thread may fail behind the loop (it lags in lockstep): report it
                # even when that happened after the last cycle
                if self.log.error and not any("log writer failed" in w for w in self.warnings):
                    self.warnings.append(f"log writer failed mid-run ({self.log.error}); control "
                                         "continued, the log is incomplete")

    def _wait_plant(self, io, plant, timeout_s: float) -> None:
        """Until the plant/rig is heard (its heartbeat), or RunError."""
        t_end = time.monotonic() + timeout_s
        while time.monotonic() < t_end:
            if plant is not None and plant.lockstep:
                return  # lockstep: it answers the first command
            res = io.poll()
            if res.rig_status is not None or res.samples:
                return
            if plant is not None and not plant.alive():
                # a fault outcome of this drop, not an exception: a campaign records it, goes on
                self.fault(FaultCode.PLANT_LOST, "plant", f"exited: {plant.stderr_tail()}")
                return
            time.sleep(0.005)
        if plant is not None:  # the simulated plant never came up: a fault outcome too
            self.fault(FaultCode.PLANT_LOST, "plant", f"no frames within {timeout_s:g} s")
            return
        raise RunError(f"no frames from the rig on the bus within {timeout_s:g} s")

    def _drive(self, io, bus, plant, log_path) -> RunResult:
        cfg, sm, lc = self.cfg, self.sm, self.cfg["loop"]
        pf, fc = cfg["preflight"], cfg["faults"]
        timeout = cfg["plant"]["startup_timeout_s"] if cfg["plant"] else 5.0
        self._wait_plant(io, plant, timeout)
        if plant is not None:
            self.warnings.extend(plant.realtime())
        bus.take()
        # A fresh RigIO from here: no half-paired sample or counter state from unlogged frames,
        # so a replay of the log starts from exactly the same decoder state.
        io = RigIO(bus, calibration=io.calibration)
        self._io = io
        model = plant_model_from_rig(self.rig)
        vp = valve_params_from_rig(self.rig) if self.actuator == "semi-active" else None
        stack = make_stack(self.controller, self.actuator, cfg["controller"], model, vp)
        tare_n = max(1, int(pf["window_s"] * self.fs * 0.5))
        pipe = Pipeline(stack, self.fs, (self.drop,) * 3, tare_n=tare_n)
        mon = Monitor(fc, self.rate_hz, self.fs)
        rules = fault_rules(self)  # bench/faults.py rules; the degraded LVDT (bench/degraded.py)
        loop = (FixedRateLoop(LockstepClock(), self.rate_hz) if self.lockstep
                else realtime_loop(self.rate_hz, lc["spin_us"]))
        clock = loop.clock
        getattr(bus, "attach_clock", lambda c: None)(clock)  # drivers.faultbus: lockstep CPU hog
        period = loop.period
        log = self.log
        pre_cycles = max(2, int(round(pf["window_s"] * self.rate_hz)))
        echo_from = int(pre_cycles * ECHO_START)
        i_test = pf["valve_test_mA"]
        test_cmd = Command(i_test, 0.0, True, MODE_SEMI, 0.0) if self.actuator == "semi-active" \
            else FAILSAFE
        status_every = max(1, int(self.rate_hz / lc["status_hz"]))
        i_max = self.rig.valve.i_max_mA
        st = {"samples_pre": 0, "echo_ok": False, "echo_seen": None, "armed_at": None,
              "end_at": None, "vs_count": 0, "rs_count": 0, "impact_t": None,
              "errors_pre": 0, "error_kinds": {}, "faults_shown": 0, "last_sample_k": None,
              "max_gap": 0,
              "confirm_pending": self.confirm is not None}
        steps_log = {"t": [], "acc_mq": [], "acc_ms": [], "acc_mns": [], "force": [],
                     "stroke": [], "current": [], "cycle": []}
        first_fault_cycle = [None]
        raw_frames = cfg["log"]["raw_frames"]

        def record_steps(steps, cyc, t_loop, batch):
            state_name = sm.state.value
            for s in steps:
                m, c = s.m, s.cmd
                batch.append(("/sensors", t_loop, (_sensor_json, (m, cyc, s.index))))
                batch.append(("/controller", t_loop,
                              (_controller_json, (m, c, s.internals, cyc, s.index, state_name))))
                batch.append(("/estimator", t_loop, (_estimator_json, (m, s.internals, cyc))))
                steps_log["t"].append(m.t)
                steps_log["acc_mq"].append(m.acc_mq)
                steps_log["acc_ms"].append(m.acc_ms)
                steps_log["acc_mns"].append(m.acc_mns)
                steps_log["force"].append(m.force)
                steps_log["stroke"].append(m.stroke)
                steps_log["current"].append(c.current_mA)
                steps_log["cycle"].append(cyc)

        def cycle(info):
            k = info.k
            self._cycle = k
            self._t_loop = t_loop = k * period
            res = io.poll()
            io.set_deadline(clock, info.deadline + period)  # ENOBUFS: retry sends until then
            rx, _ = bus.take()
            batch = []
            if raw_frames and rx:
                batch.append(("/can/rx", t_loop, (_frames_record, (t_loop, k, rx, None))))
            state = sm.state
            released = self._released_at is not None
            t_run, _ = self._run_t()
            # --- faults
            for f in mon.check(clock.now(), t_run, res, rx, k,
                               state is RunState.CONTROL, info, released):
                self.raise_fault(f)
            for f in rules.check(res, t_run, k, released):
                self.raise_fault(f)
            if self._interrupted and not (sm.faults and sm.faults[-1].code is FaultCode.ABORT):
                self.fault(FaultCode.ABORT, "operator", self._interrupted)
            if plant is not None and not plant.alive() and not sm.faulted:
                self.fault(FaultCode.PLANT_LOST, "plant", plant.stderr_tail())
            if res.valve_status is not None:
                st["vs_count"] += 1
                batch.append(("/valve_status", t_loop, (_valve_json, (t_loop, k,
                                                                      res.valve_status))))
            if res.samples and self._released_at is not None:
                # the longest wait for a sample after release: how steady the rig/plant was
                if st["last_sample_k"] is not None:
                    st["max_gap"] = max(st["max_gap"], k - st["last_sample_k"])
                st["last_sample_k"] = k
            if res.rig_status is not None:
                st["rs_count"] += 1
            # --- the law (every new sample, also while faulted: the log shows what it wanted)
            try:
                steps = pipe.observe(res.samples, rx)
            except Exception as e:
                steps = []
                self.fault(FaultCode.CONTROLLER_ERROR, self.controller,
                           f"{type(e).__name__}: {e}")
            record_steps(steps, k, t_loop, batch)
            state = sm.state
            send_rig = None
            # --- state machine
            if state is RunState.IDLE:
                sm.to(RunState.PREFLIGHT, t_loop, "start")
                state = sm.state
            if state is RunState.PREFLIGHT:
                st["samples_pre"] += len(res.samples)
                st["errors_pre"] += len(res.errors)
                for e in res.errors:
                    st["error_kinds"][e.kind] = st["error_kinds"].get(e.kind, 0) + 1
                vs = res.valve_status
                if k >= echo_from and vs is not None and test_cmd.enable \
                        and abs(vs.current_mA - i_test) <= pf["valve_echo_tol_mA"]:
                    st["echo_ok"] = True
                if vs is not None and k >= echo_from:
                    st["echo_seen"] = vs.current_mA
                if k >= pre_cycles:
                    self._preflight_verdict(st, pre_cycles, period, pipe, io, res)
                    if not sm.faulted:
                        n = pipe.tare()
                        self.event("tare", f"tared on {n} samples at rest", n=n,
                                   rest=self.rest)
                        sm.to(RunState.ARMED, t_loop, "preflight passed")
                        send_rig = ("arm", self.drop)
                        st["armed_at"] = k
            elif state is RunState.ARMED:
                rs = io.latest_rig_status
                if rs is not None and rs.armed:
                    if st["confirm_pending"]:
                        st["confirm_pending"] = False
                        st["ask"] = True  # finish this cycle (fail-safe), then ask
                    else:
                        step = pipe.release()
                        self._released_at = t_loop
                        sm.to(RunState.RELEASED, 0.0, "release")
                        send_rig = ("release", self.drop)
                        if step is not None:
                            record_steps([step], k, t_loop, batch)
                elif k - st["armed_at"] > ARM_TIMEOUT_S * self.rate_hz:
                    self.fault(FaultCode.RIG_NOT_READY, "RIG_STATUS",
                               "not armed within %.1f s" % ARM_TIMEOUT_S)
            elif state is RunState.RELEASED:
                if stack.internals.get("impact"):
                    st["impact_t"] = stack.internals.get("impact_time")
                    sm.to(RunState.CONTROL, pipe.t_last, "impact detected")
            elif state is RunState.CONTROL:
                if pipe.t_last >= (st["impact_t"] or 0.0) + lc["settle_s"]:
                    sm.to(RunState.SETTLED, pipe.t_last, "settled")
            # --- command (fail-safe unless the state allows the valve)
            if sm.valve_enabled and sm.state is RunState.PREFLIGHT:
                cmd = test_cmd if k >= echo_from else FAILSAFE
            elif sm.valve_enabled:
                cmd = pipe.last_cmd
                if not (math.isfinite(cmd.current_mA) and math.isfinite(cmd.force_N)
                        and -1e-9 <= cmd.current_mA <= i_max + 1e-9):
                    self.fault(FaultCode.COMMAND_INVALID, self.controller,
                               f"current {cmd.current_mA!r} mA, force {cmd.force_N!r} N")
                    cmd = FAILSAFE
            else:
                cmd = FAILSAFE
            if sm.faulted:
                for f in sm.faults[st["faults_shown"]:]:
                    if self.status:
                        self.status(f.message(), final=True)
                st["faults_shown"] = len(sm.faults)
            if sm.faulted and first_fault_cycle[0] is None:
                first_fault_cycle[0] = k
                send_rig = ("abort", 0.0)
                self._aborted = True
            if send_rig is not None:
                io.send_rig_command(send_rig[0], send_rig[1])
            io.send_valve(cmd)
            rules.sent(cmd)
            plant_pump()
            _, tx = bus.take()
            if raw_frames and tx:
                batch.append(("/can/tx", t_loop, (_frames_record, (t_loop, k, tx, cmd))))
            batch.append(("/timing", t_loop, {"t": t_loop, "cycle": k,
                                              "lateness_us": info.lateness * 1e6,
                                              "compute_us": (clock.now() - info.wake) * 1e6,
                                              "skipped": info.skipped,
                                              "log_dropped": log.dropped}))
            log.log_many(batch)
            if log.error and not st.get("log_error_reported"):
                st["log_error_reported"] = True
                self.warnings.append(f"log writer failed mid-run ({log.error}); control "
                                     "continued, the log is incomplete")
            if self.status and k % status_every == 0:
                self._status_line(k, pipe, cmd, loop)
            # --- end conditions
            t_rel = pipe.t_last if self._released_at is not None else None
            if sm.faulted:
                # After release: keep logging (fail-safe) to the end of the drop; before: stop.
                if self._interrupted or self._released_at is None:
                    if k - first_fault_cycle[0] >= END_CYCLES_AFTER_FAULT:
                        return False
                elif t_loop - self._released_at >= lc["duration_s"]:
                    return False
            elif t_rel is not None and t_loop - self._released_at >= lc["duration_s"]:
                if sm.state is RunState.RELEASED:
                    self.warnings.append("no impact detected before the end of the drop")
                    sm.to(RunState.SETTLED, pipe.t_last, "end of drop without impact")
                elif sm.state is RunState.CONTROL:
                    sm.to(RunState.SETTLED, pipe.t_last, "end of drop")
                return False
            if st.pop("ask", False):
                return "confirm"  # leave the loop for the operator's answer
            return True

        def plant_pump():
            if plant is not None:
                plant.pump()

        rt = cfg["realtime"]
        settings = RealtimeSettings(rt["priority"], tuple(rt["cpus"]), rt["mlockall"],
                                    rt["gc_freeze"])
        if self.lockstep:
            settings = RealtimeSettings(0, (), False, rt["gc_freeze"])
        # Real time: the log is written in each cycle's slack, up to LOG_GUARD_S before the next
        # deadline, by the loop's own thread (bench/mcap_log.py: no GIL contest with a writer
        # thread); what it leaves, the writer thread writes in the loop's sleep share (lend), on
        # the other CPU. Lockstep: simulated time has no slack; the writer thread does it.
        pacing = {} if self.lockstep else log_pacing(log)
        old_switch = sys.getswitchinterval()
        with RealtimeSession(settings) as rts:
            for w in rts.warnings:
                self.warnings.append(w)
                self.event("warning", w)
            # The writer thread and the loop share the GIL: hand it back quickly.
            sys.setswitchinterval(min(old_switch, 2e-4))
            # What piled up during the set-up (real time: a backlog that may have overflowed, i.e.
            # a counter jump in the first poll) is not the run's: drop it, unlogged and undecoded
            # (the fresh RigIO never sees it, so a replay starts from the same state).
            while bus.recv(0.0) is not None:
                pass
            bus.take()
            try:
                while True:
                    ret = [None]

                    def wrapped(info):
                        r = cycle(info)
                        ret[0] = r
                        return r is True
                    loop.run(wrapped, k0=loop.next_k, **pacing)
                    if ret[0] == "confirm":
                        ok = self.confirm(f"Release the rig from {self.drop:g} m "
                                          f"with {self.controller} ({self.actuator})? [y/N] ")
                        if not ok:
                            self.fault(FaultCode.ABORT, "operator", "release not confirmed")
                        # frames piled up while waiting: the next cycle drains (and logs) them;
                        # counters restart (replay does the same at this event)
                        io.decoder.reset_counters()
                        mon.last_seen.clear()
                        self.event("resync", "resumed after the operator's confirmation")
                        continue
                    break
            finally:
                log.unpace()
                sys.setswitchinterval(old_switch)
                # fail-safe on the way out, whatever happened
                for _ in range(3):
                    io.send_valve(FAILSAFE)
                    plant_pump()
        if self.status:
            self.status(None, final=True)
        if sm.state is RunState.SETTLED:
            sm.to(RunState.DONE, pipe.t_last, "done")
        elif sm.state is RunState.FAULT:
            sm.to(RunState.DONE, pipe.t_last, "done after fault")
        self.event("end", f"run ended in {sm.state.value}")
        traces = {k: np.asarray(v) for k, v in steps_log.items()}
        metrics = self._metrics(traces, pipe)
        outcome = "interrupted" if self._interrupted else "fault" if sm.faulted else "ok"
        lsum = loop.stats.summary()
        lsum["rx_max_gap_ms"] = st["max_gap"] * period * 1e3  # between samples, after release
        self._result = RunResult(self.out_dir, log_path, metrics, lsum, outcome,
                                 [f.as_dict() for f in sm.faults], self.warnings, {},
                                 interrupted=self._interrupted, rig_io=io.stats, traces=traces)
        return self._result

    def _preflight_verdict(self, st, pre_cycles, period, pipe, io, res) -> None:
        pf = self.cfg["preflight"]
        window = pre_cycles * period
        need = pf["min_rate_fraction"] * window
        if res.bus_state is not CtrlState.ACTIVE:
            self.fault(FaultCode.BUS_ERROR_PASSIVE, "bus", f"bus {res.bus_state.value}")
            return
        if st["samples_pre"] < need * self.fs:
            self.fault(FaultCode.SENSOR_RATE, "sensors",
                       f"{st['samples_pre']} samples in {window:.2f} s, expected "
                       f"{self.fs * window:.0f}")
            return
        vs_period = (codec.LAYOUT["VALVE_STATUS"].cycle_time_ms or 10) * 1e-3
        if st["vs_count"] < need / vs_period * 0.5:
            self.fault(FaultCode.VALVE_SILENT, "VALVE_STATUS",
                       f"{st['vs_count']} status frames in {window:.2f} s")
            return
        if st["errors_pre"]:
            # any bad frame refuses the drop; the code names the most frequent kind
            kind = max(st["error_kinds"], key=st["error_kinds"].get)
            code = {"crc": FaultCode.SENSOR_CRC, "counter": FaultCode.SENSOR_COUNTER,
                    "dlc": FaultCode.SENSOR_DLC, "range": FaultCode.SENSOR_RANGE,
                    "unknown_id": FaultCode.UNKNOWN_IDS}.get(kind, FaultCode.SENSOR_CRC)
            self.fault(code, "sensors", f"{st['errors_pre']} bad frames during preflight "
                       f"({st['error_kinds']})")
            return
        if self.actuator == "semi-active" and not st["echo_ok"]:
            self.fault(FaultCode.VALVE_ECHO, "VALVE_STATUS",
                       f"sent {pf['valve_test_mA']:g} mA, valve reports "
                       f"{st['echo_seen'] if st['echo_seen'] is not None else 'nothing'}")
            return
        rs = io.latest_rig_status
        if rs is None or rs.state != codec.RIG_HELD or rs.estop or not rs.interlock_ok:
            self.fault(FaultCode.RIG_NOT_READY, "RIG_STATUS",
                       "no rig status" if rs is None else
                       f"state {rs.state}, estop {rs.estop}, interlock {rs.interlock_ok}")
            return
        pre = list(pipe.pre)
        if not pre:
            self.fault(FaultCode.SENSOR_SILENT, "sensors", "no sample at rest")
            return
        g = self.rig.g
        for name in ("acc_mq", "acc_ms", "acc_mns"):
            mean = float(np.mean([getattr(s, name) for s in pre]))
            if abs(mean - g) > pf["tare_tol_mps2"]:
                self.fault(FaultCode.TARE, name, f"reads {mean:.3f} m/s^2 at rest, expected "
                           f"{g:.3f} +/- {pf['tare_tol_mps2']:g}")
                return
        fmean = float(np.mean([s.force for s in pre]))
        if abs(fmean) > pf["tare_force_tol_N"]:
            self.fault(FaultCode.TARE, "force", f"reads {fmean:.1f} N at rest")
            return
        smean = float(np.mean([s.stroke for s in pre]))
        if abs(smean) > pf["top_out_max_m"]:
            self.fault(FaultCode.NOT_TOP_OUT, "stroke",
                       f"reads {smean * 1e3:.2f} mm, top-out within "
                       f"{pf['top_out_max_m'] * 1e3:g} mm")
            return
        self.rest = {n: float(np.mean([getattr(s, n) for s in pre]))
                     for n in ("acc_mq", "acc_ms", "acc_mns", "force", "stroke")}

    def _status_line(self, k, pipe, cmd, loop) -> None:
        s = pipe.latest
        st = loop.stats
        lat = st.lateness_s[-1] * 1e6 if st.lateness_s else 0.0
        t, rel = self._run_t()
        tt = f"t={t:+.3f} s" if rel else f"{t:.3f} s"
        line = (f"{self.sm.state.value:15s} {tt}  "
                + (f"stroke {s.stroke * 1e3:6.1f} mm  acc_mq {s.acc_mq:+7.1f} m/s2  "
                   if s is not None else "no samples  ")
                + f"valve {cmd.current_mA:6.1f} mA  late {lat:5.0f} us  missed {st.missed}")
        self.status(line)

    def _metrics(self, tr: dict, pipe) -> dict:
        rest = getattr(self, "rest", None)
        h = self.drop
        sel = tr["t"] >= 0.0 if tr["t"].size else np.zeros(0, bool)
        t = tr["t"][sel]
        if rest is None or t.size < 2:
            return drop_metrics(np.zeros(0), np.zeros(0), np.zeros(0), f_q=self.rig.f_q, h=h)
        return frame_metrics(t, tr["acc_mq"][sel], tr["acc_mns"][sel], tr["stroke"][sel],
                             tr["force"][sel], rest, self.rig.f_q, h)


def frame_metrics(t, acc_mq, acc_mns, stroke, force, rest: dict, f_q: float, h: float,
                  contact_mps2: float = 3.0) -> dict:
    """sim_plant.metrics from decoded sensor samples (what bench-run, replay and report use).

    Kinematic accelerations are the readings minus their mean at rest (tare: g + bias). The
    impact is where the unsprung mass's accelerometer leaves free fall (reading above
    `contact_mps2`): the tyre force appears at once there, while the stroke lags behind it; the
    time is interpolated between the two samples around the crossing. Speed at impact: the
    integral of the unsprung mass's kinematic acceleration from release (t = 0) to the impact.
    Bounce cannot be told from these sensors (no tyre force): None.
    """
    t = np.asarray(t, float)
    a_q = np.asarray(acc_mq, float) - rest["acc_mq"]
    a_n_meas = np.asarray(acc_mns, float)
    a_n = a_n_meas - rest["acc_mns"]
    s = np.asarray(stroke, float) - rest["stroke"]
    f = np.asarray(force, float)
    # first contact after the free fall has begun (the hanging rig at t = 0 reads +g)
    ff = np.flatnonzero((a_n_meas < contact_mps2) & (t > 0.0))
    hit = np.flatnonzero(a_n_meas[ff[0]:] > contact_mps2) + ff[0] if ff.size else ff
    ti = None
    speed = None
    if hit.size:
        i = int(hit[0])
        if i > 0:
            y0, y1 = a_n_meas[i - 1], a_n_meas[i]
            w = (contact_mps2 - y0) / (y1 - y0) if y1 != y0 else 1.0
            ti = float(t[i - 1] + w * (t[i] - t[i - 1]))
        else:
            ti = float(t[0])
        pre = t <= ti
        if pre.sum() >= 2:
            v = np.trapezoid(a_n[pre], t[pre]) if hasattr(np, "trapezoid") else \
                np.trapz(a_n[pre], t[pre])
            speed = float(abs(v))
    contact = t >= ti if ti is not None else np.zeros(t.shape, bool)
    m = drop_metrics(t, a_q, s, contact, f_q=f_q, h=h, suspension_force=f, impact_time=ti,
                     impact_speed=speed)
    m["bounce"] = None
    return m
