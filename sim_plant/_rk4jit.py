"""The plant's right-hand side and RK4 substep loop, written once, compiled by numba.

One piece of code serves both paths: the plain-Python functions below are what `models.System.deriv`
and `stepper.Plant`'s pure-Python loop call, and `kernel()` compiles the very same functions
(`@njit(cache=True)`) for the default path. The force laws (damper, valve, end stop, tyre) are
written once (`_damper`, `_valve`, `_endstop`, `_tyre`), for the right-hand side, the observation
and `models`' element objects alike; one RK4 substep loop (`_substeps`) serves the released and
the hanging rig (`MODE_HELD`: mechanics frozen, the spool moves). This module imports nothing of
ours but the trace row layout; `models.System.params` builds the parameter vector.

Why compiled: in Python the right-hand side costs ~0.5-1 us per call and RK4 calls it 4 times per
substep, which kept the offline tools (gain sweeps, the RK23 comparison of issue 8) well below
their speed targets.

numba is a dependency, imported only by `kernel()` (the first `Plant` of a process), so processes
that never step do not pay its import. DROPBENCH_NO_NUMBA=1, or numba not importable: `kernel()`
returns None and the Plant runs these functions in Python (tests/sim_plant/test_rk4jit.py checks both agree).

The compiled copies get their own globals (`_compile`), so the module's functions stay plain Python
whichever path a Plant takes. numba's cache knows a function's name and own file, not the trace
row constants it froze from trace.py: the copies' names carry a hash of both files, so an edit to
either compiles anew instead of loading stale machine code.
"""
from __future__ import annotations

import hashlib
import math
import os
import pathlib
import threading
import types

import numpy as np

from . import trace as _trace
from .trace import (R_ACC, R_CONTACT, R_CURRENT, R_DAMPER, R_ENERGY, R_FORCE_CMD, R_MEAS,
                    R_SPOOL, R_STATE, R_STROKE, R_SUSPENSION, R_T, R_TYRE, R_V_REL)

# Parameter vector layout (`models.System.params`). The functions read it through the P_*
# indices: module-level ints, which numba freezes into the compiled code as constants.
_NAMES = ("g", "inv_mq", "inv_ms", "inv_mns", "kq", "cq", "ks", "smax", "kes", "ces",
          "Kv", "a_open", "a_span", "inv_ao2", "wn2", "zw2", "i_db", "i_span",
          "cc", "ce", "kp",
          "cl_c", "cl_e", "kh_c", "kh_e", "v_knee", "f_bo", "bo_slope", "f_fric", "v_fric",
          "pos_gain", "abo_c", "abo_e", "k_end",
          "mq", "ms", "mns", "hkq", "hks", "hkes", "hkp")
(P_G, P_INV_MQ, P_INV_MS, P_INV_MNS, P_KQ, P_CQ, P_KS, P_SMAX, P_KES, P_CES,
 P_KV, P_A_OPEN, P_A_SPAN, P_INV_AO2, P_WN2, P_ZW2, P_I_DB, P_I_SPAN,
 P_CC, P_CE, P_KP,
 P_CL_C, P_CL_E, P_KH_C, P_KH_E, P_V_KNEE, P_F_BO, P_BO_SLOPE, P_F_FRIC, P_V_FRIC,
 P_POS_GAIN, P_ABO_C, P_ABO_E, P_K_END,
 P_MQ, P_MS, P_MNS, P_HKQ, P_HKS, P_HKES, P_HKP) = range(len(_NAMES))
N_PARAMS = len(_NAMES)
for _i, _name in enumerate(_NAMES):  # the two lists above are one layout
    if globals()["P_" + _name.upper()] != _i:
        raise AssertionError(f"_rk4jit: P_{_name.upper()} is not index {_i}")

MODE_NONLINEAR, MODE_SEMI, MODE_ACTIVE, MODE_HELD = 1, 2, 4, 8   # bit flags of `mode`
FLAG_IMPACT, FLAG_BOUNCED, FLAG_ENDSTOP = 1, 2, 4  # bit flags of the loops' result

_kernel = None      # the compiled functions once built, False once known to be unavailable
_lock = threading.Lock()


def param_vector(values: dict) -> list:
    """The parameter vector (by `_NAMES`) of a mapping name -> value; absent names are 0."""
    return [float(values.get(k, 0.0)) for k in _NAMES]


