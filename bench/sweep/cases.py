"""A case (one offline drop, described by a plain dict) -> a result row (scalars, no traces).

    run_case({"height_m": 0.4, "controller": "pid-mq", "actuator": "semi-active", "seed": 3,
              "config_overrides": {"pid-mq.kp": 300.0}})
    -> {"height_m": 0.4, ..., "config:pid-mq.kp": 300.0, "first_peak_mq_mps2": ..., "outcome": "ok"}

Case keys (CASE_DEFAULTS): height_m (required), controller, actuator ("passive" with controller
passive = the nominal passive damper without a valve, as bench-sim), rig (file or None = packaged),
rig_overrides ({"suspension.ks": 18000.0}: the rig file's key paths, see RIG_KEYS), config (a
controller config file or None = controller/defaults.yaml), config_overrides ({"pid-mq.kp": 300}:
the controller config's section.key), seed (sensor noise), model, substeps, duration_s, rate_hz,
ideal_state. Any other scalar key is carried into the row untouched (a label, a cell name).
"""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from sim_plant.metrics import first_peak_window

CASE_DEFAULTS = {"height_m": None, "controller": "passive", "actuator": "semi-active",
                 "rig": None, "rig_overrides": None, "config": None, "config_overrides": None,
                 "seed": 0, "model": "linear", "substeps": 10, "duration_s": 1.5,
                 "rate_hz": 1000.0, "ideal_state": False}
ACTUATORS = ("passive", "semi-active", "active")
# What a row adds to the case: bench-sim's metrics (sim_plant.metrics.METRIC_KEYS) and these.
EXTRA_METRICS = ("peak_after_window_mq_mps2",  # max |a_mq| after [impact, impact + 1/f_q]
                 "after_window_ratio",          # that / first peak: < 1 = the first peak stays largest
                 "first_peak_ms_mps2", "peak_current_mA", "peak_force_cmd_N")
RESULT_KEYS = ("outcome", "error")

_POS, _NONNEG, _ANY = ">0", ">=0", "any"
# Rig file key path -> (Rig field, sign rule); "valve." / "sensors.X." / "nonlinear." keys map to
# the nested dataclasses' fields of the same name.
RIG_KEYS = {
    "gravity": ("g", _POS), "masses.mq": ("mq", _POS), "masses.ms": ("ms", _POS),
    "masses.mns": ("mns", _POS), "upper.kq": ("kq", _POS), "upper.f_q": ("kq", _POS),
    "upper.xi": ("xi_q", _NONNEG), "suspension.ks": ("ks", _POS),
    "suspension.xi_compression": ("xi_compression", _NONNEG),
    "suspension.xi_extension": ("xi_extension", _NONNEG),
    "suspension.stroke_max": ("stroke_max", _POS),
    "suspension.position_gain": ("position_gain", _ANY), "tire.kp": ("kp", _POS),
    "endstop.k": ("endstop_k", _POS), "endstop.c": ("endstop_c", _NONNEG),
    "limits.drop_max": ("drop_max", _POS), "active.force_max": ("active_force_max", _POS),
}
_NESTED = ("valve", "nonlinear", "sensors")


class CaseError(ValueError):
    """A malformed case: one line naming the case and the key."""


def _number(v, where: str, rule: str = _ANY) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise CaseError(f"{where}: expected a finite number, got {v!r}")
    if (rule == _POS and v <= 0) or (rule == _NONNEG and v < 0):
        raise CaseError(f"{where}: must be {rule[:-1]} 0, got {v!r}")
    return float(v)


