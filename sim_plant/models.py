"""Equations of motion of the drop rig (the paper's eqs 1-4), linear and nonlinear variants.

Coordinates (docs/physics.md): Z up; each Z_i is the height of mass i above where it sits at the
instant of first tyre contact with every spring at its free-fall length, so at release all three
equal the drop height h and the rig falls rigidly. Derived quantities:

- upper compression  dq = Zms - Zq      (kq, cq; force on mq upwards = kq dq + cq d(dq)/dt)
- stroke             s  = Zmns - Zms    (0 at top-out, > 0 in compression), v_rel = ds/dt
- tyre deflection    d  = -Zmns         (massless contact point P: force only while d > 0)

State (plain floats, 9 entries): [Zq, Zms, Zmns, dZq, dZms, dZmns, y, dy, E_diss] with y the servo
valve spool (0 open .. 1 closed) and E_diss the energy taken out by dampers, valve, end stop and the
active actuator (an extra integrated state so the energy balance can be checked).

Suspension force on ms (upwards; the reaction pushes mns down):
    F_s = ks s + F_damper(s, v_rel) + F_valve(y, v_rel) + u + F_endstop(s, v_rel)
"""
from __future__ import annotations

import csv
import math
from importlib import resources
from pathlib import Path

import numpy as np

from bench.schema import PLANT_ACTUATORS, PLANT_MODELS

from . import _rk4jit
from .rig import Rig, RigError
from .valve import valve_force, valve_law_params  # noqa: F401  (valve_force: public here too)

MODELS = PLANT_MODELS        # the vocabulary is bench.schema's (the config leaf)
ACTUATORS = PLANT_ACTUATORS
N_STATE = 9
# The entries of `System.observe`'s tuple, in order.
OBSERVED = ("acc", "stroke", "v_rel", "damper_force", "valve_force",
            "active_force", "endstop_force", "endstop", "suspension_force", "tyre_force", "contact",
            "kinetic", "gravity", "spring", "total")


class LinearDamperTyre:
    """Paper's linear model: viscous damper (rates per direction, times the optional position
    term max(0, 1 + position_gain s)), linear compression-only tyre."""

    name = "linear"

    mode = 0  # `_rk4jit` mode bits of these laws

    def __init__(self, rig: Rig, xi_compression: float, xi_extension: float):
        self.kp = rig.kp
        self.c_comp = rig.cs(xi_compression)
        self.c_ext = rig.cs(xi_extension)
        self.pos_gain = rig.position_gain
        self._p = _rk4jit.param_vector(self.law_params())
        self._tab = [[0.0, 1.0], [0.0, 0.0], [0.0, 0.0]]  # unused by the linear tyre

    def law_params(self) -> dict:
        """The laws' constants by `_rk4jit` parameter name (the methods below run `_rk4jit`'s
        laws, which the compiled plant runs too)."""
        return dict(cc=self.c_comp, ce=self.c_ext, kp=self.kp, hkp=0.5 * self.kp,
                    pos_gain=self.pos_gain)

    def damper(self, s: float, v: float) -> float:
        return _rk4jit._damper(s, v, self._p, self.mode)

    def tire(self, d: float) -> float:
        return _rk4jit._tyre(d, self._p, self._tab, self.mode)

    def tire_energy(self, d: float) -> float:
        return _rk4jit._tyre_energy(d, self._p, self._tab, self.mode)


