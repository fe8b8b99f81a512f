"""bench-run configuration: YAML, strictly validated (bench.schema), defaults from default.yaml.

Every error is a `ConfigError` with one line naming the file and the dotted key. Unknown keys are
errors (a typo must not silently fall back to a default on a rig). Every default lives in
bench/default.yaml: a user config is read over it, key by key (`validate({})` is the default).
"""
from __future__ import annotations

import os
from importlib import resources
from typing import Any

from .schema import (BUS_FIELDS, CONTROLLERS, PLANT_MODELS, STACK_ACTUATORS, SUBSTEPS, Bool,
                     Choice, Field, Int, ListOf, Num, Section, SchemaError, Str, check, read_yaml)

MAX_DROP_M = 0.76  # the rig's mechanical limit (3.9 m/s at impact)


class ConfigError(SchemaError):
    """One-line message naming file and key."""


_PATH = Field("str", nullable=True)
_COUNT = dict(ge=0, le=1_000_000)

SCHEMA = Section({
    "bus": Section({
        **{k: BUS_FIELDS[k] for k in ("interface", "channel", "bitrate", "receive_own_messages")},
        "dbc": _PATH,  # the rig's DBC: must match drivers/dropbench.dbc
    }),
    # The simulated plant; `plant: null` on the real rig.
    "plant": Section({
        "process": Bool(),  # separate sim-plant process (real time) vs in-process
        "rig": _PATH,  # rig file; null = sim_plant's packaged default
        "model": Choice(PLANT_MODELS),
        "substeps": Int(ge=SUBSTEPS[0], le=SUBSTEPS[1]),
        "seed": Int(ge=0),
        "perfect_sensors": Bool(),
        "startup_timeout_s": Num(ge=0.1, le=120.0),
        "priority": Int(ge=0, le=99),  # SCHED_FIFO for the sim-plant process
        # lockstep: sample -> command applied, as real time has it (transport + the loop's cycle)
        "command_delay_s": Num(ge=0.0, le=0.1),
        "clock_ppm": Num(ge=-1e4, le=1e4),  # the simulated rig's sampling clock error
    }, nullable=True),
    "rig": _PATH,  # rig file for the controller model (lab: the rig's)
    "calibration": _PATH,  # drivers calibration file; null = default
    "loop": Section({
        "rate_hz": Num(ge=50.0, le=10_000.0),
        "lockstep": Bool(),
        "spin_us": Num(ge=0.0, le=5000.0),
        # sample: the cycle starts on a complete sample (bench/trigger.py); clock: on deadlines
        "trigger": Choice(("sample", "clock")),
        # sample: a sample this share of a period past its expected arrival is late
        "sample_watchdog_share": Num(ge=0.05, le=0.95),
        "duration_s": Num(gt=0.1, le=30.0),  # after release
        "settle_s": Num(ge=0.05, le=30.0),  # after impact -> SETTLED
        "status_hz": Num(ge=0.5, le=100.0),
    }),
    "realtime": Section({
        "priority": Int(ge=0, le=99),
        "cpus": ListOf(Int(ge=0)),
        "mlockall": Bool(),
        "gc_freeze": Bool(),
    }),
    "run": Section({
        "controller": Choice(CONTROLLERS),
        "actuator": Choice(STACK_ACTUATORS),
        "out_dir": Str(),
        "confirm_arm": Bool(),  # the real rig asks before release
        "real_rig": Bool(),
    }),
    "preflight": Section({
        "window_s": Num(ge=0.01, le=10.0),
        "min_rate_fraction": Num(ge=0.1, le=1.0),
        "tare_tol_mps2": Num(ge=0.0, le=20.0),  # |reading - g| at rest
        "tare_force_tol_N": Num(ge=0.0, le=1e6),
        "top_out_max_m": Num(ge=0.0, le=0.3),
        "valve_test_mA": Num(ge=0.0, le=2000.0),
        "valve_echo_tol_mA": Num(ge=0.0, le=100.0),
        "valve_echo_timeout_s": Num(ge=0.001, le=10.0),
        "max_drop_m": Num(gt=0.0, le=MAX_DROP_M),
    }),
    "faults": Section({
        "sensor_timeout_cycles": Int(ge=1, le=1000),
        "stale_cycles": Int(ge=1, le=1000),
        "crc_errors_max": Int(**_COUNT),
        "unknown_ids_max": Int(**_COUNT),
        "overrun_budget": Int(**_COUNT),  # late cycles allowed while controlling
        # consecutive cycles whose VALVE_CMD the bus refused (ENOBUFS, after retrying to the
        # cycle's deadline) before the fault TX_REFUSED
        "tx_refusals_max": Int(ge=0, le=1000),
        # the LVDT alone lost after release: laws that do not need the stroke go on
        # (bench/degraded.py), the others fault as without it
        "degraded_lvdt": Bool(),
        "inject": ListOf(Str()),  # fault injection, NAME[:ARG][@t=T]: bench/faults.py
    }),
    "log": Section({
        "queue_size": Int(ge=100, le=10_000_000),
        "flush_ms": Num(ge=1.0, le=1000.0),
        "priority": Int(ge=0, le=99),
        "raw_frames": Bool(),
    }),
    # Passed to controller.registry.make_stack(config=...): the controller's schema checks it.
    "controller": Field("map"),
})

