"""Control stacks by name: impact detector + estimator + law + actuator constraint + valve inverse.

    stack = make_stack("pid-mq", actuator="semi-active", config=None, model=plant_model,
                       valve=valve_params)
    stack.tare(samples_at_rest); stack.release(t)
    cmd = stack.step(measurement, dt)      # every control tick

Every law computes u, the force on ms to add to the *nominal* passive damper (60/90 %). With the
active actuator u is the actuator force (|u| <= force_max). With the semi-active valve on a softer
base damper, the valve must make up the difference to the nominal damper as well:
    valve force target = u + (c_nominal(v) - c_base(v)) v_rel,
clipped to what the valve can do at v_rel, then inverted to a current. Hence `passive` on the
semi-active actuator makes the valve emulate the nominal damper; with base = nominal it does nothing.

Deterministic: plain float arithmetic in a fixed order, no clocks, no randomness; the same sequence
of (Measurement, dt) gives the same commands bit for bit.
"""
from __future__ import annotations

import math
import os
from importlib import resources
from pathlib import Path
from collections.abc import Mapping
from typing import Any

import yaml

from bench.schema import (CONTROLLERS, STACK_ACTUATORS, Bool, Choice, Int, Num, SchemaError,
                          Section, Str, check, fail, read_yaml)

from . import tick as _t
from .compiled import kernel
from .estimator import est_params, est_release, est_reset, est_tare
from .impact import D_T_CONTACT, impact_params, impact_release, impact_reset
from .model import PlantModel
from .pid import pid_params, pid_reset
from .smc import SS_TS, smc_params, smc_reset
from .types import FAILSAFE, Command, Measurement
from .valve_inverse import (NO_TABLE, OrificeValve, TableValve, ValveParams, shaper_params,
                            shaper_reset)

NAMES = CONTROLLERS
ACTUATORS = STACK_ACTUATORS

# Types and bounds of every key; the values themselves live in defaults.yaml (one place).
_P, _NN, _ANY = Num(gt=0), Num(ge=0), Num()
_PID = {"kp": _ANY, "ti": Num(gt=0, finite=False),  # ti: .inf = no integral
        "td": _NN, "a": _P, "setpoint_mps2": _ANY,
        "window_periods": _NN,  # 0: always on
        "handover_s": _NN}
SCHEMA = Section({
    "impact": Section({"threshold_m": _P, "hysteresis_m": _NN, "debounce": Int(gt=0),
                       "acc_threshold_mps2": _NN, "acc_fallback_delay_s": _NN}),
    "estimator": Section({"crossover_hz": _P, "damping": _P}),
    "active": Section({"force_max_N": _P, "min_suspension_force_N": _ANY, "relief_fraction": _NN,
                       "stroke_guard_m": _NN}),
    "semi_active": Section({"valve_model": Choice(("orifice", "table")), "table": Str(),
                            "v_eps_mps": _P, "preset_speed_mps": _NN, "slew_mA_per_s": _P,
                            "compensate_hysteresis": Bool()}),
    "pid-ms": Section(_PID),
    "pid-mq": Section(_PID),
    "smc": Section({"lambda": _P, "k": _NN, "phi": _P, "ramp_s": _P, "travel_m": _P,
                    "use_f5": Bool(), "mode": Choice(("windowed", "always")),
                    "window_periods": _P, "handover_s": _NN, "end_at_rest": Bool(),
                    "anchor": Choice(("contact", "detection")), "anchor_delay_s": _NN}),
})


class ConfigError(SchemaError):
    """Bad controller config: one line naming the key."""


_DEFAULTS_PATH = Path(str(resources.files("controller") / "defaults.yaml"))
_DEFAULTS_PARSED: dict[tuple, dict] = {}  # the file's (mtime, size) -> its checked defaults
# (YAML parsing is ~5 ms; reading the file per call was ~0.1 ms of a ~3 ms offline drop; a stat
# still sees an edit)


def default_config() -> dict:
    st = os.stat(_DEFAULTS_PATH)
    key = (st.st_mtime_ns, st.st_size)
    parsed = _DEFAULTS_PARSED.get(key)
    if parsed is None:
        parsed = _DEFAULTS_PARSED[key] = check(SCHEMA, yaml.safe_load(_DEFAULTS_PATH.read_text()),
                                               "controller/defaults.yaml", ConfigError)
    # callers fill it in: each gets its own copy (sections of scalars: a copy of each section
    # is a deep copy, at a fraction of copy.deepcopy's cost, which is paid per offline drop)
    return {sec: dict(body) for sec, body in parsed.items()}


