"""Fixed-step plant: classical RK4 with substeps, zero-order hold on the actuator input.

This is what the real-time / lockstep plant node steps (1 kHz control, 10 substeps). Everything is
plain Python floats: for a 9-state system that is several times faster than numpy arrays.
"""
from __future__ import annotations

from dataclasses import dataclass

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


class Plant:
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

    def _apply(self, cmd: ActuatorCommand) -> None:
        if self.actuator == "semi-active":
            self.i_eff = self.valve.command(cmd)
        elif self.actuator == "active":
            self.u = self.active.command(cmd)

    def step(self, dt: float, cmd: ActuatorCommand = FAILSAFE) -> None:
        self._apply(cmd)
        n = self.substeps
        h = dt / n
        h2, h6 = 0.5 * h, h / 6.0
        f = self._deriv
        i_eff, u = self.i_eff, self.u
        x = self.x
        held = self.held
        t = self.t
        for _ in range(n):
            k1 = f(x, i_eff, u)
            if held:
                k1 = (0.0,) * 6 + k1[6:8] + (0.0,)
            x2 = tuple(a + h2 * b for a, b in zip(x, k1))
            k2 = f(x2, i_eff, u)
            if held:
                k2 = (0.0,) * 6 + k2[6:8] + (0.0,)
            x3 = tuple(a + h2 * b for a, b in zip(x, k2))
            k3 = f(x3, i_eff, u)
            if held:
                k3 = (0.0,) * 6 + k3[6:8] + (0.0,)
            x4 = tuple(a + h * b for a, b in zip(x, k3))
            k4 = f(x4, i_eff, u)
            if held:
                k4 = (0.0,) * 6 + k4[6:8] + (0.0,)
            xn = tuple(a + h6 * (b1 + 2.0 * (b2 + b3) + b4)
                       for a, b1, b2, b3, b4 in zip(x, k1, k2, k3, k4))
            if not held:
                zn_old, zn_new = x[2], xn[2]
                if zn_new < 0.0 <= zn_old:
                    if self.impact_time is None:
                        w = zn_old / (zn_old - zn_new)
                        self.impact_time = t + w * h
                        self.impact_speed = -(x[5] + w * (xn[5] - x[5]))
                elif zn_new >= 0.0 > zn_old:
                    self.bounced = True
                if not self.endstop_hit and (xn[2] - xn[1]) > self.rig.stroke_max:
                    self.endstop_hit = True
                t += h
            x = xn
        self.x = x
        if not held:
            self.t = t
        self._truth = None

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
