"""Sensor models: accelerometers (specific force) on each mass, force transducer, LVDT stroke.

Each channel: true value + bias + white noise (density * sqrt(fs / 2), fs the sample rate),
clipped to +/- range, quantised to the resolution. Seeded: the same seed gives the same readings.
`perfect=True` returns the true values (specific force for the accelerometers) untouched.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import _rk4jit
from .rig import Rig, SensorSpec


@dataclass(frozen=True)
class SensorReading:
    """One sample, SI. Accelerometers read specific force a + g: 0 in free fall, +g at rest."""
    t: float
    acc_mq: float
    acc_ms: float
    acc_mns: float
    force: float    # force transducer between damper and ms, > 0 pushing ms up
    stroke: float   # LVDT, > 0 in compression


class _Channel:
    def __init__(self, spec: SensorSpec, fs: float):
        self.lo, self.hi = -spec.range, spec.range
        self.sigma = spec.noise_density * math.sqrt(0.5 * fs)
        self.q = spec.resolution
        self.bias = spec.bias

    def read(self, value: float, noise: float) -> float:
        v = value + self.bias + self.sigma * noise
        v = self.lo if v < self.lo else (self.hi if v > self.hi else v)
        if self.q > 0.0:
            v = round(v / self.q) * self.q
        return v


# Noise is drawn this many samples at a time: numpy's Generator fills an array sequentially, so a
# block holds the same numbers, in the same order, as one draw of 5 per sample (tested), without a
# Generator call per sample.
NOISE_BLOCK = 256

_new = object.__new__
_set = object.__setattr__


class SensorSuite:
    def __init__(self, rig: Rig, seed: int = 0, perfect: bool = False):
        sp = rig.sensors
        fs = sp.sample_rate_hz
        self.g = rig.g
        self.perfect = perfect
        self.seed = seed
        self.rng = np.random.default_rng(seed)
        self.acc = _Channel(sp.accelerometer, fs)
        self.force = _Channel(sp.force, fs)
        self.stroke = _Channel(sp.stroke, fs)
        self._noise: list = []  # the current block, consumed 5 at a time from _next
        self._next = 0
        # g, then (lo, hi, sigma, q, bias) of the accelerometers, the force, the stroke
        k = (float(self.g),) + tuple(float(v) for c in (self.acc, self.force, self.stroke)
                                     for v in (c.lo, c.hi, c.sigma, c.q, c.bias))
        # The sample arithmetic is `_rk4jit._sense`, compiled with the plant's kernel (the same
        # function in Python without numba / with DROPBENCH_NO_NUMBA=1).
        kern = _rk4jit.kernel()
        self._sense, self._k = (kern.sense, np.array(k)) if kern is not None else (_rk4jit._sense, k)

    def _refill(self) -> list:
        self._noise = self.rng.standard_normal(5 * NOISE_BLOCK).tolist()
        return self._noise

    def noise(self, n_samples: int) -> list:
        """The noise of the next n_samples samples (5 each, in `_sense`'s order), consumed from the
        generator exactly as n_samples calls of `sample` would: the suite is left in the same state
        (`offline.run_drop` senses in its compiled tick from these)."""
        out: list = []
        i, buf, need = self._next, self._noise, 5 * int(n_samples)
        while need > 0:
            if i >= len(buf):
                buf, i = self._refill(), 0
            take = min(need, len(buf) - i)
            out += buf[i:i + take]
            i += take
            need -= take
        self._next = i
        return out

    def sample(self, truth) -> SensorReading:
        a = truth.acc
        g = self.g
        if self.perfect:
            return SensorReading(truth.t, a[0] + g, a[1] + g, a[2] + g, truth.damper_force,
                                 truth.stroke)
        i = self._next
        n = self._noise
        if i >= len(n):
            n = self._refill()
            i = 0
        self._next = i + 5
        v0, v1, v2, v3, v4 = self._sense(a[0], a[1], a[2], truth.damper_force, truth.stroke,
                                         n[i], n[i + 1], n[i + 2], n[i + 3], n[i + 4], self._k)
        r = _new(SensorReading)  # the frozen __init__'s per-field object.__setattr__ is the cost
        _set(r, "__dict__", {"t": truth.t, "acc_mq": v0, "acc_ms": v1, "acc_mns": v2,
                             "force": v3, "stroke": v4})
        return r
