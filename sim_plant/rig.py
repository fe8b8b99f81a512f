"""Rig description: YAML file (SI units, valve current in mA) -> frozen `Rig`.

Required sections: `masses`, `upper`, `suspension`, `tire` (the linear model, so anyone can write one).
Optional sections (`endstop`, `limits`, `valve`, `active`, `sensors`, `nonlinear`, `gravity`, `name`)
default, section by section, to the packaged default rig; a section given is validated in full.
Every error is one line naming the file and the key: `RigError("rig.yaml: masses.ms: ...")`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import yaml


class RigError(ValueError):
    """Bad rig file: the message names the file and the key."""


@dataclass(frozen=True)
class ValveParams:
    i_deadband_mA: float
    i_sat_mA: float
    i_max_mA: float
    hysteresis_mA: float
    bandwidth_hz: float
    damping: float
    piston_area_m2: float
    area_open_m2: float
    area_min_m2: float
    rho_kg_m3: float
    cd: float
    base_xi_compression: float
    base_xi_extension: float

    @property
    def K(self) -> float:
        """Orifice gain: F = K v^2 / A^2, K = rho Ap^3 / (2 cd^2)."""
        return self.rho_kg_m3 * self.piston_area_m2 ** 3 / (2.0 * self.cd ** 2)


@dataclass(frozen=True)
class SensorSpec:
    range: float        # full scale, +/- (stroke: 0..range)
    noise_density: float  # per sqrt(Hz) (white noise, sampled at the read rate)
    resolution: float   # quantisation step
    bias: float         # constant offset (the accelerometer's is in m/s^2)


@dataclass(frozen=True)
class SensorParams:
    sample_rate_hz: float
    accelerometer: SensorSpec
    force: SensorSpec
    stroke: SensorSpec


@dataclass(frozen=True)
class NonlinearParams:
    """Multibody variant: tyre table + hydraulic damper (see docs/physics.md)."""
    tire_table: str             # CSV in sim_plant/data/ (or a path relative to the rig file)
    tire_pressure_bar: float    # interpolated between the table's pressure columns
    # Damper: F = sign(v) * (bleed * |v| below the knee, orifice quadratic above), per direction,
    # the four tuning parameters being the low/high speed coefficients of each direction.
    c_low_compression: float    # N s/m  (bleed, linear, low speed)
    c_low_extension: float      # N s/m
    k_high_compression: float   # N s^2/m^2 (orifice, quadratic, high speed)
    k_high_extension: float     # N s^2/m^2
    v_knee: float               # m/s: transition low -> high speed law (0: pure quadratic)
    blowoff_force: float        # N: relief valve caps |F| (continuous), 0 = none
    blowoff_slope: float        # N s/m above the relief
    friction_N: float           # Coulomb friction amplitude
    friction_v: float           # m/s: tanh smoothing velocity
    position_gain: float        # 1/m: F *= (1 + position_gain * stroke), the paper's position term


@dataclass(frozen=True)
class Rig:
    name: str
    source: str
    g: float
    mq: float
    ms: float
    mns: float
    kq: float
    xi_q: float
    ks: float
    xi_compression: float
    xi_extension: float
    stroke_max: float
    kp: float
    endstop_k: float
    endstop_c: float
    drop_max: float
    valve: ValveParams
    active_force_max: float
    sensors: SensorParams
    nonlinear: NonlinearParams
    # linear model's damper: F *= max(0, 1 + position_gain * stroke) (1/m; optional, 0: off)
    position_gain: float = 0.0
    nonlinear_dir: str = field(default="", compare=False)

    @property
    def f_q(self) -> float:
        """Upper system's proper frequency (Hz) on a fixed base: sqrt(kq/mq)/(2 pi)."""
        return math.sqrt(self.kq / self.mq) / (2.0 * math.pi)

    @property
    def cq(self) -> float:
        return 2.0 * self.xi_q * math.sqrt(self.kq * self.mq)

    def cs(self, xi: float) -> float:
        """Suspension damping coefficient for a rate xi = cs / (2 sqrt(ks ms))."""
        return 2.0 * xi * math.sqrt(self.ks * self.ms)

    @property
    def cs_compression(self) -> float:
        return self.cs(self.xi_compression)

    @property
    def cs_extension(self) -> float:
        return self.cs(self.xi_extension)

    @property
    def m_total(self) -> float:
        return self.mq + self.ms + self.mns

    def static_deflections(self) -> dict[str, float]:
        """Spring deflections of the rig at rest on the ground (m g / k per spring)."""
        return {"upper": self.mq * self.g / self.kq,
                "suspension": (self.mq + self.ms) * self.g / self.ks,
                "tire": self.m_total * self.g / self.kp}