def _ticks(x, t, h, n, n_ticks, i_eff, u, p, tab, mode, have_impact):
    """n_ticks ticks of n substeps each (input held): `_substeps` n_ticks times, the state at each
    tick end in an (n_ticks, 9) array. Returns (states, x, t, impact_time, impact_speed, flags)."""
    out = np.empty((n_ticks, 9))
    imp_t = imp_v = 0.0
    flags = 0
    for k in range(n_ticks):
        x, t, it, iv, f = _substeps(x, t, h, n, i_eff, u, p, tab, mode, have_impact)
        if f & FLAG_IMPACT:
            imp_t, imp_v = it, iv
            have_impact = True
        flags |= f
        for j in range(9):
            out[k, j] = x[j]
    return out, x, t, imp_t, imp_v, flags


def _tick(x, t, h, n, i_eff, u, p, tab, mode, have_impact):
    """`_substeps` plus `_observe` at the end state: what the truth of the tick reports, computed
    here so the Python side needs no second call."""
    x, t, imp_t, imp_v, flags = _substeps(x, t, h, n, i_eff, u, p, tab, mode, have_impact)
    return x, t, imp_t, imp_v, flags, _observe(x, i_eff, u, p, tab, mode)


def _fill_row(r, t, x, acc, stroke, v_rel, fdamp, fsus, ftyre, contact, spool, cur, force,
              e_res, m0, m1, m2, m3, m4):
    """Write one trace row (`trace.TRACE_KEYS`, through its R_* indices): the compiled drop tick
    and run_drop's Python loop both fill their rows here."""
    r[R_T] = t
    for j in range(6):
        r[R_STATE + j] = x[j]
    r[R_ACC], r[R_ACC + 1], r[R_ACC + 2] = acc[0], acc[1], acc[2]
    r[R_STROKE], r[R_V_REL], r[R_DAMPER] = stroke, v_rel, fdamp
    r[R_SUSPENSION], r[R_TYRE] = fsus, ftyre
    r[R_CONTACT] = 1.0 if contact else 0.0
    r[R_SPOOL] = spool
    r[R_CURRENT], r[R_FORCE_CMD] = cur, force
    r[R_ENERGY] = e_res
    r[R_MEAS], r[R_MEAS + 1], r[R_MEAS + 2], r[R_MEAS + 3], r[R_MEAS + 4] = m0, m1, m2, m3, m4


def _spool(y):
    """The spool position the truth reports: y clipped to [0, 1]."""
    y = y if y > 0.0 else 0.0
    return y if y < 1.0 else 1.0


def _drop_tick(rows, k, s, noise, n, i_eff, u, cur, force, p, tab, mode, ks):
    """One tick of an offline drop (`offline.run_drop`) in one call: for k > 0, `_substeps` over
    tick k - 1 (n substeps, input held) and the command (cur, force) of tick k - 1 into row k - 1;
    then `_observe` and `_sense` at the state, row k of the trace written (its command: 0 until
    the next call) and the sensor reading returned. s: the run's state, x (9), then t,
    have_impact, impact time, impact speed, flags, the substep length, e0; noise: the drop's
    sensor noise, 5 a tick; ks: `_sense`'s channel constants. rows[k, R_T] is the tick's time."""
    if k > 0:
        _advance(s, n, i_eff, u, p, tab, mode)
        rows[k - 1, R_CURRENT] = cur
        rows[k - 1, R_FORCE_CMD] = force
    x = (s[0], s[1], s[2], s[3], s[4], s[5], s[6], s[7], s[8])
    (acc, stroke, v_rel, fdamp, _fv, _fa, _fes, _es, fsus, ftyre, contact,
     _kin, _grav, _spring, total) = _observe(x, i_eff, u, p, tab, mode)
    i = 5 * k
    v = _sense(acc[0], acc[1], acc[2], fdamp, stroke, noise[i], noise[i + 1], noise[i + 2],
               noise[i + 3], noise[i + 4], ks)
    _fill_row(rows[k], rows[k, R_T], x, acc, stroke, v_rel, fdamp, fsus, ftyre, contact,
              _spool(x[6]), 0.0, 0.0, total - s[15], v[0], v[1], v[2], v[3], v[4])
    return v


def _advance(s, n, i_eff, u, p, tab, mode):
    """n substeps of an offline drop's state `s` (as `_drop_tick`'s) in place, input (i_eff, u)
    held: a tick, or its part before a command that arrives within it takes over."""
    x = (s[0], s[1], s[2], s[3], s[4], s[5], s[6], s[7], s[8])
    x, t, imp_t, imp_v, f = _substeps(x, s[9], s[14], n, i_eff, u, p, tab, mode, s[10] != 0.0)
    for j in range(9):
        s[j] = x[j]
    s[9] = t
    if f & FLAG_IMPACT:
        s[10], s[11], s[12] = 1.0, imp_t, imp_v
    s[13] = float(int(s[13]) | f)


