"""Sliding mode controller on ms (the paper's eqs 9-19), to cut the first peak of mq.

Affine model x' = f(x) + g u (eq. 10) with u the extra force on ms (> 0 up, reaction on mns):
    f5(x) = (kq (x1 - x2) + cq (x4 - x5) + ks s + c(v_rel) v_rel) / ms - g,   g5 = 1/ms
(s = stroke, v_rel its rate, c the nominal passive damper; springs at free length at release).
Error e = x2 - x2d (eq. 14), surface s = de/dt + lambda e (eq. 15),
    u = g5^-1 (x2d'' - lambda de/dt - f5(x) - k sat(s/phi))      (eqs 16-18; eq. 19 as printed
drops f5, which is the equivalent control's model term; `use_f5: false` reproduces that form).
The boundary layer sat(s/phi) (phi in m/s) replaces sign(s) against chattering; the output is
clipped to the actuator's limits.

Desired trajectory x2d (designed at impact from the estimated ms state z0, v0 < 0, a0): ms
decelerates with an acceleration that ramps linearly from a0 to a constant a_c over `ramp_s`, holds
a_c until the speed is zero, then stays put. A ramp rather than a step of force is what keeps the
upper mass from being kicked (a step of base acceleration gives mq a 2x overshoot; a ramp of
duration Tr gives 1 + |sin(w Tr/2)|/(w Tr/2)). a_c is solved (bisection, once, at impact) so that
ms travels exactly `travel_m` from impact to rest: the available stroke is used to spread the
deceleration, the paper's passive-optimisation idea made explicit.
"""
from __future__ import annotations

import math


def _profile(tau: float, v0: float, a0: float, ac: float, tr: float):
    """Displacement, speed, acceleration at tau of the ramp-then-constant profile (until v=0)."""
    if tau <= tr:
        j = (ac - a0) / tr
        v = v0 + a0 * tau + 0.5 * j * tau * tau
        d = v0 * tau + 0.5 * a0 * tau * tau + j * tau ** 3 / 6.0
        return d, v, a0 + j * tau
    d1, v1, _ = _profile(tr, v0, a0, ac, tr)
    tt = tau - tr
    return d1 + v1 * tt + 0.5 * ac * tt * tt, v1 + ac * tt, ac


def _stop_time(v0: float, a0: float, ac: float, tr: float) -> float:
    """First tau > 0 where the profile's speed reaches 0 (v0 < 0, ac > 0)."""
    j = (ac - a0) / tr
    # ramp phase: v0 + a0 tau + j tau^2 / 2 = 0
    if j != 0.0:
        disc = a0 * a0 - 2.0 * j * v0
        if disc >= 0.0:
            sq = math.sqrt(disc)
            roots = sorted(r for r in ((-a0 + sq) / j, (-a0 - sq) / j) if r > 0.0)
            for r in roots:
                if r <= tr:
                    return r
    elif a0 > 0.0 and -v0 / a0 <= tr:
        return -v0 / a0
    _, v1, _ = _profile(tr, v0, a0, ac, tr)
    return tr - v1 / ac


def design_trajectory(v0: float, a0: float, travel: float, ramp: float) -> tuple[float, float]:
    """(a_c, stop time) such that the profile from speed v0 < 0 travels `travel` before rest."""
    if v0 >= 0.0:
        return 0.0, 0.0

    def dist(ac):
        ts = _stop_time(v0, a0, ac, ramp)
        return -_profile(ts, v0, a0, ac, ramp)[0]

    lo, hi = 1e-3, 1e4
    if dist(hi) > travel:
        return hi, _stop_time(v0, a0, hi, ramp)
    for _ in range(40):  # geometric bisection: (1e7)^(2^-40) - 1 ~ 1e-11 relative
        mid = math.sqrt(lo * hi)
        if dist(mid) > travel:
            lo = mid
        else:
            hi = mid
    return hi, _stop_time(v0, a0, hi, ramp)


