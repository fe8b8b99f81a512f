"""One control tick of a stack: sanitise the sample, estimate, detect the impact, the law's force
in its window, the actuator's constraint and the valve inverse, as plain functions on the
stack's two float vectors (`S_*` state slots, `P_*` parameters), with the components' blocks at
fixed offsets (`SO_*`, `PO_*`) and the valve table's arrays.

`registry.ControlStack` builds the vectors and calls `stack_tick` every tick: the numba-compiled
copy of these very functions (controller/compiled.py) where numba is importable, else this
module's. Deterministic: plain float arithmetic in a fixed order, no clocks, no randomness.
"""
from __future__ import annotations

import math

from .estimator import (E_AQ, E_AS, E_BIAS_N, E_R, E_SIZE, E_STROKE0, E_W, EP_SIZE, est_step,
                        est_x)
from .impact import (D_DETECTED, D_FALLBACK, D_SIZE, D_T_CONTACT, D_T_IMPACT, DP_SIZE,
                     impact_step)
from .pid import PP_SIZE, PS_SIZE, pid_start, pid_step
from .semi_active import clip_active, clip_semi, semi_bounds
from .smc import SP_SIZE, SS_S, SS_STARTED, SS_SIZE, SS_TS, SS_X2D, smc_start, smc_step
from .types import MODE_ACTIVE, MODE_SEMI
from .valve_inverse import (SH_SIZE, SHP_SIZE, VP_SIZE, shaper_reset, shaper_step,
                            valve_current_for, valve_f_closed, valve_force)

LAW_PASSIVE, LAW_PID_MS, LAW_PID_MQ, LAW_SMC = 0.0, 1.0, 2.0, 3.0

# The stack's own state slots, then its components' blocks.
# The first slots are the stack's internals (`ControlStack.internals`), in its keys' order.
INTERNAL_KEYS = ("t", "released", "implausible", "impact", "impact_time", "impact_fallback",
                 "window", "x1", "x2", "x3", "x4", "x5", "x6", "stroke_hat", "v_rel_hat", "u_law",
                 "target_force", "clipped_force", "current", "reachable", "x2d", "s")
(S_T, S_RELEASED, S_IMPLAUSIBLE, S_IMPACT, S_IMPACT_TIME, S_IMPACT_FALLBACK, S_WINDOW,
 S_X1, S_X2, S_X3, S_X4, S_X5, S_X6, S_STROKE, S_V_REL, S_U_LAW, S_TARGET, S_CLIPPED, S_CURRENT,
 S_REACHABLE, S_X2D, S_SURFACE, S_LVDT_LOST, S_RELIEF_MAX, S_LAW_WINDOW, S_SMC_TAU0) = range(26)
# (t, x2, x5, a_ms) at the last sample, the one before, and the SMC's anchor (t nan until found)
S_H1 = S_SMC_TAU0 + 1
S_H2 = S_H1 + 4
S_ANCHOR = S_H2 + 4
S_IDEAL = S_ANCHOR + 4
N_INTERNALS = len(INTERNAL_KEYS)
if N_INTERNALS != S_SURFACE + 1:
    raise AssertionError("controller.tick: INTERNAL_KEYS and the S_* slots are one layout")
N_IDEAL = 8  # the ideal state (--ideal-state): x1..x6, stroke, v_rel
SO_EST = S_IDEAL + N_IDEAL
SO_DET = SO_EST + E_SIZE
SO_PID = SO_DET + D_SIZE
SO_SMC = SO_PID + PS_SIZE
SO_SH = SO_SMC + SS_SIZE
S_SIZE = SO_SH + SH_SIZE

(P_SEMI, P_LAW, P_DEGRADES, P_FMAX, P_F_SUSP_MIN, P_RELIEF_FRACTION, P_STROKE_GUARD, P_M_UP,
 P_CSC, P_CSE, P_KS, P_DC, P_DE, P_PRESET_V, P_STROKE_LIM, P_SETPOINT, P_WINDOW0, P_FADE,
 P_END_AT_REST, P_SMC_AT_CONTACT, P_ANCHOR_DELAY) = range(21)
PO_EST = 21
PO_DET = PO_EST + EP_SIZE
PO_PID = PO_DET + DP_SIZE
PO_SMC = PO_PID + PP_SIZE
PO_VALVE = PO_SMC + SP_SIZE
PO_SH = PO_VALVE + VP_SIZE
P_SIZE = PO_SH + SHP_SIZE