def load_config(path: str | Path) -> dict:
    """Read a YAML controller config (a subset of defaults.yaml) -> validated full config."""
    doc = read_yaml(path, ConfigError, "controller config")
    foreign = [k for k in doc if k not in SCHEMA.fields] if isinstance(doc, Mapping) else []
    if foreign and 2 * len(foreign) > len(doc):
        # most of its keys are none of a controller config's: a file of another kind (a bench
        # config; a rig file, which shares `active:` with a controller config)
        kind = ("none of its keys is one" if len(foreign) == len(doc) else
                f"{len(foreign)} of its {len(doc)} keys are not a controller config's")
        where = ("a bench config? its `controller:` section is the controller config; "
                 if "controller" in doc else "a rig file? give it as --rig; "
                 if "masses" in doc else "")
        fail(ConfigError, str(path), str(foreign[0]),
             f"unknown key: not a controller config, {kind} ({where}known: "
             f"{', '.join(SCHEMA.fields)})")
    return validate_config(doc or {}, where=str(path))


def validate_config(cfg: Mapping[str, Any] | None, where: str = "controller config",
                    prefix: str = "") -> dict:
    """Merge `cfg` over the defaults and check every key; ConfigError names the first bad one
    (`prefix`: where the section sits in the file, e.g. "controller.")."""
    if cfg is None:
        return default_config()
    out = check(SCHEMA, cfg, where, ConfigError, default_config(), prefix)
    if out["impact"]["hysteresis_m"] > out["impact"]["threshold_m"]:
        fail(ConfigError, where, f"{prefix}impact.hysteresis_m",
             f"must be <= {prefix}impact.threshold_m", out["impact"]["hysteresis_m"])
    return out


def default_table_path() -> Path:
    return Path(str(resources.files("controller") / "data" / "valve_table.csv"))


_LAWS = {"passive": _t.LAW_PASSIVE, "pid-ms": _t.LAW_PID_MS, "pid-mq": _t.LAW_PID_MQ,
         "smc": _t.LAW_SMC}


