"""bench-run configuration: YAML, strictly validated against a schema with defaults.

Every error is a `ConfigError` with one line naming the file and the dotted key. Unknown keys are
errors (a typo must not silently fall back to a default on a rig).
"""
from __future__ import annotations

import copy
import math
import os
from dataclasses import dataclass
from importlib import resources
from typing import Any

import yaml

MAX_DROP_M = 0.76  # the rig's mechanical limit (3.9 m/s at impact)


class ConfigError(ValueError):
    """One-line message naming file and key."""


@dataclass(frozen=True)
class Spec:
    type: type | tuple
    default: Any = None
    lo: float | None = None
    hi: float | None = None
    choices: tuple | None = None
    nullable: bool = False
    lo_open: bool = False  # lo excluded
    items: type | None = None  # element type for lists


_BUS_INTERFACES = ("unixcan", "virtual", "socketcan")

SCHEMA: dict = {
    "bus": {
        "interface": Spec(str, "unixcan", choices=_BUS_INTERFACES),
        "channel": Spec(str, "dropbench"),
        "bitrate": Spec(int, 1_000_000, lo=10_000, hi=8_000_000),
        "receive_own_messages": Spec(bool, False),
        "dbc": Spec(str, None, nullable=True),  # the rig's DBC: must match drivers/dropbench.dbc
    },
    # The simulated plant; `plant: null` on the real rig.
    "plant": {
        "process": Spec(bool, True),  # separate sim-plant process (real time) vs in-process
        "rig": Spec(str, None, nullable=True),  # rig file; null = sim_plant's packaged default
        "model": Spec(str, "linear", choices=("linear", "nonlinear")),
        "substeps": Spec(int, 10, lo=1, hi=1000),
        "seed": Spec(int, 0, lo=0),
        "perfect_sensors": Spec(bool, False),
        "startup_timeout_s": Spec(float, 10.0, lo=0.1, hi=120.0),
        "priority": Spec(int, 0, lo=0, hi=99),  # SCHED_FIFO for the sim-plant process
    },
    "rig": Spec(str, None, nullable=True),  # rig file for the controller model (lab: the rig's)
    "calibration": Spec(str, None, nullable=True),  # drivers calibration file; null = default
    "loop": {
        "rate_hz": Spec(float, 1000.0, lo=50.0, hi=10_000.0),
        "lockstep": Spec(bool, False),
        "spin_us": Spec(float, 200.0, lo=0.0, hi=5000.0),
        "duration_s": Spec(float, 1.5, lo=0.1, hi=30.0, lo_open=True),  # after release
        "settle_s": Spec(float, 1.0, lo=0.05, hi=30.0),  # after impact -> SETTLED
        "status_hz": Spec(float, 10.0, lo=0.5, hi=100.0),
    },
    "realtime": {
        "priority": Spec(int, 0, lo=0, hi=99),
        "cpus": Spec(list, [], items=int),
        "mlockall": Spec(bool, False),
        "gc_freeze": Spec(bool, True),
    },
    "run": {
        "controller": Spec(str, "passive", choices=("passive", "pid-ms", "pid-mq", "smc")),
        "actuator": Spec(str, "semi-active", choices=("semi-active", "active")),
        "out_dir": Spec(str, "runs"),
        "confirm_arm": Spec(bool, False),  # the real rig asks before release
        "real_rig": Spec(bool, False),
    },
    "preflight": {
        "window_s": Spec(float, 0.2, lo=0.01, hi=10.0),
        "min_rate_fraction": Spec(float, 0.8, lo=0.1, hi=1.0),
        "tare_tol_mps2": Spec(float, 1.0, lo=0.0, hi=20.0),  # |reading - g| at rest
        "tare_force_tol_N": Spec(float, 500.0, lo=0.0, hi=1e6),
        "top_out_max_m": Spec(float, 0.003, lo=0.0, hi=0.3),
        "valve_test_mA": Spec(float, 20.0, lo=0.0, hi=2000.0),
        "valve_echo_tol_mA": Spec(float, 2.0, lo=0.0, hi=100.0),
        "valve_echo_timeout_s": Spec(float, 0.2, lo=0.001, hi=10.0),
        "max_drop_m": Spec(float, MAX_DROP_M, lo=0.0, hi=MAX_DROP_M, lo_open=True),
    },
    "faults": {
        "sensor_timeout_cycles": Spec(int, 3, lo=1, hi=1000),
        "stale_cycles": Spec(int, 3, lo=1, hi=1000),
        "crc_errors_max": Spec(int, 2, lo=0, hi=1_000_000),
        "unknown_ids_max": Spec(int, 20, lo=0, hi=1_000_000),
        "overrun_budget": Spec(int, 5, lo=0, hi=1_000_000),  # late cycles allowed while controlling
        # consecutive cycles whose VALVE_CMD the bus refused (ENOBUFS, after retrying to the
        # cycle's deadline) before the fault TX_REFUSED
        "tx_refusals_max": Spec(int, 2, lo=0, hi=1000),
        # the LVDT alone lost after release: laws that do not need the stroke go on
        # (bench/degraded.py), the others fault as without it
        "degraded_lvdt": Spec(bool, False),
        "inject": Spec(list, [], items=str),  # fault injection, NAME[:ARG][@t=T]: bench/faults.py
    },
    "log": {
        "queue_size": Spec(int, 50_000, lo=100, hi=10_000_000),
        "flush_ms": Spec(float, 50.0, lo=1.0, hi=1000.0),
        "raw_frames": Spec(bool, True),
    },
    # Passed as-is to controller.registry.make_stack(config=...): the controller validates it.
    "controller": Spec(dict, {}),
}


