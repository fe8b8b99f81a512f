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
"""
from __future__ import annotations

import math


class StateEstimator:
    __slots__ = ("g", "k1c", "k2c", "bias_q", "bias_s", "bias_n", "stroke0", "z0",
                 "released", "zq", "zs", "vq", "vs", "r", "w", "aq", "as_", "an", "tared")

    def __init__(self, g: float = 9.81, crossover_hz: float = 30.0, damping: float = 0.7):
        if not (crossover_hz > 0 and damping > 0):
            raise ValueError("estimator: crossover_hz and damping must be > 0")
        wc = 2.0 * math.pi * crossover_hz
        self.g = float(g)
        self.k1c = 2.0 * damping * wc
        self.k2c = wc * wc
        self.bias_q = self.bias_s = self.bias_n = 0.0
        self.stroke0 = 0.0
        self.z0 = (0.0, 0.0, 0.0)
        self.tared = False
        self.reset()

    def reset(self) -> None:
        """Back to hanging at rest (keeps the tare)."""
        self.released = False
        self.zq = self.zs = self.vq = self.vs = 0.0
        self.r = self.w = 0.0
        self.aq = self.as_ = self.an = 0.0

    def tare(self, samples) -> int:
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
        g = self.g
        self.bias_q, self.bias_s, self.bias_n = sq / n - g, ss / n - g, sn / n - g
        self.stroke0 = sl / nl if nl else 0.0
        self.tared = True
        return n

    def release(self, t: float, z0: tuple = (0.0, 0.0, 0.0)) -> None:
        self.reset()
        self.z0 = (float(z0[0]), float(z0[1]), float(z0[2]))
        self.released = True

    def step(self, m, dt: float) -> None:
        if not self.released:
            return
        # x - x == 0.0 is math.isfinite(x) for a float (inf - inf and NaN - NaN are NaN), without
        # a call: this runs every control tick.
        valid = m.valid
        paq, pas, pan = self.aq, self.as_, self.an
        if valid:
            g = self.g
            aq = m.acc_mq - self.bias_q - g
            as_ = m.acc_ms - self.bias_s - g
            an = m.acc_mns - self.bias_n - g
            if not (aq - aq == 0.0 and as_ - as_ == 0.0 and an - an == 0.0):
                aq, as_, an = paq, pas, pan
        else:
            aq, as_, an = paq, pas, pan
        h = 0.5 * dt
        vq0, vs0, w0 = self.vq, self.vs, self.w
        vq = vq0 + h * (aq + paq)
        vs = vs0 + h * (as_ + pas)
        self.zq += h * (vq + vq0)
        self.zs += h * (vs + vs0)
        self.vq, self.vs = vq, vs
        arel = 0.5 * ((an - as_) + (pan - pas))
        r = self.r + dt * w0 + h * dt * arel
        w = w0 + dt * arel
        if valid:
            s = m.stroke - self.stroke0
            if s - s == 0.0:
                innov = s - r
                r += dt * self.k1c * innov
                w += dt * self.k2c * innov
        self.r, self.w = r, w
        self.aq, self.as_, self.an = aq, as_, an

    @property
    def x(self) -> tuple:
        z0 = self.z0
        zs = z0[1] + self.zs
        vs = self.vs
        return (z0[0] + self.zq, zs, zs + (z0[2] - z0[1]) + self.r, self.vq, vs, vs + self.w)

    @property
    def stroke(self) -> float:
        return self.r

    @property
    def v_rel(self) -> float:
        return self.w

    @property
    def acc_ms(self) -> float:
        """Kinematic acceleration of ms (m/s^2), tare-corrected."""
        return self.as_

    @property
    def acc_mq(self) -> float:
        return self.aq
