"""Fixed-step plant: classical RK4 with substeps, zero-order hold on the actuator input.

This is what the real-time / lockstep plant node steps (1 kHz control, 10 substeps). The free-flight
substep loop and the right-hand side are `_rk4jit`'s, compiled by numba (a dependency); with
DROPBENCH_NO_NUMBA=1 or no numba the same functions run in Python, on plain floats.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import _rk4jit
from .models import System, initial_state
from .rig import Rig
from .valve import FAILSAFE, ActiveActuator, ActuatorCommand, ServoValve


@dataclass(frozen=True)
class Truth:
    """The plant's true state at time t (SI). Accelerations are kinematic (d2Z/dt2, no +g)."""
    t: float
    x: tuple            # (Zq, Zms, Zmns, dZq, dZms, dZmns)
    acc: tuple          # (d2Zq, d2Zms, d2Zmns)
    stroke: float
    v_rel: float
    damper_force: float       # what the force transducer sees: passive + valve (+ active)
    suspension_force: float   # total on ms: spring + damper + valve + active + end stop
    tyre_force: float
    contact: bool
    endstop: bool             # in the end stop now
    endstop_hit: bool         # the end stop has been hit since release
    spool: float              # valve spool position (0 open .. 1 closed), 0 without the valve
    i_eff_mA: float           # valve current after fail-safe / limit / hysteresis
    active_force: float       # applied active force (N)
    held: bool
    impact_time: float | None  # first tyre contact after release (interpolated within a substep)
    impact_speed: float | None
    bounced: bool              # the tyre left the ground after first contact
    dissipated_J: float
    energy_residual_J: float   # total energy now - m g h at release (0 for an exact integrator)

    @property
    def acc_mq(self) -> float:
        return self.acc[0]


class _Actuated:
    """The actuator input both integrators hold over a control tick (zero-order hold)."""

    def _laws(self):
        """(valve law, active law): command -> i_eff (mA) / u (N); None where the actuator has
        none. `_apply` and the offline drop loop (`offline._fast_drop`) both run these."""
        act = self.actuator
        return (self.valve.command if act == "semi-active" else None,
                self.active.command if act == "active" else None)

    def _apply(self, cmd: ActuatorCommand) -> None:
        valve, active = self._input_laws
        if valve is not None:
            self.i_eff = valve(cmd)
        elif active is not None:
            self.u = active(cmd)


