"""Tuning scenarios: the operating envelope every candidate is judged on.

A scenario is one offline drop: a height, a scale of the sprung mass ms (the payload the controller
does not know: its model stays the nominal rig's) and a sensor-noise seed. The default envelope is
issue 15's: 0.171, 0.4, 0.474, 0.682 m x ms -10 % / nominal / +10 % x seeds 0, 1 (24 drops).

Scenario file (YAML), either a grid (every key optional, defaults as above):

    heights_m: [0.171, 0.4, 0.474, 0.682]
    ms_scale: [0.9, 1.0, 1.1]
    seeds: [0, 1]
    after_impact_s: 0.5        # simulated time after the impact (bounce, after-window peak)

or an explicit list (with the optional after_impact_s beside it):

    scenarios:
      - {height_m: 0.4, ms_scale: 1.0, seed: 0}

Every error is one line naming the file and the key (`ScenarioError`, a ValueError).
"""
from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, replace
from pathlib import Path

from bench.schema import SchemaError, read_yaml
from sim_plant.rig import Rig

DEFAULT_HEIGHTS = (0.171, 0.4, 0.474, 0.682)
DEFAULT_MS_SCALES = (0.9, 1.0, 1.1)
DEFAULT_SEEDS = (0, 1)
DEFAULT_AFTER_S = 0.5   # the rebound and any bounce come within ~0.3 s of the impact
_GRID_KEYS = ("heights_m", "ms_scale", "seeds", "after_impact_s")
_ITEM_KEYS = ("height_m", "ms_scale", "seed")


class ScenarioError(SchemaError):
    """Bad scenario file: one line naming the file and the key."""


@dataclass(frozen=True)
class Scenario:
    height_m: float
    ms_scale: float = 1.0
    seed: int = 0
    after_impact_s: float = DEFAULT_AFTER_S

    @property
    def drop_label(self) -> str:
        """Height and ms only: what names a drop the sensor seed does not enter (the bound)."""
        pct = 100.0 * (self.ms_scale - 1.0)
        ms = "nominal" if abs(pct) < 1e-9 else f"{pct:+.0f} %"
        return f"{self.height_m:g} m, ms {ms}"

    @property
    def label(self) -> str:
        return f"{self.drop_label}, seed {self.seed}"

    def rig(self, rig: Rig) -> Rig:
        """The plant of this scenario: the rig with ms scaled, the same damper hardware (its
        coefficients in N s/m: the rig states them as rates of 2 sqrt(ks ms), rescaled here)."""
        k = self.ms_scale
        if k == 1.0:
            return rig
        r = 1.0 / math.sqrt(k)
        v = rig.valve
        return replace(rig, ms=rig.ms * k, xi_compression=rig.xi_compression * r,
                       xi_extension=rig.xi_extension * r,
                       valve=replace(v, base_xi_compression=v.base_xi_compression * r,
                                     base_xi_extension=v.base_xi_extension * r))

    def duration(self, rig: Rig) -> float:
        """Release to impact plus after_impact_s."""
        return math.sqrt(2.0 * self.height_m / rig.g) + self.after_impact_s


def default_scenarios() -> list[Scenario]:
    return grid(DEFAULT_HEIGHTS, DEFAULT_MS_SCALES, DEFAULT_SEEDS)


def grid(heights, ms_scales=(1.0,), seeds=(0,), after_s: float = DEFAULT_AFTER_S) -> list[Scenario]:
    # the highest, heaviest drops first: they bind the stroke, so a summary reads worst first
    return [Scenario(float(h), float(m), int(s), float(after_s)) for h, m, s in
            itertools.product(sorted(heights, reverse=True), sorted(ms_scales, reverse=True),
                              seeds)]