_DEFAULTS: dict[str, Any] = {}   # the packaged default.yaml, parsed once


def default_path() -> str:
    return str(resources.files("bench").joinpath("default.yaml"))


def _defaults() -> dict:
    if not _DEFAULTS:
        path = default_path()
        _DEFAULTS.update(check(SCHEMA, read_yaml(path, ConfigError, "config"), path, ConfigError))
    return _DEFAULTS


def validate(data: Any, where: str = "<config>") -> dict:
    """Resolve `data` (parsed YAML) over bench/default.yaml: types, ranges, cross-checks."""
    if isinstance(data, dict) and data and not set(data) & set(SCHEMA.fields):
        _other_kind(data, where)
    cfg = check(SCHEMA, {} if data is None else data, where, ConfigError, _defaults())
    _defaults_keep_their_time(cfg, data, where)
    _cross_check(cfg, where)
    return cfg


# the fault budgets counted in cycles of loop.rate_hz; their defaults are bench/default.yaml's
# times (10 ms of silence, 25 ms without control), whatever rate a config sets
TIMED_BUDGETS = ("sensor_timeout_cycles", "overrun_budget")


def budgets_at_rate(faults: dict, base_hz: float, rate_hz: float, fs_hz: float,
                    keys=TIMED_BUDGETS) -> tuple[dict, tuple | None]:
    """`faults` with the budgets `keys` kept in time from `base_hz` to `rate_hz` (10 cycles at
    1 kHz are 50 at 5 kHz), the silence timeout within what the 7-bit sample counter spans at
    `fs_hz` sensors (bench/sample_counter.py) -> (faults, (scaled, cap) if it was capped)."""
    from . import sample_counter
    out, capped = dict(faults), None
    for key in keys:
        n0 = faults[key]
        out[key] = max(1, round(n0 * rate_hz / base_hz)) if n0 else 0
    if "sensor_timeout_cycles" in keys:
        cap = sample_counter.max_timeout_cycles(rate_hz, fs_hz)
        if out["sensor_timeout_cycles"] > cap:
            capped = (out["sensor_timeout_cycles"], cap)
            out["sensor_timeout_cycles"] = cap
    return out, capped


