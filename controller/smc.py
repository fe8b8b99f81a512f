"""Sliding mode controller on ms (the paper's eqs 9-19), to cut the first peak of mq.

Affine model x' = f(x) + g u (eq. 10) with u the extra force on ms (> 0 up, reaction on mns):
    f5(x) = (kq (x1 - x2) + cq (x4 - x5) + ks s + c(v_rel) v_rel) / ms - g,   g5 = 1/ms
(s = stroke, v_rel its rate, c the nominal passive damper; springs at free length at release).
Error e = x2 - x2d (eq. 14), surface s = de/dt + lambda e (eq. 15),
    u = g5^-1 (x2d'' - lambda de/dt - f5(x) - k sat(s/phi))      (eqs 16-18; eq. 19 as printed
drops f5, which is the equivalent control's model term; `use_f5: false` reproduces that form).
The boundary layer sat(s/phi) (phi in m/s) replaces sign(s) against chattering; the output is
clipped to the actuator's limits.

Desired trajectory x2d (designed from the estimated ms state z0, v0 < 0, a0 at its start): ms
decelerates with an acceleration that ramps linearly from a0 to a constant a_c over `ramp_s`, holds
a_c until the speed is zero, then stays put. A ramp rather than a step of force is what keeps the
upper mass from being kicked (a step of base acceleration gives mq a 2x overshoot; a ramp of
duration Tr gives 1 + |sin(w Tr/2)|/(w Tr/2)). a_c is solved (bisection, once, at impact) so that
ms travels exactly `travel_m` from the start to rest: the available stroke is used to spread the
deceleration, the paper's passive-optimisation idea made explicit.

The start (controller/tick.py): `anchor: contact` (the default), `anchor_delay_s` after the tyre's
contact, the passive damper alone until then; `anchor: detection`, the impact's detection. The
detection's sample moves by one with the LVDT's noise, and the first peak ~7 m/s^2 per ms of
start with it (a bimodal law); the contact is found to a few us from the unsprung accelerometer.

The arithmetic is `smc_*` on a state block (`SS_*` slots at offset `so`) and a parameter block
(`SP_*` at `po`): `SlidingMode` runs it on its own vectors, the control stack on its own.
"""
from __future__ import annotations

import math

(SS_STARTED, SS_Z0, SS_V0, SS_A0, SS_AC, SS_TS, SS_X2D, SS_V2D, SS_A2D, SS_S, SS_U) = range(11)
SS_SIZE = 11
(SP_MS, SP_KQ, SP_CQ, SP_KS, SP_CSC, SP_CSE, SP_G, SP_LAM, SP_K, SP_PHI, SP_RAMP, SP_TRAVEL,
 SP_USE_F5, SP_U_MIN, SP_U_MAX) = range(15)
SP_SIZE = 15


def _ramp(tau, v0, a0, ac, tr):
    """The profile in its ramp (tau <= tr): displacement, speed, acceleration."""
    j = (ac - a0) / tr
    v = v0 + a0 * tau + 0.5 * j * tau * tau
    # ** 3.0, not ** 3: numba turns an integer power into products (other bits than Python's)
    d = v0 * tau + 0.5 * a0 * tau * tau + j * tau ** 3.0 / 6.0
    return d, v, a0 + j * tau


def _profile(tau, v0, a0, ac, tr):
    """Displacement, speed, acceleration at tau of the ramp-then-constant profile (until v=0)."""
    if tau <= tr:
        return _ramp(tau, v0, a0, ac, tr)
    d1, v1, _ = _ramp(tr, v0, a0, ac, tr)
    tt = tau - tr
    return d1 + v1 * tt + 0.5 * ac * tt * tt, v1 + ac * tt, ac


def _stop_time(v0, a0, ac, tr):
    """First tau > 0 where the profile's speed reaches 0 (v0 < 0, ac > 0)."""
    j = (ac - a0) / tr
    # ramp phase: v0 + a0 tau + j tau^2 / 2 = 0; its positive roots in ascending order
    if j != 0.0:
        disc = a0 * a0 - 2.0 * j * v0
        if disc >= 0.0:
            sq = math.sqrt(disc)
            r1, r2 = (-a0 + sq) / j, (-a0 - sq) / j
            if r2 < r1:
                r1, r2 = r2, r1
            if 0.0 < r1 <= tr:
                return r1
            if 0.0 < r2 <= tr:
                return r2
    elif a0 > 0.0 and -v0 / a0 <= tr:
        return -v0 / a0
    _, v1, _ = _ramp(tr, v0, a0, ac, tr)
    return tr - v1 / ac


def _travel(ac, v0, a0, ramp):
    return -_profile(_stop_time(v0, a0, ac, ramp), v0, a0, ac, ramp)[0]


def design_trajectory(v0, a0, travel, ramp):
    """(a_c, stop time) such that the profile from speed v0 < 0 travels `travel` before rest."""
    if v0 >= 0.0:
        return 0.0, 0.0
    lo, hi = 1e-3, 1e4
    if _travel(hi, v0, a0, ramp) > travel:
        return hi, _stop_time(v0, a0, hi, ramp)
    for _ in range(40):  # geometric bisection: (1e7)^(2^-40) - 1 ~ 1e-11 relative
        mid = math.sqrt(lo * hi)
        if _travel(mid, v0, a0, ramp) > travel:
            lo = mid
        else:
            hi = mid
    return hi, _stop_time(v0, a0, hi, ramp)