def _valve_cmd(i, enable, play, imax, half):
    """`valve.ServoValve.command`'s arithmetic: the commanded current i (mA; 0 unless enable) ->
    (the play operator's new state, the effective current for the coming tick)."""
    if not enable or not i - i == 0.0:
        i = 0.0  # a garbage command is a lost command: fail safe
    # min(max(i, 0.0), i_max) and max(play, 0.0) as the builtins pick (the first argument
    # unless the second is strictly beyond it), without their calls: this runs every tick
    i = 0.0 if 0.0 > i else i
    i = imax if imax < i else i
    if i > play + half:
        play = i - half
    elif i < play - half:
        play = i + half
    if i == 0.0:
        play = 0.0  # de-energised: the spring returns the spool fully open
    return play, (0.0 if 0.0 > play else play)


def _active_cmd(force, enable, fmax):
    """`valve.ActiveActuator.command`'s: the force asked (N) -> the force applied."""
    if not enable or not force - force == 0.0:
        return 0.0
    force = force if force >= -fmax else -fmax
    return force if force <= fmax else fmax


# ------------------------------------------------------------------ the force laws, once

def _damper(s, vr, p, mode):
    """Passive damper force at stroke s, v_rel vr: the linear rates or `_damper_nl`."""
    if mode & MODE_NONLINEAR:
        return _damper_nl(s, vr, p)
    return _position_term(p[P_CC] * vr if vr > 0.0 else p[P_CE] * vr, s, p)


def _position_term(f, s, p):
    """The damper's optional position term (both models): f * max(0, 1 + pos_gain s)."""
    pos_gain = p[P_POS_GAIN]
    if pos_gain != 0.0:
        m = 1.0 + pos_gain * s
        f *= m if m > 0.0 else 0.0
    return f


def _valve(y, vr, p):
    """Orifice law (docs/architecture.md): sign(v) Kv v^2 (1/A(y)^2 - 1/A_open^2), y clipped to
    [0, 1]; exactly 0 when the spool is open or v = 0 (the fail-safe leaves the damper alone)."""
    yc = 0.0 if y < 0.0 else (1.0 if y > 1.0 else y)
    if yc > 0.0 and vr != 0.0:
        a = p[P_A_OPEN] - yc * p[P_A_SPAN]
        return p[P_KV] * vr * (vr if vr > 0.0 else -vr) * (1.0 / (a * a) - p[P_INV_AO2])
    return 0.0


def _spool_target(i_eff, p):
    """Steady-state spool position for a current: dead band, linear, saturation."""
    if i_eff <= p[P_I_DB]:
        return 0.0
    yss = (i_eff - p[P_I_DB]) / p[P_I_SPAN]
    return yss if yss < 1.0 else 1.0


def _endstop(s, vr, p):
    """(force, penetration) of the end stop: stiff, damped, never pulls; (0, pen) outside it."""
    pen = s - p[P_SMAX]
    if pen <= 0.0:
        return 0.0, pen
    fes = p[P_KES] * pen + p[P_CES] * vr
    return (fes if fes > 0.0 else 0.0), pen


def _tyre(d, p, tab, mode):
    """Tyre force at deflection d (compression only): linear kp or the table (`_tire_nl`)."""
    if mode & MODE_NONLINEAR:
        return _tire_nl(d, p, tab)
    return p[P_KP] * d if d > 0.0 else 0.0


def _tyre_energy(d, p, tab, mode):
    if mode & MODE_NONLINEAR:
        return _tire_energy_nl(d, p, tab)
    return p[P_HKP] * d * d if d > 0.0 else 0.0


# ------------------------------------------------------------------ right-hand side, observation

