"""The fault catalogue: every case a real drop with one fault injected, and what it must show.

Each case is a drop (0.4 m, pid-mq on the semi-active valve, default rig) with one fault injected
through `faults.inject` (the plant node's hooks or the loop's FaultBus), mostly lockstep
(deterministic), in real time where the fault is about time or the plant must keep running on its
own (loop bus-off, the plant process dying).
"""
from __future__ import annotations

import re
from dataclasses import dataclass

RATE_HZ = 1000.0
T_FAULT = 0.30        # s after release: 14 ms after impact (0.286 s), inside the control window
DROP_M = 0.4
CONTROLLER = "pid-mq"
SAFE_CYCLES = 3       # the requirement: fail-safe within 3 control cycles

# A drop that logs the first peak's whole window (the impact at 0.286 s + one upper period: to
# 0.419 s); BASE_CFG's 0.4 s drop ends inside it, so its runs have no first peak
PEAK_DURATION_S = 0.6

# Thresholds of the lab config (bench/lab.yaml), not the relaxed ones of the shared-host default.
BASE_CFG = {"loop": {"duration_s": 0.4, "settle_s": 0.3}, "preflight": {"window_s": 0.1},
            "faults": {"sensor_timeout_cycles": 3, "overrun_budget": 5},
            "plant": {"process": False},
            "realtime": {"gc_freeze": True}}


@dataclass(frozen=True)
class Case:
    name: str
    spec: str                   # faults.inject entry
    expect: str                 # FaultCode name of the first fault
    how: str                    # how it is injected (table)
    mode: str = "lockstep"      # lockstep | realtime
    detect_bound: int = SAFE_CYCLES   # cycles injection -> detection this fault allows
    why: str = ""               # the reason for a detection bound above 3 cycles
    before_release: bool = False
    bus_off: bool = False       # the loop cannot send: the rig's watchdog fails the valve safe
    cfg: tuple = ()             # ((section, key, value), ...) over BASE_CFG
    # real time: the bound follows what the host did, measured in the run (bench/reliability/
    # host.py): "exit" the kernel's report of the plant process's exit, "watchdog" the rig's
    # command watchdog on the plant's own clock
    host: str = ""


def _t(spec: str) -> str:
    return f"{spec}@t={T_FAULT:g}"


