"""The degraded LVDT mode (`faults.degraded_lvdt: true`): when the LVDT alone is flagged invalid
after release, a law that can go on without the stroke does (controller.registry.
runs_without_lvdt: passive, and the PID laws on the semi-active valve; impact detection falls
back to the accelerometer), the run says so once (a warning and an event) and no fault is
raised; every other law faults (SENSOR_RANGE [stroke], fail-safe) as without the mode. A lost
SENSOR_FS frame (silent, CRC, a raw stroke outside the DBC range) takes the force with it: that
is not the LVDT alone, and stays a fault. Before release a flagged LVDT refuses the drop."""
from __future__ import annotations

from controller.registry import runs_without_lvdt

from .faults import FaultRules


def degrades(cfg: dict, controller: str, actuator: str) -> bool:
    return bool(cfg["faults"]["degraded_lvdt"]) and runs_without_lvdt(controller, actuator)


def fault_rules(run) -> FaultRules:
    """The run's FaultRules with the degraded mode as its config and law allow (`run`: a
    bench.run.DropRun; the notice goes to its warnings and its log's events)."""
    def notice(message: str) -> None:
        run.warnings.append(message)
        run.event("warning", message)
    return FaultRules(degraded_lvdt=degrades(run.cfg, run.controller, run.actuator),
                      on_degraded=notice)