def describe(scenarios: list[Scenario]) -> str:
    """One line for a header: the grid's axes, or the count."""
    hs = sorted({s.height_m for s in scenarios})
    ms = sorted({s.ms_scale for s in scenarios})
    sd = sorted({s.seed for s in scenarios})
    if len(hs) * len(ms) * len(sd) == len(scenarios):
        return (f"{len(scenarios)} drops: heights {', '.join(f'{h:g}' for h in hs)} m x ms scale "
                f"{', '.join(f'{m:g}' for m in ms)} x sensor seeds {', '.join(map(str, sd))}")
    return f"{len(scenarios)} drops (heights {hs[0]:g}..{hs[-1]:g} m)"


def _number(where: str, v, lo: float, hi: float, integer: bool = False):
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ScenarioError(f"{where}: expected a number, got {v!r}")
    if integer and int(v) != v:
        raise ScenarioError(f"{where}: expected an integer, got {v!r}")
    if not lo <= v <= hi:
        raise ScenarioError(f"{where}: must be in [{lo:g}, {hi:g}], got {v!r}")
    return int(v) if integer else float(v)


def _list(where: str, v, lo: float, hi: float, integer: bool = False) -> list:
    if not isinstance(v, list) or not v:
        raise ScenarioError(f"{where}: expected a non-empty list, got {v!r}")
    return [_number(f"{where}[{i}]", x, lo, hi, integer) for i, x in enumerate(v)]


def parse_scenarios(doc, rig: Rig, where: str = "scenarios") -> list[Scenario]:
    """A parsed scenario document -> scenarios; heights within the rig's drop limit."""
    if not isinstance(doc, dict) or not doc:
        raise ScenarioError(f"{where}: expected a mapping (heights_m/ms_scale/seeds or "
                            f"scenarios), got {type(doc).__name__}")
    hmax = rig.drop_max
    after = _number(f"{where}: after_impact_s", doc.get("after_impact_s", DEFAULT_AFTER_S),
                    0.2, 5.0)
    if "scenarios" in doc:
        extra = sorted(set(doc) - {"scenarios", "after_impact_s"})
        if extra:
            raise ScenarioError(f"{where}: {extra[0]}: not allowed beside an explicit "
                                "scenarios list")
        items = doc["scenarios"]
        if not isinstance(items, list) or not items:
            raise ScenarioError(f"{where}: scenarios: expected a non-empty list")
        out = []
        for i, it in enumerate(items):
            w = f"{where}: scenarios[{i}]"
            if not isinstance(it, dict):
                raise ScenarioError(f"{w}: expected a mapping, got {it!r}")
            bad = sorted(set(it) - set(_ITEM_KEYS), key=str)
            if bad:
                raise ScenarioError(f"{w}.{bad[0]}: unknown key (known: {', '.join(_ITEM_KEYS)})")
            if "height_m" not in it:
                raise ScenarioError(f"{w}.height_m: missing key")
            out.append(Scenario(_number(f"{w}.height_m", it["height_m"], 1e-3, hmax),
                                _number(f"{w}.ms_scale", it.get("ms_scale", 1.0), 0.5, 2.0),
                                _number(f"{w}.seed", it.get("seed", 0), 0, 2 ** 31, True),
                                after))
        return out
    bad = sorted(set(doc) - set(_GRID_KEYS), key=str)
    if bad:
        raise ScenarioError(f"{where}: {bad[0]}: unknown key (known: "
                            f"{', '.join(_GRID_KEYS)}, scenarios)")
    hs = _list(f"{where}: heights_m", doc.get("heights_m", list(DEFAULT_HEIGHTS)), 1e-3, hmax)
    ms = _list(f"{where}: ms_scale", doc.get("ms_scale", list(DEFAULT_MS_SCALES)), 0.5, 2.0)
    sd = _list(f"{where}: seeds", doc.get("seeds", list(DEFAULT_SEEDS)), 0, 2 ** 31, True)
    return grid(hs, ms, sd, after)


def load_scenarios(path: str | Path | None, rig: Rig) -> list[Scenario]:
    """Read a scenario file (None: the default envelope)."""
    if path is None:
        return default_scenarios()
    p = Path(path)
    doc = read_yaml(p, ScenarioError, "scenario file")
    return parse_scenarios(doc, rig, str(p))
