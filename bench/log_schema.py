"""The run log's topics and their JSON schemas: the one declaration of what each record holds.

Every field a record builder of bench.run writes is declared here with its type and unit (in
`description`), and nothing else: each object schema has `additionalProperties: false` and
`required` = every field it declares, so a record with a field too many or too few fails
validation (tests/bench/test_log_schema.py validates every message of a drop against these with
`jsonschema`). The MCAP log registers them as its channels' schemas (encoding `jsonschema`) and the
live view (bench.live) advertises the same ones to Foxglove.

Attachments: the files a reader needs without the repository (`run_attachments`): the DBC the
frames were coded with, the rig file, the calibration file.

Times: a record's `t` is the loop's time in s (0 = the loop's first cycle, the drop's release
is the /state transition to RELEASED), except where the operator reads time since the release:
/state after the release and the `fault` events carry that run time (the `t=+0.333 s after
release` of the fault's message), so DONE's `t` is not the `end` event's of the same cycle. The
`cycle` of a record, and its MCAP `log_time` (the log's start, Unix ns, + the loop time of the
cycle that queued it), are one clock for every channel.
"""
from __future__ import annotations

import os

SCHEMA_DIALECT = "https://json-schema.org/draft/2020-12/schema"


def num(what: str, unit: str = "") -> dict:
    return {"type": "number", "description": f"{what} [{unit}]" if unit else what}


def real(what: str, unit: str = "") -> dict:
    """A float that may be non-finite: NaN is written null, +-inf as "inf"/"-inf"."""
    d = num(what, unit)
    d["type"] = ["number", "null", "string"]
    d["pattern"] = "^-?inf$"  # (applies to strings only)
    return d


def integer(what: str, unit: str = "") -> dict:
    return {"type": "integer", "description": f"{what} [{unit}]" if unit else what}


def boolean(what: str) -> dict:
    return {"type": "boolean", "description": what}


def string(what: str) -> dict:
    return {"type": "string", "description": what}


def obj(props: dict, what: str = "", optional: tuple = ()) -> dict:
    """An object of exactly these fields (all required but `optional`)."""
    s = {"type": "object", "properties": props, "additionalProperties": False,
         "required": [k for k in props if k not in optional]}
    if what:
        s["description"] = what
    return s


T = num("loop time of the cycle (0 = the loop's first cycle)", "s")
CYCLE = integer("loop cycle number")
INDEX = integer("sensor sample index (the rig's sample counter, unwrapped)")
T_SAMPLE = num("sample time (0 = release, from the sample counter)", "s")

_FRAME = obj({"ts": num("reception/send timestamp of the frame (python-can)", "s"),
              "id": integer("CAN identifier (drivers/dropbench.dbc)"),
              "dlc": integer("data length", "bytes"),
              "data": string("payload, hex")}, "one CAN frame")
_FRAMES = {"type": "array", "items": _FRAME, "description": "the frames of this cycle"}

_COMMAND = {"current_mA": num("valve current commanded", "mA"),
            "force_N": num("active force commanded", "N"),
            "enable": boolean("valve/actuator enabled (false = fail-safe)"),
            "mode": integer("0 fail-safe/passive, 1 semi-active current, 2 active force")}
_SENT = obj(dict(_COMMAND), "the command sent in this cycle's VALVE_CMD")

# controller.registry's ControlStack.internals, written through bench.run's _jsonable
_INTERNALS = obj({
    "t": num("time of the step (0 = release)", "s"),
    "released": boolean("the stack was told of the release"),
    "implausible": num("count of implausible samples or periods so far", "1"),
    "impact": boolean("impact detected"),
    "impact_time": real("detected impact time (null before)", "s"),
    "impact_fallback": boolean("impact taken from the acceleration fallback"),
    "window": boolean("inside the control window (one upper period after impact)"),
    "x1": real("estimated Zq", "m"), "x2": real("estimated Zms", "m"),
    "x3": real("estimated Zmns", "m"), "x4": real("estimated dZq", "m/s"),
    "x5": real("estimated dZms", "m/s"), "x6": real("estimated dZmns", "m/s"),
    "stroke_hat": real("estimated stroke (positive in compression)", "m"),
    "v_rel_hat": real("estimated stroke rate (positive in compression)", "m/s"),
    "u_law": real("the law's force on ms, added to the nominal passive damper", "N"),
    "target_force": real("target damper force", "N"),
    "clipped_force": real("target force after the actuator's limits", "N"),
    "current": real("valve current from the inverse valve model", "mA"),
    "reachable": boolean("the target was reachable (not clipped)"),
    "x2d": real("sliding mode: desired ms trajectory", "m"),
    "s": real("sliding mode: sliding variable", "m/s"),
}, "the control stack's internals after the step")