_REQUIRED = ("masses", "upper", "suspension", "tire")
_OPTIONAL = ("name", "gravity", "endstop", "limits", "valve", "active", "sensors", "nonlinear")
_POSITIVE, _NONNEG, _ANY = "positive", "non-negative", "any"

_SECTION_KEYS: dict[str, dict[str, str]] = {
    "masses": {"mq": _POSITIVE, "ms": _POSITIVE, "mns": _POSITIVE},
    "suspension": {"ks": _POSITIVE, "xi_compression": _NONNEG, "xi_extension": _NONNEG,
                   "stroke_max": _POSITIVE, "position_gain": _ANY},
    "tire": {"kp": _POSITIVE},
    "endstop": {"k": _POSITIVE, "c": _NONNEG},
    "limits": {"drop_max": _POSITIVE},
    "active": {"force_max": _POSITIVE},
    "valve": {"i_deadband_mA": _NONNEG, "i_sat_mA": _POSITIVE, "i_max_mA": _POSITIVE,
              "hysteresis_mA": _NONNEG, "bandwidth_hz": _POSITIVE, "damping": _POSITIVE,
              "piston_area_m2": _POSITIVE, "area_open_m2": _POSITIVE, "area_min_m2": _POSITIVE,
              "rho_kg_m3": _POSITIVE, "cd": _POSITIVE, "base_xi_compression": _NONNEG,
              "base_xi_extension": _NONNEG},
    "nonlinear": {"tire_table": "str", "tire_pressure_bar": _POSITIVE,
                  "c_low_compression": _NONNEG, "c_low_extension": _NONNEG,
                  "k_high_compression": _NONNEG, "k_high_extension": _NONNEG,
                  "v_knee": _NONNEG, "blowoff_force": _NONNEG, "blowoff_slope": _NONNEG,
                  "friction_N": _NONNEG, "friction_v": _POSITIVE, "position_gain": _ANY},
}
_SENSOR_KEYS = {"range": _POSITIVE, "noise_density": _NONNEG, "resolution": _NONNEG, "bias": _ANY}


def default_rig_path() -> Path:
    return Path(str(resources.files("sim_plant") / "rigs" / "default.yaml"))


def _read_yaml(path: Path) -> dict:
    try:
        text = path.read_text()
    except OSError as e:
        raise RigError(f"{path}: cannot read rig file: {e.strerror or e}") from None
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f" (line {mark.line + 1})" if mark is not None else ""
        raise RigError(f"{path}: not valid YAML{where}: {getattr(e, 'problem', e)}") from None
    if not isinstance(doc, dict):
        raise RigError(f"{path}: a rig file must be a mapping of sections, got {type(doc).__name__}")
    return doc


class _Reader:
    def __init__(self, path: Path):
        self.path = path

    def fail(self, key: str, msg: str):
        raise RigError(f"{self.path}: {key}: {msg}")

    def number(self, key: str, value: Any, kind: str) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            self.fail(key, f"expected a number, got {value!r}")
        v = float(value)
        if not math.isfinite(v):
            self.fail(key, f"must be finite, got {value!r}")
        if kind == _POSITIVE and v <= 0:
            self.fail(key, f"must be > 0, got {value!r}")
        if kind == _NONNEG and v < 0:
            self.fail(key, f"must be >= 0, got {value!r}")
        return v

    def section(self, doc: dict, key: str, spec: dict[str, str], need: set[str] | None = None,
                prefix: str = "") -> dict[str, Any]:
        sec = doc[key]
        name = prefix + key
        if not isinstance(sec, dict):
            self.fail(name, f"expected a mapping, got {type(sec).__name__}")
        unknown = sorted(set(sec) - set(spec))
        if unknown:
            self.fail(f"{name}.{unknown[0]}", f"unknown key (known: {', '.join(spec)})")
        need = set(spec) if need is None else need
        missing = [k for k in spec if k in need and k not in sec]
        if missing:
            self.fail(f"{name}.{missing[0]}", "missing key")
        out = {}
        for k, kind in spec.items():
            if k not in sec:
                continue
            if kind == "str":
                if not isinstance(sec[k], str) or not sec[k]:
                    self.fail(f"{name}.{k}", f"expected a file name, got {sec[k]!r}")
                out[k] = sec[k]
            else:
                out[k] = self.number(f"{name}.{k}", sec[k], kind)
        return out