CASES: tuple[Case, ...] = (
    Case("sensor silent (accelerometers)", _t("sensor-silent:acc"), "SENSOR_SILENT",
         "plant drops SENSOR_ACC"),
    Case("sensor silent (force + LVDT)", _t("sensor-silent:fs"), "SENSOR_SILENT",
         "plant drops SENSOR_FS"),
    Case("frozen counter", _t("frozen-counter:acc"), "SENSOR_STALE",
         "plant repeats its last SENSOR_ACC frame"),
    Case("CRC errors", _t("crc:fs"), "SENSOR_CRC", "plant flips a bit after the CRC"),
    Case("wrong DLC", _t("dlc:acc"), "SENSOR_DLC", "plant sends SENSOR_ACC with 6 bytes"),
    Case("out-of-range raw value", _t("out-of-range:stroke"), "SENSOR_RANGE",
         "Stroke raw 65001 (DBC max 65000), CRC valid"),
    Case("NaN from the sensor", _t("nan:acc_mq"), "SENSOR_RANGE",
         "sensor model gives NaN: wire 0 + Clipped flag"),
    Case("burst of unknown IDs", _t("unknown-ids:50"), "UNKNOWN_IDS",
         "50 frames 0x3F0-0x3F7 in one burst"),
    Case("error-passive", _t("error-passive"), "BUS_ERROR_PASSIVE",
         "FaultBus: loop controller error-passive (error frame)"),
    Case("bus-off", _t("bus-off"), "BUS_OFF",
         "FaultBus: loop controller bus-off (send raises, rx lost)", mode="realtime",
         bus_off=True, host="watchdog", cfg=(("faults", "overrun_budget", 25),
                            ("faults", "sensor_timeout_cycles", 50),
                            ("loop", "duration_s", 1.0))),  # a late plant thread still gets to t
    Case("rig controller bus-off", _t("plant-bus-off"), "SENSOR_SILENT",
         "plant's own controller bus-off: its frames stop"),
    Case("valve status silent", _t("valve-status-silent"), "VALVE_SILENT",
         "plant stops VALVE_STATUS", detect_bound=51,
         why="VALVE_STATUS comes every 10 ms; silent = 5 periods (50 ms)"),
    Case("valve reports a fault", _t("valve-fault:0x02"), "VALVE_FAULT",
         "VALVE_STATUS with fault bit open coil", detect_bound=11,
         why="the next VALVE_STATUS (10 ms period) carries it"),
    Case("valve commands not applied", _t("cmd-lost"), "VALVE_FAULT",
         "VALVE_CMD corrupted before the valve (rig watchdog)", detect_bound=11,
         why="the rig counts the bad command in its next VALVE_STATUS (10 ms)"),
    Case("valve does not follow", _t("valve-stuck"), "VALVE_FAULT",
         "valve applies nothing, reports 0 mA, no fault bit", detect_bound=31,
         why="3 VALVE_STATUS frames (10 ms period) in a row off the last 10 commands"),
    Case("E-stop", _t("estop"), "RIG_FAULT", "rig E-stop pressed (RIG_STATUS at once)"),
    Case("plant node dies", _t("plant-dies"), "SENSOR_SILENT",
         "plant node stops sending and receiving"),
    Case("plant process dies", _t("plant-dies:exit"), "PLANT_LOST",
         "sim-plant process exits at once (os._exit), real time", mode="realtime",
         detect_bound=14, host="exit", why="real time: the exit is seen by polling the child (and by the "
         "sensors' silence timeout, here 50 ms so that the exit is what is reported)",
         cfg=(("plant", "process", True), ("faults", "overrun_budget", 1000),
              ("faults", "sensor_timeout_cycles", 50), ("loop", "duration_s", 1.0))),
    Case("CPU hog: overrun storm", _t("cpu-hog:3"), "OVERRUN_BUDGET",
         "FaultBus takes 3 ms (simulated) of every 1 ms cycle", detect_bound=9,
         why="budget 5 missed deadlines while controlling: each stalled cycle misses 2, the 3rd "
             "stalled cycle is 9 periods after the first"),
    Case("duplicated frames", _t("duplicate:acc"), "SENSOR_DUPLICATE",
         "FaultBus: every SENSOR_ACC frame received twice (same bytes)"),
    Case("stale frame replayed", _t("replay:fs"), "SENSOR_REPLAY",
         "FaultBus: a SENSOR_FS frame from 5 frames back received again (valid CRC, old "
         "counter)"),
    Case("frames out of order", _t("reorder:acc"), "SENSOR_ORDER",
         "FaultBus: two consecutive SENSOR_ACC frames received swapped"),
    Case("transmit queue full", _t("tx-full:5"), "TX_REFUSED",
         "FaultBus: every send raises ENOBUFS through 5 cycles (retried to each cycle's "
         "deadline)",
         # real time: a lockstep plant that hears no command does not tick; in its own process:
         # the loop's retries must not starve it of the GIL
         mode="realtime",
         cfg=(("plant", "process", True), ("faults", "overrun_budget", 25),
              ("faults", "sensor_timeout_cycles", 50), ("loop", "duration_s", 1.0))),
    Case("CRC errors before release", "crc:fs", "SENSOR_CRC",
         "plant corrupts SENSOR_FS from the start", before_release=True),
    Case("sensor silent before release", "sensor-silent:acc", "SENSOR_RATE",
         "plant never sends SENSOR_ACC", before_release=True, detect_bound=10**6,
         why="preflight: no release without every channel at rate"),
)


def t_of(spec: str) -> float | None:
    """The `@t=T` of a fault spec (None: active from the start)."""
    m = re.search(r"@t=([0-9.eE+-]+)$", spec)
    return float(m.group(1)) if m else None
