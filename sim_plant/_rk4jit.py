"""The plant's right-hand side and RK4 substep loop, written once, compiled by numba.

One piece of code serves both paths: the plain-Python functions below are what `models.System.deriv`
and `stepper.Plant`'s pure-Python loop call, and `kernel()` compiles the very same functions
(`@njit(cache=True)`) for the default path. Why compiled: in Python the right-hand side costs
~0.5-1 us per call and RK4 calls it 4 times per substep, which kept the offline tools (gain sweeps,
the RK23 comparison of issue 8) well below their speed targets.

numba is a dependency, imported only by `kernel()` (the first `Plant` of a process), so processes
that never step do not pay its import. DROPBENCH_NO_NUMBA=1, or numba not importable: `kernel()`
returns None and the Plant runs these functions in Python (tests/test_rk4jit.py checks both agree).

The compiled copies get their own globals (`_compile`), so the module's functions stay plain Python
whichever path a Plant takes.
"""
from __future__ import annotations

import math
import os
import threading
import types

import numpy as np

# Parameter vector layout (`params(system)`); the functions read it by these indices.
_NAMES = ("g", "inv_mq", "inv_ms", "inv_mns", "kq", "cq", "ks", "smax", "kes", "ces",
          "Kv", "a_open", "a_span", "inv_ao2", "wn2", "zw2", "i_db", "i_span",
          "cc", "ce", "kp",
          "cl_c", "cl_e", "kh_c", "kh_e", "v_knee", "f_bo", "bo_slope", "f_fric", "v_fric",
          "pos_gain", "abo_c", "abo_e", "k_end",
          "mq", "ms", "mns", "hkq", "hks", "hkes", "hkp", "inv_ao2p", "two")
N_PARAMS = len(_NAMES)

MODE_NONLINEAR, MODE_SEMI, MODE_ACTIVE = 1, 2, 4   # bit flags of `mode`
FLAG_IMPACT, FLAG_BOUNCED, FLAG_ENDSTOP = 1, 2, 4  # bit flags of the loops' result

_kernel = None      # the compiled functions once built, False once known to be unavailable
_lock = threading.Lock()


def param_vector(values: dict) -> list:
    """The parameter vector (by `_NAMES`) of a mapping name -> value; absent names are 0."""
    return [float(values.get(k, 0.0)) for k in _NAMES]


def params(system, compiled: bool = True):
    """(params, tab, mode) of a `models.System`: tab = the nonlinear tyre table (deflections,
    forces, energies at its nodes); numpy arrays for the compiled functions, lists (faster to index
    in Python) for the pure-Python path."""
    from .models import LinearDamperTyre
    r, el = system.rig, system.el
    vp = r.valve
    a_open = vp.area_open_m2
    wn = 2.0 * math.pi * vp.bandwidth_hz
    v = dict(g=r.g, inv_mq=1.0 / r.mq, inv_ms=1.0 / r.ms, inv_mns=1.0 / r.mns, kq=r.kq, cq=r.cq,
             ks=r.ks, smax=r.stroke_max, kes=r.endstop_k, ces=r.endstop_c, Kv=vp.K,
             a_open=a_open, a_span=a_open - vp.area_min_m2, inv_ao2=1.0 / (a_open * a_open),
             wn2=wn * wn, zw2=2.0 * vp.damping * wn, i_db=vp.i_deadband_mA,
             i_span=vp.i_sat_mA - vp.i_deadband_mA,
             mq=r.mq, ms=r.ms, mns=r.mns, hkq=0.5 * r.kq, hks=0.5 * r.ks, hkes=0.5 * r.endstop_k,
             inv_ao2p=1.0 / a_open ** 2, two=2.0)
    mode = 0
    if isinstance(el, LinearDamperTyre):
        v.update(cc=el.c_comp, ce=el.c_ext, kp=el.kp, hkp=0.5 * el.kp, pos_gain=el.pos_gain)
        tab = [[0.0, 1.0], [0.0, 0.0], [0.0, 0.0]]
    else:
        mode |= MODE_NONLINEAR
        v.update(el.law_params())
        tab = [list(col) for col in el._tab]
    if system.actuator == "semi-active":
        mode |= MODE_SEMI
    elif system.actuator == "active":
        mode |= MODE_ACTIVE
    p = param_vector(v)
    if compiled:
        return np.array(p), np.array(tab), mode
    return p, tab, mode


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