# Plausibility limits of a sample: far beyond any sensor range of the rig, so only faults hit them.
ACC_MAX = 1.0e4        # m/s^2 (about 1000 g)
FORCE_MAX = 1.0e6      # N
DT_MAX = 1.0           # s: a control period longer than this is a clock fault


FAILSAFE_OUT = (True, 0.0, 0.0, 0, 0.0, True)  # stack_tick's result for the fail-safe command


def _failsafe(s, p):
    if p[P_SEMI] != 0.0:
        shaper_reset(s, SO_SH)  # the valve de-energises: its hysteresis state restarts from 0
    return FAILSAFE_OUT


def stack_tick(s, p, tc, sp, tf, t, aq, as_, an, force, stroke, valid, lvdt_ok, dt, ideal):
    """One control tick on a sample -> (failsafe, current_mA, force_N, mode, target_force_N,
    reachable): failsafe True means the fail-safe command. `ideal`: the state in the S_IDEAL
    slots replaces the estimate (--ideal-state)."""
    s[S_T] = t
    if s[S_RELEASED] == 0.0:
        return FAILSAFE_OUT
    if not 0.0 < dt <= DT_MAX:
        s[S_IMPLAUSIBLE] += 1.0
        return _failsafe(s, p)  # a clock fault: do not integrate over it
    # the sample as this tick may use it: without the LVDT once it is lost, invalid when
    # physically impossible
    if not lvdt_ok or s[S_LVDT_LOST] != 0.0:
        if p[P_DEGRADES] == 0.0:
            valid = False
        else:
            s[S_LVDT_LOST] = 1.0
            stroke = math.nan
    sl = p[P_STROKE_LIM]
    if valid and not (-ACC_MAX <= aq <= ACC_MAX and -ACC_MAX <= as_ <= ACC_MAX
                      and -ACC_MAX <= an <= ACC_MAX
                      and (-sl <= stroke <= sl or s[S_LVDT_LOST] != 0.0)
                      and -FORCE_MAX <= force <= FORCE_MAX):
        # physically impossible (or NaN): a sensor fault, handled like an invalid sample
        s[S_IMPLAUSIBLE] += 1.0
        valid = False
    _estimate(s, p, t, aq, as_, an, stroke, valid, dt, ideal)
    if not valid:
        s[S_WINDOW] = 0.0
        return _failsafe(s, p)  # no trustworthy sample this tick: the passive damper alone
    v = s[S_V_REL]
    if p[P_SEMI] != 0.0:
        d_nom = (p[P_DC] if v > 0.0 else p[P_DE]) * v
        fcl = valve_f_closed(p, PO_VALVE, tc, sp, tf, v)
        lo, hi = semi_bounds(v, fcl)  # the valve force range at v, less d_nom: the law's
        u = _law_force(s, p, t, dt, lo - d_nom, hi - d_nom)
        out = _semi_command(s, p, tc, sp, tf, u, v, d_nom, fcl, dt)
    else:
        fmax = p[P_FMAX]
        u = _law_force(s, p, t, dt, _active_lo(s, p, v), fmax)
        if p[P_LAW] == LAW_PASSIVE:
            out = FAILSAFE_OUT
        else:
            f, ok = clip_active(u, fmax)
            out = (False, 0.0, f, MODE_ACTIVE, u, ok)
    s[S_TARGET], s[S_CLIPPED], s[S_CURRENT] = out[4], out[2], out[1]
    s[S_REACHABLE] = 1.0 if out[5] else 0.0
    s[S_X2D], s[S_SURFACE] = s[SO_SMC + SS_X2D], s[SO_SMC + SS_S]  # SMC's (0 for the others)
    return out


