"""Impact detection: the rig has landed when the suspension stroke becomes positive (the paper).

Primary: stroke above `threshold_m` for `debounce` consecutive valid samples. Hysteresis: a sample
between `threshold_m - hysteresis_m` and the threshold neither counts nor resets the run, so noise
chattering across the threshold during the landing does not restart the debounce; only a sample
below the lower edge does. The impact time is the time of the first sample of the winning run.

Fallback (flagged `fallback=True`, source "accelerometer"): the unsprung mass's accelerometer reads
~0 in free fall and jumps to several g at tyre contact. If that lasts `acc_fallback_delay_s`
(longer than a stroke detection normally takes) without the stroke having confirmed, the LVDT has
missed the sign change (stuck, invalid, offset) and the accelerometer run's first sample is taken.

With the LVDT known lost (`lvdt_ok=False`, the degraded mode) there is nothing to wait for: the
accelerometer alone detects, on two consecutive samples above its threshold.

The tyre's contact, a few ms before the stroke confirms: the unsprung accelerometer leaving free
fall (CONTACT_MPS2 above its ~0 reading) on two consecutive valid samples, and not back to free
fall before the detection (a release's ringing is not the tyre), the instant found back
along their slope to the free-fall level (the tyre force ramps up from contact, ~50 m/s^2 per ms
at 2.8 m/s, so a threshold crossing would read it up to a sample late), never before the last
free-fall sample. `D_T_CONTACT` (nan until then) lets a law time itself from the contact instead of
from the detection, whose sample the LVDT's noise moves by one (the SMC's `anchor: contact`).
bench.run.metrics.contact finds the same instant offline, from a whole trace.

Armed only between `release()` and detection; latched once detected (a bounce on the stroke signal
afterwards changes nothing) until `reset()`.

The logic is `impact_step` on a state block (`D_*` slots at offset `so`) and a parameter block
(`DP_*` at `po`): `ImpactDetector` runs it on its own vectors, the control stack on its own.
"""
from __future__ import annotations

import math

(D_ARMED, D_DETECTED, D_T_IMPACT, D_FALLBACK, D_N, D_T_FIRST, D_ACC_ON, D_ACC_T_FIRST,
 D_C_N, D_C_T1, D_C_A1, D_T_CONTACT, D_T_FREE) = range(13)
D_SIZE = 13
# the unsprung mass's reading above free fall (~0) at which the tyre pushes: 40 sigma of the
# accelerometer's noise at 1 kHz, a tenth of a ms of the tyre's force ramp
CONTACT_MPS2 = 3.0
DP_THRESHOLD, DP_LOWER, DP_DEBOUNCE, DP_ACC_THRESHOLD, DP_ACC_DELAY = range(5)
DP_SIZE = 5


def impact_params(p, po: int, threshold_m: float, hysteresis_m: float, debounce: int,
                  acc_threshold_mps2: float, acc_fallback_delay_s: float) -> None:
    if threshold_m <= 0 or hysteresis_m < 0 or hysteresis_m > threshold_m:
        raise ValueError("impact: need threshold_m > 0 and 0 <= hysteresis_m <= threshold_m")
    if int(debounce) != debounce or debounce < 1:
        raise ValueError(f"impact.debounce: must be an integer >= 1, got {debounce!r}")
    p[po + DP_THRESHOLD] = float(threshold_m)
    p[po + DP_LOWER] = float(threshold_m - hysteresis_m)
    p[po + DP_DEBOUNCE] = float(int(debounce))
    p[po + DP_ACC_THRESHOLD] = float(acc_threshold_mps2)
    p[po + DP_ACC_DELAY] = float(acc_fallback_delay_s)


def impact_reset(s, so: int) -> None:
    for k in range(D_SIZE):
        s[so + k] = 0.0
    s[so + D_T_IMPACT] = float("nan")
    s[so + D_T_CONTACT] = float("nan")


