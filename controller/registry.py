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
from importlib import resources
from pathlib import Path
from typing import Any, Mapping

import yaml

from bench.schema import (CONTROLLERS, STACK_ACTUATORS, Bool, Choice, Int, Num, SchemaError,
                          Section, Str, check, fail, read_yaml)

from .estimator import StateEstimator
from .impact import ImpactDetector
from .model import PlantModel
from .pid import PID
from .semi_active import clip_active, clip_semi
from .smc import SlidingMode
from .types import FAILSAFE, MODE_ACTIVE, MODE_PASSIVE, MODE_SEMI, Command, Measurement
from .valve_inverse import CurrentShaper, OrificeValve, TableValve, ValveParams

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
                    "window_periods": _P, "handover_s": _NN, "end_at_rest": Bool()}),
})


class ConfigError(SchemaError):
    """Bad controller config: one line naming the key."""


_DEFAULTS_PARSED: dict[str, dict] = {}  # defaults.yaml text -> checked defaults
# (YAML parsing is ~5 ms)


def default_config() -> dict:
    text = (resources.files("controller") / "defaults.yaml").read_text()
    parsed = _DEFAULTS_PARSED.get(text)
    if parsed is None:
        parsed = _DEFAULTS_PARSED[text] = check(SCHEMA, yaml.safe_load(text),
                                                "controller/defaults.yaml", ConfigError)
    # callers fill it in: each gets its own copy (sections of scalars: a copy of each section
    # is a deep copy, at a fraction of copy.deepcopy's cost, which is paid per offline drop)
    return {sec: dict(body) for sec, body in parsed.items()}


def load_config(path: str | Path) -> dict:
    """Read a YAML controller config (a subset of defaults.yaml) -> validated full config."""
    doc = read_yaml(path, ConfigError, "controller config")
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


class _Passive:
    window = math.inf
    fade = 0.0

    def start(self, st):
        pass

    def force(self, st, m, tau, dt, lo, hi):
        return 0.0

    def reset(self):
        pass


class _PidLaw:
    """PID on the kinematic acceleration of ms or mq (tare-corrected accelerometer)."""

    def __init__(self, which: str, c: dict, model: PlantModel, lo: float, hi: float):
        self.which = which
        self.setpoint = float(c["setpoint_mps2"])
        self.window = (c["window_periods"] * model.period_q if c["window_periods"] > 0
                       else math.inf)
        self.fade = float(c["handover_s"])
        self.pid = PID(c["kp"], c["ti"], c["td"], c["a"], lo, hi)
        self._on_ms = which == "ms"
        self._pid_step = self.pid.step

    def _error(self, st):
        est = st.est
        return self.setpoint - (est.as_ if self._on_ms else est.aq)

    def start(self, st):
        self.pid.start(self._error(st), 0.0)

    def force(self, st, m, tau, dt, lo, hi):
        return self._pid_step(self._error(st), dt, lo, hi)

    def reset(self):
        self.pid.reset()


class _SmcLaw:
    def __init__(self, model: PlantModel, c: dict, lo: float, hi: float):
        self.smc = SlidingMode(model, c["lambda"], c["k"], c["phi"], c["ramp_s"], c["travel_m"],
                               c["use_f5"], lo, hi)
        self.window = self.window0 = (c["window_periods"] * model.period_q
                                      if c["mode"] == "windowed" else math.inf)
        self.end_at_rest = bool(c["end_at_rest"])
        self.fade = float(c["handover_s"])

    def start(self, st):
        x = st.x
        self.smc.start(x[1], x[4], st.est.acc_ms)
        if self.end_at_rest:
            # ms at rest on x2d: holding it there would fight the compressed spring by pulling
            # ms down and the wheel up (a hop); the passive damper takes over instead
            self.window = min(self.window0, self.smc.ts)

    def force(self, st, m, tau, dt, lo, hi):
        return self.smc.step(tau, st.x, st.stroke, st.v_rel, lo, hi)

    def reset(self):
        self.smc.reset()
        self.window = self.window0


