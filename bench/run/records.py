"""The JSON records a drop logs per topic, built lazily on the log's writer (bench/mcap_log.py
declares their schemas). Each builder takes one tuple, as the loop queues it: `(builder, args)`."""
from __future__ import annotations

import math


def frames_json(frames) -> list:
    return [{"ts": float(m.timestamp), "id": m.arbitration_id, "dlc": m.dlc,
             "data": bytes(m.data).hex()} for m in frames]


def frames_record(a) -> dict:
    """/can/rx and /can/tx: (t, cycle, frames, the command sent or None)."""
    t, k, frames, cmd = a
    out = {"t": t, "cycle": k, "frames": frames_json(frames)}
    if cmd is not None:
        out["sent"] = {"current_mA": cmd.current_mA, "force_N": cmd.force_N,
                       "enable": cmd.enable, "mode": cmd.mode}
    return out


def sensor_record(a) -> dict:
    """/sensors: (Measurement, cycle, sample index)."""
    m, k, index = a
    return {"t": m.t, "cycle": k, "index": index, "acc_mq": m.acc_mq, "acc_ms": m.acc_ms,
            "acc_mns": m.acc_mns, "force": m.force, "stroke": m.stroke, "valid": m.valid}


def controller_record(a) -> dict:
    """/controller: (Measurement, Command, internals, cycle, sample index, run state name)."""
    m, c, internals, k, index, state = a
    return {"t": m.t, "cycle": k, "index": index, "state": state, "current_mA": c.current_mA,
            "force_N": c.force_N, "enable": c.enable, "mode": c.mode,
            "target_force_N": c.target_force_N, "reachable": c.reachable,
            "internals": jsonable(internals)}


# the estimated state x1..x6 (Zq, Zms, Zmns, dZq, dZms, dZmns), stroke and its rate
ESTIMATOR_KEYS = ("x1", "x2", "x3", "x4", "x5", "x6", "stroke_hat", "v_rel_hat")


def estimator_record(a) -> dict:
    """/estimator: (Measurement, internals, cycle); a key missing or not finite is null."""
    m, it, k = a
    out = {"t": m.t, "cycle": k}
    for key in ESTIMATOR_KEYS:
        v = it.get(key)
        out[key] = float(v) if isinstance(v, (int, float)) and math.isfinite(v) else None
    return out


def valve_record(a) -> dict:
    """/valve_status: (t, cycle, codec.ValveStatus)."""
    t, k, vs = a
    return {"t": t, "cycle": k, "current_mA": vs.current_mA, "spool": vs.spool, "mode": vs.mode,
            "enable": vs.enable, "watchdog": vs.watchdog, "faults": vs.faults}


def timing_record(t: float, k: int, lateness_s: float, compute_s: float, skipped: int,
                  log_dropped: int) -> dict:
    """/timing (built at once: it is small)."""
    return {"t": t, "cycle": k, "lateness_us": lateness_s * 1e6, "compute_us": compute_s * 1e6,
            "skipped": skipped, "log_dropped": log_dropped}


def jsonable(d: dict) -> dict:
    """A controller's internals as plain JSON values: nan -> null, +-inf -> "inf"/"-inf",
    numpy scalars -> float."""
    out = {}
    for k, v in d.items():
        t = type(v)
        if t is bool or t is int or t is str or v is None:
            out[k] = v
        elif t is float:
            out[k] = v if v - v == 0.0 else None if v != v else str(v)  # finite, nan, +-inf
        elif isinstance(v, float):  # float subclasses (np.float64)
            out[k] = v if math.isfinite(v) else None if math.isnan(v) else str(v)
        else:
            out[k] = v if isinstance(v, (bool, int, str)) else float(v)
    return out
