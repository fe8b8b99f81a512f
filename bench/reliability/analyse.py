"""What the MCAP log of a faulted run shows: injection, detection, fail-safe, abort, completeness,
and whether bench-replay reproduces it bit for bit. Everything from the log alone."""
from __future__ import annotations

import contextlib
import io
import json

from drivers import codec

from ..mcap_read import read_log
from .cases import RATE_HZ


def valve_str(v) -> str:
    return f"mode {v.mode}, enable {int(v.enable)}, {v.current_mA:g} mA"


def frames(rec):
    for f in rec.get("frames", []):
        yield int(f["id"]), bytes.fromhex(f["data"])


def analyse(log_path, t_at: float | None, rate_hz: float = RATE_HZ) -> dict:
    """What the MCAP log of a faulted run shows (see the module docstring)."""
    d = read_log(str(log_path))
    out: dict = {"truncated": d.truncated, "has_summary": d.has_summary, "problems": []}
    tx = sorted(d.topic("/can/tx"), key=lambda r: r["cycle"])
    faults = d.events("fault")
    states = d.topic("/state")
    out["released"] = any(s.get("to") == "RELEASED" for s in states)
    # release cycle: the /can/tx record with the RIG_CMD release
    rel_idx = None
    for i, rec in enumerate(tx):
        for fid, data in frames(rec):
            if fid == codec.ID_RIG_CMD:
                r = codec.decode(fid, data)
                if type(r) is codec.RigCommand and r.command == codec.CMD_RELEASE:
                    rel_idx = i
    sensors = d.topic("/sensors")
    if t_at is None:
        out["inject_cycle"] = tx[0]["cycle"] if tx else 0
    else:
        # the cycle that received the sample at t_at, or (lost/corrupted) would have: one sample
        # per cycle from the last good one
        at = [r for r in sensors if abs(r["t"] - t_at) < 0.5 / rate_hz]
        pre = [r for r in sensors if r["t"] < t_at - 0.5 / rate_hz]
        if at:
            out["inject_cycle"] = int(at[0]["cycle"])
        elif pre and rel_idx is not None:
            last = max(pre, key=lambda r: r["t"])
            out["inject_cycle"] = int(last["cycle"]) + round((t_at - last["t"]) * rate_hz)
        else:
            out["inject_cycle"] = None
    first = faults[0] if faults else None
    out["fault"] = first
    # faults after the first: a consequence of the fault (or of the safe state) named as another
    out["later_faults"] = [(f["code"], f["channel"]) for f in faults[1:]]
    out["detect_cycle"] = int(first["cycle"]) if first else None
    valve = [(rec["cycle"], codec.decode(fid, data)) for rec in tx for fid, data in frames(rec)
             if fid == codec.ID_VALVE_CMD]
    out["abort_sent"] = any(type(r) is codec.RigCommand and r.command == codec.CMD_ABORT
                            for rec in tx for fid, data in frames(rec)
                            if fid == codec.ID_RIG_CMD for r in [codec.decode(fid, data)])
    c0 = out["inject_cycle"]
    if c0 is not None:
        before = [v for c, v in valve if c < c0]
        after = [(c, v) for c, v in valve if c >= c0]
        out["was_enabled"] = bool(before) and type(before[-1]) is codec.ValveCommandFrame \
            and before[-1].enable
        fs = next(((c, v) for c, v in after if type(v) is codec.ValveCommandFrame
                   and not v.enable and v.mode == 0 and v.current_mA == 0.0), None)
        out["failsafe_cycle"] = fs[0] if fs else None
        out["valve_cmd"] = valve_str(fs[1]) if fs else ""
        out["all_failsafe_after"] = fs is not None and all(
            type(v) is codec.ValveCommandFrame and not v.enable and v.mode == 0
            for c, v in after if c >= fs[0])
    # complete: footer and summary, a timing record for every cycle, nothing dropped
    timing = d.topic("/timing")
    cycles = [r["cycle"] for r in timing]
    gaps = [b - a for a, b in zip(cycles, cycles[1:]) if b - a != 1]
    dropped = max((r.get("log_dropped", 0) for r in timing), default=0)
    out["timing_gaps"] = len(gaps)
    # the host's starvation as the loop lived it: deadlines skipped, per cycle
    out["skipped"] = {int(r["cycle"]): int(r["skipped"]) for r in timing if r.get("skipped")}
    rx_ts = [f["ts"] for r in d.topic("/can/rx") for f in r.get("frames", [])]
    out["last_rx_ts"] = max(rx_ts) if rx_ts else None  # sender's wall time of the last frame
    out["log_dropped"] = dropped
    out["log_complete"] = (not d.truncated and d.has_summary and dropped == 0
                           and bool(d.events("end")))
    return out


def replay_check(log_path) -> tuple[int, bool | None, dict]:
    """bench-replay on the log (in this process: the same `main`) -> (exit code, True when every
    logged command and VALVE_CMD was reproduced and none differs, its JSON). A run refused in
    preflight has no command to compare: bench-replay says exit 1, not bit exact, 0 mismatches."""
    from .. import cli_replay
    buf = io.StringIO()
    err = io.StringIO()
    with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(err):
        rc = cli_replay.main([str(log_path), "--json"])
    try:
        out = json.loads(buf.getvalue())
    except ValueError:
        return rc, None, {"error": err.getvalue().strip()}
    return rc, bool(out.get("bit_exact")), out

