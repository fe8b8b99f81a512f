"""Actuator truth: the servo valve (semi-active) and the ideal active force actuator.

The spool's second-order dynamics and the orifice force are integrated with the mechanics in
`sim_plant.models.System` (states y, dy); this module holds the command, the per-tick current
handling (driver limit, hysteresis) and the steady-state law of docs/architecture.md, which is
`_rk4jit`'s (`_spool_target`, `_valve`): the plant integrates the very same functions.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from . import _rk4jit
from .rig import Rig, ValveParams


@dataclass(frozen=True)
class ActuatorCommand:
    """What the plant receives each control tick (held constant until the next: ZOH).

    enable=False is the fail-safe: valve current 0 / active force 0 -> the passive damper alone.
    force_N follows the damper sign convention: > 0 pushes ms up (and mns down).
    """
    current_mA: float = 0.0
    force_N: float = 0.0
    enable: bool = False


FAILSAFE = ActuatorCommand()


def valve_law_params(vp: ValveParams) -> dict:
    """The valve's constants by `_rk4jit` parameter name: orifice law and spool dynamics."""
    a_open = vp.area_open_m2
    wn = 2.0 * math.pi * vp.bandwidth_hz
    return dict(Kv=vp.K, a_open=a_open, a_span=a_open - vp.area_min_m2,
                inv_ao2=1.0 / (a_open * a_open), wn2=wn * wn, zw2=2.0 * vp.damping * wn,
                i_db=vp.i_deadband_mA, i_span=vp.i_sat_mA - vp.i_deadband_mA)


def _vector(vp: ValveParams) -> list:
    return _rk4jit.param_vector(valve_law_params(vp))


def y_steady(vp: ValveParams, i_mA: float) -> float:
    """Steady-state spool position for a current: dead band, linear, saturation at i_sat."""
    return _rk4jit._spool_target(i_mA, _vector(vp))


def valve_force(vp: ValveParams, y: float, v: float) -> float:
    """Orifice law: added force at spool y (clipped to 0..1), speed v:
    sign(v) K v^2 (1/A(y)^2 - 1/A_open^2)."""
    return _rk4jit._valve(y, v, _vector(vp))


def steady_force(vp: ValveParams, i_mA: float, v_rel: float) -> float:
    """Added (dissipative) force once the spool has settled at `y_steady(i)`."""
    p = _vector(vp)
    return _rk4jit._valve(_rk4jit._spool_target(i_mA, p), v_rel, p)


class ServoValve:
    """Per-tick current handling of the valve: fail-safe, driver limit, hysteresis (play operator).

    The hysteresis is a backlash of total width `hysteresis_mA` between the commanded current and
    the current the spool's magnetic circuit acts on: rising and falling commands settle at spool
    positions `hysteresis_mA` apart.
    """

    def __init__(self, vp: ValveParams):
        self.p = vp
        self.i_eff = 0.0

    def reset(self) -> None:
        self.i_eff = 0.0

    def command(self, cmd: ActuatorCommand) -> float:
        """Effective current (mA) for the coming tick."""
        p = self.p
        self.i_eff, i = _rk4jit._valve_cmd(cmd.current_mA, cmd.enable, self.i_eff, p.i_max_mA,
                                           0.5 * p.hysteresis_mA)
        return i


class ActiveActuator:
    """Ideal force actuator between ms and mns, saturated at +/- force_max (simulation only)."""

    def __init__(self, rig: Rig):
        self.f_max = rig.active_force_max

    def command(self, cmd: ActuatorCommand) -> float:
        return _rk4jit._active_cmd(cmd.force_N, cmd.enable, self.f_max)
