"""The tuning objective and its hard constraints, one candidate at a time.

Objective: the first peak of mq's acceleration (`sim_plant.metrics`: max |a_mq| from the impact
over one proper period of mq) per scenario, aggregated as the worst case (default) or the mean.

Hard constraints, on every scenario:
- no bounce (the tyre never leaves the ground after the first contact), no end stop;
- max stroke <= stroke_max - 0.02 m;
- the first peak stays the largest: max |a_mq| after the window <= 1.005 x the first peak;
- actuator bounds: |force| <= active.force_max_N, current <= the valve's i_max (the stack clips to
  them; checked, not assumed).

Feasibility first, lexicographically (Deb's rule): every feasible candidate ranks before every
infeasible one whatever its peak; feasible ones by the objective; infeasible ones by how far down a
fixed scenario order they got before failing, then by the size of the violation there. An
infeasible candidate is never given a score a feasible one could have (`INFEASIBLE` is far above
any peak). The scenarios of a candidate run in that fixed order and stop at the first violation
(the order puts the extremes first, which fail most): the same drops for any worker count.

`evaluate_scenario(case)` is one candidate on one scenario; `evaluate_candidate(task)` one
candidate on all of them (what the optimiser maps over the engine). Both are module-level and take
picklable tuples, so a process pool or a Dask cluster can run them.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

from controller.registry import load_config, validate_config
from sim_plant.offline import run_drop
from sim_plant.rig import Rig, load_rig
from sim_plant.sensors import SensorSuite

from ..offline import make_control
from ..sweep.cases import metrics_of
from .scenarios import Scenario
from .targets import Target, apply_rig, config_mapping

STROKE_MARGIN_M = 0.02
PEAK_RATIO = 1.005
INFEASIBLE = 1.0e6          # energy floor of an infeasible candidate
_PER_SCENARIO = 1.0e3       # per scenario not reached, for the ranking among infeasible ones
OBJECTIVES = ("worst", "mean")


@lru_cache(maxsize=8)
def _rig(path: str | None) -> Rig:
    return load_rig(path)


def drop_row(rig: Rig, scenario: Scenario, controller: str | None, actuator: str,
             config: dict | None = None) -> dict:
    """One drop of a scenario: `rig` is the candidate's (the controller's model); the plant is
    the scenario's variant of it. -> metrics, constraint margins, feasibility."""
    plant = scenario.rig(rig)
    h = scenario.height_m
    control = None
    if controller is not None:
        control = make_control(controller, actuator, rig, config, drop_height=h)
    res = run_drop(plant, h, control=control, actuator=actuator,
                   duration=scenario.duration(plant), sensors=SensorSuite(plant, seed=scenario.seed))
    m = metrics_of(res)
    fp = m["first_peak_mq_mps2"]
    row = {"height_m": h, "ms_scale": scenario.ms_scale, "seed": scenario.seed,
           "first_peak_mq_mps2": fp, "max_stroke_m": m["max_stroke_m"],
           "bounce": bool(m["bounce"]), "endstop_hit": bool(m["endstop_hit"]),
           "peak_force_cmd_N": m["peak_force_cmd_N"], "peak_current_mA": m["peak_current_mA"],
           "after_window_peak_mq_mps2": m["peak_after_window_mq_mps2"] or 0.0}
    if m["impact_time_s"] is None or fp is None:
        row.update(feasible=False, violation=100.0, why="no impact")
        return row
    fmax = validate_config(config)["active"]["force_max_N"] if actuator == "active" else math.inf
    row.update(_violation(row, rig.stroke_max - STROKE_MARGIN_M, fmax, rig.valve.i_max_mA))
    return row


def _violation(row: dict, stroke_lim: float, force_max: float, i_max: float) -> dict:
    """Each constraint's excess, normalised to about 1 for a clear miss; 0 on all: feasible."""
    parts = {
        "bounce": 1.0 if row["bounce"] else 0.0,
        "end stop": 1.0 if row["endstop_hit"] else 0.0,
        "stroke": max(0.0, row["max_stroke_m"] - stroke_lim) / 0.01,
        "first peak not largest": max(0.0, row["after_window_peak_mq_mps2"]
                                      / row["first_peak_mq_mps2"] - PEAK_RATIO) / 0.01,
        "force bound": max(0.0, row["peak_force_cmd_N"] - force_max - 1e-6) / 100.0,
        "current bound": max(0.0, row["peak_current_mA"] - i_max - 1e-9),
    }
    v = sum(parts.values())
    return {"feasible": v == 0.0, "violation": v,
            "why": ", ".join(k for k, x in parts.items() if x > 0.0)}