def _defaults_keep_their_time(cfg: dict, data, where: str) -> None:
    """A config that sets loop.rate_hz and leaves a fault budget to its default gets the
    default's time, as --rate does (DropRun._at_rate): 10 cycles of the 1 kHz default are 50
    at 5 kHz, not 2 ms, which this host's plant stalls passed; the silence timeout capped where
    the sample counter wraps (61 cycles at 10 kHz). A budget the config gives is its own, in
    cycles (and checked as given)."""
    base = _defaults()["loop"]["rate_hz"]
    rate = cfg["loop"]["rate_hz"]
    given = (data or {}).get("faults") or {}
    keys = tuple(k for k in TIMED_BUDGETS if k not in given)
    if rate == base or not keys:
        return
    from . import sample_counter
    fs = max(rate, sample_counter.rig_sample_rate(cfg, where) or 0.0)
    cfg["faults"], _ = budgets_at_rate(cfg["faults"], base, rate, fs, keys)


def _other_kind(data: dict, where: str) -> None:
    """A file of another kind given as the bench config (no bench key in it): a controller
    config (bench-tune's output) or a rig file, said so with where it goes."""
    from controller.registry import SCHEMA as CONTROLLER_SCHEMA
    from sim_plant.rig import SCHEMA as RIG_SCHEMA
    first = next(iter(data))
    for schema, what, goes in (
            (CONTROLLER_SCHEMA, "a controller config (bench-tune writes those)",
             "give it to bench-sim --config, or put its keys under `controller:` in a bench "
             "config"),
            (RIG_SCHEMA, "a rig file", "name it in a bench config as `rig:` (and `plant: {rig: "
             "...}` for the simulated plant), or give it to the offline tools' --rig")):
        if all(isinstance(k, str) and k in schema.fields for k in data):
            raise ConfigError(f"{where}: {first}: unknown key: this is {what}, not a bench "
                              f"config: {goes}")


def _cross_check(cfg: dict, where: str) -> None:
    # the controller section is the controller's to check; checked here so a bad gain is refused
    # at load (naming this file), not after the plant has started
    from controller.registry import ConfigError as ControllerConfigError, validate_config
    try:
        validate_config(cfg["controller"], where, "controller.")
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


def log_priority(cfg: dict) -> int:
    """The log writer thread's SCHED_FIFO priority with a real-time loop: `log.priority`, but
    under the loop's and the plant process's (a writer over them takes the CPU from the loop or
    from the plant, whose ticks stand for the rig's sampling; a plant at normal priority: the
    writer too); 0 without a real-time loop."""
    rp = cfg["realtime"]["priority"]
    if not rp:
        return 0
    caps = [cfg["log"]["priority"], rp - 1]
    if cfg["plant"] is not None and cfg["plant"]["process"]:
        caps.append(cfg["plant"]["priority"] - 1)
    return max(0, min(caps))


def load_config(path: str | None = None) -> dict:
    """Load and validate a config file (None = the packaged bench/default.yaml)."""
    path = path or default_path()
    where = os.fspath(path)
    cfg = validate(read_yaml(path, ConfigError, "config"), where)
    # file paths in a config are relative to the config file, not to where bench-run is started
    base = os.path.dirname(os.path.abspath(where))
    for sec, key in ((None, "rig"), (None, "calibration"), ("plant", "rig")):
        d = cfg if sec is None else cfg[sec]
        if d is not None and d.get(key) and not os.path.isabs(d[key]):
            d[key] = os.path.join(base, d[key])
    _check_files(cfg, where)
    cfg["_source"] = where
    return cfg


def _check_files(cfg: dict, where: str) -> None:
    """The rig and calibration files the config names, read now: one that cannot serve (or a
    rig value this bench cannot have: a unit slip, bench.faults.check_rig) is refused naming
    this config and its key too (the loader's message names only the file)."""
    from drivers.calibration import load_calibration
    from sim_plant.rig import load_rig

    from .faults import check_rig
    def rig(path):
        check_rig(load_rig(path))
    plant = cfg["plant"] or {}
    for key, path, load in (("rig", cfg["rig"], rig), ("plant.rig", plant.get("rig"), rig),
                            ("calibration", cfg["calibration"], load_calibration)):
        if path:
            try:
                load(path)
            except ValueError as e:  # (RigError, CalibrationError: SchemaErrors, ValueErrors)
                raise ConfigError(f"{where}: {key}: {str(e).splitlines()[0]}") from None