def _drop_tick(rows, k, s, noise, n, i_eff, u, cur, force, p, tab, mode, ks):
    """One tick of an offline drop (`offline.run_drop`) in one call: for k > 0, `_substeps` over
    tick k - 1 (n substeps, input held) and the command (cur, force) of tick k - 1 into row k - 1;
    then `_observe` and `_sense` at the state, row k of the trace written (but its time and
    command) and the sensor reading returned. s: the run's state, x (9), then t, have_impact,
    impact time, impact speed, flags, the substep length, e0; noise: the drop's sensor noise, 5 a
    tick; ks: `_sense`'s channel constants. Row layout: `offline.TRACE_KEYS`."""
    x = (s[0], s[1], s[2], s[3], s[4], s[5], s[6], s[7], s[8])
    if k > 0:
        x, t, imp_t, imp_v, f = _substeps(x, s[9], s[14], n, i_eff, u, p, tab, mode, s[10] != 0.0)
        for j in range(9):
            s[j] = x[j]
        s[9] = t
        if f & FLAG_IMPACT:
            s[10], s[11], s[12] = 1.0, imp_t, imp_v
        s[13] = float(int(s[13]) | f)
        rows[k - 1, 17] = cur
        rows[k - 1, 18] = force
    (acc, stroke, v_rel, fdamp, _fv, _fa, _fes, _es, fsus, ftyre, contact,
     _kin, _grav, _spring, total) = _observe(x, i_eff, u, p, tab, mode)
    r = rows[k]
    for j in range(6):
        r[1 + j] = x[j]
    r[7], r[8], r[9] = acc
    r[10], r[11], r[12], r[13], r[14] = stroke, v_rel, fdamp, fsus, ftyre
    r[15] = 1.0 if contact else 0.0
    y = x[6]
    y = y if y > 0.0 else 0.0
    r[16] = y if y < 1.0 else 1.0
    r[19] = total - s[15]
    i = 5 * k
    v = _sense(acc[0], acc[1], acc[2], fdamp, stroke, noise[i], noise[i + 1], noise[i + 2],
               noise[i + 3], noise[i + 4], ks)
    for j in range(5):
        r[20 + j] = v[j]
    return v


def _observe(x, i_eff, u, p, tab, mode):
    """`models.System.observe`: (acc, stroke, v_rel, damper_force, valve_force, active_force,
    endstop_force, endstop, suspension_force, tyre_force, contact, kinetic, gravity, spring,
    total energy) at x; the forces as the element laws and `models.valve_force` compute them."""
    zq, zs, zn, vq, vs, vn, y, dy, ediss = x
    d = _deriv(x, i_eff, u, p, tab, mode)
    s, vr = zn - zs, vn - vs
    nonlin = (mode & MODE_NONLINEAR) != 0
    if nonlin:
        fd = _damper_nl(s, vr, p)
    else:
        fd = _damper_lin(s, vr, p)
    fv = 0.0
    if (mode & MODE_SEMI) and vr != 0.0:
        yc = y if y > 0.0 else 0.0
        yc = yc if yc < 1.0 else 1.0
        a = p[11] - yc * p[12]
        fv = math.copysign(p[10] * vr * vr * (1.0 / (a * a) - p[41]), vr)
    fa = u if mode & MODE_ACTIVE else 0.0
    pen = s - p[7]
    if pen > 0.0:
        fes = p[8] * pen + p[9] * vr
        fes = fes if fes > 0.0 else 0.0
        pos = pen
    else:
        fes = pos = 0.0
    dt = -zn
    if nonlin:
        ft = _tire_nl(dt, p, tab)
        et = _tire_energy_nl(dt, p, tab)
    else:
        ft = p[20] * dt if dt > 0.0 else 0.0
        et = p[40] * dt * dt if dt > 0.0 else 0.0
    mq, ms, mns = p[34], p[35], p[36]
    kin = 0.5 * (mq * vq * vq + ms * vs * vs + mns * vn * vn)
    grav = p[0] * (mq * zq + ms * zs + mns * zn)
    # ** with the exponent read at run time: the C library's pow, as CPython's float ** computes
    # it (numba would turn a literal 2 into a product, which differs in the last bit at times).
    spring = p[37] * (zs - zq) ** p[42] + p[38] * s * s + et + p[39] * pos * pos
    return ((d[3], d[4], d[5]), s, vr, fd + fv + fa, fv, fa, fes, pen > 0.0,
            p[6] * s + fd + fv + fa + fes, ft, zn < 0.0,
            kin, grav, spring, kin + grav + spring + ediss)


