"""Fixed-step plant: classical RK4 with substeps, zero-order hold on the actuator input.

This is what the real-time / lockstep plant node steps (1 kHz control, 10 substeps). Everything is
plain Python floats: for a 9-state system that is several times faster than numpy arrays. Where
numba is installed the free-flight substep loop runs compiled (`_rk4jit`: the same arithmetic, ~1 us
per right-hand side call in Python was what limited the offline tools); DROPBENCH_NO_NUMBA=1 or no
numba: the pure-Python loop below.
"""
from __future__ import annotations

from dataclasses import dataclass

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

    def _apply(self, cmd: ActuatorCommand) -> None:
        if self.actuator == "semi-active":
            self.i_eff = self.valve.command(cmd)
        elif self.actuator == "active":
            self.u = self.active.command(cmd)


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
        self._deriv = self.system.deriv
        self.valve = ServoValve(rig.valve)
        self.active = ActiveActuator(rig)
        self.e0 = rig.g * rig.m_total * self.h
        # Compiled substep loop, or None (pure Python). Built/loaded here, so a real-time node
        # pays the JIT (or cache load) at construction, never inside a tick.
        self._kernel = _rk4jit.kernel()
        if self._kernel is not None:
            self._kargs = _rk4jit.params(self.system)
        self._reset()
        self.held = bool(held)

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


    def step(self, dt: float, cmd: ActuatorCommand = FAILSAFE) -> None:
        self._apply(cmd)
        if self.held:
            self._step_held(dt)
        elif self._kernel is not None:
            self._step_free_jit(dt)
        else:
            self._step_free(dt)
        self._truth = None

    def _step_free(self, dt: float) -> None:
        n = self.substeps
        h = dt / n
        h2, h6 = 0.5 * h, h / 6.0
        f = self._deriv
        i_eff, u = self.i_eff, self.u
        smax = self.rig.stroke_max
        a0, a1, a2, a3, a4, a5, a6, a7, a8 = self.x
        t = self.t
        for _ in range(n):
            # Unrolled RK4 on plain floats: no per-stage tuple comprehensions or arrays.
            k1 = f((a0, a1, a2, a3, a4, a5, a6, a7, a8), i_eff, u)
            p0, p1, p2, p3, p4, p5, p6, p7, p8 = k1
            k2 = f((a0 + h2 * p0, a1 + h2 * p1, a2 + h2 * p2, a3 + h2 * p3, a4 + h2 * p4,
                    a5 + h2 * p5, a6 + h2 * p6, a7 + h2 * p7, a8 + h2 * p8), i_eff, u)
            q0, q1, q2, q3, q4, q5, q6, q7, q8 = k2
            k3 = f((a0 + h2 * q0, a1 + h2 * q1, a2 + h2 * q2, a3 + h2 * q3, a4 + h2 * q4,
                    a5 + h2 * q5, a6 + h2 * q6, a7 + h2 * q7, a8 + h2 * q8), i_eff, u)
            r0, r1, r2, r3, r4, r5, r6, r7, r8 = k3
            s0, s1, s2, s3, s4, s5, s6, s7, s8 = f(
                (a0 + h * r0, a1 + h * r1, a2 + h * r2, a3 + h * r3, a4 + h * r4,
                 a5 + h * r5, a6 + h * r6, a7 + h * r7, a8 + h * r8), i_eff, u)
            zn_old, vn_old = a2, a5
            a0 += h6 * (p0 + 2.0 * (q0 + r0) + s0)
            a1 += h6 * (p1 + 2.0 * (q1 + r1) + s1)
            a2 += h6 * (p2 + 2.0 * (q2 + r2) + s2)
            a3 += h6 * (p3 + 2.0 * (q3 + r3) + s3)
            a4 += h6 * (p4 + 2.0 * (q4 + r4) + s4)
            a5 += h6 * (p5 + 2.0 * (q5 + r5) + s5)
            a6 += h6 * (p6 + 2.0 * (q6 + r6) + s6)
            a7 += h6 * (p7 + 2.0 * (q7 + r7) + s7)
            a8 += h6 * (p8 + 2.0 * (q8 + r8) + s8)
            if a2 < 0.0 <= zn_old:
                if self.impact_time is None:
                    # Contact inside this substep: interpolate the crossing.
                    w = zn_old / (zn_old - a2)
                    self.impact_time = t + w * h
                    self.impact_speed = -(vn_old + w * (a5 - vn_old))
            elif a2 >= 0.0 > zn_old:
                self.bounced = True
            if a2 - a1 > smax:
                self.endstop_hit = True
            t += h
        self.x = (a0, a1, a2, a3, a4, a5, a6, a7, a8)
        self.t = t

    def _step_free_jit(self, dt: float) -> None:
        n = self.substeps
        p, defl, force, mode = self._kargs
        self.x, self.t, imp_t, imp_v, flags = self._kernel(
            self.x, self.t, dt / n, n, float(self.i_eff), float(self.u), p, defl, force, mode,
            self.impact_time is not None)
        if flags & _rk4jit.FLAG_IMPACT:
            self.impact_time, self.impact_speed = imp_t, imp_v
        if flags & _rk4jit.FLAG_BOUNCED:
            self.bounced = True
        if flags & _rk4jit.FLAG_ENDSTOP:
            self.endstop_hit = True

    def _step_held(self, dt: float) -> None:
        """Mechanics frozen; only the spool (states 6, 7) moves."""
        n = self.substeps
        h = dt / n
        f = self._deriv
        i_eff, u = self.i_eff, self.u
        x = self.x
        for _ in range(n):
            k1 = f(x, i_eff, u)
            x2 = x[:6] + (x[6] + 0.5 * h * k1[6], x[7] + 0.5 * h * k1[7], x[8])
            k2 = f(x2, i_eff, u)
            x3 = x[:6] + (x[6] + 0.5 * h * k2[6], x[7] + 0.5 * h * k2[7], x[8])
            k3 = f(x3, i_eff, u)
            x4 = x[:6] + (x[6] + h * k3[6], x[7] + h * k3[7], x[8])
            k4 = f(x4, i_eff, u)
            x = x[:6] + (x[6] + h / 6.0 * (k1[6] + 2.0 * (k2[6] + k3[6]) + k4[6]),
                         x[7] + h / 6.0 * (k1[7] + 2.0 * (k2[7] + k3[7]) + k4[7]), x[8])
        self.x = x

    @property
    def truth(self) -> Truth:
        if self._truth is None:
            o = self.system.outputs(self.x, self.i_eff, self.u)
            en = self.system.energy(self.x)
            x = self.x
            self._truth = Truth(
                t=self.t, x=x[:6], acc=(0.0, 0.0, 0.0) if self.held else o["acc"],
                stroke=o["stroke"], v_rel=o["v_rel"], damper_force=o["damper_force"],
                suspension_force=o["suspension_force"], tyre_force=o["tyre_force"],
                contact=o["contact"], endstop=o["endstop"], endstop_hit=self.endstop_hit,
                spool=min(1.0, max(0.0, x[6])), i_eff_mA=self.i_eff,
                active_force=o["active_force"], held=self.held, impact_time=self.impact_time,
                impact_speed=self.impact_speed, bounced=self.bounced, dissipated_J=x[8],
                energy_residual_J=en["total"] - self.e0)
        return self._truth