def check_case(case, where: str = "case") -> dict:
    """The case with its defaults filled; CaseError (one line) on a bad key or value."""
    if not isinstance(case, dict):
        raise CaseError(f"{where}: expected a mapping, got {type(case).__name__}")
    c = {**CASE_DEFAULTS, **case}
    c["height_m"] = _number(c["height_m"], f"{where}: height_m", _POS)
    from controller.registry import NAMES
    if c["controller"] not in NAMES:
        raise CaseError(f"{where}: controller: {c['controller']!r} is not one of "
                        f"{', '.join(NAMES)}")
    if c["actuator"] not in ACTUATORS:
        raise CaseError(f"{where}: actuator: {c['actuator']!r} is not one of "
                        f"{', '.join(ACTUATORS)}")
    if c["actuator"] == "passive" and c["controller"] != "passive":
        raise CaseError(f"{where}: actuator: passive (no valve) needs controller passive")
    for k in ("seed", "substeps"):
        if isinstance(c[k], bool) or not isinstance(c[k], int) or c[k] < (0 if k == "seed" else 1):
            raise CaseError(f"{where}: {k}: expected an integer >= {0 if k == 'seed' else 1}, "
                            f"got {c[k]!r}")
    for k in ("duration_s", "rate_hz"):
        c[k] = _number(c[k], f"{where}: {k}", _POS)
    if c["model"] not in ("linear", "nonlinear"):
        raise CaseError(f"{where}: model: {c['model']!r} is not one of linear, nonlinear")
    for k in ("rig", "config"):
        if c[k] is not None and not isinstance(c[k], str):
            raise CaseError(f"{where}: {k}: expected a file name or null, got {c[k]!r}")
    for k in ("rig_overrides", "config_overrides"):
        ov = c[k] or {}
        if not isinstance(ov, dict):
            raise CaseError(f"{where}: {k}: expected a mapping of key paths, got "
                            f"{type(ov).__name__}")
        for path, v in ov.items():
            _number(v, f"{where}: {k}.{path}")
            if k == "rig_overrides":
                _rig_target(path, f"{where}: {k}")
            else:
                _config_key(path, f"{where}: {k}.{path}")
    return c


def _config_key(path, where: str) -> None:
    """section.key of the controller config (every config has the defaults' keys)."""
    from controller.registry import default_config
    if not isinstance(path, str) or path.count(".") != 1:
        raise CaseError(f"{where}: expected section.key (e.g. pid-mq.kp)")
    sec, key = path.split(".")
    known = default_config()
    if sec not in known:
        raise CaseError(f"{where}: unknown controller config section (known: "
                        f"{', '.join(known)})")
    if key not in known[sec]:
        raise CaseError(f"{where}: unknown controller config key (known in {sec}: "
                        f"{', '.join(known[sec])})")


def _rig_target(path, where: str):
    if not isinstance(path, str):
        raise CaseError(f"{where}.{path}: expected a rig key path such as suspension.ks")
    if path in RIG_KEYS:
        return RIG_KEYS[path]
    head, _, rest = path.partition(".")
    if head in _NESTED and rest:
        return (path, _ANY)
    raise CaseError(f"{where}.{path}: unknown rig key (known: {', '.join(RIG_KEYS)}, "
                    "valve.*, sensors.*.*, nonlinear.*)")


def apply_rig_overrides(rig, overrides: dict | None, where: str = "rig_overrides"):
    """A copy of `rig` with rig-file key paths set. Applied in the order given; upper.f_q sets kq
    from the (possibly overridden) mq; masses.mq alone keeps kq (the spring), so f_q moves."""
    if not overrides:
        return rig
    for path, v in overrides.items():
        fld, rule = _rig_target(path, where)
        v = _number(v, f"{where}.{path}", rule)
        head, _, rest = path.partition(".")
        if path == "upper.f_q":
            rig = replace(rig, kq=rig.mq * (2.0 * math.pi * v) ** 2)
        elif head in _NESTED and path not in RIG_KEYS:
            rig = _replace_nested(rig, head, rest, v, f"{where}.{path}")
        else:
            rig = replace(rig, **{fld: v})
    return rig


def _replace_nested(rig, head: str, rest: str, v: float, where: str):
    obj = getattr(rig, head)
    if head == "sensors" and "." in rest:
        ch, _, key = rest.partition(".")
        spec = getattr(obj, ch, None)
        if spec is None or ch == "sample_rate_hz" or key not in spec.__dataclass_fields__:
            raise CaseError(f"{where}: unknown rig key")
        return replace(rig, sensors=replace(obj, **{ch: replace(spec, **{key: v})}))
    if rest not in obj.__dataclass_fields__ or not isinstance(getattr(obj, rest), float):
        raise CaseError(f"{where}: unknown rig key")
    return replace(rig, **{head: replace(obj, **{rest: v})})


# --- per process caches: a worker runs thousands of cases on a handful of files -----------------
_RIGS: dict = {}
_CONFIGS: dict = {}


def _rig(path):
    hit = _RIGS.get(path)
    if hit is None:
        from sim_plant.rig import load_rig
        hit = _RIGS[path] = load_rig(path)
    return hit


def controller_config(path, overrides: dict | None, where: str = "config_overrides") -> dict:
    """The validated controller config: file (None = defaults) with section.key overrides."""
    from controller.registry import load_config, validate_config
    base = _CONFIGS.get(path)
    if base is None:
        base = _CONFIGS[path] = load_config(path) if path else validate_config(None)
    if not overrides:
        return base
    cfg = {sec: dict(body) for sec, body in base.items()}
    for key, v in overrides.items():
        _config_key(key, f"{where}.{key}")
        sec, k = key.split(".")
        cfg[sec][k] = v
    return validate_config(cfg, where=where)


