"""State estimate x1..x6 = [Zq, Zms, Zmns, dZq, dZms, dZmns] from the sensors.

- Tare (rig hanging at rest before release): each accelerometer's mean minus g is its bias; the
  LVDT's mean is its zero offset (the hanging rig is at top-out, stroke 0).
- From release, Zq/dZq and Zms/dZms by trapezoidal integration of the kinematic accelerations
  (reading - bias - g), as the paper does. Positions count from release (+ optional z0).
- The suspension coordinate (stroke r = Zmns - Zms and v_rel = dr/dt) has two sources: the double
  integral of (a_mns - a_ms), good at high frequency but drifting, and the LVDT, drift-free. They
  are fused by a second-order complementary filter (a steady-state Kalman observer):
      r' = w + 2 zeta w_c (s_lvdt - r),   w' = a_rel + w_c^2 (s_lvdt - r)
  discretised with forward Euler at each step; w_c = 2 pi crossover_hz. Zmns = Zms + r, dZmns =
  dZms + w. This also rides through the unsprung accelerometer clipping at tyre contact.
- An invalid sample advances the prediction with the last accelerations, without LVDT correction.

The arithmetic is `est_step` on a state block (`E_*` slots of a float vector at offset `so`) and a
parameter block (`EP_*` at `po`): `StateEstimator` runs it on its own vectors, the control stack
on its own, compiled (controller/compiled.py).
"""
from __future__ import annotations

import math

(E_RELEASED, E_ZQ, E_ZS, E_VQ, E_VS, E_R, E_W, E_AQ, E_AS, E_AN, E_BIAS_Q, E_BIAS_S, E_BIAS_N,
 E_STROKE0, E_TARED, E_Z0Q, E_Z0S, E_Z0N) = range(18)
E_SIZE = 18
EP_G, EP_K1C, EP_K2C = range(3)
EP_SIZE = 3


def est_params(p, po: int, g: float, crossover_hz: float, damping: float) -> None:
    if not (crossover_hz > 0 and damping > 0):
        raise ValueError("estimator: crossover_hz and damping must be > 0")
    wc = 2.0 * math.pi * crossover_hz
    p[po + EP_G] = float(g)
    p[po + EP_K1C] = 2.0 * damping * wc
    p[po + EP_K2C] = wc * wc


def est_reset(s, so: int) -> None:
    """Back to hanging at rest (keeps the tare and z0)."""
    for k in range(E_RELEASED, E_AN + 1):
        s[so + k] = 0.0


def est_tare(s, so: int, p, po: int, samples) -> int:
    """Bias removal from samples of the rig at rest (hanging). Returns the count used."""
    n = 0
    sq = ss = sn = sl = 0.0
    nl = 0
    isfinite = math.isfinite
    for m in samples:
        if not m.valid:
            continue
        aq, as_, an = m.acc_mq, m.acc_ms, m.acc_mns
        if not (isfinite(aq) and isfinite(as_) and isfinite(an)):
            continue
        sq += aq
        ss += as_
        sn += an
        n += 1
        st = m.stroke
        if isfinite(st):
            sl += st
            nl += 1
    if n == 0:
        raise ValueError("estimator.tare: no valid sample to tare on")
    g = p[po + EP_G]
    s[so + E_BIAS_Q], s[so + E_BIAS_S], s[so + E_BIAS_N] = sq / n - g, ss / n - g, sn / n - g
    s[so + E_STROKE0] = sl / nl if nl else 0.0
    s[so + E_TARED] = 1.0
    return n


def est_release(s, so: int, z0) -> None:
    est_reset(s, so)
    s[so + E_Z0Q], s[so + E_Z0S], s[so + E_Z0N] = float(z0[0]), float(z0[1]), float(z0[2])
    s[so + E_RELEASED] = 1.0


def est_step(s, so, p, po, valid, acc_mq, acc_ms, acc_mns, stroke, dt):
    if s[so + E_RELEASED] == 0.0:
        return
    # x - x == 0.0 is math.isfinite(x) for a float (inf - inf and NaN - NaN are NaN), without
    # a call: this runs every control tick.
    paq, pas, pan = s[so + E_AQ], s[so + E_AS], s[so + E_AN]
    if valid:
        g = p[po + EP_G]
        aq = acc_mq - s[so + E_BIAS_Q] - g
        as_ = acc_ms - s[so + E_BIAS_S] - g
        an = acc_mns - s[so + E_BIAS_N] - g
        if not (aq - aq == 0.0 and as_ - as_ == 0.0 and an - an == 0.0):
            aq, as_, an = paq, pas, pan
    else:
        aq, as_, an = paq, pas, pan
    h = 0.5 * dt
    vq0, vs0, w0 = s[so + E_VQ], s[so + E_VS], s[so + E_W]
    vq = vq0 + h * (aq + paq)
    vs = vs0 + h * (as_ + pas)
    s[so + E_ZQ] += h * (vq + vq0)
    s[so + E_ZS] += h * (vs + vs0)
    s[so + E_VQ], s[so + E_VS] = vq, vs
    arel = 0.5 * ((an - as_) + (pan - pas))
    r = s[so + E_R] + dt * w0 + h * dt * arel
    w = w0 + dt * arel
    if valid:
        st = stroke - s[so + E_STROKE0]
        if st - st == 0.0:
            innov = st - r
            r += dt * p[po + EP_K1C] * innov
            w += dt * p[po + EP_K2C] * innov
    s[so + E_R], s[so + E_W] = r, w
    s[so + E_AQ], s[so + E_AS], s[so + E_AN] = aq, as_, an


def est_x(s, so):
    """x1..x6 of the estimate."""
    zs = s[so + E_Z0S] + s[so + E_ZS]
    vs = s[so + E_VS]
    return (s[so + E_Z0Q] + s[so + E_ZQ], zs, zs + (s[so + E_Z0N] - s[so + E_Z0S]) + s[so + E_R],
            s[so + E_VQ], vs, vs + s[so + E_W])


class StateEstimator:
    """The estimator on its own state and parameter vectors (`est_*` above)."""

    __slots__ = ("s", "p")

    def __init__(self, g: float = 9.81, crossover_hz: float = 30.0, damping: float = 0.7):
        self.p = [0.0] * EP_SIZE
        est_params(self.p, 0, g, crossover_hz, damping)
        self.s = [0.0] * E_SIZE

    def reset(self) -> None:
        est_reset(self.s, 0)

    def tare(self, samples) -> int:
        return est_tare(self.s, 0, self.p, 0, samples)

    def release(self, t: float, z0: tuple = (0.0, 0.0, 0.0)) -> None:
        est_release(self.s, 0, z0)

    def step(self, m, dt: float) -> None:
        est_step(self.s, 0, self.p, 0, m.valid, m.acc_mq, m.acc_ms, m.acc_mns, m.stroke, dt)

    @property
    def x(self) -> tuple:
        return est_x(self.s, 0)

    g = property(lambda self: self.p[EP_G])
    bias_q = property(lambda self: self.s[E_BIAS_Q])
    bias_s = property(lambda self: self.s[E_BIAS_S])
    bias_n = property(lambda self: self.s[E_BIAS_N])
    stroke0 = property(lambda self: self.s[E_STROKE0])
    released = property(lambda self: self.s[E_RELEASED] != 0.0)
    stroke = property(lambda self: self.s[E_R], doc="stroke estimate (m)")
    v_rel = property(lambda self: self.s[E_W], doc="its rate (m/s)")
    acc_ms = property(lambda self: self.s[E_AS], doc="kinematic acceleration of ms, tared")
    acc_mq = property(lambda self: self.s[E_AQ])