def _parse(doc: dict, path: Path, defaults: dict | None) -> Rig:
    r = _Reader(path)
    unknown = sorted(set(doc) - set(_REQUIRED) - set(_OPTIONAL), key=str)
    if unknown:
        r.fail(str(unknown[0]), f"unknown section (known: {', '.join(_REQUIRED + _OPTIONAL)})")
    for name in _REQUIRED:
        if name not in doc:
            r.fail(name, "missing section")
    if defaults is not None:
        # Optional sections not given come from the packaged default rig (already validated).
        doc = {**{k: v for k, v in defaults.items() if k in _OPTIONAL}, **doc}
    for name in _OPTIONAL:
        if name not in doc:
            r.fail(name, "missing section")

    m = r.section(doc, "masses", _SECTION_KEYS["masses"])
    # upper: {kq, xi} or {f_q, xi}, exactly one of kq / f_q.
    up_spec = {"kq": _POSITIVE, "f_q": _POSITIVE, "xi": _NONNEG}
    up = r.section(doc, "upper", up_spec, need={"xi"})
    if ("kq" in up) == ("f_q" in up):
        r.fail("upper.kq", "give exactly one of kq or f_q")
    kq = up["kq"] if "kq" in up else m["mq"] * (2.0 * math.pi * up["f_q"]) ** 2
    s = r.section(doc, "suspension", _SECTION_KEYS["suspension"],
                  need=set(_SECTION_KEYS["suspension"]) - {"position_gain"})
    t = r.section(doc, "tire", _SECTION_KEYS["tire"])
    es = r.section(doc, "endstop", _SECTION_KEYS["endstop"])
    lim = r.section(doc, "limits", _SECTION_KEYS["limits"])
    act = r.section(doc, "active", _SECTION_KEYS["active"])
    v = r.section(doc, "valve", _SECTION_KEYS["valve"])
    if v["i_sat_mA"] <= v["i_deadband_mA"]:
        r.fail("valve.i_sat_mA", f"must exceed i_deadband_mA ({v['i_deadband_mA']:g})")
    if v["i_max_mA"] < v["i_sat_mA"]:
        r.fail("valve.i_max_mA", f"must be >= i_sat_mA ({v['i_sat_mA']:g})")
    if v["area_min_m2"] >= v["area_open_m2"]:
        r.fail("valve.area_min_m2", f"must be < area_open_m2 ({v['area_open_m2']:g})")
    nl = r.section(doc, "nonlinear", _SECTION_KEYS["nonlinear"])

    sens = doc["sensors"]
    if not isinstance(sens, dict):
        r.fail("sensors", f"expected a mapping, got {type(sens).__name__}")
    sens_keys = ("sample_rate_hz", "accelerometer", "force", "stroke")
    for k in sens:
        if k not in sens_keys:
            r.fail(f"sensors.{k}", f"unknown key (known: {', '.join(sens_keys)})")
    for k in sens_keys:
        if k not in sens:
            r.fail(f"sensors.{k}", "missing key")
    specs = {k: SensorSpec(**r.section(sens, k, _SENSOR_KEYS, prefix="sensors."))
             for k in sens_keys[1:]}
    rate = r.number("sensors.sample_rate_hz", sens["sample_rate_hz"], _POSITIVE)

    g = r.number("gravity", doc["gravity"], _POSITIVE)
    name = doc["name"]
    if not isinstance(name, str):
        r.fail("name", f"expected a string, got {name!r}")
    return Rig(name=name, source=str(path), g=g, mq=m["mq"], ms=m["ms"], mns=m["mns"], kq=kq,
               xi_q=up["xi"], ks=s["ks"], xi_compression=s["xi_compression"],
               xi_extension=s["xi_extension"], stroke_max=s["stroke_max"], kp=t["kp"],
               position_gain=s.get("position_gain", 0.0),
               endstop_k=es["k"], endstop_c=es["c"], drop_max=lim["drop_max"],
               valve=ValveParams(**v), active_force_max=act["force_max"],
               sensors=SensorParams(sample_rate_hz=rate, **specs),
               nonlinear=NonlinearParams(**nl), nonlinear_dir=str(path.parent))


def load_rig(path: str | Path | None = None) -> Rig:
    """Load and validate a rig file (None: the packaged default rig)."""
    dpath = default_rig_path()
    ddoc = _read_yaml(dpath)
    if path is None:
        return _parse(ddoc, dpath, None)
    p = Path(path)
    return _parse(_read_yaml(p), p, ddoc)