def impact_step(s, so, p, po, t, stroke, acc_mns, stroke_valid, lvdt_ok):
    """Feed one sample; True once the impact is detected (latched)."""
    if s[so + D_DETECTED] != 0.0 or s[so + D_ARMED] == 0.0:
        return s[so + D_DETECTED] != 0.0
    if stroke_valid and acc_mns == acc_mns:
        _contact_step(s, so, t, acc_mns)
    if stroke_valid and stroke == stroke:  # NaN is an invalid sample: hold the run
        if stroke > p[po + DP_THRESHOLD]:
            if s[so + D_N] == 0.0:
                s[so + D_T_FIRST] = t
            s[so + D_N] += 1.0
            if s[so + D_N] >= p[po + DP_DEBOUNCE]:
                s[so + D_DETECTED] = 1.0
                s[so + D_T_IMPACT] = s[so + D_T_FIRST]
                return True
        elif stroke <= p[po + DP_LOWER]:
            s[so + D_N] = 0.0
    if acc_mns > p[po + DP_ACC_THRESHOLD]:
        if s[so + D_ACC_ON] == 0.0:
            s[so + D_ACC_ON] = 1.0
            s[so + D_ACC_T_FIRST] = t
        elif t - s[so + D_ACC_T_FIRST] >= (p[po + DP_ACC_DELAY] if lvdt_ok else 0.0):
            s[so + D_DETECTED] = 1.0
            s[so + D_FALLBACK] = 1.0
            s[so + D_T_IMPACT] = s[so + D_ACC_T_FIRST]
            return True
    else:
        s[so + D_ACC_ON] = 0.0
    return False


def _contact_step(s, so, t, a):
    """The tyre's contact from the unsprung accelerometer: two samples above the level confirm it;
    a free-fall sample before the detection clears it (the tyre pushes from contact to well past
    the detection, so what fell back was not the tyre: a release's ringing, a knock)."""
    n = s[so + D_C_N]
    if a <= CONTACT_MPS2:
        s[so + D_C_N] = 0.0
        s[so + D_T_CONTACT] = math.nan
        s[so + D_T_FREE] = t
        return
    if n >= 2.0:
        return
    if n == 0.0:
        s[so + D_C_T1], s[so + D_C_A1] = t, a
    else:
        t1, a1 = s[so + D_C_T1], s[so + D_C_A1]
        tc = t1
        if a > a1:
            tc = t1 - a1 * (t - t1) / (a - a1)
        t0 = s[so + D_T_FREE]
        if tc < t0:
            tc = t0
        s[so + D_T_CONTACT] = tc
    s[so + D_C_N] = n + 1.0


class ImpactDetector:
    """The detector on its own state and parameter vectors (`impact_*` above)."""

    __slots__ = ("s", "p")

    def __init__(self, threshold_m: float = 5e-4, hysteresis_m: float = 2.5e-4, debounce: int = 2,
                 acc_threshold_mps2: float = 29.43, acc_fallback_delay_s: float = 0.015):
        self.p = [0.0] * DP_SIZE
        impact_params(self.p, 0, threshold_m, hysteresis_m, debounce, acc_threshold_mps2,
                      acc_fallback_delay_s)
        self.s = [0.0] * D_SIZE
        self.reset()

    def reset(self) -> None:
        impact_reset(self.s, 0)

    def release(self, t: float) -> None:
        """Arm at release (before it, the hanging rig is handled and the stroke means nothing)."""
        impact_release(self.s, 0)

    def step(self, t: float, stroke: float, acc_mns: float, stroke_valid: bool = True,
             lvdt_ok: bool = True) -> bool:
        return impact_step(self.s, 0, self.p, 0, t, stroke, acc_mns, stroke_valid, lvdt_ok)

    armed = property(lambda self: self.s[D_ARMED] != 0.0)
    detected = property(lambda self: self.s[D_DETECTED] != 0.0)
    fallback = property(lambda self: self.s[D_FALLBACK] != 0.0)
    t_impact = property(lambda self: self.s[D_T_IMPACT])
    t_contact = property(lambda self: self.s[D_T_CONTACT], doc="the tyre's contact; nan before")

    @property
    def source(self) -> str:
        return impact_source(self.s, 0)


def impact_release(s, so: int) -> None:
    if s[so + D_DETECTED] == 0.0:
        s[so + D_ARMED] = 1.0


def impact_source(s, so: int) -> str:
    if s[so + D_DETECTED] == 0.0:
        return "none"
    return "accelerometer" if s[so + D_FALLBACK] != 0.0 else "stroke"