def _observe(x, i_eff, u, p, tab, mode):
    """`models.System.observe`: (acc, stroke, v_rel, damper_force, valve_force, active_force,
    endstop_force, endstop, suspension_force, tyre_force, contact, kinetic, gravity, spring,
    total energy) at x, with the laws `_deriv` uses."""
    zq, zs, zn, vq, vs, vn, y, dy, ediss = x
    d = _deriv(x, i_eff, u, p, tab, mode)
    s, vr = zn - zs, vn - vs
    fd = _damper(s, vr, p, mode)
    fv = _valve(y, vr, p) if mode & MODE_SEMI else 0.0
    fa = u if mode & MODE_ACTIVE else 0.0
    fes, pen = _endstop(s, vr, p)
    pos = pen if pen > 0.0 else 0.0
    ft = _tyre(-zn, p, tab, mode)
    mq, ms, mns = p[P_MQ], p[P_MS], p[P_MNS]
    kin = 0.5 * (mq * vq * vq + ms * vs * vs + mns * vn * vn)
    grav = p[P_G] * (mq * zq + ms * zs + mns * zn)
    dq = zs - zq
    spring = (p[P_HKQ] * (dq * dq) + p[P_HKS] * s * s + _tyre_energy(-zn, p, tab, mode)
              + p[P_HKES] * pos * pos)
    return ((d[3], d[4], d[5]), s, vr, fd + fv + fa, fv, fa, fes, pen > 0.0,
            p[P_KS] * s + fd + fv + fa + fes, ft, zn < 0.0,
            kin, grav, spring, kin + grav + spring + ediss)


def _deriv(x, i_eff, u, p, tab, mode):
    """The 9 state derivatives at x (`models.System.deriv`; docs/physics.md). MODE_HELD: the
    hanging rig, only the spool (states 6, 7) moves."""
    zq, zs, zn, vq, vs, vn, y, dy, _ = x
    ddy = p[P_WN2] * (_spool_target(i_eff, p) - y) - p[P_ZW2] * dy if mode & MODE_SEMI else 0.0
    if mode & MODE_HELD:
        return (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, dy, ddy, 0.0)
    cq = p[P_CQ]
    dvq = vs - vq
    fq = p[P_KQ] * (zs - zq) + cq * dvq
    s = zn - zs
    vr = vn - vs
    fd = _damper(s, vr, p, mode)
    pdiss = fd * vr + cq * dvq * dvq
    fsus = p[P_KS] * s + fd
    if mode & MODE_SEMI:
        fv = _valve(y, vr, p)
        fsus += fv
        pdiss += fv * vr
    if mode & MODE_ACTIVE:
        fsus += u
        pdiss += u * vr
    fes, pen = _endstop(s, vr, p)
    if pen > 0.0:
        fsus += fes
        pdiss += (fes - p[P_KES] * pen) * vr
    g = p[P_G]
    return (vq, vs, vn,
            fq * p[P_INV_MQ] - g,
            (fsus - fq) * p[P_INV_MS] - g,
            (_tyre(-zn, p, tab, mode) - fsus) * p[P_INV_MNS] - g,
            dy, ddy, pdiss)


def _substeps(x, t, h, n, i_eff, u, p, tab, mode, have_impact):
    """n RK4 substeps of length h from state x (9-tuple) at t, input (i_eff, u) held.
    Returns (x, t, impact_time, impact_speed, flags): flags as FLAG_*; the impact is only looked
    for when have_impact is False (the first crossing of Zmns = 0 is interpolated). With
    MODE_HELD the mechanics stay where they are (their derivatives are 0) and only the spool
    moves: the hanging rig, the same loop."""
    a0, a1, a2, a3, a4, a5, a6, a7, a8 = x
    h2, h6 = 0.5 * h, h / 6.0
    smax = p[P_SMAX]
    imp_t = imp_v = 0.0
    flags = 0
    for _ in range(n):
        # Unrolled RK4 on plain floats: no per-stage comprehensions or arrays.
        p0, p1, p2, p3, p4, p5, p6, p7, p8 = _deriv(
            (a0, a1, a2, a3, a4, a5, a6, a7, a8), i_eff, u, p, tab, mode)
        q0, q1, q2, q3, q4, q5, q6, q7, q8 = _deriv(
            (a0 + h2 * p0, a1 + h2 * p1, a2 + h2 * p2, a3 + h2 * p3, a4 + h2 * p4,
             a5 + h2 * p5, a6 + h2 * p6, a7 + h2 * p7, a8 + h2 * p8),
            i_eff, u, p, tab, mode)
        r0, r1, r2, r3, r4, r5, r6, r7, r8 = _deriv(
            (a0 + h2 * q0, a1 + h2 * q1, a2 + h2 * q2, a3 + h2 * q3, a4 + h2 * q4,
             a5 + h2 * q5, a6 + h2 * q6, a7 + h2 * q7, a8 + h2 * q8),
            i_eff, u, p, tab, mode)
        s0, s1, s2, s3, s4, s5, s6, s7, s8 = _deriv(
            (a0 + h * r0, a1 + h * r1, a2 + h * r2, a3 + h * r3, a4 + h * r4,
             a5 + h * r5, a6 + h * r6, a7 + h * r7, a8 + h * r8),
            i_eff, u, p, tab, mode)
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
            if not have_impact:
                # Contact inside this substep: interpolate the crossing.
                w = zn_old / (zn_old - a2)
                imp_t = t + w * h
                imp_v = -(vn_old + w * (a5 - vn_old))
                have_impact = True
                flags |= FLAG_IMPACT
        elif a2 >= 0.0 > zn_old:
            flags |= FLAG_BOUNCED
        if a2 - a1 > smax:
            flags |= FLAG_ENDSTOP
        t += h
    return (a0, a1, a2, a3, a4, a5, a6, a7, a8), t, imp_t, imp_v, flags