class ControlStack:
    """A named stack on its state and parameter vectors (controller/tick.py): `step` runs one
    compiled `stack_tick` (or its Python original, without numba) and wraps the result."""

    def __init__(self, name: str, actuator: str, cfg: dict, model: PlantModel, valve=None,
                 valve_params: ValveParams | None = None):
        self.name, self.actuator, self.cfg, self.model = name, actuator, cfg, model
        self.semi = actuator == "semi-active"
        self.valve = valve
        self.degrades = runs_without_lvdt(name, actuator)
        p = [0.0] * _t.P_SIZE
        ci, ce, ca = cfg["impact"], cfg["estimator"], cfg["active"]
        impact_params(p, _t.PO_DET, ci["threshold_m"], ci["hysteresis_m"], ci["debounce"],
                      ci["acc_threshold_mps2"], ci["acc_fallback_delay_s"])
        est_params(p, _t.PO_EST, model.g, ce["crossover_hz"], ce["damping"])
        fmax = float(ca["force_max_N"])
        p[_t.P_SEMI], p[_t.P_LAW] = float(self.semi), _LAWS[name]
        p[_t.P_DEGRADES] = float(self.degrades)
        p[_t.P_FMAX], p[_t.P_F_SUSP_MIN] = fmax, float(ca["min_suspension_force_N"])
        p[_t.P_RELIEF_FRACTION] = float(ca["relief_fraction"])
        p[_t.P_STROKE_GUARD] = float(ca["stroke_guard_m"])
        p[_t.P_M_UP] = model.ms + model.mq
        p[_t.P_CSC], p[_t.P_CSE], p[_t.P_KS] = model.cs_compression, model.cs_extension, model.ks
        p[_t.P_DC] = model.cs_compression - model.cs_base_compression
        p[_t.P_DE] = model.cs_extension - model.cs_base_extension
        p[_t.P_PRESET_V] = float(cfg["semi_active"]["preset_speed_mps"])
        p[_t.P_STROKE_LIM] = 10.0 * model.stroke_max
        # the per-step valve range bounds the law on the valve, force_max the active one
        lo, hi = (-math.inf, math.inf) if self.semi else (-fmax, fmax)
        self._law_params(p, name, cfg, model, lo, hi)
        tables = NO_TABLE
        if self.semi:
            cs = cfg["semi_active"]
            p[_t.PO_VALVE:_t.PO_VALVE + len(valve.vp)] = valve.vp
            tables = (valve.tc, valve.sp, valve.tf)
            shaper_params(p, _t.PO_SH, valve_params.i_deadband_mA, valve_params.i_max_mA,
                          cs["slew_mA_per_s"], valve_params.hysteresis_mA,
                          cs["compensate_hysteresis"])
        s = [0.0] * _t.S_SIZE
        k = kernel()
        if k is None:
            self._tick = _t.stack_tick
        else:
            import numpy as np
            self._tick = k.stack_tick
            p, s = np.array(p), np.array(s)
            tables = tuple(np.array(a, dtype=float) for a in tables)
        self._p, self._s, self._tables = p, s, tables
        self.reset()

    @staticmethod
    def _law_params(p, name, cfg, model, lo, hi):
        p[_t.P_WINDOW0], p[_t.P_FADE] = math.inf, 0.0
        if name in ("pid-ms", "pid-mq"):
            c = cfg[name]
            pid_params(p, _t.PO_PID, c["kp"], c["ti"], c["td"], c["a"], lo, hi)
            p[_t.P_SETPOINT] = float(c["setpoint_mps2"])
            if c["window_periods"] > 0:
                p[_t.P_WINDOW0] = c["window_periods"] * model.period_q
            p[_t.P_FADE] = float(c["handover_s"])
        elif name == "smc":
            c = cfg["smc"]
            smc_params(p, _t.PO_SMC, model, c["lambda"], c["k"], c["phi"], c["ramp_s"],
                       c["travel_m"], c["use_f5"], lo, hi)
            if c["mode"] == "windowed":
                p[_t.P_WINDOW0] = c["window_periods"] * model.period_q
            p[_t.P_END_AT_REST] = float(bool(c["end_at_rest"]))
            p[_t.P_SMC_AT_CONTACT] = float(c["anchor"] == "contact")
            p[_t.P_ANCHOR_DELAY] = float(c["anchor_delay_s"])
            p[_t.P_FADE] = float(c["handover_s"])

    # -- lifecycle -------------------------------------------------------------------------------
    def reset(self) -> None:
        s = self._s
        for k in range(_t.SO_EST):
            s[k] = 0.0
        est_reset(s, _t.SO_EST)
        impact_reset(s, _t.SO_DET)
        pid_reset(s, _t.SO_PID)
        smc_reset(s, _t.SO_SMC)
        shaper_reset(s, _t.SO_SH)
        s[_t.S_RELIEF_MAX] = math.inf
        s[_t.S_IMPACT_TIME] = math.nan
        s[_t.S_ANCHOR] = math.nan
        s[_t.S_LAW_WINDOW] = self._p[_t.P_WINDOW0]

    def tare(self, samples) -> int:
        return est_tare(self._s, _t.SO_EST, self._p, _t.PO_EST, samples)

    def release(self, t: float, z0: tuple = (0.0, 0.0, 0.0)) -> None:
        s = self._s
        s[_t.S_RELEASED] = 1.0
        est_release(s, _t.SO_EST, z0)
        impact_release(s, _t.SO_DET)

    # -- the tick --------------------------------------------------------------------------------
    def step(self, m: Measurement, dt: float, state: tuple | None = None) -> Command:
        """One control tick. `state` = (x1..x6 tuple, stroke, v_rel) bypasses the estimator
        (--ideal-state)."""
        s = self._s
        if state is not None:
            x, stroke, v_rel = state
            s[_t.S_IDEAL:_t.S_IDEAL + _t.N_IDEAL] = (*x, stroke, v_rel)
        tc, sp, tf = self._tables
        return _command(self._tick(s, self._p, tc, sp, tf, m.t, m.acc_mq, m.acc_ms, m.acc_mns,
                                   m.force, m.stroke, m.valid, m.lvdt_ok, dt, state is not None))

    def step_values(self, t, acc_mq, acc_ms, acc_mns, force, stroke, dt) -> Command:
        """`step` on a valid sample's values, no Measurement built (the offline drops' path)."""
        tc, sp, tf = self._tables
        return _command(self._tick(self._s, self._p, tc, sp, tf, t, acc_mq, acc_ms, acc_mns,
                                   force, stroke, True, True, dt, False))

    @property
    def compiled(self) -> bool:
        """Whether `step` runs the compiled tick (else the Python original)."""
        return self._tick is not _t.stack_tick

    def vectors(self) -> tuple:
        """(state, parameters, valve currents, speeds, forces): what `stack_tick` runs on, for
        a loop that calls the compiled tick itself (bench.offline_loop)."""
        return (self._s, self._p) + self._tables

    # -- what the tick left ----------------------------------------------------------------------
    @property
    def internals(self) -> dict:
        """The stack's internals after its last tick (a new dict each time)."""
        return _internals_dict(self._internal_values())

    def snapshot(self) -> "Internals":
        """The internals after the last tick as a mapping that builds its dict when first read
        (the loop records every step's, converted in its slack, not between sample and
        command)."""
        return Internals(self._internal_values())

    def _internal_values(self) -> list:
        v = self._s[:_t.S_LVDT_LOST + 1]
        return v.tolist() if self.compiled else v

    released = property(lambda self: self._s[_t.S_RELEASED] != 0.0)
    fmax = property(lambda self: float(self._p[_t.P_FMAX]), doc="the active actuator's limit (N)")
    lvdt_lost = property(lambda self: self._s[_t.S_LVDT_LOST] != 0.0)
    # internals["impact"] / ["impact_time"] without building the dict (the loop asks each cycle)
    impact = property(lambda self: bool(self._s[_t.S_IMPACT] != 0.0))
    impact_time = property(lambda self: float(self._s[_t.S_IMPACT_TIME]), doc="nan before it")
    contact_time = property(lambda self: float(self._s[_t.SO_DET + D_T_CONTACT]),
                            doc="the tyre's contact from the unsprung accelerometer; nan before")

    @property
    def x(self) -> tuple:
        """The state the law used at the last tick: x1..x6 (estimated, or the ideal state)."""
        return tuple(float(v) for v in self._s[_t.S_X1:_t.S_X6 + 1])

    @property
    def smc_stop_time(self) -> float:
        """SMC: when its desired trajectory comes to rest (s after the impact; 0 before it)."""
        return float(self._s[_t.SO_SMC + SS_TS] - self._s[_t.S_SMC_TAU0])


