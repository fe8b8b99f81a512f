"""The plant node (`sim-plant`): the stand-in for the rig on a CAN bus.

`sim_plant.stepper.Plant` + `sim_plant.sensors.SensorSuite` + the `drivers` codecs, speaking the
frames of drivers/dropbench.dbc exactly as the rig's controller would:

- publishes SENSOR_ACC + SENSOR_FS every sample (sensor models, specific force), VALVE_STATUS
  and RIG_STATUS at their DBC cycle times (RIG_STATUS also at once on every state change);
- consumes VALVE_CMD through the servo valve model (mode 0 fail-safe, 1 current, 2 active force
  on an `active` node) and RIG_CMD (arm, release, reset, abort, disarm);
- is held at its drop height until armed and then released; abort / E-stop force the valve
  fail-safe (latched until reset); command watchdog: no valid VALVE_CMD for `watchdog_ms` while
  released -> valve fail-safe, Watchdog flag + fault bit in VALVE_STATUS (latched until reset).

Two ways to run:
- real time (`start()` / `run_realtime()`): own fixed-rate thread at the sensor rate;
- lockstep (`run_lockstep()`, or in-process `handle(msg)` / `poll_bus()`): every VALVE_CMD frame
  (valid or not) advances the plant by one period 1/rate with the last valid command, then the
  node publishes that tick's sensor frames. The watchdog counts plant time there.

Fault-injection extension points (used by the faults work, `--fault NAME[@t=T]`):
`tx_hooks` / `rx_hooks`: callables `hook(msg, node) -> msg | list[msg] | None` applied to every
outgoing / incoming can.Message (None drops it); `sensor_hooks`: `hook(reading, node) -> reading`;
`tick_hooks`: `hook(node)` at the start of every tick; `FAULTS`: name -> factory(node, t, arg)
that installs hooks; the bus itself can be wrapped (`node.bus`).

Here: the node's state, the commands it obeys, and its tick; what it sends is
`sim_plant.node_frames`, how it is run (the loops, the thread) `sim_plant.node_loops`.
"""
from __future__ import annotations

import gc
import threading
import time
from collections.abc import Callable

import can
import numpy as np

from bench.schema import PLANT_ACTUATORS
from drivers import codec
from drivers.codec import FrameError, RigCommand, SensorSample, ValveCommandFrame

from . import faults as _plant_faults
from .arrivals import Arrivals
from .metrics import drop_metrics
from .node_frames import NodeFrames, cycle_ticks
from .node_loops import NodeLoops
from .rig import Rig, load_rig
from .sensors import SensorSuite
from .stepper import Plant
from .valve import FAILSAFE, ActuatorCommand

# RIG_STATUS.FaultCode (the DBC's VAL_ table): release while not armed, a requested drop height
# outside (0, drop_max], ...
FC_NONE, FC_RELEASE_REFUSED, FC_BAD_HEIGHT, FC_ABORTED, FC_WATCHDOG, FC_ESTOP = (
    codec.RigFaultCode.NONE, codec.RigFaultCode.RELEASE_REFUSED, codec.RigFaultCode.BAD_HEIGHT,
    codec.RigFaultCode.ABORTED, codec.RigFaultCode.WATCHDOG, codec.RigFaultCode.ESTOP)

DEFAULT_DROP_M = 0.4
ACTUATORS = PLANT_ACTUATORS

# fault name -> factory(node, t_at: float | None, arg: str | None) installing hooks on the node
FAULTS: dict[str, Callable] = {}
_plant_faults.register(FAULTS)


def freeze_startup_heap() -> None:
    """For a process that runs a node in real time, before it starts: the objects of the
    imports and the set-up (tens of thousands) leave the collector's reach, so a full
    collection during the run takes microseconds, not the ~8 ms it takes here with them (a
    tick that late at 5 kHz loses samples). The collector stays on: the node runs for as long
    as it is left."""
    gc.collect()
    gc.freeze()