def _check(spec: Spec, value: Any, key: str, where: str) -> Any:
    if value is None:
        if spec.nullable:
            return None
        raise ConfigError(f"{where}: {key}: must not be null")
    t = spec.type
    if t is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where}: {key}: expected a number, got {type(value).__name__} "
                              f"{value!r}")
        value = float(value)
        if not math.isfinite(value):
            raise ConfigError(f"{where}: {key}: must be finite, got {value!r}")
    elif t is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: {key}: expected an integer, got {type(value).__name__} "
                              f"{value!r}")
    elif t is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: {key}: expected true/false, got {value!r}")
    elif t is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: {key}: expected a string, got {type(value).__name__} "
                              f"{value!r}")
    elif t is list:
        if not isinstance(value, list):
            raise ConfigError(f"{where}: {key}: expected a list, got {type(value).__name__}")
        for i, v in enumerate(value):
            if spec.items is int and (isinstance(v, bool) or not isinstance(v, int) or v < 0):
                raise ConfigError(f"{where}: {key}[{i}]: expected a non-negative integer, got {v!r}")
        value = list(value)
    elif t is dict:
        if not isinstance(value, dict):
            raise ConfigError(f"{where}: {key}: expected a mapping, got {type(value).__name__}")
        value = copy.deepcopy(value)
    if spec.choices is not None and value not in spec.choices:
        raise ConfigError(f"{where}: {key}: {value!r} is not one of {', '.join(spec.choices)}")
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        if spec.lo is not None and (value < spec.lo or (spec.lo_open and value == spec.lo)):
            op = ">" if spec.lo_open else ">="
            raise ConfigError(f"{where}: {key}: {value!r} out of range (must be {op} {spec.lo:g})")
        if spec.hi is not None and value > spec.hi:
            raise ConfigError(f"{where}: {key}: {value!r} out of range (must be <= {spec.hi:g})")
    return value


