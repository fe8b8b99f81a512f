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
import datetime
import math
import pathlib
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import yaml

from drivers.codec import SensorSample

CHANNELS = ("acc_mq", "acc_ms", "acc_mns", "force", "stroke")
UNITS = {"acc_mq": "m/s^2", "acc_ms": "m/s^2", "acc_mns": "m/s^2", "force": "N", "stroke": "m"}
DEFAULT_PATH = pathlib.Path(__file__).with_name("calibration.yaml")
G = 9.80665
# What each channel reads with the rig held at rest at its drop height (before release):
# accelerometers measure specific force (+g at rest), the suspension hangs at top-out
# (stroke 0) and the damper carries no force.
REST_VALUES = {"acc_mq": G, "acc_ms": G, "acc_mns": G, "force": 0.0, "stroke": 0.0}


class CalibrationError(ValueError):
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


def _num(v, where: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise CalibrationError(f"{where}: expected a finite number, got {v!r}")
    return float(v)


def from_mapping(data, source: str = "<mapping>") -> Calibration:
    if not isinstance(data, Mapping) or not isinstance(data.get("channels"), Mapping):
        raise CalibrationError(f"{source}: channels: expected a mapping of channel -> calibration")
    chans = data["channels"]
    extra = sorted(set(data) - {"channels"})
    if extra:
        raise CalibrationError(f"{source}: unknown key {extra[0]!r} (expected only 'channels')")
    out = {}
    for name in CHANNELS:
        where = f"{source}: channels.{name}"
        c = chans.get(name)
        if c is None:
            raise CalibrationError(f"{where}: missing")
        if not isinstance(c, Mapping):
            raise CalibrationError(f"{where}: expected a mapping")
        allowed = {"unit", "serial", "date", "gain", "offset", "two_point", "poly", "tare"}
        bad = sorted(set(c) - allowed)
        if bad:
            raise CalibrationError(f"{where}.{bad[0]}: unknown key (allowed: "
                                   f"{', '.join(sorted(allowed))})")
        forms = [k for k in ("gain", "two_point", "poly") if k in c]
        if len(forms) > 1 or ("offset" in c and "gain" not in c):
            raise CalibrationError(f"{where}: give exactly one of gain(/offset), two_point, poly")
        if not forms:
            coeffs = (0.0, 1.0)
        elif forms[0] == "gain":
            coeffs = (_num(c.get("offset", 0.0), f"{where}.offset"), _num(c["gain"], f"{where}.gain"))
        elif forms[0] == "two_point":
            tp = c["two_point"]
            if not isinstance(tp, Mapping) or set(tp) != {"raw", "value"}:
                raise CalibrationError(f"{where}.two_point: expected {{raw: [r1, r2], value: [v1, v2]}}")
            r = tp["raw"]
            v = tp["value"]
            if not (isinstance(r, list) and isinstance(v, list) and len(r) == len(v) == 2):
                raise CalibrationError(f"{where}.two_point: raw and value must be lists of 2")
            r1, r2 = (_num(x, f"{where}.two_point.raw") for x in r)
            v1, v2 = (_num(x, f"{where}.two_point.value") for x in v)
            if r1 == r2:
                raise CalibrationError(f"{where}.two_point.raw: the two points must differ")
            gain = (v2 - v1) / (r2 - r1)
            coeffs = (v1 - gain * r1, gain)
        else:
            p = c["poly"]
            if not isinstance(p, list) or not 1 <= len(p) <= 6:
                raise CalibrationError(f"{where}.poly: expected a list of 1..6 coefficients")
            coeffs = tuple(_num(x, f"{where}.poly") for x in p)
            if len(coeffs) == 1:
                coeffs = coeffs + (0.0,)
        if len(coeffs) >= 2 and all(x == 0 for x in coeffs[1:]):
            raise CalibrationError(f"{where}: zero gain (the channel would read a constant)")
        unit = c.get("unit", UNITS[name])
        if unit != UNITS[name]:
            raise CalibrationError(f"{where}.unit: {unit!r}, the loop works in {UNITS[name]!r}")
        date = c.get("date", "")
        if isinstance(date, (datetime.date, datetime.datetime)):
            date = date.isoformat()
        out[name] = ChannelCal(name, coeffs, unit, str(c.get("serial", "")), str(date),
                               _num(c.get("tare", 0.0), f"{where}.tare"))
    unknown = sorted(set(chans) - set(CHANNELS))
    if unknown:
        raise CalibrationError(f"{source}: channels.{unknown[0]}: unknown channel "
                               f"(expected {', '.join(CHANNELS)})")
    return Calibration(out, source)


def load_calibration(path: str | pathlib.Path | None = None) -> Calibration:
    """Load a calibration YAML (None = the packaged identity calibration)."""
    p = pathlib.Path(path) if path is not None else DEFAULT_PATH
    try:
        text = p.read_text()
    except OSError as e:
        raise CalibrationError(f"{p}: cannot read calibration file: {e.strerror}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        at = f" line {mark.line + 1}" if mark else ""
        raise CalibrationError(f"{p}:{at} invalid YAML: {getattr(e, 'problem', e)}") from None
    return from_mapping(data, str(p))