class PlantNode(NodeFrames, NodeLoops):
    """The rig on a bus; its frames are NodeFrames', its loops NodeLoops' (module docstring)."""

    def __init__(self, bus: can.BusABC, rig: Rig | None = None,
                 drop_height: float = DEFAULT_DROP_M, *, model: str = "linear",
                 actuator: str = "semi-active", rate_hz: float | None = None, seed: int = 0,
                 perfect_sensors: bool = False, substeps: int = 10, watchdog_ms: float = 20.0,
                 done_after_s: float = 2.0, record: bool = False, command_delay_s: float = 0.0,
                 clock_ppm: float = 0.0):
        self.bus = bus
        self.rig = rig if rig is not None else load_rig()
        if actuator not in ACTUATORS:
            raise ValueError(f"actuator: {actuator!r} is not one of {', '.join(ACTUATORS)}")
        self._check_height(drop_height)
        self.rate_hz = float(rate_hz or self.rig.sensors.sample_rate_hz)
        if not self.rate_hz > 0:
            raise ValueError(f"rate: must be > 0, got {rate_hz!r}")
        self.dt = 1.0 / self.rate_hz
        if not (0.0 <= command_delay_s <= 0.1 and abs(clock_ppm) <= 1e4):
            raise ValueError(f"command delay {command_delay_s!r} s (0..0.1), clock error "
                             f"{clock_ppm!r} ppm (+-1e4): out of range")
        # lockstep: a VALVE_CMD acts this long after the sample before it (real time: on arrival)
        self.command_delay_s = float(command_delay_s)
        # real time: the sampling clock's error (a drifting rig clock); the physics keeps dt
        self.period = self.dt * (1.0 + clock_ppm * 1e-6)
        self.model, self.actuator, self.substeps = model, actuator, substeps
        self.h = float(drop_height)
        self.plant = self._new_plant(self.h)
        self.sensors = SensorSuite(self.rig, seed=seed, perfect=perfect_sensors)
        self.watchdog_s = watchdog_ms * 1e-3
        self.done_after_s = done_after_s
        self.encoder = codec.Encoder()
        self.decoder = codec.Decoder()
        self.state = codec.RIG_HELD
        self.fault_code = FC_NONE
        self.estop_active = False
        self.forced_failsafe = False
        self.watchdog_tripped = False
        self.cmd = FAILSAFE               # the valid command in effect, as the plant gets it
        self.arrivals = Arrivals()         # valid commands not yet in effect
        self.cmd_frame: ValveCommandFrame | None = None
        self.cmd_errors = 0
        self._cmd_errors_reported = 0
        self._mode_error = False
        self.ticks = 0
        self.sample = 0
        self.overruns = 0
        self._late: list[float] = []       # real time: tick start minus its deadline (s)
        self.lockstep = False
        self._last_valid_cmd = 0.0
        self.rx_time = 0.0  # the last frame's arrival on `clock()` (handle())
        self._vs_every = cycle_ticks("VALVE_STATUS", self.rate_hz)
        self._rs_every = cycle_ticks("RIG_STATUS", self.rate_hz)
        self.tx_hooks: list[Callable] = []
        self.rx_hooks: list[Callable] = []
        self.sensor_hooks: list[Callable] = []
        self.tick_hooks: list[Callable] = []
        self.tx_errors = 0
        self.record = record
        self.truth_log: list = []          # Truth after each tick (record=True)
        # since release: (t, d2Zq, stroke, tyre, suspension and damper force)
        self._trace: list[tuple] = []
        self.sent_samples: list[SensorSample] = []   # what went on the wire (record=True)
        self._lock = threading.RLock()
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()

    # ------------------------------------------------------------------ helpers
    def _check_height(self, h: float) -> None:
        if not (isinstance(h, (int, float)) and 0.0 < h <= self.rig.drop_max):
            raise ValueError(f"drop height: {h!r} m outside (0, {self.rig.drop_max}] "
                             f"(limits.drop_max of rig {self.rig.name})")

    def _new_plant(self, h: float) -> Plant:
        return Plant(self.rig, h, model=self.model,
                     actuator="passive" if self.actuator == "passive" else self.actuator,
                     substeps=self.substeps, held=True)

    def clock(self) -> float:
        """The node's clock: plant time in lockstep; in real time time.perf_counter, the clock of
        the frames' arrival stamps (`rx_time`) and of the command watchdog."""
        return self.ticks * self.dt if self.lockstep else time.perf_counter()

    @property
    def released(self) -> bool:
        return not self.plant.held

    # ------------------------------------------------------------------ commands
    def effective_command(self) -> ActuatorCommand:
        if self.forced_failsafe or self.estop_active or self.watchdog_tripped:
            return FAILSAFE
        return self.cmd

    def _set_state(self, state: int) -> None:
        if state != self.state:
            self.state = state
            self.publish_rig_status()

    def _valve_command(self, f: ValveCommandFrame, t: float | None) -> None:
        self.cmd_frame = f
        # the watchdog counts from the frame's arrival, as a rig's amplifier does (lockstep:
        # from the tick it answers)
        self._last_valid_cmd = self.clock() if t is None else t
        self._mode_error = False
        if f.mode == 0 or not f.enable:
            cmd = FAILSAFE
        elif f.mode == 1:
            cmd = ActuatorCommand(current_mA=f.current_mA, force_N=0.0, enable=True)
        elif self.actuator == "active":
            cmd = ActuatorCommand(current_mA=0.0, force_N=f.force_N, enable=True)
        else:                            # active force asked of a valve: refuse, fail safe
            self._mode_error = True
            cmd = FAILSAFE
        # it takes effect at the substep of its arrival (the tick that covers it splits there)
        if t is None:
            t = self.ticks * self.dt + self.command_delay_s
        self.arrivals.add(t, cmd)

    def _rig_command(self, c: RigCommand) -> None:
        cmd = c.command
        if cmd in (codec.CMD_ARM, codec.CMD_RELEASE) and c.drop_height > 0.0 \
                and self.state in (codec.RIG_HELD, codec.RIG_ARMED) \
                and abs(c.drop_height - self.h) > 1e-9:
            try:
                self._check_height(c.drop_height)
            except ValueError:
                self.fault_code = FC_BAD_HEIGHT
                self.publish_rig_status()
                return
            self.h = c.drop_height
            self.plant = self._new_plant(self.h)
        if cmd == codec.CMD_ARM:
            if self.state == codec.RIG_HELD:
                self.fault_code = FC_NONE
                self._set_state(codec.RIG_ARMED)
        elif cmd == codec.CMD_DISARM:
            if self.state == codec.RIG_ARMED:
                self._set_state(codec.RIG_HELD)
        elif cmd == codec.CMD_RELEASE:
            if self.state == codec.RIG_ARMED:
                self.plant.release()
                self._last_valid_cmd = self.clock()    # the loop gets a full watchdog period
                self._set_state(codec.RIG_RELEASED)
            else:
                self.fault_code = FC_RELEASE_REFUSED
                self.publish_rig_status()
        elif cmd == codec.CMD_ABORT:
            self.forced_failsafe = True
            self.fault_code = FC_ABORTED
            self._set_state(codec.RIG_FAULT)
        elif cmd == codec.CMD_RESET:
            if not self.estop_active:
                self.reset()
        self.publish_rig_status()

    def reset(self) -> None:
        """Re-hang the rig at its height, clear the latches (the RESET command)."""
        self.plant = self._new_plant(self.h)
        self._trace.clear()
        self.forced_failsafe = self.watchdog_tripped = False
        self.fault_code = FC_NONE
        self.cmd, self.cmd_frame = FAILSAFE, None
        self.arrivals.clear()
        self._set_state(codec.RIG_HELD)

    def estop(self, active: bool = True) -> None:
        """The rig's E-stop button (for fault injection): valve fail-safe, state ESTOP."""
        self.estop_active = active
        if active:
            self.fault_code = FC_ESTOP
            self._set_state(codec.RIG_ESTOP)
        else:
            self.publish_rig_status()

    def handle(self, msg: can.Message, t: float | None = None) -> None:
        """Process one received frame (in lockstep a VALVE_CMD frame also advances one tick).
        `t`: when it arrived (time.perf_counter; None: now, in lockstep the last sample's time
        + command_delay_s): a valve command acts from that substep on. In real time the stamp
        is taken here, before the rx hooks, which may read it as `rx_time`."""
        if t is None and not self.lockstep:
            t = time.perf_counter()
        self.rx_time = self.clock() if t is None else t
        with self._lock:
            msgs = [msg]
            for hook in self.rx_hooks:
                out = []
                for m in msgs:
                    r = hook(m, self)
                    if r is not None:
                        out.extend(r if isinstance(r, list) else [r])
                msgs = out
            for m in msgs:
                self._handle_one(m, t)

    def _handle_one(self, msg: can.Message, t: float | None) -> None:
        if msg.is_error_frame or msg.is_extended_id or msg.is_remote_frame:
            return
        fid = msg.arbitration_id
        r = self.decoder.decode(fid, msg.data)
        if type(r) is FrameError:
            if fid == codec.ID_VALVE_CMD:
                self.cmd_errors += 1
            r = r.frame                  # after lost frames the frame itself is still good
        if type(r) is ValveCommandFrame:
            self._valve_command(r, t)
        elif type(r) is RigCommand:
            self._rig_command(r)
        if self.lockstep and fid == codec.ID_VALVE_CMD:
            self.tick()                  # a tick of the loop's clock, even with a bad frame

    # ------------------------------------------------------------------ the tick
    def tick(self, start: float | None = None) -> None:
        """Advance the plant one period with the effective command, publish that tick's frames.
        `start`: real time, the wall-clock (time.perf_counter) start of the tick's span: the valve
        commands that arrived within it act from their substep (None: all from the start)."""
        with self._lock:
            for hook in self.tick_hooks:
                hook(self)
            if self.released and not self.watchdog_tripped \
                    and self.clock() - self._last_valid_cmd > self.watchdog_s + 1e-9:
                self.watchdog_tripped = True
                self.fault_code = FC_WATCHDOG
                self.publish_rig_status()
            first = self.effective_command()
            then = []
            n = self.plant.substeps
            for j, cmd in (self.arrivals.due(self.ticks * self.dt, self.dt, n) if self.lockstep
                           else self.arrivals.due(start, self.period, n)):
                self.cmd = cmd
                then.append((j, self.effective_command()))  # (latches and fault hooks too)
            self.plant.step(self.dt, first, then)
            self.ticks += 1
            tr = self.plant.truth
            if self.record:
                self.truth_log.append(tr)
            if not tr.held:
                self._trace.append((tr.t, tr.acc[0], tr.stroke, tr.tyre_force, tr.suspension_force,
                                    tr.damper_force))
            self.publish_sensors()
            if self.state == codec.RIG_RELEASED and self.plant.t >= self.done_after_s:
                self._set_state(codec.RIG_DONE)
            if self.ticks % self._vs_every == 0:
                self.publish_valve_status()
            if self.ticks % self._rs_every == 0:
                self.publish_rig_status()

    def truth_metrics(self) -> dict | None:
        """sim_plant.metrics on the plant's own truth since release (None before release)."""
        if not self._trace:
            return None
        t, a, st, ft, fs, fd = (np.array(c) for c in zip(*self._trace))
        tr = self.plant.truth
        return drop_metrics(t, a, st, ft, f_q=self.rig.f_q, h=self.h, suspension_force=fs,
                            damper_force=fd, impact_time=tr.impact_time,
                            impact_speed=tr.impact_speed, endstop_hit=tr.endstop_hit,
                            bounced=tr.bounced, energy_residual_J=tr.energy_residual_J)

    def summary(self) -> dict:
        tr = self.plant.truth
        return {"ticks": self.ticks, "samples": self.sample, "t": tr.t, "state": self.state,
                "released": self.released, "impact_time_s": tr.impact_time,
                "watchdog_tripped": self.watchdog_tripped, "cmd_errors": self.cmd_errors,
                "overruns": self.overruns, "tx_errors": self.tx_errors,
                "rx_errors": dict(self.decoder.errors), "lateness_us": self.lateness_us(),
                "truth_metrics": self.truth_metrics()}