# Plausibility limits of a sample: far beyond any sensor range of the rig, so only faults hit them.
_ACC_MAX = 1.0e4        # m/s^2 (about 1000 g)
_FORCE_MAX = 1.0e6      # N
_ACC_MIN, _FORCE_MIN = -_ACC_MAX, -_FORCE_MAX
_DT_MAX = 1.0           # s: a control period longer than this is a clock fault

_INTERNAL_KEYS = ("t", "released", "implausible", "impact", "impact_time", "impact_fallback",
                  "window", "x1", "x2", "x3", "x4", "x5", "x6", "stroke_hat", "v_rel_hat", "u_law",
                  "target_force", "clipped_force", "current", "reachable", "x2d", "s")


class ControlStack:
    def __init__(self, name: str, actuator: str, cfg: dict, model: PlantModel, valve=None,
                 valve_params: ValveParams | None = None):
        self.name, self.actuator, self.cfg, self.model = name, actuator, cfg, model
        ci = cfg["impact"]
        self.det = ImpactDetector(ci["threshold_m"], ci["hysteresis_m"], ci["debounce"],
                                  ci["acc_threshold_mps2"], ci["acc_fallback_delay_s"])
        ce = cfg["estimator"]
        self.est = StateEstimator(model.g, ce["crossover_hz"], ce["damping"])
        self.semi = actuator == "semi-active"
        self.fmax = float(cfg["active"]["force_max_N"])
        self.f_susp_min = float(cfg["active"]["min_suspension_force_N"])
        self.relief_fraction = float(cfg["active"]["relief_fraction"])
        self.stroke_guard = float(cfg["active"]["stroke_guard_m"])
        self._m_up = model.ms + model.mq
        self.valve = valve
        if self.semi:
            cs = cfg["semi_active"]
            self.shaper = CurrentShaper(valve_params.i_deadband_mA, valve_params.i_max_mA,
                                        cs["slew_mA_per_s"], valve_params.hysteresis_mA,
                                        cs["compensate_hysteresis"])
            lo, hi = -math.inf, math.inf   # the per-step valve range bounds the law
        else:
            self.shaper = None
            lo, hi = -self.fmax, self.fmax
        if name == "passive":
            self.law = _Passive()
        elif name in ("pid-ms", "pid-mq"):
            self.law = _PidLaw(name[-2:], cfg[name], model, lo, hi)
        else:
            self.law = _SmcLaw(model, cfg["smc"], lo, hi)
        self._dc = model.cs_compression - model.cs_base_compression
        self._de = model.cs_extension - model.cs_base_extension
        self.preset_v = float(cfg["semi_active"]["preset_speed_mps"])
        self._stroke_lim = 10.0 * model.stroke_max
        self.internals = dict.fromkeys(_INTERNAL_KEYS, 0.0)
        self._smc = self.law.smc if isinstance(self.law, _SmcLaw) else None  # x2d, s each tick
        self._passive = name == "passive"
        self.degrades = runs_without_lvdt(name, actuator)
        self.reset()

    # -- lifecycle -------------------------------------------------------------------------------
    def reset(self) -> None:
        self.det.reset()
        self.est.reset()
        self.law.reset()
        if self.shaper is not None:
            self.shaper.reset()
        self.released = False
        self.relief_max = math.inf
        self.x = (0.0,) * 6
        self.stroke = self.v_rel = 0.0
        for k in _INTERNAL_KEYS:
            self.internals[k] = 0.0
        self.internals["impact_time"] = float("nan")
        self.lvdt_lost = False
        self.internals.pop("lvdt_lost", None)  # present (True) only once lost: the degraded mode
        for k in ("released", "impact", "impact_fallback", "window", "reachable"):
            self.internals[k] = False

    def tare(self, samples) -> int:
        return self.est.tare(samples)

    def release(self, t: float, z0: tuple = (0.0, 0.0, 0.0)) -> None:
        self.released = True
        self.est.release(t, z0)
        self.det.release(t)
        self.internals["released"] = True

    def _without_lvdt(self, m: Measurement) -> Measurement:
        """The LVDT flagged invalid (or lost before in this drop): a law that does not need the
        stroke goes on without it, latched for the drop (the estimator predicts the stroke from
        the accelerometers alone, impact detection falls back to the accelerometer); any other
        law gets an invalid sample (fail-safe), as for any sensor fault."""
        if not self.degrades:
            return Measurement(m.t, m.acc_mq, m.acc_ms, m.acc_mns, m.force, m.stroke, False)
        if not self.lvdt_lost:
            self.lvdt_lost = True
            self.internals["lvdt_lost"] = True
        return Measurement(m.t, m.acc_mq, m.acc_ms, m.acc_mns, m.force, math.nan, m.valid, False)

    def _failsafe(self) -> Command:
        if self.shaper is not None:
            self.shaper.reset()  # the valve de-energises: its hysteresis state restarts from 0
        return FAILSAFE

    # -- the tick --------------------------------------------------------------------------------
    def step(self, m: Measurement, dt: float, state: tuple | None = None) -> Command:
        """One control tick. `state` = (x1..x6 tuple, stroke, v_rel) bypasses the estimator
        (--ideal-state)."""
        it = self.internals
        it["t"] = m.t
        if not self.released:
            return FAILSAFE
        if not 0.0 < dt <= _DT_MAX:
            it["implausible"] += 1.0
            return self._failsafe()  # a clock fault: do not integrate over it
        m = self._sanitised(m)
        self._estimate(m, dt, state)
        if not m.valid:
            it["window"] = False
            return self._failsafe()  # no trustworthy sample this tick: the passive damper alone
        v = self.v_rel
        if self.semi:
            d_nom = (self._dc if v > 0.0 else self._de) * v
            fcl = self.valve.f_closed(v)
            # semi_bounds(v, fcl) inline (every tick): the valve force range at v, less d_nom
            if v > 0.0:
                lo, hi = 0.0 - d_nom, fcl - d_nom
            elif v < 0.0:
                lo, hi = -fcl - d_nom, 0.0 - d_nom
            else:
                lo = hi = 0.0 - d_nom
            u = self._law_force(m, dt, lo, hi)
            cmd = self._semi_command(u, v, d_nom, fcl, dt)
        else:
            u = self._law_force(m, dt, self._active_lo(v), self.fmax)
            if self._passive:
                cmd = FAILSAFE
            else:
                f, ok = clip_active(u, self.fmax)
                cmd = Command(0.0, f, True, MODE_ACTIVE, u, ok)
        self._record(cmd)
        return cmd

    def _sanitised(self, m: Measurement) -> Measurement:
        """The sample as this tick may use it: without the LVDT once it is lost, invalid when
        physically impossible."""
        sl = self._stroke_lim
        if not m.lvdt_ok or self.lvdt_lost:
            m = self._without_lvdt(m)
        if m.valid and not (_ACC_MIN <= m.acc_mq <= _ACC_MAX and _ACC_MIN <= m.acc_ms <= _ACC_MAX
                            and _ACC_MIN <= m.acc_mns <= _ACC_MAX
                            and (-sl <= m.stroke <= sl or self.lvdt_lost)
                            and _FORCE_MIN <= m.force <= _FORCE_MAX):
            # physically impossible (or NaN): a sensor fault, handled like an invalid sample
            self.internals["implausible"] += 1.0
            m = Measurement(m.t, m.acc_mq, m.acc_ms, m.acc_mns, m.force, m.stroke, False)
        return m

    def _estimate(self, m: Measurement, dt: float, state: tuple | None) -> None:
        """The state estimate (or the given ideal state), and impact detection: the law starts
        at the impact."""
        it = self.internals
        est = self.est
        est.step(m, dt)
        if state is None:
            self.x = est.x
            self.stroke, self.v_rel = est.r, est.w
        else:
            self.x, self.stroke, self.v_rel = state
        det = self.det
        if not det.detected:
            if det.step(m.t, m.stroke - est.stroke0, m.acc_mns - est.bias_n, m.valid,
                        not self.lvdt_lost):
                v_imp = -self.x[4] if self.x[4] < 0.0 else 0.0
                self.relief_max = self.relief_fraction * self.model.cs_compression * v_imp
                self.law.start(self)
                it["impact"] = True
                it["impact_time"] = det.t_impact
                it["impact_fallback"] = det.fallback
        x = self.x
        it["x1"], it["x2"], it["x3"], it["x4"], it["x5"], it["x6"] = x
        it["stroke_hat"], it["v_rel_hat"] = self.stroke, self.v_rel

    def _active_lo(self, v: float) -> float:
        """The least force the active actuator may give this tick (the most is force_max)."""
        lo, hi = -self.fmax, self.fmax
        # the suspension as a whole (passive + u) never pushes ms up by less than
        # f_susp_min (0: it never pulls ms down / the wheel up)
        mdl = self.model
        f_pass = mdl.ks * self.stroke + (mdl.cs_compression if v > 0.0
                                         else mdl.cs_extension) * v
        floor = self.f_susp_min - f_pass
        if floor > lo:
            lo = floor if floor < hi else hi
        # relief bounded by a fraction of the nominal damper force at the impact speed:
        # at low drops the full force_max would unload the wheel and make it hop
        if -self.relief_max > lo:
            lo = -self.relief_max if -self.relief_max < hi else hi
        if v > 0.0 and self.stroke_guard > 0.0:
            # stroke guard: at least the force that stops ms + mq (relative to mns) before
            # stroke_guard at a constant deceleration, whatever the law wants
            rem = self.stroke_guard - self.stroke
            need = self._m_up * v * v / (2.0 * (rem if rem > 1e-3 else 1e-3)) - f_pass
            if need > lo:
                lo = need if need < hi else hi
        return lo

    def _law_force(self, m: Measurement, dt: float, lo: float, hi: float) -> float:
        """u: the law's force in its window after the impact, faded out after it, else 0."""
        u = 0.0
        active = False
        det = self.det
        if det.detected:
            tau = m.t - det.t_impact
            law = self.law
            win = law.window
            if tau <= win:
                active = True
                u = law.force(self, m, tau, dt, lo, hi)
            elif tau < win + law.fade:
                # hand over to passive gradually: a force step would kick mq and the rebound
                active = True
                u = law.force(self, m, tau, dt, lo, hi) * (1.0 - (tau - win) / law.fade)
        it = self.internals
        it["window"] = active
        it["u_law"] = u
        return u

    def _semi_command(self, u: float, v: float, d_nom: float, fcl: float, dt: float) -> Command:
        """The valve current: the preset before the impact, else the one for u + d_nom."""
        valve = self.valve
        if not self.det.detected:
            # Before impact v_rel is noise around 0, where the orifice inverse would chase it to
            # full closure and back; hold the spool where it emulates the nominal damper at the
            # expected closing speed instead, so it is in place at the first contact.
            vp = self.preset_v
            fv = self._dc * vp
            i_want, ok2 = valve.current_for(fv, vp)
            i = self.shaper.step(i_want, dt)
            # force_N: what that current gives at the measured v_rel (~0 in free fall)
            return Command(i, valve.force(i, v), True, MODE_SEMI, fv, ok2)
        fv, ok = clip_semi(u + d_nom, v, fcl)
        i_want, ok2 = valve.current_for(fv, v)
        i = self.shaper.step(i_want, dt)
        return Command(i, fv, True, MODE_SEMI, u + d_nom, ok and ok2)

    def _record(self, cmd: Command) -> None:
        it = self.internals
        it["target_force"] = cmd.target_force_N
        it["clipped_force"] = cmd.force_N
        it["current"] = cmd.current_mA
        it["reachable"] = cmd.reachable
        smc = self._smc
        if smc is not None:
            it["x2d"], it["s"] = smc.x2d, smc.s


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