def scenario_order(scenarios: list[Scenario]) -> list[Scenario]:
    """The fixed evaluation order: per seed, the extremes of the envelope first (highest and
    heaviest, lowest and lightest: where the stroke and the bounce constraints bind)."""
    hs = sorted({s.height_m for s in scenarios})
    ms = sorted({s.ms_scale for s in scenarios})

    def spread(v, vals):
        lo, hi = vals[0], vals[-1]
        return 0.0 if hi == lo else abs((v - lo) / (hi - lo) - 0.5)

    return sorted(scenarios, key=lambda s: (s.seed, -(spread(s.height_m, hs)
                                                      + spread(s.ms_scale, ms)),
                                            -s.height_m, -s.ms_scale))


@dataclass(frozen=True)
class Spec:
    """Everything a worker needs to evaluate candidates (picklable, small)."""
    target: Target
    rig_path: str | None
    scenarios: tuple[Scenario, ...]     # in evaluation order
    objective: str = "worst"
    stop_at_first_violation: bool = True
    config_path: str | None = None      # a controller config the candidates' keys go over


@lru_cache(maxsize=8)
def _config(path: str) -> dict:
    return load_config(path)


def candidate_setup(spec: Spec, x) -> tuple[Rig, dict | None]:
    rig_over, cfg_over = spec.target.overrides(x)
    rig = apply_rig(_rig(spec.rig_path), rig_over)
    cfg = config_mapping(cfg_over) if cfg_over else None
    if spec.config_path is not None:
        base = {sec: dict(body) for sec, body in _config(spec.config_path).items()}
        for sec, body in (cfg or {}).items():
            base[sec].update(body)
        cfg = base
    return rig, cfg


def evaluate_scenario(case: tuple) -> dict:
    """case = (spec, x, scenario index) -> the scenario's row (an error becomes an infeasible
    row naming it: a campaign never loses the other drops)."""
    spec, x, i = case
    sc = spec.scenarios[i]
    try:
        rig, cfg = candidate_setup(spec, x)
        return drop_row(rig, sc, spec.target.controller, spec.target.actuator, cfg)
    except (ValueError, ArithmeticError) as e:
        return {"height_m": sc.height_m, "ms_scale": sc.ms_scale, "seed": sc.seed,
                "feasible": False, "violation": 100.0, "why": f"error: {e}"}


def aggregate(values: list[float], objective: str) -> float:
    return max(values) if objective == "worst" else sum(values) / len(values)


def score(spec: Spec, rows: list[dict]) -> dict:
    """Rows of one candidate (in evaluation order, possibly stopped at a violation) -> energy."""
    n = len(spec.scenarios)
    bad = next((k for k, r in enumerate(rows) if not r["feasible"]), None)
    if bad is None and len(rows) == n:
        value = aggregate([r["first_peak_mq_mps2"] for r in rows], spec.objective)
        return {"energy": value, "value": value, "feasible": True}
    k = len(rows) if bad is None else bad
    v = rows[k]["violation"] if bad is not None else 0.0
    return {"energy": INFEASIBLE + _PER_SCENARIO * (n - k) + min(v, _PER_SCENARIO - 1.0),
            "value": None, "feasible": False,
            "why": f"{rows[k]['why']} at {spec.scenarios[k].label}" if bad is not None else ""}


def max_drops(spec: Spec) -> int:
    """The most drops evaluate_candidate can spend on one candidate (none violated)."""
    if spec.target.controller is None:  # as evaluate_candidate: one drop per (height, ms)
        return len({(s.height_m, s.ms_scale) for s in spec.scenarios})
    return len(spec.scenarios)


def evaluate_candidate(task: tuple) -> dict:
    """task = (spec, x) -> {"energy", "value", "feasible", "drops", "rows"}: the scenarios in
    order, stopping at the first violation unless spec says otherwise."""
    spec, x = task
    rows, seen = [], {}
    passive = spec.target.controller is None
    drops = 0
    for i, sc in enumerate(spec.scenarios):
        # no controller: the sensor seed changes the readings, not the drop (run once)
        key = (sc.height_m, sc.ms_scale)
        if passive and key in seen:
            r = dict(seen[key], seed=sc.seed)
        else:
            r = evaluate_scenario((spec, x, i))
            seen[key] = r
            drops += 1
        rows.append(r)
        if not r["feasible"] and spec.stop_at_first_violation:
            break
    out = score(spec, rows)
    out["drops"] = drops
    out["rows"] = rows
    return out