class SlidingMode:
    __slots__ = ("mq", "ms", "kq", "cq", "ks", "csc", "cse", "g", "lam", "k", "phi", "ramp",
                 "travel", "use_f5", "u_min", "u_max", "started", "z0", "v0", "a0", "ac", "ts",
                 "x2d", "v2d", "a2d", "s", "u")

    def __init__(self, model, lam: float = 20.0, k: float = 5.0, phi: float = 0.2,
                 ramp_s: float = 0.03, travel_m: float = 0.22, use_f5: bool = True,
                 u_min: float = -math.inf, u_max: float = math.inf):
        for name, v in (("lambda", lam), ("phi", phi), ("ramp_s", ramp_s), ("travel_m", travel_m)):
            if not (v > 0 and math.isfinite(v)):
                raise ValueError(f"smc.{name}: must be finite and > 0, got {v!r}")
        if not (k >= 0 and math.isfinite(k)):
            raise ValueError(f"smc.k: must be finite and >= 0, got {k!r}")
        self.mq, self.ms, self.kq, self.cq, self.ks = model.mq, model.ms, model.kq, model.cq, model.ks
        self.csc, self.cse, self.g = model.cs_compression, model.cs_extension, model.g
        self.lam, self.k, self.phi = float(lam), float(k), float(phi)
        self.ramp, self.travel, self.use_f5 = float(ramp_s), float(travel_m), bool(use_f5)
        self.u_min, self.u_max = float(u_min), float(u_max)
        self.reset()

    def reset(self) -> None:
        self.started = False
        self.z0 = self.v0 = self.a0 = self.ac = self.ts = 0.0
        self.x2d = self.v2d = self.a2d = self.s = self.u = 0.0

    def start(self, z0: float, v0: float, a0: float) -> None:
        """Design x2d from the ms state at impact (position, speed < 0, kinematic acceleration)."""
        self.z0, self.v0, self.a0 = z0, v0, a0
        self.ac, self.ts = design_trajectory(v0, a0, self.travel, self.ramp)
        self.started = True

    def desired(self, tau: float) -> tuple[float, float, float]:
        if tau <= 0.0:
            return self.z0, self.v0, self.a0
        if self.v0 >= 0.0:
            return self.z0, 0.0, 0.0
        if tau >= self.ts:
            d, _, _ = _profile(self.ts, self.v0, self.a0, self.ac, self.ramp)
            return self.z0 + d, 0.0, 0.0
        d, v, a = _profile(tau, self.v0, self.a0, self.ac, self.ramp)
        return self.z0 + d, v, a

    def step(self, tau: float, x, stroke: float, v_rel: float,
             lo: float = -math.inf, hi: float = math.inf) -> float:
        """tau: time since impact (s); x: x1..x6; -> force on ms (N) within [lo, hi] & limits."""
        x2d, v2d, a2d = self.desired(tau)
        self.x2d, self.v2d, self.a2d = x2d, v2d, a2d
        e = x[1] - x2d
        de = x[4] - v2d
        s = de + self.lam * e
        self.s = s
        sat = s / self.phi
        if sat > 1.0:
            sat = 1.0
        elif sat < -1.0:
            sat = -1.0
        acc = a2d - self.lam * de - self.k * sat
        if self.use_f5:
            c = self.csc if v_rel > 0.0 else self.cse
            f5 = (self.kq * (x[0] - x[1]) + self.cq * (x[3] - x[4]) + self.ks * stroke
                  + c * v_rel) / self.ms - self.g
            acc -= f5
        u = self.ms * acc
        lo = self.u_min if lo < self.u_min else lo
        hi = self.u_max if hi > self.u_max else hi
        if u > hi:
            u = hi
        elif u < lo:
            u = lo
        elif u != u:
            u = 0.0 if lo <= 0.0 <= hi else lo
        self.u = u
        return u