_ESTIMATOR = {k: real(w, u) for k, w, u in (
    ("x1", "Zq", "m"), ("x2", "Zms", "m"), ("x3", "Zmns", "m"), ("x4", "dZq", "m/s"),
    ("x5", "dZms", "m/s"), ("x6", "dZmns", "m/s"),
    ("stroke_hat", "stroke (positive in compression)", "m"),
    ("v_rel_hat", "stroke rate (positive in compression)", "m/s"))}
for _v in _ESTIMATOR.values():
    _v["type"] = ["number", "null"]  # (bench.run writes a non-finite estimate as null)
    _v["description"] = "estimated " + _v["description"]

_RUN_STATES = ["IDLE", "PREFLIGHT", "ARMED", "RELEASED", "IMPACT/CONTROL", "SETTLED", "DONE",
               "FAULT"]


def _state(what: str) -> dict:
    return {"type": "string", "enum": _RUN_STATES, "description": what}


_CAN_RX = obj({"t": T, "cycle": CYCLE, "frames": _FRAMES}, "CAN frames received in a cycle")
_CAN_TX = obj({"t": T, "cycle": CYCLE, "frames": _FRAMES, "sent": _SENT},
              "CAN frames sent in a cycle, and the command they carried")

_SENSORS = obj({
    "t": T_SAMPLE, "cycle": CYCLE, "index": INDEX,
    "acc_mq": num("mq accelerometer, specific force (+g at rest, 0 in free fall)", "m/s^2"),
    "acc_ms": num("ms accelerometer, specific force", "m/s^2"),
    "acc_mns": num("mns (unsprung) accelerometer, specific force", "m/s^2"),
    "force": num("force transducer, damper force on ms (dissipative: sign of v_rel)", "N"),
    "stroke": num("LVDT stroke (0 at top-out, positive in compression)", "m"),
    "valid": boolean("the sample passed the frame checks"),
}, "one calibrated sensor sample")

_CONTROLLER = obj({
    "t": T_SAMPLE, "cycle": CYCLE, "index": INDEX,
    "state": _state("run state when the step was taken"),
    **_COMMAND,
    "target_force_N": num("target damper force", "N"),
    "reachable": boolean("the target was reachable (not clipped)"),
    "internals": _INTERNALS,
}, "one controller step (one per new sample)")

_ESTIMATOR_REC = obj({"t": T_SAMPLE, "cycle": CYCLE, **_ESTIMATOR},
                     "the state estimate after a step")

_VALVE = obj({
    "t": T, "cycle": CYCLE,
    "current_mA": num("valve current measured (VALVE_STATUS.CurrentMeas)", "mA"),
    "spool": num("spool position, 0 open .. 1 closed", "1"),
    "mode": integer("valve mode echoed (0 fail-safe, 1 current, 2 force)"),
    "enable": boolean("valve driver enabled"),
    "watchdog": boolean("the valve's command watchdog expired"),
    "faults": integer("VALVE_STATUS.Faults bits (drivers/dropbench.dbc)"),
}, "the latest VALVE_STATUS frame of a cycle")

_TIMING = obj({
    "t": T, "cycle": CYCLE,
    "lateness_us": num("wake-up after the cycle's deadline", "us"),
    "compute_us": num("wake-up to the end of the cycle's work", "us"),
    "skipped": integer("deadlines skipped before this cycle (missed)"),
    "log_dropped": integer("log records dropped so far (queue full)"),
}, "the loop's timing of a cycle")

_STATE = obj({
    "t": num("time of the transition (loop time before release, then run time)", "s"),
    "from": _state("state left"), "to": _state("state entered"),
    "reason": string("why"), "cycle": CYCLE,
}, "a run state transition")

