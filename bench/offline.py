"""Wire a `controller` stack into `sim_plant.offline.run_drop` (offline closed loop, no CAN).

    control = make_control("smc", "active", rig, drop_height=0.4)
    res = run_drop(rig, 0.4, control=control, actuator="active")

The callback converts SensorReading -> controller Measurement and Command -> ActuatorCommand, and
runs the stack exactly as the real-time loop does: tare on the hanging rig, release at the first
tick, one `step` per control tick. `ideal_state=True` feeds the plant's true state to the law in
place of the estimate (the estimator still runs, for comparison in the internals).
"""
from __future__ import annotations

from typing import Any, Mapping

from controller.model import PlantModel
from controller.registry import make_stack
from controller.types import Measurement
from controller.valve_inverse import ValveParams
from sim_plant.rig import Rig
from sim_plant.sensors import SensorSuite
from sim_plant.stepper import Plant
from sim_plant.valve import ActuatorCommand

from .offline_loop import compiled_loop


def plant_model_from_rig(rig: Rig) -> PlantModel:
    """The controller's model of a rig (same numbers: the model is 'matched')."""
    return PlantModel.from_mapping({
        "mq": rig.mq, "ms": rig.ms, "mns": rig.mns, "kq": rig.kq, "cq": rig.cq, "ks": rig.ks,
        "cs_compression": rig.cs_compression, "cs_extension": rig.cs_extension, "kp": rig.kp,
        "stroke_max": rig.stroke_max, "g": rig.g,
        "cs_base_compression": rig.cs(rig.valve.base_xi_compression),
        "cs_base_extension": rig.cs(rig.valve.base_xi_extension),
        "active_force_max": rig.active_force_max,
    }, where=f"{rig.source or rig.name}: plant model")


def valve_params_from_rig(rig: Rig) -> ValveParams:
    v = rig.valve
    return ValveParams(v.i_deadband_mA, v.i_sat_mA, v.i_max_mA, v.hysteresis_mA,
                       v.piston_area_m2, v.area_open_m2, v.area_min_m2, v.rho_kg_m3, v.cd)


def rig_stack(name: str, actuator: str, rig: Rig, config: Mapping[str, Any] | None = None):
    """The control stack `name` on a rig: the controller's model of the rig and, for the
    semi-active actuator, its valve (what the loop, the replay and the offline runs build)."""
    return make_stack(name, actuator, config, plant_model_from_rig(rig),
                      valve_params_from_rig(rig) if actuator == "semi-active" else None)


def tare_samples(rig: Rig, drop_height: float, n: int = 200, seed: int = 12345,
                 perfect: bool = False) -> list[Measurement]:
    """Samples of the rig hanging at rest (what the bench records before release)."""
    key = (rig, float(drop_height), n, seed, perfect)
    hit = _TARES.get(key)
    if hit is None:
        hit = _TARES[key] = tuple(_tare_samples(rig, drop_height, n, seed, perfect))
        if len(_TARES) > 64:
            del _TARES[next(iter(_TARES))]
    return list(hit)


# Seeded, so the same for every drop of a sweep: built once per process (Measurements are frozen;
# ~1.5 ms of a ~20 ms offline drop).
_TARES: dict = {}


def _tare_samples(rig, drop_height, n, seed, perfect):
    plant = Plant(rig, drop_height, held=True)
    sens = SensorSuite(rig, seed=seed, perfect=perfect)
    tr = plant.truth
    out = []
    for _ in range(n):
        r = sens.sample(tr)
        out.append(Measurement(r.t, r.acc_mq, r.acc_ms, r.acc_mns, r.force, r.stroke))
    return out


def make_control(name: str, actuator: str, rig: Rig, config: Mapping[str, Any] | None = None,
                 ideal_state: bool = False, drop_height: float = 0.4, rate_hz: float = 1000.0,
                 tare: bool = True, perfect_tare: bool = False, stack_out: list | None = None,
                 log: list | None = None):
    """-> control(t, reading, truth) -> ActuatorCommand for run_drop.

    actuator: "active" | "semi-active" (the plant's actuator must match; "passive" with the
    passive plant is also accepted and means the `passive` stack on the active actuator, i.e.
    fail-safe commands). stack_out: if a list, the ControlStack is appended (for inspection);
    log: if a list, a copy of the stack's internals is appended every tick. rate_hz must be
    run_drop's (dt is the nominal period).
    """
    act = "active" if actuator == "passive" else actuator
    stack = rig_stack(name, act, rig, config)
    if tare:
        stack.tare(tare_samples(rig, drop_height, perfect=perfect_tare))
    if stack_out is not None:
        stack_out.append(stack)
    dt = 1.0 / rate_hz  # run_drop ticks at exactly k / rate_hz: the nominal period, bit for bit
    z0 = (drop_height, drop_height, drop_height)
    released = False
    step, tick = stack.step, stack.step_values

    def step_values(t, acc_mq, acc_ms, acc_mns, force, stroke, state=None):
        """One tick from the sensor values -> the stack's Command (run_drop calls this directly
        when the control needs no truth, i.e. without ideal_state)."""
        nonlocal released
        if not released:
            stack.release(t, z0)
            released = True
        if state is None and log is None:  # the stack's tick on the values: no Measurement
            return tick(t, acc_mq, acc_ms, acc_mns, force, stroke, dt)
        cmd = step(Measurement(t, acc_mq, acc_ms, acc_mns, force, stroke), dt, state)
        if log is not None:
            log.append(stack.internals)
        return cmd

    def control(t, reading, truth):
        state = (tuple(truth.x), truth.stroke, truth.v_rel) if ideal_state else None
        cmd = step_values(t, reading.acc_mq, reading.acc_ms, reading.acc_mns, reading.force,
                          reading.stroke, state)
        return _command(cmd.current_mA, cmd.force_N, cmd.enable)

    if not ideal_state:
        control.step_values = step_values
        if log is None and stack.compiled:
            def run_ticks(plant, rows, st, noise, nsub, p, tab, mode, ks, tl, act, imax, half,
                          fmax, i_eff, u, play):
                """Every tick of run_drop's drop in one compiled loop (bench.offline_loop)."""
                nonlocal released
                loop = compiled_loop(plant)
                if not released:
                    stack.release(float(tl[0]), z0)
                    released = True
                return loop(rows, st, noise, nsub, p, tab, mode, ks, tl, act, imax, half, fmax,
                            i_eff, u, play, *stack.vectors(), dt)
            control.run_ticks = run_ticks
    return control


_new, _set = object.__new__, object.__setattr__


def _command(current_mA: float, force_N: float, enable: bool) -> ActuatorCommand:
    """ActuatorCommand(current_mA, force_N, enable), its __dict__ filled at once (the frozen
    dataclass's __init__ pays an object.__setattr__ per field: ~3 % of an offline drop)."""
    c = _new(ActuatorCommand)
    _set(c, "__dict__", {"current_mA": current_mA, "force_N": force_N, "enable": enable})
    return c
