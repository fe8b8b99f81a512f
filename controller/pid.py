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
"""
from __future__ import annotations

import math


class PID:
    __slots__ = ("kp", "ti", "td", "a", "u_min", "u_max", "integ", "deriv", "e_prev", "started",
                 "_T", "_ci", "_beta", "_cd", "u")

    def __init__(self, kp: float, ti: float = math.inf, td: float = 0.0, a: float = 0.1,
                 u_min: float = -math.inf, u_max: float = math.inf):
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
        self.kp, self.ti, self.td, self.a = float(kp), float(ti), float(td), float(a)
        self.u_min, self.u_max = float(u_min), float(u_max)
        self._T = -1.0
        self.reset()

    def reset(self) -> None:
        self.integ = 0.0
        self.deriv = 0.0
        self.e_prev = 0.0
        self.u = 0.0
        self.started = False

    def _coeffs(self, T: float) -> None:
        self._T = T
        self._ci = 0.0 if math.isinf(self.ti) else self.kp * T / (2.0 * self.ti)
        if self.td > 0.0:
            den = 2.0 * self.a * self.td + T
            self._beta = (2.0 * self.a * self.td - T) / den
            self._cd = self.kp * 2.0 * self.td / den
        else:
            self._beta = 0.0
            self._cd = 0.0

    def start(self, e0: float, u0: float = 0.0) -> None:
        """Bumpless start: first output u0 for error e0, no derivative kick."""
        self.e_prev = e0
        self.deriv = 0.0
        self.integ = 0.0 if math.isinf(self.ti) else u0 - self.kp * e0
        self.u = u0
        self.started = True

    def step(self, e: float, T: float, lo: float = -math.inf, hi: float = math.inf) -> float:
        """One sample of error e after a period T (s) -> output within [max(lo,u_min), min(hi,u_max)]."""
        if T != self._T:
            if not T > 0:
                raise ValueError(f"pid: period must be > 0, got {T!r}")
            self._coeffs(T)
        if not self.started:
            self.start(e, 0.0)
        lo = self.u_min if lo < self.u_min else lo
        hi = self.u_max if hi > self.u_max else hi
        if lo > hi:
            lo = hi = 0.5 * (lo + hi)
        e_prev, integ0 = self.e_prev, self.integ
        de = self._ci * (e + e_prev)
        deriv = self.deriv = self._beta * self.deriv + self._cd * (e - e_prev)
        self.e_prev = e
        pd = self.kp * e + deriv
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
            integ, self.deriv = 0.0, 0.0
            u = 0.0 if lo <= 0.0 <= hi else (lo if lo > 0.0 else hi)
        self.integ = integ
        self.u = u
        return u
