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

Armed only between `release()` and detection; latched once detected (a bounce on the stroke signal
afterwards changes nothing) until `reset()`.
"""
from __future__ import annotations


class ImpactDetector:
    __slots__ = ("threshold", "lower", "debounce", "acc_threshold", "acc_delay",
                 "armed", "detected", "t_impact", "fallback", "_n", "_t_first",
                 "_acc_t_first")

    def __init__(self, threshold_m: float = 5e-4, hysteresis_m: float = 2.5e-4, debounce: int = 2,
                 acc_threshold_mps2: float = 29.43, acc_fallback_delay_s: float = 0.015):
        if threshold_m <= 0 or hysteresis_m < 0 or hysteresis_m > threshold_m:
            raise ValueError("impact: need threshold_m > 0 and 0 <= hysteresis_m <= threshold_m")
        if int(debounce) != debounce or debounce < 1:
            raise ValueError(f"impact.debounce: must be an integer >= 1, got {debounce!r}")
        self.threshold = float(threshold_m)
        self.lower = float(threshold_m - hysteresis_m)
        self.debounce = int(debounce)
        self.acc_threshold = float(acc_threshold_mps2)
        self.acc_delay = float(acc_fallback_delay_s)
        self.reset()

    def reset(self) -> None:
        self.armed = False
        self.detected = False
        self.t_impact = float("nan")
        self.fallback = False
        self._n = 0
        self._t_first = 0.0
        self._acc_t_first = None

    def release(self, t: float) -> None:
        """Arm at release (before it, the hanging rig is handled and the stroke means nothing)."""
        if not self.detected:
            self.armed = True

    @property
    def source(self) -> str:
        if not self.detected:
            return "none"
        return "accelerometer" if self.fallback else "stroke"

    def step(self, t: float, stroke: float, acc_mns: float, stroke_valid: bool = True,
             lvdt_ok: bool = True) -> bool:
        """Feed one sample; returns True once the impact is detected (latched)."""
        if self.detected or not self.armed:
            return self.detected
        if stroke_valid and stroke == stroke:  # NaN is an invalid sample: hold the run
            if stroke > self.threshold:
                if self._n == 0:
                    self._t_first = t
                self._n += 1
                if self._n >= self.debounce:
                    self.detected = True
                    self.t_impact = self._t_first
                    return True
            elif stroke <= self.lower:
                self._n = 0
        if acc_mns > self.acc_threshold:
            if self._acc_t_first is None:
                self._acc_t_first = t
            elif t - self._acc_t_first >= (self.acc_delay if lvdt_ok else 0.0):
                self.detected = True
                self.fallback = True
                self.t_impact = self._acc_t_first
                return True
        else:
            self._acc_t_first = None
        return False