def drop(case: dict):
    """The DropResult of a checked case (run_drop with the case's rig, control and seed)."""
    from sim_plant.offline import run_drop
    from sim_plant.sensors import SensorSuite

    from ..offline import make_control
    rig = apply_rig_overrides(_rig(case["rig"]), case["rig_overrides"])
    h = case["height_m"]
    if h > rig.drop_max:
        raise CaseError(f"height_m {h:g}: above the rig's limit of {rig.drop_max:g} m")
    control = None
    if case["actuator"] != "passive":
        cfg = controller_config(case["config"], case["config_overrides"])
        control = make_control(case["controller"], case["actuator"], rig, cfg,
                               ideal_state=case["ideal_state"], drop_height=h,
                               rate_hz=case["rate_hz"])
    return run_drop(rig, h, model=case["model"], control=control, rate_hz=case["rate_hz"],
                    substeps=case["substeps"], duration=case["duration_s"],
                    actuator=case["actuator"], sensors=SensorSuite(rig, seed=case["seed"]))


def window_figures(t, acc_mq, acc_ms, impact_time, f_q: float, first_peak) -> dict:
    """The figures around the first-peak window [impact, impact + 1/f_q] from kinematic
    accelerations: the peak after it, its ratio to the first peak (< 1: the first peak stays
    the largest) and the first peak of ms. None where there is no impact."""
    out = dict.fromkeys(EXTRA_METRICS[:3])
    if impact_time is None or not len(t):
        return out
    win, after = first_peak_window(t, impact_time, f_q)
    if win.any():
        out["first_peak_ms_mps2"] = float(np.max(np.abs(np.asarray(acc_ms)[win])))
    if after.any():
        pa = float(np.max(np.abs(np.asarray(acc_mq)[after])))
        out["peak_after_window_mq_mps2"] = pa
        out["after_window_ratio"] = pa / first_peak if first_peak else None
    return out


def metrics_of(res) -> dict:
    """bench-sim's metrics of a DropResult plus EXTRA_METRICS (floats / bools / None)."""
    m = {k: (v if isinstance(v, (bool, type(None))) else float(v))
         for k, v in res.metrics.items()}
    tr = res.traces
    m.update(window_figures(tr["t"], tr["acc_mq"], tr["acc_ms"], m.get("impact_time_s"),
                            res.rig.f_q, m.get("first_peak_mq_mps2")))
    m["peak_current_mA"] = float(np.max(tr["current_mA"]))
    m["peak_force_cmd_N"] = float(np.max(np.abs(tr["force_cmd_N"])))
    return m


def case_columns(case: dict) -> dict:
    """The case as row scalars: overrides flattened to `rig:PATH` / `config:SECTION.KEY`."""
    row = {}
    for k, v in case.items():
        if k in ("rig_overrides", "config_overrides"):
            tag = "rig" if k == "rig_overrides" else "config"
            for path, x in (v or {}).items():
                row[f"{tag}:{path}"] = x
        elif v is None or isinstance(v, (bool, int, float, str)):
            row[k] = v
    return row


def run_case(case: dict) -> dict:
    """One offline drop -> its row; a failure is a row with outcome "error" and a one-line reason
    (never an exception: one bad case must not sink a sweep of thousands)."""
    try:
        c = check_case(case)
    except CaseError as e:
        return {**case_columns(case if isinstance(case, dict) else {}), "outcome": "error",
                "error": str(e)}
    row = case_columns(c)
    try:
        row.update(metrics_of(drop(c)))
        row.update(outcome="ok", error=None)
    except Exception as e:  # noqa: BLE001 - recorded in the row, the sweep goes on
        row = error_row(c, e)
    return row


def error_row(case, exc: BaseException) -> dict:
    """The row of a case whose drop never returned (its worker process died...)."""
    msg = str(exc).splitlines()[0] if str(exc) else ""
    return {**case_columns(case if isinstance(case, dict) else {}), "outcome": "error",
            "error": f"{type(exc).__name__}: {msg}"[:300]}


def warm() -> None:
    """Compile / load the plant kernel and the closed-loop path once (a worker's first drop)."""
    run_case({"height_m": 0.05, "controller": "passive", "actuator": "semi-active",
              "duration_s": 0.05})
