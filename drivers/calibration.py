"""Sensor calibration: per channel raw (as decoded from the wire) -> calibrated SI value.

YAML (`drivers/calibration.yaml` is the identity used with the simulated plant):

    channels:
      acc_mq: {unit: m/s^2, serial: ACC-1234, date: 2026-11-02, gain: 1.002, offset: -0.03}
      force:  {unit: N, serial: LC-77, date: 2026-11-02,
               two_point: {raw: [0.0, 10000.0], value: [12.0, 10031.0]}}
      stroke: {unit: m, serial: LVDT-9, date: 2026-11-02, poly: [0.0, 1.0, 0.02]}

One of `gain`/`offset` (offset defaults to 0), `two_point` or `poly` (coefficients, lowest order
first: value = c0 + c1*raw + c2*raw^2 ...). `tare` (optional, default 0) is added after the
polynomial; `Calibration.tare(...)` computes it from samples at rest. Every channel of
CHANNELS must be present.
"""
from __future__ import annotations

import dataclasses
import math
import pathlib
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

from bench.schema import (REQUIRED, ListOf, Num, SchemaError, Section, Str, Text, check, fail,
                          read_yaml)
from drivers.codec import SensorSample

CHANNELS = ("acc_mq", "acc_ms", "acc_mns", "force", "stroke")
UNITS = {"acc_mq": "m/s^2", "acc_ms": "m/s^2", "acc_mns": "m/s^2", "force": "N", "stroke": "m"}
DEFAULT_PATH = pathlib.Path(__file__).with_name("calibration.yaml")
G = 9.80665
# What each channel reads with the rig held at rest at its drop height (before release):
# accelerometers measure specific force (+g at rest), the suspension hangs at top-out
# (stroke 0) and the damper carries no force.
REST_VALUES = {"acc_mq": G, "acc_ms": G, "acc_mns": G, "force": 0.0, "stroke": 0.0}


class CalibrationError(SchemaError):
    """Bad calibration file or data; one line naming file and key."""


@dataclass(frozen=True)
class ChannelCal:
    name: str
    coeffs: tuple[float, ...]         # value = sum(c_k raw^k) + tare
    unit: str
    serial: str = ""
    date: str = ""
    tare: float = 0.0

    def apply(self, raw: float) -> float:
        c = self.coeffs
        if len(c) == 2:
            return c[0] + c[1] * raw + self.tare
        v = 0.0
        for ck in reversed(c):       # Horner
            v = v * raw + ck
        return v + self.tare


@dataclass(frozen=True)
class Calibration:
    channels: dict[str, ChannelCal]
    source: str = "<identity>"

    @classmethod
    def identity(cls) -> "Calibration":
        return cls({n: ChannelCal(n, (0.0, 1.0), UNITS[n], "SIM", "") for n in CHANNELS})

    @property
    def is_identity(self) -> bool:
        return all(c.coeffs == (0.0, 1.0) and c.tare == 0.0 for c in self.channels.values())

    def apply(self, s: SensorSample) -> SensorSample:
        """Calibrated copy of `s`; `raw` holds `s` as it came off the wire."""
        ch = self.channels
        return SensorSample(s.sample, ch["acc_mq"].apply(s.acc_mq), ch["acc_ms"].apply(s.acc_ms),
                            ch["acc_mns"].apply(s.acc_mns), ch["force"].apply(s.force),
                            ch["stroke"].apply(s.stroke), s.clipped, s.index, s.timestamp,
                            raw=s.raw if s.raw is not None else s)

    def tare(self, samples: Iterable[SensorSample], channels: Iterable[str] = CHANNELS,
             rest: Mapping[str, float] | None = None, g: float = G) -> "Calibration":
        """New calibration whose tare makes the mean of `samples` (raw, taken at rest) read
        `rest[ch]` on each of `channels` (default: `g` on the accelerometers, 0 N, 0 m; pass the
        rig's g, the simulated plant uses 9.81)."""
        if rest is None:
            rest = {**REST_VALUES, "acc_mq": g, "acc_ms": g, "acc_mns": g}
        raws = [s.raw if s.raw is not None else s for s in samples]
        if not raws:
            raise CalibrationError(f"{self.source}: tare needs at least one sample at rest")
        new = dict(self.channels)
        for name in channels:
            if name not in new:
                raise CalibrationError(f"{self.source}: tare: unknown channel {name!r}")
            c = dataclasses.replace(new[name], tare=0.0)
            mean = math.fsum(c.apply(getattr(r, name)) for r in raws) / len(raws)
            new[name] = dataclasses.replace(c, tare=rest[name] - mean)
        return Calibration(new, self.source)

    def to_mapping(self) -> dict:
        return {"channels": {n: {"unit": c.unit, "serial": c.serial, "date": c.date,
                                 "poly": list(c.coeffs), "tare": c.tare}
                             for n, c in self.channels.items()}}


_CHANNEL = Section({
    "unit": Str(None), "serial": Text(""), "date": Text(""),
    "gain": Num(None), "offset": Num(None),
    "two_point": Section({"raw": ListOf(Num(), length=(2, 2)),
                          "value": ListOf(Num(), length=(2, 2))}, default=None),
    "poly": ListOf(Num(), None, length=(1, 6)),
    "tare": Num(0.0),
}, default=REQUIRED)
SCHEMA = Section({"channels": Section({n: _CHANNEL for n in CHANNELS}, default=REQUIRED)})


def _coeffs(c: dict, where: str, key: str) -> tuple[float, ...]:
    forms = [k for k in ("gain", "two_point", "poly") if c[k] is not None]
    if len(forms) > 1 or (c["offset"] is not None and c["gain"] is None):
        fail(CalibrationError, where, key, "give exactly one of gain(/offset), two_point, poly")
    if not forms:
        return (0.0, 1.0)
    if forms[0] == "gain":
        return (c["offset"] or 0.0, c["gain"])
    if forms[0] == "two_point":
        (r1, r2), (v1, v2) = c["two_point"]["raw"], c["two_point"]["value"]
        if r1 == r2:
            fail(CalibrationError, where, f"{key}.two_point.raw", "the two points must differ",
                 [r1, r2])
        gain = (v2 - v1) / (r2 - r1)
        return (v1 - gain * r1, gain)
    coeffs = tuple(c["poly"])
    return coeffs + (0.0,) if len(coeffs) == 1 else coeffs


def from_mapping(data, source: str = "<mapping>") -> Calibration:
    d = check(SCHEMA, data, source, CalibrationError)
    out = {}
    for name in CHANNELS:
        c, key = d["channels"][name], f"channels.{name}"
        coeffs = _coeffs(c, source, key)
        if all(x == 0 for x in coeffs[1:]):
            fail(CalibrationError, source, key, "zero gain (the channel would read a constant)")
        unit = UNITS[name] if c["unit"] is None else c["unit"]
        if unit != UNITS[name]:
            fail(CalibrationError, source, f"{key}.unit", f"the loop works in {UNITS[name]!r}",
                 unit)
        out[name] = ChannelCal(name, coeffs, unit, c["serial"], c["date"], c["tare"])
    return Calibration(out, source)


def load_calibration(path: str | pathlib.Path | None = None) -> Calibration:
    """Load a calibration YAML (None = the packaged identity calibration)."""
    p = pathlib.Path(path) if path is not None else DEFAULT_PATH
    return from_mapping(read_yaml(p, CalibrationError, "calibration file"), str(p))
