"""One drop test, orchestrated: checks, log, plant, bus, then the loop of cycles, then the result.

    result = DropRun(cfg, drop=0.4, controller="pid-mq", ...).execute()

The same loop drives the real rig (lab config: socketcan, no plant) and the simulated plant:
- real time: the plant node runs as its own process (`sim-plant`) on the unixcan bus, so the
  physics does not compete with the loop for the GIL;
- lockstep: the plant node runs in-process on a `virtual` bus and advances one control period per
  VALVE_CMD frame, pumped synchronously after each send; the loop runs on simulated time. The run
  is then deterministic and equals the offline `bench-sim` up to the frames' quantisation.

One cycle is cycle.py's, the per-state procedure procedure.py's, the plant plant_host.py's.
"""
from __future__ import annotations

import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

from controller.registry import validate_config
from controller.types import FAILSAFE
from drivers.bus import open_bus
from drivers.calibration import load_calibration
from drivers.rig_io import RigIO
from drivers.tx_retry import preflight_warnings
from sim_plant.metrics import drop_metrics, ends_in_first_peak, first_peak_end
from sim_plant.rig import load_rig

from ..clock import LockstepClock
from ..config import budgets_at_rate, log_priority
from ..degraded import fault_rules
from ..faults import Injection
from ..loop import FixedRateLoop, RealtimeSession, RealtimeSettings
from ..log_schema import run_attachments
from ..mcap_log import McapLog
from ..mcap_read import LOG_NAME
from ..monitor import Monitor
from ..offline import rig_stack
from ..pipeline import Pipeline, TapBus, tare_count
from ..state import Fault, FaultCode, RunState, RunStateMachine
from ..trigger import SampleTrigger
from .cycle import Cycle
from .metrics import fault_in_first_peak, frame_metrics
from .plant_host import PlantHost, bus_for_open
from .procedure import Procedure
from .progress import COUNTED, Progress, Traces
from .realtime import log_pacing, realtime_loop
from .result import RunError, RunResult

VERSION = "0.1.0"