def _substeps(x, t, h, n, i_eff, u, p, tab, mode, have_impact):
    """n RK4 substeps of length h from state x (9-tuple) at t, input (i_eff, u) held.
    Returns (x, t, impact_time, impact_speed, flags): flags as FLAG_*; the impact is only looked
    for when have_impact is False (the first crossing of Zmns = 0 is interpolated)."""
    a0, a1, a2, a3, a4, a5, a6, a7, a8 = x
    h2, h6 = 0.5 * h, h / 6.0
    smax = p[7]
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


def _held(x, h, n, i_eff, u, p, tab, mode):
    """n RK4 substeps of the hanging rig: mechanics frozen, only the spool (states 6, 7) moves."""
    a0, a1, a2, a3, a4, a5, y, dy, a8 = x
    for _ in range(n):
        k1 = _deriv((a0, a1, a2, a3, a4, a5, y, dy, a8), i_eff, u, p, tab, mode)
        k2 = _deriv((a0, a1, a2, a3, a4, a5, y + 0.5 * h * k1[6], dy + 0.5 * h * k1[7], a8),
                    i_eff, u, p, tab, mode)
        k3 = _deriv((a0, a1, a2, a3, a4, a5, y + 0.5 * h * k2[6], dy + 0.5 * h * k2[7], a8),
                    i_eff, u, p, tab, mode)
        k4 = _deriv((a0, a1, a2, a3, a4, a5, y + h * k3[6], dy + h * k3[7], a8),
                    i_eff, u, p, tab, mode)
        y, dy = (y + h / 6.0 * (k1[6] + 2.0 * (k2[6] + k3[6]) + k4[6]),
                 dy + h / 6.0 * (k1[7] + 2.0 * (k2[7] + k3[7]) + k4[7]))
    return (a0, a1, a2, a3, a4, a5, y, dy, a8)


def _deriv(x, i_eff, u, p, tab, mode):
    """The 9 state derivatives at x (`models.System.deriv`; docs/physics.md)."""
    zq, zs, zn, vq, vs, vn, y, dy, _ = x
    g, inv_mq, inv_ms, inv_mns, kq, cq, ks = p[0], p[1], p[2], p[3], p[4], p[5], p[6]
    dq = zs - zq
    dvq = vs - vq
    fq = kq * dq + cq * dvq
    s = zn - zs
    vr = vn - vs
    nonlin = (mode & MODE_NONLINEAR) != 0
    if nonlin:
        fd = _damper_nl(s, vr, p)
    else:
        fd = _damper_lin(s, vr, p)
    pdiss = fd * vr + cq * dvq * dvq
    fsus = ks * s + fd
    if mode & MODE_SEMI:
        yc = 0.0 if y < 0.0 else (1.0 if y > 1.0 else y)
        if yc > 0.0 and vr != 0.0:
            a = p[11] - yc * p[12]
            fv = p[10] * vr * (vr if vr > 0.0 else -vr) * (1.0 / (a * a) - p[13])
            fsus += fv
            pdiss += fv * vr
        if i_eff <= p[16]:
            yss = 0.0
        else:
            yss = (i_eff - p[16]) / p[17]
            if yss > 1.0:
                yss = 1.0
        ddy = p[14] * (yss - y) - p[15] * dy
    else:
        ddy = 0.0
    if mode & MODE_ACTIVE:
        fsus += u
        pdiss += u * vr
    pen = s - p[7]
    if pen > 0.0:
        kes = p[8]
        fes = kes * pen + p[9] * vr
        if fes < 0.0:
            fes = 0.0  # a contact force never pulls
        fsus += fes
        pdiss += (fes - kes * pen) * vr
    if nonlin:
        ft = _tire_nl(-zn, p, tab)
    else:
        ft = -p[20] * zn if zn < 0.0 else 0.0
    return (vq, vs, vn,
            fq * inv_mq - g,
            (fsus - fq) * inv_ms - g,
            (ft - fsus) * inv_mns - g,
            dy, ddy, pdiss)