def smc_params(p, po: int, model, lam: float, k: float, phi: float, ramp_s: float,
               travel_m: float, use_f5: bool, u_min: float, u_max: float) -> None:
    for name, v in (("lambda", lam), ("phi", phi), ("ramp_s", ramp_s), ("travel_m", travel_m)):
        if not (v > 0 and math.isfinite(v)):
            raise ValueError(f"smc.{name}: must be finite and > 0, got {v!r}")
    if not (k >= 0 and math.isfinite(k)):
        raise ValueError(f"smc.k: must be finite and >= 0, got {k!r}")
    for i, v in ((SP_MS, model.ms), (SP_KQ, model.kq), (SP_CQ, model.cq), (SP_KS, model.ks),
                 (SP_CSC, model.cs_compression), (SP_CSE, model.cs_extension), (SP_G, model.g),
                 (SP_LAM, lam), (SP_K, k), (SP_PHI, phi), (SP_RAMP, ramp_s),
                 (SP_TRAVEL, travel_m), (SP_USE_F5, 1.0 if use_f5 else 0.0),
                 (SP_U_MIN, u_min), (SP_U_MAX, u_max)):
        p[po + i] = float(v)


def smc_reset(s, so: int) -> None:
    for k in range(SS_SIZE):
        s[so + k] = 0.0


def smc_start(s, so, p, po, z0, v0, a0):
    """Design x2d from the ms state at impact (position, speed < 0, kinematic acceleration)."""
    s[so + SS_Z0], s[so + SS_V0], s[so + SS_A0] = z0, v0, a0
    s[so + SS_AC], s[so + SS_TS] = design_trajectory(v0, a0, p[po + SP_TRAVEL], p[po + SP_RAMP])
    s[so + SS_STARTED] = 1.0


def smc_desired(s, so, p, po, tau):
    z0, v0 = s[so + SS_Z0], s[so + SS_V0]
    if tau <= 0.0:
        return z0, v0, s[so + SS_A0]
    if v0 >= 0.0:
        return z0, 0.0, 0.0
    if tau >= s[so + SS_TS]:
        d, _, _ = _profile(s[so + SS_TS], v0, s[so + SS_A0], s[so + SS_AC], p[po + SP_RAMP])
        return z0 + d, 0.0, 0.0
    d, v, a = _profile(tau, v0, s[so + SS_A0], s[so + SS_AC], p[po + SP_RAMP])
    return z0 + d, v, a


def smc_step(s, so, p, po, tau, x1, x2, x4, x5, stroke, v_rel, lo, hi):
    """tau: time since impact (s); x1, x2, x4, x5 of the state -> force on ms (N) within [lo, hi]
    and the limits."""
    x2d, v2d, a2d = smc_desired(s, so, p, po, tau)
    s[so + SS_X2D], s[so + SS_V2D], s[so + SS_A2D] = x2d, v2d, a2d
    e = x2 - x2d
    de = x5 - v2d
    lam = p[po + SP_LAM]
    sl = de + lam * e
    s[so + SS_S] = sl
    sat = sl / p[po + SP_PHI]
    if sat > 1.0:
        sat = 1.0
    elif sat < -1.0:
        sat = -1.0
    acc = a2d - lam * de - p[po + SP_K] * sat
    ms = p[po + SP_MS]
    if p[po + SP_USE_F5] != 0.0:
        c = p[po + SP_CSC] if v_rel > 0.0 else p[po + SP_CSE]
        f5 = (p[po + SP_KQ] * (x1 - x2) + p[po + SP_CQ] * (x4 - x5) + p[po + SP_KS] * stroke
              + c * v_rel) / ms - p[po + SP_G]
        acc -= f5
    u = ms * acc
    u_min, u_max = p[po + SP_U_MIN], p[po + SP_U_MAX]
    lo = u_min if lo < u_min else lo
    hi = u_max if hi > u_max else hi
    if u > hi:
        u = hi
    elif u < lo:
        u = lo
    elif u != u:
        u = 0.0 if lo <= 0.0 <= hi else lo
    s[so + SS_U] = u
    return u


class SlidingMode:
    """The law on its own state and parameter vectors (`smc_*` above)."""

    __slots__ = ("s", "p")

    def __init__(self, model, lam: float = 20.0, k: float = 5.0, phi: float = 0.2,
                 ramp_s: float = 0.03, travel_m: float = 0.22, use_f5: bool = True,
                 u_min: float = -math.inf, u_max: float = math.inf):
        self.p = [0.0] * SP_SIZE
        smc_params(self.p, 0, model, lam, k, phi, ramp_s, travel_m, use_f5, u_min, u_max)
        self.s = [0.0] * SS_SIZE

    def reset(self) -> None:
        smc_reset(self.s, 0)

    def start(self, z0: float, v0: float, a0: float) -> None:
        smc_start(self.s, 0, self.p, 0, z0, v0, a0)

    def desired(self, tau: float) -> tuple[float, float, float]:
        return smc_desired(self.s, 0, self.p, 0, tau)

    def step(self, tau: float, x, stroke: float, v_rel: float,
             lo: float = -math.inf, hi: float = math.inf) -> float:
        """tau: time since impact (s); x: x1..x6 -> force on ms (N) within [lo, hi] & limits."""
        return smc_step(self.s, 0, self.p, 0, tau, x[0], x[1], x[3], x[4], stroke, v_rel, lo, hi)

    started = property(lambda self: self.s[SS_STARTED] != 0.0)
    ac = property(lambda self: self.s[SS_AC])
    ts = property(lambda self: self.s[SS_TS])
    x2d = property(lambda self: self.s[SS_X2D])
    s_surface = property(lambda self: self.s[SS_S], doc="the sliding variable s")
    u = property(lambda self: self.s[SS_U])