def _merge(schema: dict, data: Any, prefix: str, where: str, nullable_sections=()) -> dict:
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: {prefix or 'top level'}: expected a mapping, got "
                          f"{type(data).__name__}")
    out = {}
    for key in data:
        if not isinstance(key, str) or key not in schema:
            full = f"{prefix}{key}"
            raise ConfigError(f"{where}: {full}: unknown key (known: {', '.join(schema)})")
    for key, spec in schema.items():
        full = f"{prefix}{key}"
        if isinstance(spec, dict):
            if key in data and data[key] is None and full in nullable_sections:
                out[key] = None
            else:
                out[key] = _merge(spec, data.get(key, {}), full + ".", where)
        else:
            out[key] = _check(spec, data[key], full, where) if key in data else \
                copy.deepcopy(spec.default)
    return out


def validate(data: Any, where: str = "<config>") -> dict:
    """Resolve `data` (parsed YAML) against the schema: defaults filled, types checked."""
    if data is None:
        data = {}
    cfg = _merge(SCHEMA, data, "", where, nullable_sections=("plant",))
    # the controller section is the controller's to check; checked here so a bad gain is refused
    # at load (naming this file), not after the plant has started
    from controller.registry import ConfigError as ControllerConfigError, validate_config
    try:
        validate_config(cfg["controller"], where=f"{where}: controller")
    except ControllerConfigError as e:
        raise ConfigError(str(e).splitlines()[0]) from None
    if cfg["bus"]["dbc"] is not None:
        from .faults import check_dbc
        dbc = cfg["bus"]["dbc"]
        if not os.path.isabs(dbc) and where not in ("<config>",) and os.path.dirname(where):
            dbc = os.path.join(os.path.dirname(where), dbc)  # relative to the config file
        try:
            check_dbc(dbc, f"{where}: bus.dbc")
        except ValueError as e:
            raise ConfigError(str(e)) from None
    if cfg["faults"]["inject"]:
        from .faults import Injection
        try:
            inj = Injection.from_specs(cfg["faults"]["inject"])
        except ValueError as e:
            raise ConfigError(f"{where}: {e}") from None
        if inj.plant and cfg["plant"] is None:
            raise ConfigError(f"{where}: faults.inject: {inj.plant[0][3]} is a fault of the "
                              "simulated plant (config has plant: null)")
    from . import sample_counter  # the silence fault must come before the counter wraps
    err = sample_counter.check(cfg, where, sample_counter.rig_sample_rate(cfg, where))
    if err:
        raise ConfigError(err)
    if cfg["run"]["real_rig"] and cfg["plant"] is not None:
        raise ConfigError(f"{where}: plant: must be null when run.real_rig is true")
    if cfg["plant"] is not None and cfg["bus"]["interface"] == "socketcan" \
            and not cfg["plant"]["process"]:
        raise ConfigError(f"{where}: plant.process: an in-process plant needs bus.interface "
                          "virtual (socketcan plants run as a separate sim-plant process)")
    return cfg


def default_path() -> str:
    return str(resources.files("bench").joinpath("default.yaml"))


def load_config(path: str | None = None) -> dict:
    """Load and validate a config file (None = the packaged bench/default.yaml)."""
    path = path or default_path()
    where = os.fspath(path)
    try:
        with open(path, encoding="utf-8") as f:
            text = f.read()
    except OSError as e:
        raise ConfigError(f"{where}: cannot read config: {e.strerror or e}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        at = f" line {mark.line + 1}" if mark is not None else ""
        problem = getattr(e, "problem", None) or "invalid YAML"
        raise ConfigError(f"{where}:{at}: YAML error: {problem}") from None
    cfg = validate(data, where)
    # file paths in a config are relative to the config file, not to where bench-run is started
    base = os.path.dirname(os.path.abspath(where))
    for sec, key in ((None, "rig"), (None, "calibration"), ("plant", "rig")):
        d = cfg if sec is None else cfg[sec]
        if d is not None and d.get(key) and not os.path.isabs(d[key]):
            d[key] = os.path.join(base, d[key])
    cfg["_source"] = where
    return cfg