def _command(out: tuple) -> Command:
    """stack_tick's result -> the Command it stands for."""
    fs, i, f, mode, target, ok = out
    return FAILSAFE if fs else Command(i, f, True, mode, target, ok)


def _internals_dict(v: list) -> dict:
    out = dict(zip(_t.INTERNAL_KEYS, v))
    out["released"], out["impact"] = v[_t.S_RELEASED] != 0.0, v[_t.S_IMPACT] != 0.0
    out["impact_fallback"] = v[_t.S_IMPACT_FALLBACK] != 0.0
    out["window"], out["reachable"] = v[_t.S_WINDOW] != 0.0, v[_t.S_REACHABLE] != 0.0
    if v[_t.S_LVDT_LOST] != 0.0:
        out["lvdt_lost"] = True  # present only once lost: the degraded mode
    return out


class Internals(Mapping):
    """A stack's internals at one tick (`ControlStack.snapshot`): the values of its internal
    slots, made the `internals` dict on first read."""

    __slots__ = ("_v", "_d")

    def __init__(self, values: list):
        self._v, self._d = values, None

    def _dict(self) -> dict:
        if self._d is None:
            self._d = _internals_dict(self._v)
        return self._d

    def __getitem__(self, key):
        return self._dict()[key]

    def __iter__(self):
        return iter(self._dict())

    def __len__(self) -> int:
        return len(self._dict())

    def __repr__(self) -> str:
        return f"Internals({self._dict()!r})"


def runs_without_lvdt(name: str, actuator: str) -> bool:
    """Whether a law can go on when only the LVDT is lost (the degraded mode): the PID laws act
    on accelerations, and on the semi-active valve any current only dissipates (a passive damper
    between open and closed: no energy goes in), so a stroke estimated from the accelerometers
    alone costs performance, never safety; passive needs nothing. Not SMC (its sliding surface
    and f5 use the stroke) and no law on the active actuator (its stroke guard keeps ms off the
    end stop with the stroke)."""
    return name == "passive" or (name in ("pid-ms", "pid-mq") and actuator == "semi-active")


def make_stack(name: str, actuator: str = "active", config: Mapping | None = None,
               model: PlantModel | Mapping | None = None,
               valve: ValveParams | Mapping | None = None) -> ControlStack:
    """Build a named stack. `config` is a partial mapping over defaults.yaml (validated here);
    `model` the controller's PlantModel (or its mapping); `valve` the valve parameters (rig's
    `valve:` section or ValveParams), needed for the semi-active actuator."""
    if name not in NAMES:
        raise ConfigError(f"controller: unknown name {name!r} (known: {', '.join(NAMES)})")
    if actuator not in ACTUATORS:
        raise ConfigError(f"actuator: unknown {actuator!r} (known: {', '.join(ACTUATORS)})")
    cfg = validate_config(config)
    if model is None:
        raise ConfigError("controller: a plant model is required (PlantModel or mapping)")
    if not isinstance(model, PlantModel):
        model = PlantModel.from_mapping(model)
    vmodel, vp = None, None
    if actuator == "semi-active":
        if valve is None:
            raise ConfigError("controller: the semi-active actuator needs the valve parameters")
        vp = valve if isinstance(valve, ValveParams) else ValveParams.from_mapping(valve)
        cs = cfg["semi_active"]
        if cs["valve_model"] == "orifice":
            vmodel = OrificeValve(vp, cs["v_eps_mps"])
        else:
            path = cs["table"] or default_table_path()
            vmodel = TableValve.from_csv(path, v_eps=cs["v_eps_mps"], i_max=vp.i_max_mA)
    return ControlStack(name, actuator, cfg, model, vmodel, vp)