# ------------------------------------------------------------------ the nonlinear laws

def _tire_nl(d, p, tab):
    """models.NonlinearDamperTyre.tire (tab: deflections, forces, energies at the nodes)."""
    if d <= 0.0:
        return 0.0
    xs, fs = tab[0], tab[1]
    last = len(xs) - 1
    if d >= xs[last]:
        return fs[last] + p[P_K_END] * (d - xs[last])
    i = _segment(xs, d)
    return fs[i] + (fs[i + 1] - fs[i]) * (d - xs[i]) / (xs[i + 1] - xs[i])


def _tire_energy_nl(d, p, tab):
    """models.NonlinearDamperTyre.tire_energy."""
    if d <= 0.0:
        return 0.0
    xs, fs, es = tab[0], tab[1], tab[2]
    last = len(xs) - 1
    if d >= xs[last]:
        x0 = xs[last]
        return es[last] + (fs[last] + 0.5 * p[P_K_END] * (d - x0)) * (d - x0)
    i = _segment(xs, d)
    return es[i] + 0.5 * (fs[i] + _tire_nl(d, p, tab)) * (d - xs[i])


def _segment(xs, d):
    """Bisection: the table segment holding d (xs[0] <= d < xs[-1])."""
    lo, hi = 0, len(xs) - 1
    while hi - lo > 1:
        mid = (lo + hi) >> 1
        if xs[mid] <= d:
            lo = mid
        else:
            hi = mid
    return lo


def _damper_nl(s, v, p):
    """models.NonlinearDamperTyre.damper."""
    if v > 0.0:
        a, cl, kh, abo = v, p[P_CL_C], p[P_KH_C], p[P_ABO_C]
    else:
        a, cl, kh, abo = -v, p[P_CL_E], p[P_KH_E], p[P_ABO_E]
    if a > abo:
        f = p[P_F_BO] + p[P_BO_SLOPE] * (a - abo)
    else:
        vk = p[P_V_KNEE]
        f = cl * a if a <= vk else cl * a + kh * (a * a - vk * vk)
    f = _position_term(f, s, p)
    if v < 0.0:
        f = -f
    if p[P_F_FRIC] > 0.0:
        f += p[P_F_FRIC] * math.tanh(v / p[P_V_FRIC])
    return f


def _sense(a0, a1, a2, fd, st, n0, n1, n2, n3, n4, k):
    """`sensors.SensorSuite.sample`'s arithmetic, each channel's `_Channel.read`: value + bias +
    sigma * noise, clipped to the range, quantised to the resolution. a0..a2: the kinematic
    accelerations (the accelerometers read a + g), fd the damper force, st the stroke, n0..n4 the
    sample's noise; k = (g, then lo, hi, sigma, q, bias of the accelerometers, the force, the
    stroke). round() rounds half to even in both paths (numba: llvm.rint)."""
    g, lo, hi, sg, q, b = k[0], k[1], k[2], k[3], k[4], k[5]
    v0 = a0 + g + b + sg * n0
    v1 = a1 + g + b + sg * n1
    v2 = a2 + g + b + sg * n2
    v0 = lo if v0 < lo else (hi if v0 > hi else v0)
    v1 = lo if v1 < lo else (hi if v1 > hi else v1)
    v2 = lo if v2 < lo else (hi if v2 > hi else v2)
    if q > 0.0:
        v0, v1, v2 = round(v0 / q) * q, round(v1 / q) * q, round(v2 / q) * q
    lo, hi, sg, q, b = k[6], k[7], k[8], k[9], k[10]
    v3 = fd + b + sg * n3
    v3 = lo if v3 < lo else (hi if v3 > hi else v3)
    if q > 0.0:
        v3 = round(v3 / q) * q
    lo, hi, sg, q, b = k[11], k[12], k[13], k[14], k[15]
    v4 = st + b + sg * n4
    v4 = lo if v4 < lo else (hi if v4 > hi else v4)
    if q > 0.0:
        v4 = round(v4 / q) * q
    return v0, v1, v2, v3, v4