class DropRun:
    def __init__(self, cfg: dict, drop: float, controller: str, actuator: str,
                 out_dir: str | os.PathLike, lockstep: bool = False, rate_hz: float | None = None,
                 confirm=None, status=None, rig_file: str | None = None, plant_setup=None,
                 log_tee=None):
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
        self.log_tee = log_tee  # McapLog(tee=...): a live view of the records, None = none
        self.wrap_bus = None  # callable(bus) -> bus around the loop's bus (bench-perf stamps)
        self.injection = Injection.from_specs(cfg["faults"]["inject"])  # bench/faults.py
        if self.injection.plant:
            self.plant_setup = lambda node, user=plant_setup: (
                self.injection.install_plant(node), user and user(node))
        plant_rig = (cfg["plant"] or {}).get("rig")
        self.rig_path = rig_file or cfg["rig"] or plant_rig
        self.rig = load_rig(self.rig_path)
        self.fs = self.rate_hz if self.lockstep else self.rig.sensors.sample_rate_hz  # sensors
        self.sm = RunStateMachine(listener=self._on_event)
        self.log: McapLog | None = None
        self.warnings: list[str] = []
        self.cfg = cfg = self._at_rate(cfg)
        self.interrupted: str | None = None  # the signal's name, set by interrupt()
        self.progress = Progress(confirm_pending=confirm is not None)
        self.rest: dict | None = None  # mean readings at rest, set by the preflight
        self._result: RunResult | None = None
        self._fault_keys: dict = {}
        self.sample_locked = False  # loop.trigger sample, in real time (execute decides)

    def _at_rate(self, cfg: dict) -> dict:
        """The config at this run's loop rate: a rate other than its own (--rate) keeps its
        sensor silence timeout in time, not in cycles (10 cycles of a 1 kHz config are 50 at
        5 kHz, not 2 ms), within what the 7-bit sample counter spans at the run's sensor rate
        (bench/sample_counter.py; the config's own check ran at its own rate), and its overrun
        budget too (25 missed cycles of a 1 kHz config are 25 ms without control: 125 at 5 kHz,
        a stalled host's missed cycles are judged on it)."""
        base = float(cfg["loop"]["rate_hz"])
        if self.rate_hz == base:
            return cfg
        faults, capped = budgets_at_rate(cfg["faults"], base, self.rate_hz, self.fs)
        if capped:
            self.warnings.append(
                f"faults.sensor_timeout_cycles: {cfg['faults']['sensor_timeout_cycles']} at "
                f"{base:g} Hz is {capped[0]} at {self.rate_hz:g} Hz, more than the 7-bit sample "
                f"counter spans ({self.fs:g} Hz sensors): {capped[1]}")
        return {**cfg, "loop": {**cfg["loop"], "rate_hz": self.rate_hz}, "faults": faults}

    # ------------------------------------------------------------------ events
    def _on_event(self, kind: str, payload: dict) -> None:
        if self.log is None:
            return
        p = self.progress
        if kind == "state":
            self.log.log("/state", p.t_loop, {**payload, "cycle": p.cycle})
        else:
            self.log.log("/events", p.t_loop, {"t": payload.get("t", p.t_loop),
                                                "kind": kind, "code": payload.get("code", ""),
                                                "channel": payload.get("channel", ""),
                                                "message": payload.get("message", ""),
                                                "cycle": p.cycle})

    def event(self, kind: str, message: str, **extra) -> None:
        if self.log is not None:
            p = self.progress
            self.log.log("/events", p.t_loop, {"t": p.t_loop, "kind": kind, "code": "",
                                                "channel": "", "message": message,
                                                "cycle": p.cycle, **extra})

    def run_time(self) -> tuple[float, bool]:
        """(t, released): s since release, or since the loop started before it."""
        p = self.progress
        if p.released_at is None:
            return p.t_loop, False
        return p.t_loop - p.released_at, True

    def fault(self, code: FaultCode, channel: str = "", detail: str = "") -> None:
        t, rel = self.run_time()
        self.raise_fault(Fault(code, t, channel, detail, self.progress.cycle, not rel))

    def raise_fault(self, f: Fault) -> None:
        """Each (code, channel) is reported once; repeats are counted. A fault the monitor marks
        `expected` (what our own abort makes the rig report) confirms the fail-safe: an event."""
        if f.expected:
            self.event("failsafe_confirmed", f"{f.channel}: {f.detail}")
            return
        key = (f.code, f.channel)
        if key in self._fault_keys:
            self._fault_keys[key] += 1
            return
        self._fault_keys[key] = 1
        self.sm.fault(f)

    def interrupt(self, signame: str) -> None:
        self.interrupted = signame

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
            # the controller config in effect, over the defaults.yaml of the day: a replay
            # reproduces the run's commands after the defaults have changed
            "controller": {"json": json.dumps(validate_config(cfg["controller"]),
                                              sort_keys=True)},
            "rig": {"name": self.rig.name, "source": str(self.rig.source or ""),
                    "yaml": rig_text, "f_q_hz": repr(self.rig.f_q)},
            "calibration": {"source": cal.source, "json": json.dumps(cal.to_mapping())},
        }

    # ------------------------------------------------------------------ the run
    def execute(self) -> RunResult:
        cfg = self.cfg
        max_drop = min(cfg["preflight"]["max_drop_m"], self.rig.drop_max)
        if not 0 < self.drop <= max_drop:
            raise RunError(f"drop height {self.drop:g} m outside (0, {max_drop:g}] m")
        simulated = cfg["plant"] is not None
        if self.lockstep and not simulated:
            raise RunError("--lockstep needs the simulated plant (config has plant: null)")
        self.sample_locked = cfg["loop"]["trigger"] == "sample" and not self.lockstep
        if self.sample_locked and abs(self.rate_hz - self.fs) > 1e-6 * self.fs:
            self.sample_locked = False  # (one cycle per sample: the rates must be equal)
            self.warnings.append(f"loop.trigger: sample runs one cycle per sample of the rig "
                                 f"({self.fs:g} Hz); at {self.rate_hz:g} Hz the loop runs on "
                                 "its clock")
        cal = load_calibration(cfg["calibration"])
        log_path = self._open_log(cal)
        plant = None
        bus = None
        try:
            if simulated:
                plant = PlantHost(cfg, self.rig_path, self.drop, self.actuator, self.fs,
                                  self.lockstep)
                plant.setup = self.plant_setup
            bus_cfg_used = plant.bus_cfg if plant is not None else bus_for_open(cfg["bus"])
            bus = self._open_bus(bus_cfg_used)
            self.warnings.extend(preflight_warnings(bus_cfg_used))  # SocketCAN txqueuelen
            if plant is not None:
                plant.start(self.rig)
                self.warnings.extend(plant.warnings)
            io = RigIO(bus, calibration=cal)
            return self._drive(io, bus, plant, log_path)
        except RunError as e:
            self.event("refused", str(e))  # the log says why nothing happened
            raise
        finally:
            self._close(plant, bus)

    def _open_log(self, cal) -> Path:
        """The log, refused before anything moves when its path is not writable."""
        cfg = self.cfg
        tee = {} if self.log_tee is None else {"tee": self.log_tee}
        try:
            self.out_dir.mkdir(parents=True, exist_ok=True)
            log_path = self.out_dir / LOG_NAME
            self.log = McapLog(str(log_path), metadata=self._metadata(cal),
                               attachments=run_attachments(self.rig.source, cal.source),
                               queue_size=cfg["log"]["queue_size"],
                               flush_s=cfg["log"]["flush_ms"] * 1e-3,
                               thread_priority=0 if self.lockstep else log_priority(cfg),
                               wait_for_room=self.lockstep, **tee)
        except OSError as e:
            raise RunError(f"log path {self.out_dir}: not writable: "
                           f"{e.strerror or e}") from None
        return log_path

    def _open_bus(self, bus_cfg: dict) -> TapBus:
        try:
            raw = open_bus(bus_cfg, role="loop" if bus_cfg["interface"] != "virtual"
                           else None, where=self.cfg.get("_source", "config") + ": bus")
        except Exception as e:  # python-can raises several types for a missing device
            raise RunError(f"bus {bus_cfg['interface']}:{bus_cfg['channel']} not available: "
                           f"{e}") from None
        if self.wrap_bus is not None:
            raw = self.wrap_bus(raw)
        return TapBus(self.injection.wrap_bus(raw, self.fs))  # (it counts the sensors' frames)

    def _close(self, plant, bus) -> None:
        """Plant, bus and log closed whatever happened; the result completed with what they
        report at the end."""
        truth = None
        if plant is not None:
            try:
                truth = plant.stop()
            except Exception as e:  # never lose the log over the plant's shutdown
                self.warnings.append(f"plant stop: {e}")
        res = self._result
        if res is not None and truth is not None:
            res.truth = truth
            # late plant ticks (real time): its physics ran behind the clock
            res.loop["plant_overruns"] = truth.get("overruns")
        if bus is not None:
            bus.shutdown()
        if self.log is not None:
            self.log.close()
            # the writer thread may fail behind the loop (it lags in lockstep): report it
            # even when that happened after the last cycle
            if self.log.error and not any("log writer failed" in w for w in self.warnings):
                self.warnings.append(f"log writer failed mid-run ({self.log.error}); control "
                                     "continued, the log is incomplete")
            log = self.log
            if log.behind:
                self.warnings.append(
                    f"the log fell behind the loop (its queue passed half of log.queue_size "
                    f"{log.queue_size} at log time {log.behind_t:.2f} s, {log.behind} time(s)): "
                    "its writer took the loop's time to catch up (in the lateness after it)")
            if log.dropped:
                self.warnings.append(f"the log dropped {log.dropped} records (its queue full, "
                                     f"log.queue_size {log.queue_size}): the log is incomplete")
            if res is not None:
                res.log_records, res.log_dropped = log.written, log.dropped

    def _wait_plant(self, io, plant, timeout_s: float) -> None:
        """Until the plant/rig is heard (its heartbeat): a simulated plant that is not is a
        PLANT_LOST fault of the drop, a rig that is not a RunError."""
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
        cfg = self.cfg
        timeout = cfg["plant"]["startup_timeout_s"] if cfg["plant"] else 5.0
        self._wait_plant(io, plant, timeout)
        if plant is not None:
            self.warnings.extend(plant.realtime())
        bus.take()
        # A fresh RigIO from here: no half-paired sample or counter state from unlogged frames,
        # so a replay of the log starts from exactly the same decoder state.
        io = RigIO(bus, calibration=io.calibration)
        stack = rig_stack(self.controller, self.actuator, self.rig, cfg["controller"])
        tare_n = tare_count(cfg["preflight"]["window_s"], self.fs)
        pipe = Pipeline(stack, self.fs, (self.drop,) * 3, tare_n=tare_n)
        # bench/faults.py's rules, with the degraded LVDT where the config and the law allow
        mon = Monitor(cfg["faults"], self.rate_hz, self.fs, rules=fault_rules(self))
        loop = (FixedRateLoop(LockstepClock(), self.rate_hz) if self.lockstep
                else realtime_loop(self.rate_hz, cfg["loop"]["spin_us"]))
        if self.sample_locked:  # (lockstep: every cycle starts with its sample, bench/trigger.py)
            loop.trigger = SampleTrigger(io, loop.clock, loop.period,
                                         cfg["loop"]["sample_watchdog_share"])
        getattr(bus, "attach_clock", lambda c: None)(loop.clock)  # faultbus: lockstep CPU hog
        traces = Traces()
        cycle = Cycle(self, io, bus, plant, pipe, mon,
                      Procedure(self, pipe, stack, io, loop.period), loop, traces)
        self._loop(cycle)
        return self._finish(pipe, loop, io, traces, log_path, mon)

    def _loop(self, cycle: Cycle) -> None:
        """The cycles, in a real-time session, until the run ends; the operator's confirmation
        in between (the loop is left to ask)."""
        rt, loop, bus, io = self.cfg["realtime"], cycle.loop, cycle.bus, cycle.io
        settings = RealtimeSettings(rt["priority"], tuple(rt["cpus"]), rt["mlockall"],
                                    rt["gc_freeze"])
        if self.lockstep:
            settings = RealtimeSettings(0, (), False, rt["gc_freeze"])
        # Real time: the log is written in each cycle's slack, up to LOG_GUARD_S before the next
        # deadline, by the loop's own thread (bench/mcap_log.py: no GIL contest with a writer
        # thread); what it leaves, the writer thread writes in the loop's sleep share (lend), on
        # the other CPU. Lockstep: simulated time has no slack; the writer thread does it.
        pacing = {} if self.lockstep else log_pacing(self.log)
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
                    loop.run(cycle, k0=loop.next_k, **pacing)
                    if cycle.leave != "confirm":
                        break
                    if not self.confirm(f"Release the rig from {self.drop:g} m "
                                        f"with {self.controller} ({self.actuator})? [y/N] "):
                        self.fault(FaultCode.ABORT, "operator", "release not confirmed")
                    # frames piled up while waiting: the next cycle drains (and logs) them;
                    # counters restart (replay does the same at this event)
                    io.decoder.reset_counters()
                    cycle.mon.resync()
                    self.event("resync", "resumed after the operator's confirmation")
            finally:
                self.log.unpace()
                sys.setswitchinterval(old_switch)
                # fail-safe on the way out, whatever happened
                for _ in range(3):
                    io.send_valve(FAILSAFE)
                    cycle.pump()

    def _finish(self, pipe, loop, io, traces, log_path, mon) -> RunResult:
        sm = self.sm
        if self.status:
            self.status(None, final=True)
        if sm.state is RunState.SETTLED:
            sm.to(RunState.DONE, pipe.t_last, "done")
        elif sm.state is RunState.FAULT:
            sm.to(RunState.DONE, pipe.t_last, "done after fault")
        self.event("end", f"run ended in {sm.state.value}")
        tr = traces.arrays()
        metrics = self._metrics(tr)
        ti = metrics.get("impact_time_s")
        f = sm.first_fault
        peak = metrics.get("first_peak_mq_mps2")
        if ti is not None and peak is None and tr["t"].size and ends_in_first_peak(
                tr["t"], ti, self.rig.f_q):
            why = ("the run stopped at its fault" if sm.faulted else "the run was interrupted"
                   if self.interrupted else "a longer loop.duration_s logs it")
            self.warnings.append(
                f"no first peak: the samples end {1e3 * (float(tr['t'][-1]) - ti):.0f} ms "
                f"after the impact, inside the first peak's window (one upper period, "
                f"{1e3 / self.rig.f_q:.0f} ms): {why}; max stroke and peak force are of "
                "the samples before")
        elif (ti is not None and peak is None and f is not None and f.channel == "acc_mq"
              and fault_in_first_peak(f.t, ti, self.rig.f_q)):  # (frame_metrics's rule)
            self.warnings.append(
                f"no first peak: mq's accelerometer faulted ({f.code.name} at t={f.t:+.3f} s) "
                f"inside the first peak's window (to t={first_peak_end(ti, self.rig.f_q):+.3f} "
                "s): its readings from there are not readings")
        outcome = "interrupted" if self.interrupted else "fault" if sm.faulted else "ok"
        timed, *counts = self.progress.samples_at_fault or (None,)
        lsum = loop.stats.summary(timed)
        if loop.trigger is not None:
            lsum.update(loop.trigger.summary(), **loop.trigger.jitter())
            # after a fault the samples it silenced are all late: counted apart, and the
            # lateness and compute are of the cycles up to it
            for key, n in zip(COUNTED, counts):
                lsum[f"{key}_after_fault"] = lsum[key] - n
                lsum[key] = n
        else:
            lsum["trigger"] = "lockstep" if self.lockstep else "clock"
        # the longest wait for a sample after release: one still open at the end counts, not
        # one open at a fault (the fault's own silence: its message gives it)
        p = self.progress
        open_gap = (p.cycle - p.last_sample_k if p.last_sample_k is not None
                    and p.first_fault_cycle is None else 0)
        lsum["rx_max_gap_ms"] = max(p.max_gap, open_gap) * loop.period * 1e3
        # the loop's own longest absence (a stalled host: the sample-locked loop skips no
        # deadline when the rig stalls with it), and the cycles the overrun budget judged
        lsum["stall_max_ms"] = 1e3 * mon.away_max_s
        lsum["missed_in_control"] = mon.late_in_control
        self._result = RunResult(self.out_dir, log_path, metrics, lsum, outcome,
                                 [f.as_dict() for f in sm.faults], self.warnings, {},
                                 interrupted=self.interrupted, rig_io=io.stats, traces=tr,
                                 rest=self.rest, controller=self.controller,
                                 actuator=self.actuator, rate_hz=self.rate_hz,
                                 rig=str(self.rig.source or self.rig.name), f_q_hz=self.rig.f_q,
                                 free_fall_speed_mps=math.sqrt(2 * self.rig.g * self.drop))
        return self._result

    def status_line(self, pipe, cmd, loop) -> None:
        s = pipe.latest
        st = loop.stats
        lat = st.lateness_s[-1] * 1e6 if st.lateness_s else 0.0
        t, rel = self.run_time()
        tt = f"t={t:+.3f} s" if rel else f"{t:.3f} s"
        line = (f"{self.sm.state.value:15s} {tt}  "
                + (f"stroke {s.stroke * 1e3:6.1f} mm  acc_mq {s.acc_mq:+7.1f} m/s2  "
                   if s is not None else "no samples  ")
                + f"valve {cmd.current_mA:6.1f} mA  late {lat:5.0f} us  missed {st.missed}")
        self.status(line)

    def _metrics(self, tr: dict) -> dict:
        rest = self.rest
        h = self.drop
        sel = tr["t"] >= 0.0 if tr["t"].size else np.zeros(0, bool)
        t = tr["t"][sel]
        if rest is None or t.size < 2:
            return drop_metrics(np.zeros(0), np.zeros(0), np.zeros(0), f_q=self.rig.f_q, h=h)
        f = self.sm.first_fault
        return frame_metrics(t, tr["acc_mq"][sel], tr["acc_mns"][sel], tr["stroke"][sel],
                             tr["force"][sel], rest, self.rig.f_q, h, self.rig.g,
                             fault_t=None if f is None else f.t,
                             fault_channel="" if f is None else f.channel)