def _tire_nl(d, p, tab):
    """models.NonlinearDamperTyre.tire (tab: deflections, forces, energies at the nodes)."""
    if d <= 0.0:
        return 0.0
    xs, fs = tab[0], tab[1]
    last = len(xs) - 1
    if d >= xs[last]:
        return fs[last] + p[33] * (d - xs[last])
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
        return es[last] + (fs[last] + 0.5 * p[33] * (d - x0)) * (d - x0)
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


def _damper_lin(s, v, p):
    """models.LinearDamperTyre.damper: c v per direction, times max(0, 1 + pos_gain s)."""
    f = p[18] * v if v > 0.0 else p[19] * v
    if p[30] != 0.0:
        m = 1.0 + p[30] * s
        f *= m if m > 0.0 else 0.0
    return f


def _damper_nl(s, v, p):
    """models.NonlinearDamperTyre.damper."""
    if v > 0.0:
        a, cl, kh, abo = v, p[21], p[23], p[31]
    else:
        a, cl, kh, abo = -v, p[22], p[24], p[32]
    if a > abo:
        f = p[26] + p[27] * (a - abo)
    else:
        vk = p[25]
        f = cl * a if a <= vk else cl * a + kh * (a * a - vk * vk)
    pos_gain = p[30]
    if pos_gain != 0.0:
        m = 1.0 + pos_gain * s
        f *= m if m > 0.0 else 0.0
    if v < 0.0:
        f = -f
    if p[28] > 0.0:
        f += p[28] * math.tanh(v / p[29])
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


_COMPILED = ("_segment", "_tire_nl", "_tire_energy_nl", "_damper_lin", "_damper_nl", "_deriv",
             "_observe", "_held", "_substeps", "_tick", "_ticks", "_sense", "_drop_tick")


def _compile():
    try:
        import numba
    except ImportError:
        return None

    # The compiled functions resolve each other through `env`, a copy of this module's globals in
    # which the names above are bound to their compiled versions (numba reads a function's globals
    # when it types it, at its first call).
    env = dict(globals())

    def jit(name):
        fn = globals()[name]
        twin = types.FunctionType(fn.__code__, env, name, fn.__defaults__)
        twin.__qualname__, twin.__module__, twin.__doc__ = fn.__qualname__, fn.__module__, fn.__doc__
        try:
            return numba.njit(cache=True)(twin)
        except RuntimeError:  # no writable cache location: compile in every process instead
            return numba.njit(twin)

    for name in _COMPILED:
        env[name] = jit(name)
    k = types.SimpleNamespace(tick=env["_tick"], ticks=env["_ticks"], held=env["_held"],
                              observe=env["_observe"], deriv=env["_deriv"], sense=env["_sense"],
                              drop_tick=env["_drop_tick"])
    # Compile (or load from the cache) the per-tick loops now, never at the first real step: a
    # 1 ms tick. `ticks` (offline, `Plant.advance`) compiles or loads at its first call.
    p = np.zeros(N_PARAMS)
    p[1] = p[2] = p[3] = p[17] = p[29] = p[42] = 1.0
    tab = np.array([[0.0, 1.0], [0.0, 1.0], [0.0, 0.5]])
    mode = MODE_NONLINEAR | MODE_SEMI
    k.tick((1.0,) * 9, 0.0, 1e-4, 1, 0.0, 0.0, p, tab, mode, False)
    k.held((1.0,) * 9, 1e-4, 1, 0.0, 0.0, p, tab, mode)
    k.sense(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, np.ones(16))
    return k


def kernel():
    """The compiled functions (`.tick`, `.ticks`, `.held`, `.observe`, `.deriv`, `.sense`: the module's
    functions of the same names), compiled / loaded on the first call; or None: pure Python."""
    global _kernel
    with _lock:
        if _kernel is None:
            disabled = os.environ.get("DROPBENCH_NO_NUMBA", "") not in ("", "0")
            _kernel = (None if disabled else _compile()) or False
    return _kernel or None