def _estimate(s, p, t, aq, as_, an, stroke, valid, dt, ideal):
    """The state estimate (or the ideal state), the SMC's anchor, and impact detection: the law
    starts at the impact."""
    est_step(s, SO_EST, p, PO_EST, valid, aq, as_, an, stroke, dt)
    if ideal:
        for j in range(N_IDEAL):
            s[S_X1 + j] = s[S_IDEAL + j]
    else:
        x1, x2, x3, x4, x5, x6 = est_x(s, SO_EST)
        s[S_X1], s[S_X2], s[S_X3], s[S_X4], s[S_X5], s[S_X6] = x1, x2, x3, x4, x5, x6
        s[S_STROKE], s[S_V_REL] = s[SO_EST + E_R], s[SO_EST + E_W]
    before = s[SO_DET + D_DETECTED] == 0.0
    hit = before and impact_step(s, SO_DET, p, PO_DET, t, stroke - s[SO_EST + E_STROKE0],
                                 an - s[SO_EST + E_BIAS_N], valid, s[S_LVDT_LOST] == 0.0)
    if valid and p[P_SMC_AT_CONTACT] != 0.0 and (before or s[S_ANCHOR] != s[S_ANCHOR]):
        _anchor_step(s, p, t)
    if hit:
        x5 = s[S_X5]
        v_imp = -x5 if x5 < 0.0 else 0.0
        s[S_RELIEF_MAX] = p[P_RELIEF_FRACTION] * p[P_CSC] * v_imp
        _law_start(s, p)
        s[S_IMPACT] = 1.0
        s[S_IMPACT_TIME] = s[SO_DET + D_T_IMPACT]
        s[S_IMPACT_FALLBACK] = s[SO_DET + D_FALLBACK]


def _anchor_step(s, p, t):
    """ms's state (t, x2, x5, a_ms) at the contact + anchor_delay_s into S_ANCHOR, interpolated
    between the samples around it once the contact is known (at its second sample: the instant is
    up to two samples back, so the last two are kept); cleared with the contact."""
    x2, x5, a = s[S_X2], s[S_X5], s[SO_EST + E_AS]
    tc = s[SO_DET + D_T_CONTACT]
    if tc != tc:
        s[S_ANCHOR] = math.nan  # no contact (or one the detector cleared): no anchor from it
    elif s[S_ANCHOR] != s[S_ANCHOR] and t >= tc + p[P_ANCHOR_DELAY]:
        ta = tc + p[P_ANCHOR_DELAY]
        h = S_H1 if ta >= s[S_H1] else S_H2  # the older sample of the pair around ta
        t0, z0, v0, a0 = s[h], s[h + 1], s[h + 2], s[h + 3]
        if h == S_H1:
            t1, z1, v1, a1 = t, x2, x5, a
        else:
            t1, z1, v1, a1 = s[S_H1], s[S_H1 + 1], s[S_H1 + 2], s[S_H1 + 3]
        w = (ta - t0) / (t1 - t0) if t1 > t0 else 1.0
        w = 0.0 if w < 0.0 else (1.0 if w > 1.0 else w)
        s[S_ANCHOR + 1] = z0 + w * (z1 - z0)
        s[S_ANCHOR + 2] = v0 + w * (v1 - v0)
        s[S_ANCHOR + 3] = a0 + w * (a1 - a0)
        s[S_ANCHOR] = ta
    s[S_H2], s[S_H2 + 1], s[S_H2 + 2], s[S_H2 + 3] = s[S_H1], s[S_H1 + 1], s[S_H1 + 2], s[S_H1 + 3]
    s[S_H1], s[S_H1 + 1], s[S_H1 + 2], s[S_H1 + 3] = t, x2, x5, a


def _pid_error(s, p):
    """PID on the kinematic acceleration of ms or mq (tare-corrected accelerometer)."""
    a = s[SO_EST + E_AS] if p[P_LAW] == LAW_PID_MS else s[SO_EST + E_AQ]
    return p[P_SETPOINT] - a


def _law_start(s, p):
    law = p[P_LAW]
    if law == LAW_PID_MS or law == LAW_PID_MQ:
        pid_start(s, SO_PID, p, PO_PID, _pid_error(s, p), 0.0)
    elif law == LAW_SMC:
        _smc_start(s, p)


def _smc_start(s, p):
    """The SMC's trajectory from ms's state at the detection, or (`anchor: contact`) at a fixed
    time after the tyre's contact: the detection's sample is moved by one by the LVDT's noise,
    and the first peak with it. Until that time comes the law waits (0: the passive damper)."""
    ta = s[S_ANCHOR]
    if (p[P_SMC_AT_CONTACT] != 0.0 and s[SO_DET + D_T_CONTACT] == s[SO_DET + D_T_CONTACT]
            and s[SO_DET + D_FALLBACK] == 0.0):
        if ta != ta:
            return
        smc_start(s, SO_SMC, p, PO_SMC, s[S_ANCHOR + 1], s[S_ANCHOR + 2], s[S_ANCHOR + 3])
        s[S_SMC_TAU0] = s[SO_DET + D_T_IMPACT] - ta
    else:
        smc_start(s, SO_SMC, p, PO_SMC, s[S_X2], s[S_X5], s[SO_EST + E_AS])
        s[S_SMC_TAU0] = 0.0
    if p[P_END_AT_REST] != 0.0:
        # ms at rest on x2d: holding it there would fight the compressed spring by pulling
        # ms down and the wheel up (a hop); the passive damper takes over instead
        ts = s[SO_SMC + SS_TS] - s[S_SMC_TAU0]
        w0 = p[P_WINDOW0]
        s[S_LAW_WINDOW] = w0 if w0 <= ts else ts


