"""What bench-tune tunes: a target is a controller (or none), an actuator and its parameters.

Each parameter lives in the rig (a key path such as `suspension.xi_compression`) or in the
controller config (`pid-mq.kp`), has search bounds and may be searched on a log scale. A candidate
vector x maps to (rig overrides, config overrides); the tools apply them as a rig file and a
controller config would (`apply_rig`, `config_mapping`), so the files bench-tune writes reproduce
the tuned drops exactly.

Targets (issue 15):
- `passive-law`: the rig's passive damper law: compression and extension rates and the stroke
  term `suspension.position_gain` (F = c(v) v max(0, 1 + gain stroke)); no controller.
- `pid-ms`, `pid-mq`, `smc` on the semi-active (default) or active actuator: the law's gains.
- `semi-active`: the valve's base damper setting (rig), the spool preset before impact and one
  law's gains (config), with the rig's valve as it is; the law is given (`law=`).
- `check`: nothing tuned; a law (or the passive rig) with its config judged on the scenarios.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any, Mapping

from sim_plant.rig import Rig

from ..sweep.cases import apply_rig_overrides

TARGETS = ("passive-law", "pid-ms", "pid-mq", "smc", "semi-active", "bound", "check")
LAW_TARGETS = ("pid-ms", "pid-mq", "smc")
ACTUATORS = ("active", "semi-active")
# the rig's actuator, as bench-run and bench-sim default to (active is simulation only)
DEFAULT_ACTUATOR = "semi-active"


class TargetError(ValueError):
    """A bad target / actuator / law combination: one line."""


@dataclass(frozen=True)
class Param:
    key: str            # "rig:<section>.<key>" or "config:<section>.<key>"
    lo: float
    hi: float
    log: bool = False   # searched as log10(value) between log10(lo) and log10(hi)

    @property
    def where(self) -> str:
        return self.key.split(":", 1)[0]

    @property
    def path(self) -> str:
        return self.key.split(":", 1)[1]

    @property
    def bounds(self) -> tuple[float, float]:
        return (math.log10(self.lo), math.log10(self.hi)) if self.log else (self.lo, self.hi)

    def value(self, x: float) -> float:
        # 6 significant digits: what the written file holds is what was evaluated
        return float(f"{(10.0 ** x if self.log else x):.6g}")


# Search bounds: wide around the hand-tuned defaults (controller/defaults.yaml, docs/physics.md).
# handover_s: the fade to passive after the window (a step of force kicks mq: the after-window
# constraint); at most HANDOVER_MAX_S, which the bound's window covers
HANDOVER_MAX_S = 0.03
_PID = (Param("kp", 0.0, 1000.0), Param("ti", 0.01, 10.0, log=True), Param("td", 0.0, 0.08),
        Param("handover_s", 0.0, HANDOVER_MAX_S))
_SMC = (Param("lambda", 5.0, 200.0, log=True), Param("k", 0.0, 60.0),
        Param("phi", 0.01, 1.0, log=True), Param("ramp_s", 0.01, 0.15),
        Param("travel_m", 0.10, 0.28), Param("handover_s", 0.0, HANDOVER_MAX_S),
        Param("anchor_delay_s", 0.0, 0.02))
_LAW_PARAMS = {"pid-ms": _PID, "pid-mq": _PID, "smc": _SMC}
_PASSIVE = (Param("rig:suspension.xi_compression", 0.05, 1.2),
            Param("rig:suspension.xi_extension", 0.3, 1.5),
            Param("rig:suspension.position_gain", 0.0, 30.0))
_SEMI_BASE = (Param("rig:valve.base_xi_compression", 0.0, 0.6),
              Param("rig:valve.base_xi_extension", 0.3, 1.2),
              Param("config:semi_active.preset_speed_mps", 0.0, 4.0))

@dataclass(frozen=True)
class Target:
    name: str                 # passive-law | pid-ms | pid-mq | smc | semi-active
    controller: str | None    # the law run in every drop (None: the passive rig)
    actuator: str             # passive | active | semi-active (the plant's)
    params: tuple[Param, ...]

    @property
    def bounds(self) -> list[tuple[float, float]]:
        return [p.bounds for p in self.params]

    @property
    def label(self) -> str:
        if self.name == "check":
            return f"{self.controller or 'passive'} --actuator {self.actuator}"
        if self.controller is None:
            return self.name
        if self.name == "semi-active":
            return f"semi-active ({self.controller})"
        return f"{self.name} --actuator {self.actuator}"

    def values(self, x) -> dict[str, float]:
        """Candidate vector -> {key: value} (rounded as written to the output files)."""
        return {p.key: p.value(float(v)) for p, v in zip(self.params, x)}

    def overrides(self, x) -> tuple[dict, dict]:
        """-> (rig overrides {path: value}, config overrides {path: value})."""
        rig, cfg = {}, {}
        for key, v in self.values(x).items():
            where, path = key.split(":", 1)
            (rig if where == "rig" else cfg)[path] = v
        return rig, cfg

    def writes_rig(self) -> bool:
        return any(p.where == "rig" for p in self.params)

    def writes_config(self) -> bool:
        return any(p.where == "config" for p in self.params)


def make_target(name: str, actuator: str | None = None, law: str | None = None) -> Target:
    """The target by name; actuator for the laws (default semi-active, DEFAULT_ACTUATOR), law
    for semi-active (default smc)."""
    if name not in TARGETS or name == "bound":
        raise TargetError(f"unknown target {name!r} (known: {', '.join(TARGETS)})")
    if name == "check":  # nothing tuned: a law (or the passive rig) judged on the scenarios
        if law in (None, "passive") and actuator is None:
            return Target(name, None, "passive", ())
        return Target(name, law or "passive", actuator or DEFAULT_ACTUATOR, ())
    if name == "passive-law":
        if actuator not in (None, "passive") or law is not None:
            raise TargetError("passive-law tunes the passive damper: no --actuator or --law")
        return Target(name, None, "passive", _PASSIVE)
    if name == "semi-active":
        if actuator not in (None, "semi-active"):
            raise TargetError("semi-active: the actuator is the valve (no --actuator active)")
        law = law or "smc"
        if law not in LAW_TARGETS:
            raise TargetError(f"--law: unknown {law!r} (known: {', '.join(LAW_TARGETS)})")
        return Target(name, law, "semi-active", _SEMI_BASE + _config_params(law))
    if law is not None:
        raise TargetError(f"--law is for the semi-active target, not {name}")
    actuator = actuator or DEFAULT_ACTUATOR
    if actuator not in ACTUATORS:
        raise TargetError(f"--actuator: unknown {actuator!r} (known: {', '.join(ACTUATORS)})")
    return Target(name, name, actuator, _config_params(name))


def _config_params(law: str) -> tuple[Param, ...]:
    return tuple(replace(p, key=f"config:{law}.{p.key}") for p in _LAW_PARAMS[law])


def apply_rig(rig: Rig, overrides: Mapping[str, float]) -> Rig:
    """The rig with the target's key paths set (the sweep engine's rule: the rig file's paths)."""
    return apply_rig_overrides(rig, dict(overrides))


def config_mapping(overrides: Mapping[str, Any]) -> dict:
    """{"pid-mq.kp": 240} -> {"pid-mq": {"kp": 240}} (a controller config document)."""
    out: dict = {}
    for path, v in overrides.items():
        sec, key = path.split(".", 1)
        out.setdefault(sec, {})[key] = v
    return out


def rig_document(doc: Mapping, default_doc: Mapping, overrides: Mapping[str, float]) -> dict:
    """A rig file's YAML document with overrides set (a section the file leaves to the default
    rig is copied in whole first: a section given is validated in full)."""
    out = {k: (dict(v) if isinstance(v, Mapping) else v) for k, v in doc.items()}
    for path, v in overrides.items():
        sec, key = path.split(".", 1)
        if sec not in out:
            out[sec] = dict(default_doc[sec])
        out[sec][key] = float(v)
    return out