_NULLABLE_NUM = lambda what, unit: {**num(what, unit), "type": ["number", "null"]}  # noqa: E731
# the kind-specific fields: required for their kind, and only there
EVENT_KIND_FIELDS = {
    "tare": {
        "n": integer("samples tared on (kind tare)"),
        "rest": obj({k: num(f"mean {k} at rest", u) for k, u in (
            ("acc_mq", "m/s^2"), ("acc_ms", "m/s^2"), ("acc_mns", "m/s^2"), ("force", "N"),
            ("stroke", "m"))}, "means at rest (kind tare)"),
    },
    # bench/trigger.py's SampleTrigger.summary(), once a second with loop.trigger: sample
    "phase_lock": {
        "trigger": string("the cycle's trigger (kind phase_lock): sample"),
        "late_samples": integer("samples the watchdog found late so far (kind phase_lock)"),
        "lost_samples": integer("samples never received so far (kind phase_lock)"),
        "rig_period_us": _NULLABLE_NUM("the rig's sample period, fitted; null before 200 "
                                       "samples (kind phase_lock)", "us"),
        "rig_drift_ppm": _NULLABLE_NUM("the rig's clock against the loop's; null before 200 "
                                       "samples (kind phase_lock)", "ppm"),
        "phase_lock_points": integer("arrivals in the phase-lock fit (kind phase_lock)"),
        "phase_lock_rejected": integer("arrivals left out of the fit (kind phase_lock)"),
    },
}
_EVENTS = obj({
    "t": num("time of the event (loop time, or the fault's run time)", "s"),
    "kind": string("fault, warning, tare, phase_lock, resync, refused, failsafe_confirmed, end"),
    "code": string("fault code name (faults), else empty"),
    "channel": string("the channel the fault concerns (faults), else empty"),
    "message": string("one line for the operator"),
    "cycle": CYCLE,
    **{k: v for fields in EVENT_KIND_FIELDS.values() for k, v in fields.items()},
}, "an event of the run", optional=tuple(k for f in EVENT_KIND_FIELDS.values() for k in f))
_EVENTS["allOf"] = [
    {"if": {"properties": {"kind": {"const": kind}}}, "then": {"required": list(fields)},
     "else": {"not": {"anyOf": [{"required": [k]} for k in fields]}}}
    for kind, fields in EVENT_KIND_FIELDS.items()]

# topic -> (schema name, JSON schema)
TOPICS: dict[str, tuple[str, dict]] = {
    "/can/rx": ("dropbench.CanRx", _CAN_RX),
    "/can/tx": ("dropbench.CanTx", _CAN_TX),
    "/sensors": ("dropbench.Sensors", _SENSORS),
    "/controller": ("dropbench.Controller", _CONTROLLER),
    "/timing": ("dropbench.Timing", _TIMING),
    "/state": ("dropbench.State", _STATE),
    "/events": ("dropbench.Event", _EVENTS),
    "/estimator": ("dropbench.Estimator", _ESTIMATOR_REC),
    "/valve_status": ("dropbench.ValveStatus", _VALVE),
}
for _name, _s in TOPICS.values():
    _s["$schema"] = SCHEMA_DIALECT
    _s["title"] = _name


def attachment(name: str, data, media_type: str) -> tuple[str, bytes, str]:
    """(name, bytes, media_type) from a path or bytes (an unreadable file: OSError)."""
    if not isinstance(data, (bytes, bytearray)):
        with open(data, "rb") as f:
            data = f.read()
    return str(name), bytes(data), str(media_type)


def run_attachments(rig_source, calibration_source, dbc=None) -> list:
    """The files a run's log carries (McapLog's `attachments`): the DBC the frames were coded
    with (drivers/dropbench.dbc), the rig file and the calibration file, each only if it is a
    file (the identity calibration has none)."""
    if dbc is None:
        from drivers.codec import DBC_PATH as dbc
    out = [("dropbench.dbc", dbc, "text/x-dbc")]
    for name, src in (("rig.yaml", rig_source), ("calibration.yaml", calibration_source)):
        if src and os.path.isfile(src):
            out.append((name, src, "application/yaml"))
    return out