_COMPILED = ("_segment", "_tire_nl", "_tire_energy_nl", "_position_term", "_damper_nl", "_damper",
             "_valve", "_spool_target", "_endstop", "_tyre", "_tyre_energy", "_deriv", "_observe",
             "_substeps", "_tick", "_ticks", "_sense", "_spool", "_fill_row", "_advance",
             "_drop_tick", "_valve_cmd", "_active_cmd")


# The functions a Plant calls, by the kernel's names: the Python ones (`kernel()` gives the
# compiled ones under the same names).
PURE = types.SimpleNamespace(tick=_tick, ticks=_ticks, substeps=_substeps, observe=_observe,
                             deriv=_deriv, sense=_sense, drop_tick=_drop_tick,
                             advance=_advance, valve_cmd=_valve_cmd, active_cmd=_active_cmd)


# The force laws: small, called 4 times a substep; numba inlines them into the right-hand side
# (as calls they cost the linear plant twice its time).
_INLINED = ("_position_term", "_damper", "_valve", "_spool_target", "_endstop", "_tyre",
            "_tyre_energy", "_spool")


def _sources_tag(files=(__file__, _trace.__file__)) -> str:
    """A hash of the files the compiled code is made of (this one and the trace layout)."""
    h = hashlib.sha256()
    for f in files:
        h.update(pathlib.Path(f).read_bytes())
    return h.hexdigest()[:16]


def _compile():
    try:
        import numba
    except ImportError:
        return None

    # The compiled functions resolve each other through `env`, a copy of this module's globals in
    # which the names above are bound to their compiled versions (numba reads a function's globals
    # when it types it, at its first call).
    env = dict(globals())
    tag = _sources_tag()

    def jit(name):
        fn = globals()[name]
        twin = types.FunctionType(fn.__code__, env, name, fn.__defaults__)
        twin.__qualname__, twin.__module__, twin.__doc__ = (f"{fn.__qualname__}_{tag}",
                                                            fn.__module__, fn.__doc__)
        opts = {"inline": "always"} if name in _INLINED else {}
        try:
            return numba.njit(cache=True, **opts)(twin)
        except RuntimeError:  # no writable cache location: compile in every process instead
            return numba.njit(**opts)(twin)

    for name in _COMPILED:
        env[name] = jit(name)
    k = types.SimpleNamespace(tick=env["_tick"], ticks=env["_ticks"], substeps=env["_substeps"],
                              observe=env["_observe"], deriv=env["_deriv"], sense=env["_sense"],
                              drop_tick=env["_drop_tick"], advance=env["_advance"],
                              valve_cmd=env["_valve_cmd"],
                              active_cmd=env["_active_cmd"])
    # Compile (or load from the cache) the per-tick loops now, never at the first real step: a
    # 1 ms tick. `ticks` (offline, `Plant.advance`) compiles or loads at its first call.
    p = np.zeros(N_PARAMS)
    p[P_INV_MQ] = p[P_INV_MS] = p[P_INV_MNS] = p[P_I_SPAN] = p[P_V_FRIC] = 1.0
    tab = np.array([[0.0, 1.0], [0.0, 1.0], [0.0, 0.5]])
    mode = MODE_NONLINEAR | MODE_SEMI
    k.tick((1.0,) * 9, 0.0, 1e-4, 1, 0.0, 0.0, p, tab, mode, False)
    k.substeps((1.0,) * 9, 0.0, 1e-4, 1, 0.0, 0.0, p, tab, mode | MODE_HELD, True)
    k.sense(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, np.ones(16))
    return k


def kernel():
    """The compiled functions (`.tick`, `.ticks`, `.substeps`, `.observe`, `.deriv`, `.sense`,
    `.drop_tick`: the module's functions of the same names), compiled / loaded on the first call;
    or None: pure Python."""
    global _kernel
    with _lock:
        if _kernel is None:
            disabled = os.environ.get("DROPBENCH_NO_NUMBA", "") not in ("", "0")
            _kernel = (None if disabled else _compile()) or False
    return _kernel or None
