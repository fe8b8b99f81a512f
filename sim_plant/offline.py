"""Offline closed-loop drops: `run_drop(...)` with the fixed-step Plant (rk4) or solve_ivp RK23.

The control callback `control(t, reading, truth) -> ActuatorCommand` is called at `rate_hz`
(t = k / rate_hz, k = 0, 1, ...); its command is held until the next tick (ZOH). Traces are sampled
at the ticks: sample k is the state at t_k and the command applied over [t_k, t_k+1).
A callback that needs no truth may carry `step_values(t, acc_mq, acc_ms, acc_mns, force, stroke)`
-> command (`bench.offline.make_control` without ideal_state does): with the rk4 plant and real
sensors run_drop then calls that instead, and builds no Truth / SensorReading per tick (same
results, bit for bit; about half the time of a drop).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.integrate import solve_ivp

from . import _rk4jit
from .metrics import drop_metrics
from .models import System, initial_state
from .rig import Rig
from .sensors import SensorReading, SensorSuite
from .stepper import Plant, Truth, _Actuated, make_truth
from .trace import N_TRACE, R_CURRENT, R_FORCE_CMD, R_T, TRACE_KEYS
from .valve import FAILSAFE, ActiveActuator, ActuatorCommand, ServoValve

INTEGRATORS = ("rk4", "rk23")
# The actuator's command law as a control's `run_ticks` is told it (by the plant's actuator)
ACT_NONE, ACT_VALVE, ACT_FORCE = 0, 1, 2
_ACT = {"semi-active": ACT_VALVE, "active": ACT_FORCE}
__all__ = ["ACT_FORCE", "ACT_NONE", "ACT_VALVE", "AdaptivePlant", "DropResult", "INTEGRATORS",
           "TRACE_KEYS", "run_drop", "truth_at"]


class AdaptivePlant(_Actuated):
    """Same interface as `stepper.Plant`, integrated with scipy solve_ivp (RK23, error control).

    Tyre contact (Zmns = 0) and the end stop (stroke = stroke_max) are terminal events: the
    integration stops exactly on each switch of the right-hand side and restarts from there, so
    the adaptive method never steps across a kink. `advance_to(t_end, t_eval)` integrates a longer
    stretch with a constant input in one call (the passive case).
    """

    def __init__(self, rig: Rig, drop_height: float, model: str = "linear",
                 actuator: str = "passive", rtol: float = 1e-6, atol: float = 1e-9,
                 method: str = "RK23"):
        self.rig, self.h = rig, float(drop_height)
        self.method = method  # RK23 (the paper's); other solve_ivp methods for references
        self.actuator = actuator
        self.system = System(rig, model, actuator)
        self.valve = ServoValve(rig.valve)
        self.active = ActiveActuator(rig)
        self._input_laws = self._laws()
        self.rtol, self.atol = rtol, atol
        self.e0 = rig.g * rig.m_total * self.h
        self.x = initial_state(self.h)
        self.t = 0.0
        self.i_eff = self.u = 0.0
        self.impact_time = self.impact_speed = None
        self.bounced = self.endstop_hit = False
        self.n_fev = 0
        self._first_step = None
        smax = rig.stroke_max

        def contact(t, y):
            return y[2]

        def endstop(t, y):
            return y[2] - y[1] - smax

        contact.terminal = endstop.terminal = True
        self._events = [contact, endstop]
        # Watch each event only in the direction it can cross next (restarting on a root would
        # otherwise find it again at once).
        self._dirs = [-1.0, 1.0]


    def step(self, dt: float, cmd: ActuatorCommand = FAILSAFE) -> None:
        self._apply(cmd)
        self.advance_to(self.t + dt)

    def advance_to(self, t_end: float, t_eval=None) -> np.ndarray | None:
        deriv, i_eff, u = self.system.deriv, self.i_eff, self.u

        def fun(t, y):
            return deriv(y.tolist(), i_eff, u)

        out = [] if t_eval is not None else None
        t_eval = None if t_eval is None else np.asarray(t_eval, float)
        t0, x0 = self.t, np.array(self.x)
        while t0 < t_end:
            for ev, d in zip(self._events, self._dirs):
                ev.direction = d
            te = None
            if t_eval is not None:
                te = t_eval[(t_eval > t0) & (t_eval <= t_end)]
            # Reuse the last accepted step size (saves the initial-step probe every tick).
            fs = self._first_step
            fs = min(fs, t_end - t0) if fs else None
            sol = solve_ivp(fun, (t0, t_end), x0, method=self.method, rtol=self.rtol, atol=self.atol,
                            events=self._events, dense_output=t_eval is not None,
                            first_step=fs)
            self.n_fev += sol.nfev
            if len(sol.t) > 2:  # the last step is often cut short by t_end: take the one before
                self._first_step = float(sol.t[-2] - sol.t[-3])
            elif len(sol.t) == 2 and self._first_step is None:
                self._first_step = float(sol.t[-1] - sol.t[-2])
            t1 = float(sol.t[-1])
            if t_eval is not None and te.size:
                te = te[te <= t1]
                if te.size:
                    out.append(sol.sol(te).T)
            x0 = sol.y[:, -1]
            if sol.status == 1:  # an event: record it, flip its direction, restart from it
                for k, (tev, yev) in enumerate(zip(sol.t_events, sol.y_events)):
                    if len(tev):
                        t1, x0 = float(tev[0]), yev[0]
                        self._on_event(k, t1, x0)
                        self._dirs[k] = -self._dirs[k]
            elif sol.status < 0:
                raise RuntimeError(f"solve_ivp failed at t={t0:.6f}: {sol.message}")
            t0 = t1
        self.t, self.x = float(t_end), tuple(float(v) for v in x0)
        return np.vstack(out) if out else None

    def _on_event(self, k: int, t: float, y) -> None:
        if k == 0:
            if self._dirs[0] < 0 and self.impact_time is None:
                self.impact_time, self.impact_speed = t, float(-y[5])
            elif self._dirs[0] > 0:
                self.bounced = True
        elif k == 1 and self._dirs[1] > 0:
            self.endstop_hit = True

    @property
    def truth(self) -> Truth:
        return self.truth_at(self.t)

    def truth_at(self, t: float) -> Truth:
        return truth_at(self.system, self.x, t, self.i_eff, self.u, self)


def truth_at(system: System, x, t: float, i_eff: float, u: float, src) -> Truth:
    """The truth of a released rig at state x, time t; event flags and e0 from src."""
    x = tuple(x)
    return make_truth(system.observe(x, i_eff, u), x, t, i_eff, False, src, src.e0)


@dataclass
class DropResult:
    traces: dict            # name -> np.ndarray, TRACE_KEYS, one sample per control tick
    metrics: dict           # drop_metrics(...) of the run
    rig: Rig
    model: str
    actuator: str
    integrator: str
    info: dict = field(default_factory=dict)  # n_steps, n_fev, endstop_hit, ...


Control = "Callable[[float, SensorReading, Truth], ActuatorCommand]"


def delay_substep(command_delay_s: float, rate_hz: float, substeps: int) -> int:
    """The substep of its tick a command delayed this long takes over from (Arrivals.due's
    rule, the plant node's: the one that holds the arrival)."""
    if not command_delay_s:
        return 0
    return min(int(math.floor(command_delay_s * rate_hz * substeps + 1e-9)), substeps)


def run_drop(rig: Rig, drop_height: float, model: str = "linear", integrator: str = "rk4",
             control=None, rate_hz: float = 1000.0, substeps: int = 10, duration: float = 1.5,
             actuator: str = "passive", sensors: SensorSuite | None = None,
             rtol: float = 1e-6, atol: float = 1e-9,
             command_delay_s: float = 0.0) -> DropResult:
    """One drop from release (t = 0) for `duration` s. sensors: None = SensorSuite(rig, seed=0).
    `command_delay_s` (rk4, under one tick): the command computed from sample k takes over from
    the substep that holds k / rate_hz + command_delay_s, as the plant node applies a command
    when it arrives (the one before holds until then); 0 = from the tick's start."""
    if integrator not in INTEGRATORS:
        raise ValueError(f"integrator: unknown {integrator!r} (known: {', '.join(INTEGRATORS)})")
    if not drop_height > 0:
        raise ValueError(f"drop_height: must be > 0, got {drop_height!r}")
    if not rate_hz > 0 or not duration > 0:
        raise ValueError("rate_hz and duration must be > 0")
    if not 0.0 <= command_delay_s < 1.0 / rate_hz:
        raise ValueError(f"command_delay_s: must be in [0, one tick), got {command_delay_s!r}")
    if command_delay_s and integrator != "rk4":
        raise ValueError("command_delay_s: needs the fixed-step rk4 integrator")
    sensors = SensorSuite(rig, seed=0) if sensors is None else sensors
    dt = 1.0 / rate_hz
    n = int(round(duration * rate_hz)) + 1
    tgrid = np.arange(n) * dt
    rows = np.empty((n, N_TRACE))
    if integrator == "rk4":
        plant = Plant(rig, drop_height, model=model, actuator=actuator, substeps=substeps)
    else:
        plant = AdaptivePlant(rig, drop_height, model=model, actuator=actuator,
                              rtol=rtol, atol=atol)

    delay_j = delay_substep(command_delay_s, rate_hz, substeps)
    tl = tgrid.tolist()  # the tick times as floats (the callback and the truths get these)
    sample = sensors.sample

    row = [0.0] * N_TRACE
    fill = _rk4jit._fill_row  # the compiled drop tick's row writer, in Python

    def record(k, tr: Truth, rd: SensorReading, cmd: ActuatorCommand):
        on = cmd.enable
        fill(row, tl[k], tr.x, tr.acc, tr.stroke, tr.v_rel, tr.damper_force,
             tr.suspension_force, tr.tyre_force, tr.contact, tr.spool,
             cmd.current_mA if on else 0.0, cmd.force_N if on else 0.0, tr.energy_residual_J,
             rd.acc_mq, rd.acc_ms, rd.acc_mns, rd.force, rd.stroke)
        rows[k] = row

    if control is None and integrator == "rk23":
        # Passive: one continuous solve (restarted only at contact / end-stop events).
        states = plant.advance_to(tgrid[-1], t_eval=tgrid[1:])
        sysm = plant.system
        src = _Flags(plant)
        for k in range(n):
            x = initial_state(drop_height) if k == 0 else tuple(states[k - 1].tolist())
            tr = truth_at(sysm, x, tl[k], 0.0, 0.0, src)
            record(k, tr, sample(tr), FAILSAFE)
    elif integrator == "rk4" and not sensors.perfect and not plant.held and (
            control is None or hasattr(control, "step_values")):
        _fast_drop(plant, sensors, None if control is None else control.step_values, tl, rows,
                   dt, None if delay_j else getattr(control, "run_ticks", None), delay_j)
    else:
        truth, step = plant.truth_at, plant.step
        last = n - 1
        before = FAILSAFE
        for k, tk in enumerate(tl):
            tr = truth(tk)  # pinned to the tick: summed substeps drift from k / rate
            rd = sample(tr)
            cmd = control(tk, rd, tr) if control is not None else FAILSAFE
            record(k, tr, rd, cmd)
            if k < last:
                if delay_j:
                    step(dt, before, ((delay_j, cmd),))
                else:
                    step(dt, cmd)
                before = cmd
    traces = {key: rows[:, j] for j, key in enumerate(TRACE_KEYS)}
    traces["contact"] = traces["contact"].astype(bool)
    final = plant.truth
    m = drop_metrics(traces["t"], traces["acc_mq"], traces["stroke"], traces["tyre_force"],
                     f_q=rig.f_q, h=drop_height, suspension_force=traces["suspension_force"],
                     damper_force=traces["damper_force"],
                     impact_time=final.impact_time, impact_speed=final.impact_speed,
                     energy_residual_J=float(np.max(np.abs(traces["energy_residual_J"]))),
                     endstop_hit=final.endstop_hit, bounced=final.bounced)
    info = {"n_ticks": n, "endstop_hit": final.endstop_hit,
            "n_fev": getattr(plant, "n_fev", None)}
    return DropResult(traces, m, rig, model, actuator, integrator, info)


def _fast_drop(plant: Plant, sensors: SensorSuite, values, tl: list, rows: np.ndarray,
               dt: float, run_ticks=None, delay_j: int = 0) -> None:
    """run_drop's tick loop for a control that needs no Truth: `values(t, acc_mq, acc_ms, acc_mns,
    force, stroke)` -> a command (anything with current_mA, force_N, enable) from the sensor
    values alone; None: the fail-safe command (passive). The plant's substeps, the observation,
    the sensor arithmetic and the trace row are one `_rk4jit._drop_tick` call a tick: the same
    numbers as the Truth / SensorReading loop, bit for bit (tests/sim_plant/test_sim_offline.py); the plant
    is left as `step` would leave it."""
    n = len(tl)
    fn, (p, tab, mode) = plant._fns.drop_tick, plant._args
    ks = sensors._k
    noise = sensors.noise(n)
    st = list(plant.x) + [plant.t, float(plant.impact_time is not None), 0.0, 0.0, 0.0,
                          dt / plant.substeps, plant.e0]
    if plant._kernel is not None:
        noise, st = np.array(noise), np.array(st)
    rows[:, R_T] = tl
    nsub = plant.substeps
    i_eff, u = float(plant.i_eff), float(plant.u)
    if run_ticks is not None and plant._kernel is not None:
        # the control runs every tick itself, on the compiled functions of the plant: the same
        # _drop_tick, and the command laws `_apply` runs (`valve`'s, through _rk4jit)
        sv = plant.valve
        act = _ACT.get(plant.actuator, ACT_NONE)
        i_eff, u, sv.i_eff = run_ticks(plant._kernel, rows, st, noise, nsub, p, tab, mode, ks,
                                       np.array(tl), act, sv.p.i_max_mA,
                                       0.5 * sv.p.hysteresis_mA, plant.active.f_max, i_eff, u,
                                       sv.i_eff)
    else:
        i_eff, u = _tick_loop(plant, values, fn, rows, st, noise, nsub, p, tab, mode, ks, tl,
                              i_eff, u, delay_j)
    st = [float(v) for v in st]
    plant.x, plant.t = tuple(st[:9]), st[9]
    plant.i_eff, plant.u = i_eff, u
    plant._truth = plant._obs = None
    if st[13]:
        plant._flags(int(st[13]), st[11], st[12])


def _tick_loop(plant, values, fn, rows, st, noise, nsub, p, tab, mode, ks, tl, i_eff, u,
               delay_j: int = 0):
    """_fast_drop's ticks with the control called from here each tick -> (i_eff, u).
    `delay_j`: each tick's first substeps with the input before its command (run_drop's
    command_delay_s)."""
    valve, active = plant._laws()  # what the plant's `_apply` runs
    adv = plant._fns.advance
    cur = force = 0.0
    last = len(tl) - 1
    cmd = FAILSAFE
    i0, u0 = i_eff, u  # the input before the newest command
    for k, tk in enumerate(tl):
        if delay_j and k:
            adv(st, delay_j, i0, u0, p, tab, mode)
            r = fn(rows, k, st, noise, nsub - delay_j, i_eff, u, cur, force, p, tab, mode, ks)
        else:
            r = fn(rows, k, st, noise, nsub, i_eff, u, cur, force, p, tab, mode, ks)
        if values is not None:
            cmd = values(tk, *r)
        if cmd.enable:
            cur, force = cmd.current_mA, cmd.force_N
        else:
            cur = force = 0.0
        if k < last:  # the plant's _apply: the command held over the coming tick
            i0, u0 = i_eff, u
            if valve is not None:
                i_eff = valve(cmd)
            elif active is not None:
                u = active(cmd)
    rows[last, R_CURRENT], rows[last, R_FORCE_CMD] = cur, force
    return i_eff, u


class _Flags:
    """Event flags of a finished adaptive run (truths built after the solve see the final flags;
    only impact/bounce/end-stop summaries use them)."""

    def __init__(self, p: AdaptivePlant):
        self.endstop_hit, self.impact_time = p.endstop_hit, p.impact_time
        self.impact_speed, self.bounced, self.e0 = p.impact_speed, p.bounced, p.e0
