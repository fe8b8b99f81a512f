"""The controller's own model of the rig (never imports sim_plant; bench builds it from a Rig).

Geometry convention (same as the plant, docs/physics.md): every spring is at its free length at
release (the rig falls rigidly), so the suspension spring force on ms is ks * stroke and the upper
spring force on ms is kq * (Zq - Zms) with positions counted from release.
"""
from __future__ import annotations

import math
from dataclasses import MISSING, dataclass, fields
from typing import Any, Mapping


class ModelError(ValueError):
    """Bad plant model mapping: the message names the key."""


@dataclass(frozen=True, slots=True)
class PlantModel:
    mq: float
    ms: float
    mns: float
    kq: float
    cq: float
    ks: float
    cs_compression: float        # nominal passive damper (the paper's 60 %)
    cs_extension: float          # nominal passive damper (the paper's 90 %)
    kp: float
    stroke_max: float
    g: float = 9.81
    cs_base_compression: float = 0.0   # softer base setting used with the servo valve
    cs_base_extension: float = 0.0
    active_force_max: float = 3000.0

    @property
    def f_q(self) -> float:
        """Upper system's proper frequency (Hz) on a fixed base."""
        return math.sqrt(self.kq / self.mq) / (2.0 * math.pi)

    @property
    def period_q(self) -> float:
        return 1.0 / self.f_q

    def cs_nominal(self, v_rel: float) -> float:
        return self.cs_compression if v_rel > 0.0 else self.cs_extension

    def cs_base(self, v_rel: float) -> float:
        return self.cs_base_compression if v_rel > 0.0 else self.cs_base_extension

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any], where: str = "plant model") -> "PlantModel":
        if not isinstance(data, Mapping):
            raise ModelError(f"{where}: expected a mapping, got {type(data).__name__}")
        names = {f.name: f for f in fields(cls)}
        unknown = sorted(set(data) - set(names), key=str)
        if unknown:
            raise ModelError(f"{where}: {unknown[0]}: unknown key (known: {', '.join(names)})")
        kw = {}
        for name, f in names.items():
            if name not in data:
                if f.default is MISSING:
                    raise ModelError(f"{where}: {name}: missing key")
                continue
            v = data[name]
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ModelError(f"{where}: {name}: expected a finite number, got {v!r}")
            if v < 0 or (v == 0 and name in ("mq", "ms", "mns", "kq", "ks", "kp", "stroke_max",
                                               "g", "active_force_max")):
                raise ModelError(f"{where}: {name}: must be > 0, got {v!r}")
            kw[name] = float(v)
        return cls(**kw)