def _law(s, p, tau, dt, lo, hi):
    law = p[P_LAW]
    if law == LAW_SMC:
        if s[SO_SMC + SS_STARTED] == 0.0:
            _smc_start(s, p)
            if s[SO_SMC + SS_STARTED] == 0.0:
                return 0.0
        return smc_step(s, SO_SMC, p, PO_SMC, tau + s[S_SMC_TAU0], s[S_X1], s[S_X2], s[S_X4],
                        s[S_X5], s[S_STROKE], s[S_V_REL], lo, hi)
    if law == LAW_PASSIVE:
        return 0.0
    return pid_step(s, SO_PID, p, PO_PID, _pid_error(s, p), dt, lo, hi)


def _law_force(s, p, t, dt, lo, hi):
    """u: the law's force in its window after the impact, faded out after it, else 0."""
    u = 0.0
    active = False
    if s[SO_DET + D_DETECTED] != 0.0:
        tau = t - s[SO_DET + D_T_IMPACT]
        win = s[S_LAW_WINDOW]
        fade = p[P_FADE]
        if tau <= win:
            active = True
            u = _law(s, p, tau, dt, lo, hi)
        elif tau < win + fade:
            # hand over to passive gradually: a force step would kick mq and the rebound
            active = True
            u = _law(s, p, tau, dt, lo, hi) * (1.0 - (tau - win) / fade)
    s[S_WINDOW] = 1.0 if active else 0.0
    s[S_U_LAW] = u
    return u


def _active_lo(s, p, v):
    """The least force the active actuator may give this tick (the most is force_max)."""
    fmax = p[P_FMAX]
    lo, hi = -fmax, fmax
    stroke = s[S_STROKE]
    # the suspension as a whole (passive + u) never pushes ms up by less than
    # f_susp_min (0: it never pulls ms down / the wheel up)
    f_pass = p[P_KS] * stroke + (p[P_CSC] if v > 0.0 else p[P_CSE]) * v
    floor = p[P_F_SUSP_MIN] - f_pass
    if floor > lo:
        lo = floor if floor < hi else hi
    # relief bounded by a fraction of the nominal damper force at the impact speed:
    # at low drops the full force_max would unload the wheel and make it hop
    rm = s[S_RELIEF_MAX]
    if -rm > lo:
        lo = -rm if -rm < hi else hi
    guard = p[P_STROKE_GUARD]
    if v > 0.0 and guard > 0.0:
        # stroke guard: at least the force that stops ms + mq (relative to mns) before
        # stroke_guard at a constant deceleration, whatever the law wants
        rem = guard - stroke
        need = p[P_M_UP] * v * v / (2.0 * (rem if rem > 1e-3 else 1e-3)) - f_pass
        if need > lo:
            lo = need if need < hi else hi
    return lo


def _semi_command(s, p, tc, sp, tf, u, v, d_nom, fcl, dt):
    """The valve current: the preset before the impact, else the one for u + d_nom."""
    if s[SO_DET + D_DETECTED] == 0.0:
        # Before impact v_rel is noise around 0, where the orifice inverse would chase it to
        # full closure and back; hold the spool where it emulates the nominal damper at the
        # expected closing speed instead, so it is in place at the first contact.
        vp = p[P_PRESET_V]
        fv = p[P_DC] * vp
        i_want, ok2 = valve_current_for(p, PO_VALVE, tc, sp, tf, fv, vp)
        i = shaper_step(s, SO_SH, p, PO_SH, i_want, dt)
        # force_N: what that current gives at the measured v_rel (~0 in free fall)
        return False, i, valve_force(p, PO_VALVE, tc, sp, tf, i, v), MODE_SEMI, fv, ok2
    fv, ok = clip_semi(u + d_nom, v, fcl)
    i_want, ok2 = valve_current_for(p, PO_VALVE, tc, sp, tf, fv, v)
    i = shaper_step(s, SO_SH, p, PO_SH, i_want, dt)
    return False, i, fv, MODE_SEMI, u + d_nom, ok and ok2