class Plant(_Actuated):
    """Plant(rig, drop_height, model, actuator, substeps); starts released at t = 0 unless
    held=True. `hold()` re-hangs the rig at the drop height (t = 0, state reset); `release()` drops
    it. While held the mechanics are frozen, the valve spool still moves. `step(dt, cmd)` advances
    dt with cmd held."""

    def __init__(self, rig: Rig, drop_height: float, model: str = "linear",
                 actuator: str = "passive", substeps: int = 10, held: bool = False):
        if not drop_height > 0.0:
            raise ValueError(f"drop_height: must be > 0, got {drop_height!r}")
        if int(substeps) < 1:
            raise ValueError(f"substeps: must be >= 1, got {substeps!r}")
        self.rig, self.h = rig, float(drop_height)
        self.model, self.actuator = model, actuator
        self.substeps = int(substeps)
        self.system = System(rig, model, actuator)
        self.valve = ServoValve(rig.valve)
        self.active = ActiveActuator(rig)
        self._input_laws = self._laws()
        self.e0 = rig.g * rig.m_total * self.h
        # Compiled functions, or None (pure Python). Built/loaded here, so a real-time node pays
        # the JIT (or cache load) at construction, never inside a tick.
        self._kernel = _rk4jit.kernel()
        self._reset()
        self.held = bool(held)

    def _use(self, kern) -> None:
        """Run the compiled functions `kern`, or (None) `_rk4jit`'s in Python: the functions,
        their parameter arguments and the per-tick call, picked once."""
        self._fns = kern if kern is not None else _rk4jit.PURE
        self._args = self.system.params(compiled=kern is not None)
        self._tick = (self._fns.tick,) + self._args

    # the compiled functions in use, or None; assigning None switches the plant to pure Python
    _kernel = property(lambda self: None if self._fns is _rk4jit.PURE else self._fns, _use)

    def _reset(self) -> None:
        self.x = initial_state(self.h)
        self.t = 0.0
        self.i_eff = 0.0
        self.u = 0.0
        self.valve.reset()
        self.impact_time = None
        self.impact_speed = None
        self.bounced = False
        self.endstop_hit = False
        self._truth = None
        self._obs = None

    def hold(self) -> None:
        self._reset()
        self.held = True

    def release(self) -> None:
        self.held = False

    def set_state(self, x, t: float = 0.0) -> None:
        """Start from a given state (6 or 9 entries), e.g. the rig at rest on the ground."""
        x = tuple(float(v) for v in x)
        self.x = x + (0.0,) * (9 - len(x))
        self.t = float(t)
        self._truth = None


    def step(self, dt: float, cmd: ActuatorCommand = FAILSAFE, then=()) -> None:
        """dt with cmd held; `then`: (substep j, command) pairs, j ascending in 0..substeps: each
        command takes over from substep j of this tick on (a valve driver applies a command when
        it arrives, the spool dynamics do the rest). Pieces of one tick are the same substeps
        as an unsplit tick: with no switch the result is bit for bit `step(dt, cmd)`."""
        n = self.substeps
        j = 0
        for j_next, nxt in then:
            j_next = min(max(int(j_next), j), n)
            if j_next > j:
                self._substeps(dt, cmd, j_next - j)
            j, cmd = j_next, nxt
        self._substeps(dt, cmd, n - j)

    def _substeps(self, dt: float, cmd: ActuatorCommand, m: int) -> None:
        """m of the tick's substeps (length dt / substeps) with cmd."""
        self._apply(cmd)
        if m <= 0:
            self._truth = None
            return
        n = self.substeps
        if self.held:
            self._step_held(dt, m)
        else:
            fn, p, tab, mode = self._tick
            i_eff, u = float(self.i_eff), float(self.u)
            x, self.t, imp_t, imp_v, flags, obs = fn(
                self.x, self.t, dt / n, m, i_eff, u, p, tab, mode,
                self.impact_time is not None)
            self.x = x
            self._obs = (x, i_eff, u, obs)  # System.observe at x, for the truth
            if flags:
                self._flags(flags, imp_t, imp_v)
        self._truth = None

    def advance(self, n_ticks: int, dt: float, cmd: ActuatorCommand = FAILSAFE) -> np.ndarray:
        """n_ticks ticks of dt with cmd held, in one call of the compiled loop: the same states
        and flags as n_ticks calls of `step(dt, cmd)`, bit for bit. Returns the state at each tick
        end, an (n_ticks, 9) array (the fixed-step twin of `AdaptivePlant.advance_to`)."""
        n_ticks = int(n_ticks)
        if n_ticks < 0:
            raise ValueError(f"n_ticks: must be >= 0, got {n_ticks!r}")
        self._apply(cmd)  # idempotent: the valve's play operator settles on the first call
        if self.held:
            out = np.empty((n_ticks, 9))
            for k in range(n_ticks):
                self._step_held(dt)
                out[k] = self.x
        else:
            n = self.substeps
            p, tab, mode = self._args
            out, self.x, self.t, imp_t, imp_v, flags = self._fns.ticks(
                self.x, self.t, dt / n, n, n_ticks, float(self.i_eff), float(self.u), p, tab,
                mode, self.impact_time is not None)
            if flags:
                self._flags(flags, imp_t, imp_v)
        self._truth = None
        return out

    def _flags(self, flags: int, imp_t: float, imp_v: float) -> None:
        if flags & _rk4jit.FLAG_IMPACT:
            self.impact_time, self.impact_speed = imp_t, imp_v
        if flags & _rk4jit.FLAG_BOUNCED:
            self.bounced = True
        if flags & _rk4jit.FLAG_ENDSTOP:
            self.endstop_hit = True

    def _step_held(self, dt: float, m: int | None = None) -> None:
        """Mechanics frozen; only the spool (states 6, 7) moves: the substep loop in MODE_HELD
        (the time stays 0 until release); m of the tick's substeps (None: all)."""
        n = self.substeps
        p, tab, mode = self._args
        self.x = self._fns.substeps(self.x, 0.0, dt / n, n if m is None else m,
                                    float(self.i_eff), float(self.u), p, tab,
                                    mode | _rk4jit.MODE_HELD, True)[0]

    @property
    def truth(self) -> Truth:
        if self._truth is None:
            self._truth = self.truth_at(self.t)
        return self._truth

    def truth_at(self, t: float) -> Truth:
        """The truth now, stamped t (the offline loop pins it to the tick: summed substeps drift)."""
        x, i_eff, u = self.x, self.i_eff, self.u
        c = self._obs  # computed by the compiled tick, if it is of this state and input
        obs = c[3] if c is not None and c[0] is x and c[1] == i_eff and c[2] == u else \
            self.system.observe(x, i_eff, u)
        return make_truth(obs, x, t, i_eff, self.held, self, self.e0)


_new = object.__new__
_set = object.__setattr__
_spool = _rk4jit._spool


def make_truth(obs, x, t, i_eff, held, flags, e0) -> Truth:
    """Truth at state x from its `System.observe` tuple obs; flags: an object with the event
    attributes (impact_time, impact_speed, bounced, endstop_hit). Fills the frozen dataclass's
    __dict__ in one go: its generated __init__ pays an object.__setattr__ per field, 20 per
    tick."""
    (acc, stroke, v_rel, fdamp, _fv, fact, _fes, endstop, fsus, ftyre, contact,
     _kin, _grav, _spring, total) = obs
    tr = _new(Truth)
    _set(tr, "__dict__", {
        "t": t, "x": x[:6], "acc": (0.0, 0.0, 0.0) if held else acc, "stroke": stroke,
        "v_rel": v_rel, "damper_force": fdamp, "suspension_force": fsus, "tyre_force": ftyre,
        "contact": contact, "endstop": endstop, "endstop_hit": flags.endstop_hit,
        "spool": _spool(x[6]), "i_eff_mA": i_eff, "active_force": fact, "held": held,
        "impact_time": flags.impact_time, "impact_speed": flags.impact_speed,
        "bounced": flags.bounced, "dissipated_J": x[8], "energy_residual_J": total - e0})
    return tr
