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

from bench.schema import REQUIRED, Num, Section, SchemaError, Str, check, fail, read_yaml


class RigError(SchemaError):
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
    nonlinear_dir: str = field(default="", compare=False)
    # the linear model's damper: F *= max(0, 1 + position_gain * stroke) (1/m; 0: off)
    position_gain: float = 0.0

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


_POS, _NONNEG, _ANY = Num(gt=0), Num(ge=0), Num()
_OPTIONAL = ("name", "gravity", "endstop", "limits", "valve", "active", "sensors", "nonlinear")
_SENSOR = Section({"range": _POS, "noise_density": _NONNEG, "resolution": _NONNEG, "bias": _ANY},
                  default=REQUIRED)


def _sec(fields: dict) -> Section:
    return Section(fields, default=REQUIRED)


SCHEMA = Section({
    "name": Str(),
    "gravity": _POS,
    "masses": _sec({"mq": _POS, "ms": _POS, "mns": _POS}),
    # {kq, xi} or {f_q, xi}: exactly one of kq / f_q
    "upper": _sec({"kq": Num(None, gt=0), "f_q": Num(None, gt=0), "xi": _NONNEG}),
    "suspension": _sec({"ks": _POS, "xi_compression": _NONNEG, "xi_extension": _NONNEG,
                        "stroke_max": _POS, "position_gain": Num(0.0)}),
    "tire": _sec({"kp": _POS}),
    "endstop": _sec({"k": _POS, "c": _NONNEG}),
    "limits": _sec({"drop_max": _POS}),
    "active": _sec({"force_max": _POS}),
    "valve": _sec({"i_deadband_mA": _NONNEG, "i_sat_mA": _POS, "i_max_mA": _POS,
                   "hysteresis_mA": _NONNEG, "bandwidth_hz": _POS, "damping": _POS,
                   "piston_area_m2": _POS, "area_open_m2": _POS, "area_min_m2": _POS,
                   "rho_kg_m3": _POS, "cd": _POS, "base_xi_compression": _NONNEG,
                   "base_xi_extension": _NONNEG}),
    "sensors": _sec({"sample_rate_hz": _POS, "accelerometer": _SENSOR, "force": _SENSOR,
                     "stroke": _SENSOR}),
    "nonlinear": _sec({"tire_table": Str(), "tire_pressure_bar": _POS,
                       "c_low_compression": _NONNEG, "c_low_extension": _NONNEG,
                       "k_high_compression": _NONNEG, "k_high_extension": _NONNEG,
                       "v_knee": _NONNEG, "blowoff_force": _NONNEG, "blowoff_slope": _NONNEG,
                       "friction_N": _NONNEG, "friction_v": _POS, "position_gain": _ANY}),
})


def default_rig_path() -> Path:
    return Path(str(resources.files("sim_plant") / "rigs" / "default.yaml"))


def _parse(doc: Any, path: Path, defaults: dict | None) -> Rig:
    where = str(path)
    if defaults is not None and isinstance(doc, dict):
        # Optional sections not given come from the packaged default rig (a section given is
        # checked in full: half a valve is an error, not a valve patched from the default).
        doc = {**{k: v for k, v in defaults.items() if k in _OPTIONAL}, **doc}
    d = check(SCHEMA, doc, where, RigError)
    m, up, v = d["masses"], d["upper"], d["valve"]
    if (up["kq"] is None) == (up["f_q"] is None):
        fail(RigError, where, "upper.kq", "give exactly one of kq or f_q")
    kq = up["kq"] if up["kq"] is not None else m["mq"] * (2.0 * math.pi * up["f_q"]) ** 2
    if v["i_sat_mA"] <= v["i_deadband_mA"]:
        fail(RigError, where, "valve.i_sat_mA", f"must exceed i_deadband_mA "
                                                f"({v['i_deadband_mA']:g})", v["i_sat_mA"])
    if v["i_max_mA"] < v["i_sat_mA"]:
        fail(RigError, where, "valve.i_max_mA", f"must be >= i_sat_mA ({v['i_sat_mA']:g})",
             v["i_max_mA"])
    if v["area_min_m2"] >= v["area_open_m2"]:
        fail(RigError, where, "valve.area_min_m2",
             f"must be < area_open_m2 ({v['area_open_m2']:g})", v["area_min_m2"])
    if not d["nonlinear"]["tire_table"]:
        fail(RigError, where, "nonlinear.tire_table", "expected a file name", "")
    s, es, sens = d["suspension"], d["endstop"], d["sensors"]
    specs = {k: SensorSpec(**sens[k]) for k in ("accelerometer", "force", "stroke")}
    return Rig(name=d["name"], source=where, g=d["gravity"], mq=m["mq"], ms=m["ms"],
               mns=m["mns"], kq=kq, xi_q=up["xi"], ks=s["ks"], xi_compression=s["xi_compression"],
               xi_extension=s["xi_extension"], stroke_max=s["stroke_max"], kp=d["tire"]["kp"],
               position_gain=s["position_gain"],
               endstop_k=es["k"], endstop_c=es["c"], drop_max=d["limits"]["drop_max"],
               valve=ValveParams(**v), active_force_max=d["active"]["force_max"],
               sensors=SensorParams(sample_rate_hz=sens["sample_rate_hz"], **specs),
               nonlinear=NonlinearParams(**d["nonlinear"]), nonlinear_dir=str(path.parent))


def _read_yaml(path: Path) -> Any:
    return read_yaml(path, RigError, "rig file")


def load_rig(path: str | Path | None = None) -> Rig:
    """Load and validate a rig file (None: the packaged default rig)."""
    dpath = default_rig_path()
    ddoc = _read_yaml(dpath)
    if path is None:
        return _parse(ddoc, dpath, None)
    p = Path(path)
    return _parse(_read_yaml(p), p, ddoc)