def load_tire_table(path: str | Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """CSV: header `deflection_m,<p1>,<p2>,...` (pressures in bar), rows of force (N); lines
    starting with '#' are comments.

    Returns (deflection[m], pressures[bar], force[n_defl, n_press]). Deflections start at 0 and
    increase; forces start at 0 and increase with deflection (a tyre does not pull).
    """
    p = Path(path)
    try:
        rows = [r for r in csv.reader(p.read_text().splitlines())
                if r and not r[0].lstrip().startswith("#")]  # '#' lines: provenance notes
    except OSError as e:
        raise RigError(f"{p}: cannot read tyre table: {e.strerror or e}") from None
    try:
        head = rows[0]
        if head[0].strip() != "deflection_m" or len(head) < 2:
            raise ValueError("header must be deflection_m,<pressure bar>,...")
        pressures = np.array([float(h) for h in head[1:]])
        data = np.array([[float(c) for c in r] for r in rows[1:] if r], dtype=float)
    except (ValueError, IndexError) as e:
        raise RigError(f"{p}: bad tyre table: {e}") from None
    if data.ndim != 2 or data.shape[1] != len(pressures) + 1 or data.shape[0] < 2:
        raise RigError(f"{p}: bad tyre table: need >= 2 rows of {len(pressures) + 1} columns")
    defl, force = data[:, 0], data[:, 1:]
    if defl[0] != 0.0 or np.any(np.diff(defl) <= 0):
        raise RigError(f"{p}: bad tyre table: deflection must start at 0 and increase")
    if np.any(force[0] != 0.0) or np.any(np.diff(force, axis=0) < 0):
        raise RigError(f"{p}: bad tyre table: force must start at 0 and not decrease")
    if np.any(np.diff(pressures) <= 0):
        raise RigError(f"{p}: bad tyre table: pressures must increase")
    return defl, pressures, force


def _tire_table_path(rig: Rig) -> Path:
    name = rig.nonlinear.tire_table
    local = Path(rig.nonlinear_dir) / name
    if rig.nonlinear_dir and local.is_file():
        return local
    return Path(str(resources.files("sim_plant") / "data" / name))


class NonlinearDamperTyre:
    """Multibody variant: tabulated tyre (per pressure, interpolated) and hydraulic damper.

    Damper force per direction (c_low, k_high: the four tuning parameters), a = |v_rel|:
        bleed + orifice: a <= v_knee: c_low a;  above: c_low a + k_high (a^2 - v_knee^2)
        blow-off:        once that reaches blowoff_force (at a_bo) the relief opens:
                         F = blowoff_force + blowoff_slope (a - a_bo)   (continuous, monotone)
        position term:   * max(0, 1 + position_gain * s)   (damping that grows with rod position)
        friction:        + friction_N * tanh(v_rel / friction_v)
    With k_high = 0, v_knee large, no blow-off, no friction, no position term and a linear tyre
    table, this is the linear model (tests check it).
    """

    name = "nonlinear"
    mode = _rk4jit.MODE_NONLINEAR

    def __init__(self, rig: Rig, scale_compression: float = 1.0, scale_extension: float = 1.0):
        nl = rig.nonlinear
        defl, pressures, force = load_tire_table(_tire_table_path(rig))
        p = nl.tire_pressure_bar
        if not pressures[0] <= p <= pressures[-1]:
            raise RigError(f"{rig.source}: nonlinear.tire_pressure_bar: {p:g} outside the table's "
                           f"{pressures[0]:g}..{pressures[-1]:g} bar")
        j = int(np.searchsorted(pressures, p, side="right")) - 1
        j = min(j, len(pressures) - 2) if len(pressures) > 1 else 0
        if len(pressures) == 1:
            col = force[:, 0]
        else:
            w = (p - pressures[j]) / (pressures[j + 1] - pressures[j])
            col = (1.0 - w) * force[:, j] + w * force[:, j + 1]
        self.defl = [float(v) for v in defl]
        self.force = [float(v) for v in col]
        # Beyond the table: extrapolate with the last segment's stiffness.
        self.k_end = (self.force[-1] - self.force[-2]) / (self.defl[-1] - self.defl[-2])
        # Cumulative energy at each node (trapezoid = exact for piecewise-linear force).
        e = [0.0]
        for i in range(1, len(self.defl)):
            e.append(e[-1] + 0.5 * (self.force[i] + self.force[i - 1])
                     * (self.defl[i] - self.defl[i - 1]))
        self.energy_nodes = e
        self.cl_c = nl.c_low_compression * scale_compression
        self.cl_e = nl.c_low_extension * scale_extension
        self.kh_c = nl.k_high_compression * scale_compression
        self.kh_e = nl.k_high_extension * scale_extension
        self.v_knee = nl.v_knee
        self.f_bo = nl.blowoff_force
        self.bo_slope = nl.blowoff_slope
        self.f_fric = nl.friction_N
        self.v_fric = nl.friction_v
        self.pos_gain = nl.position_gain
        self.abo_c = self._blowoff_speed(self.cl_c, self.kh_c)
        self.abo_e = self._blowoff_speed(self.cl_e, self.kh_e)
        self._p = _rk4jit.param_vector(self.law_params())
        self._tab = [list(self.defl), list(self.force), list(self.energy_nodes)]

    def law_params(self) -> dict:
        """The laws' constants by `_rk4jit` parameter name (the damper, tyre and tyre energy below
        are `_rk4jit`'s functions, which the compiled plant runs too)."""
        return dict(cl_c=self.cl_c, cl_e=self.cl_e, kh_c=self.kh_c, kh_e=self.kh_e,
                    v_knee=self.v_knee, f_bo=self.f_bo, bo_slope=self.bo_slope,
                    f_fric=self.f_fric, v_fric=self.v_fric, pos_gain=self.pos_gain,
                    abo_c=self.abo_c, abo_e=self.abo_e, k_end=self.k_end)

    def tire(self, d: float) -> float:
        return _rk4jit._tyre(d, self._p, self._tab, self.mode)

    def tire_energy(self, d: float) -> float:
        return _rk4jit._tyre_energy(d, self._p, self._tab, self.mode)

    def _blowoff_speed(self, cl: float, kh: float) -> float:
        """Speed at which the bleed/orifice law reaches the relief setting (inf: never)."""
        fb, vk = self.f_bo, self.v_knee
        if fb <= 0.0:
            return math.inf
        if fb <= cl * vk:
            return fb / cl if cl > 0.0 else math.inf
        if kh == 0.0:
            return fb / cl if cl > 0.0 else math.inf
        # cl a + kh (a^2 - vk^2) = fb, positive root
        c = -(fb + kh * vk * vk)
        return (-cl + math.sqrt(cl * cl - 4.0 * kh * c)) / (2.0 * kh)

    def damper(self, s: float, v: float) -> float:
        return _rk4jit._damper(s, v, self._p, self.mode)


def make_elements(rig: Rig, model: str, actuator: str):
    """Damper + tyre laws of a model; the semi-active rig uses the valve's softer base setting."""
    if model not in MODELS:
        raise ValueError(f"model: unknown {model!r} (known: {', '.join(MODELS)})")
    if actuator not in ACTUATORS:
        raise ValueError(f"actuator: unknown {actuator!r} (known: {', '.join(ACTUATORS)})")
    if actuator == "semi-active":
        xc, xe = rig.valve.base_xi_compression, rig.valve.base_xi_extension
    else:
        xc, xe = rig.xi_compression, rig.xi_extension
    if model == "linear":
        return LinearDamperTyre(rig, xc, xe)
    # The tuning parameters describe the nominal absorber; the softer base setting scales them.
    sc = xc / rig.xi_compression if rig.xi_compression > 0 else 1.0
    se = xe / rig.xi_extension if rig.xi_extension > 0 else 1.0
    return NonlinearDamperTyre(rig, sc, se)


class System:
    """Right-hand side and outputs of the rig, on plain floats (fast for a 9-state system).

    `deriv(x, i_eff, u)`: i_eff = valve current after dead band/hysteresis handling (mA, used only
    with the semi-active actuator), u = active force (N, only with the active actuator). Returns the
    9 derivatives as a tuple. `observe(x, i_eff, u)`: the outputs and energy terms at x as one
    tuple, named by `OBSERVED`.
    """

    def __init__(self, rig: Rig, model: str = "linear", actuator: str = "passive"):
        self.rig, self.model, self.actuator = rig, model, actuator
        self.el = make_elements(rig, model, actuator)
        self.deriv, self.observe = self._build()

    def params(self, compiled: bool = True):
        """(params, tab, mode) of `_rk4jit`'s functions for this system: the parameter vector
        (`_rk4jit._NAMES`), the element's tyre table (deflections, forces, energies at its nodes)
        and the mode bits; numpy arrays for the compiled functions, lists (faster to index in
        Python) for the pure-Python path."""
        r, el = self.rig, self.el
        v = dict(g=r.g, inv_mq=1.0 / r.mq, inv_ms=1.0 / r.ms, inv_mns=1.0 / r.mns, kq=r.kq,
                 cq=r.cq, ks=r.ks, smax=r.stroke_max, kes=r.endstop_k, ces=r.endstop_c,
                 mq=r.mq, ms=r.ms, mns=r.mns, hkq=0.5 * r.kq, hks=0.5 * r.ks,
                 hkes=0.5 * r.endstop_k)
        v.update(valve_law_params(r.valve))
        v.update(el.law_params())
        mode = el.mode
        if self.actuator == "semi-active":
            mode |= _rk4jit.MODE_SEMI
        elif self.actuator == "active":
            mode |= _rk4jit.MODE_ACTIVE
        p, tab = _rk4jit.param_vector(v), [list(col) for col in el._tab]
        if compiled:
            return np.array(p), np.array(tab), mode
        return p, tab, mode

    def _build(self):
        # The one right-hand side and observation (`_rk4jit`'s, which the compiled RK4 loop also
        # runs), here in Python on the rig's constants.
        p, tab, mode = self.params(compiled=False)
        f, o = _rk4jit._deriv, _rk4jit._observe

        def deriv(x, i_eff=0.0, u=0.0):
            return f(x, i_eff, u, p, tab, mode)

        def observe(x, i_eff=0.0, u=0.0):
            return o(x, i_eff, u, p, tab, mode)

        return deriv, observe

    def outputs(self, x, i_eff: float = 0.0, u: float = 0.0) -> dict:
        """Forces and accelerations at state x (for truth, traces and energy)."""
        return dict(zip(OBSERVED[:11], self.observe(x, i_eff, u)))

    def energy(self, x) -> dict:
        """Energy terms (J); potential reference Z = 0. total = kinetic + potential + dissipated."""
        o = dict(zip(OBSERVED[11:], self.observe(x)[11:]))
        o["dissipated"] = x[8]
        return o


def initial_state(drop_height: float) -> tuple:
    """Rig hanging at the drop height, springs at their free-fall length, at rest."""
    h = float(drop_height)
    return (h, h, h, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


def rest_state(rig: Rig) -> tuple:
    """Static equilibrium on the ground (linear springs): each spring deflected by m g / k."""
    dd = rig.static_deflections()
    zn = -dd["tire"]
    zs = zn - dd["suspension"]
    zq = zs - dd["upper"]
    return (zq, zs, zn, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


def upper_state_matrix(rig: Rig) -> np.ndarray:
    """Upper system (mq, kq, cq) on a fixed base: state [dq, d(dq)/dt]."""
    return np.array([[0.0, 1.0], [-rig.kq / rig.mq, -rig.cq / rig.mq]])


def contact_state_matrix(rig: Rig, xi_suspension: float | None = None) -> np.ndarray:
    """Linear system in tyre contact (6x6, state [Zq, Zms, Zmns, dZq, dZms, dZmns]), one damping
    rate for the suspension (default: compression)."""
    cs = rig.cs(rig.xi_compression if xi_suspension is None else xi_suspension)
    M = np.diag([rig.mq, rig.ms, rig.mns])
    K = np.array([[rig.kq, -rig.kq, 0.0],
                  [-rig.kq, rig.kq + rig.ks, -rig.ks],
                  [0.0, -rig.ks, rig.ks + rig.kp]])
    C = np.array([[rig.cq, -rig.cq, 0.0],
                  [-rig.cq, rig.cq + cs, -cs],
                  [0.0, -cs, cs]])
    Minv = np.linalg.inv(M)
    return np.block([[np.zeros((3, 3)), np.eye(3)], [-Minv @ K, -Minv @ C]])
