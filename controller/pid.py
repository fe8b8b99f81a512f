"""The paper's PID, eq. 8:  H(p) = U/E = Kp (1 + 1/(Ti p) + Td p / (a Td p + 1)).

Discretisation: Tustin (bilinear, p -> (2/T)(z-1)/(z+1)) applied term by term, which is exactly
the Tustin transform of H since the transform is linear:

    I[k] = I[k-1] + Kp T/(2 Ti) (e[k] + e[k-1])
    D[k] = beta D[k-1] + Kp 2 Td/(2 a Td + T) (e[k] - e[k-1]),  beta = (2 a Td - T)/(2 a Td + T)
    u[k] = Kp e[k] + I[k] + D[k]

(tests/controller/test_controller_pid.py checks this against scipy.signal.cont2discrete(..., "bilinear")).
Ti = inf removes the integral, Td = 0 the derivative; a > 0 is required when Td > 0 (a = 0 is an
ideal differentiator whose Tustin image rings at Nyquist).

Anti-windup by conditional integration: when the output saturates, the integral step that would
push it further into the limit is not taken.
The limits may change every step (`lo`, `hi`: the semi-active constraint moves with v_rel).

Bumpless start: `start(e0, u0)` sets e[k-1] = e0 (no derivative kick) and the integral so that the
first output equals u0 (the force the passive system was producing: 0 extra force).

The arithmetic is `pid_*` on a state block (`PS_*` slots at offset `so`) and a parameter block
(`PP_*` at `po`): `PID` runs it on its own vectors, the control stack on its own, compiled.
"""
from __future__ import annotations

import math

(PS_INTEG, PS_DERIV, PS_E_PREV, PS_U, PS_STARTED, PS_T, PS_CI, PS_BETA, PS_CD) = range(9)
PS_SIZE = 9
PP_KP, PP_TI, PP_TD, PP_A, PP_U_MIN, PP_U_MAX = range(6)
PP_SIZE = 6


def pid_params(p, po: int, kp: float, ti: float, td: float, a: float, u_min: float,
               u_max: float) -> None:
    if not (math.isfinite(kp)):
        raise ValueError(f"pid.kp: must be finite, got {kp!r}")
    if not ti > 0:
        raise ValueError(f"pid.ti: must be > 0 (inf: no integral), got {ti!r}")
    if not (td >= 0 and math.isfinite(td)):
        raise ValueError(f"pid.td: must be finite and >= 0, got {td!r}")
    if td > 0 and not (a > 0 and math.isfinite(a)):
        raise ValueError(f"pid.a: must be > 0 with a derivative (td > 0), got {a!r}")
    if not u_min <= u_max:
        raise ValueError(f"pid: u_min {u_min!r} > u_max {u_max!r}")
    p[po + PP_KP], p[po + PP_TI], p[po + PP_TD] = float(kp), float(ti), float(td)
    p[po + PP_A], p[po + PP_U_MIN], p[po + PP_U_MAX] = float(a), float(u_min), float(u_max)


def pid_reset(s, so: int) -> None:
    """The states to zero; the coefficients are recomputed at the next step."""
    for k in range(PS_SIZE):
        s[so + k] = 0.0
    s[so + PS_T] = -1.0


def _pid_coeffs(s, so, p, po, T):
    s[so + PS_T] = T
    kp, ti, td = p[po + PP_KP], p[po + PP_TI], p[po + PP_TD]
    s[so + PS_CI] = 0.0 if math.isinf(ti) else kp * T / (2.0 * ti)
    if td > 0.0:
        den = 2.0 * p[po + PP_A] * td + T
        s[so + PS_BETA] = (2.0 * p[po + PP_A] * td - T) / den
        s[so + PS_CD] = kp * 2.0 * td / den
    else:
        s[so + PS_BETA] = 0.0
        s[so + PS_CD] = 0.0


def pid_start(s, so, p, po, e0, u0):
    """Bumpless start: first output u0 for error e0, no derivative kick."""
    s[so + PS_E_PREV] = e0
    s[so + PS_DERIV] = 0.0
    s[so + PS_INTEG] = 0.0 if math.isinf(p[po + PP_TI]) else u0 - p[po + PP_KP] * e0
    s[so + PS_U] = u0
    s[so + PS_STARTED] = 1.0


def pid_step(s, so, p, po, e, T, lo, hi):
    """One sample of error e after a period T > 0 (s) -> output within
    [max(lo, u_min), min(hi, u_max)]."""
    if T != s[so + PS_T]:
        _pid_coeffs(s, so, p, po, T)
    if s[so + PS_STARTED] == 0.0:
        pid_start(s, so, p, po, e, 0.0)
    u_min, u_max = p[po + PP_U_MIN], p[po + PP_U_MAX]
    lo = u_min if lo < u_min else lo
    hi = u_max if hi > u_max else hi
    if lo > hi:
        lo = hi = 0.5 * (lo + hi)
    e_prev, integ0 = s[so + PS_E_PREV], s[so + PS_INTEG]
    de = s[so + PS_CI] * (e + e_prev)
    deriv = s[so + PS_BETA] * s[so + PS_DERIV] + s[so + PS_CD] * (e - e_prev)
    s[so + PS_DERIV] = deriv
    s[so + PS_E_PREV] = e
    pd = p[po + PP_KP] * e + deriv
    integ = integ0 + de
    u = pd + integ
    if u > hi:
        if de > 0.0:
            integ = integ0  # do not wind further into the upper limit
        u = hi
    elif u < lo:
        if de < 0.0:
            integ = integ0
        u = lo
    if u != u or integ - integ != 0.0 or deriv - deriv != 0.0:
        # overflow from absurd (finite) inputs: restart the states rather than emit NaN
        integ = 0.0
        s[so + PS_DERIV] = 0.0
        u = 0.0 if lo <= 0.0 <= hi else (lo if lo > 0.0 else hi)
    s[so + PS_INTEG] = integ
    s[so + PS_U] = u
    return u


class PID:
    """The PID on its own state and parameter vectors (`pid_*` above)."""

    __slots__ = ("s", "p")

    def __init__(self, kp: float, ti: float = math.inf, td: float = 0.0, a: float = 0.1,
                 u_min: float = -math.inf, u_max: float = math.inf):
        self.p = [0.0] * PP_SIZE
        pid_params(self.p, 0, kp, ti, td, a, u_min, u_max)
        self.s = [0.0] * PS_SIZE
        self.reset()

    def reset(self) -> None:
        pid_reset(self.s, 0)

    def start(self, e0: float, u0: float = 0.0) -> None:
        pid_start(self.s, 0, self.p, 0, e0, u0)

    def step(self, e: float, T: float, lo: float = -math.inf, hi: float = math.inf) -> float:
        if not T > 0:
            raise ValueError(f"pid: period must be > 0, got {T!r}")
        return pid_step(self.s, 0, self.p, 0, e, T, lo, hi)

    kp = property(lambda self: self.p[PP_KP])
    ti = property(lambda self: self.p[PP_TI])
    td = property(lambda self: self.p[PP_TD])
    a = property(lambda self: self.p[PP_A])
    u_min = property(lambda self: self.p[PP_U_MIN])
    u_max = property(lambda self: self.p[PP_U_MAX])
    integ = property(lambda self: self.s[PS_INTEG])
    deriv = property(lambda self: self.s[PS_DERIV])
    e_prev = property(lambda self: self.s[PS_E_PREV])
    u = property(lambda self: self.s[PS_U])
    started = property(lambda self: self.s[PS_STARTED] != 0.0)
