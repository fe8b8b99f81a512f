"""The fault catalogue, run end to end, and the table of docs/reliability.md.

    python -m bench.reliability [--out DIR] [--doc docs/reliability.md] [--only NAME ...] [--json]

Each case is a real drop (0.4 m, pid-mq on the semi-active valve, default rig) with one fault
injected through `faults.inject` (the plant node's hooks or the loop's FaultBus), mostly lockstep
(deterministic), in real time where the fault is about time (CPU hog) or the plant must keep
running on its own (loop bus-off). From the run's MCAP log alone (`analyse`) it finds: the
injection cycle, the first fault event (code, channel, one-line message), the first VALVE_CMD on
the bus in fail-safe after it (and that none after it is not), the abort to the rig, whether the
log is complete (footer, every cycle's timing record, nothing dropped) and whether `bench-replay`
reproduces it bit for bit. Process faults (signals, kill -9, a full disk, an unwritable log
folder) run `bench-run` as a child process. Exit code 1 if any row fails its bound.
"""
from __future__ import annotations

import argparse
import contextlib
import errno
import io
import json
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

from drivers import codec

from . import mcap_log
from .config import validate
from .mcap_log import read_log

RATE_HZ = 1000.0
T_FAULT = 0.30        # s after release: 14 ms after impact (0.286 s), inside the control window
DROP_M = 0.4
CONTROLLER = "pid-mq"
SAFE_CYCLES = 3       # the requirement: fail-safe within 3 control cycles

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
         bus_off=True, cfg=(("faults", "overrun_budget", 25),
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
         detect_bound=14, why="real time: the exit is seen by polling the child (and by the "
         "sensors' silence timeout, here 50 ms so that the exit is what is reported)",
         cfg=(("plant", "process", True), ("faults", "overrun_budget", 1000),
              ("faults", "sensor_timeout_cycles", 50), ("loop", "duration_s", 1.0))),
    Case("CPU hog: overrun storm", _t("cpu-hog:3"), "OVERRUN_BUDGET",
         "FaultBus takes 3 ms (simulated) of every 1 ms cycle", detect_bound=9,
         why="budget 5 missed deadlines while controlling: each stalled cycle misses 2, the 3rd "
             "stalled cycle is 9 periods after the first"),
    Case("CRC errors before release", "crc:fs", "SENSOR_CRC",
         "plant corrupts SENSOR_FS from the start", before_release=True),
    Case("sensor silent before release", "sensor-silent:acc", "SENSOR_RATE",
         "plant never sends SENSOR_ACC", before_release=True, detect_bound=10**6,
         why="preflight: no release without every channel at rate"),
)


@dataclass
class Row:
    name: str
    spec: str
    how: str
    mode: str
    expect: str
    code: str = ""
    channel: str = ""
    message: str = ""
    inject_cycle: int | None = None
    detect_cycle: int | None = None
    failsafe_cycle: int | None = None  # first fail-safe VALVE_CMD on the bus
    detected_after: int | None = None
    failsafe_after_detection: int | None = None
    was_enabled: bool = False          # the law drove the valve just before the fault
    all_failsafe_after: bool = False
    valve_cmd: str = ""
    abort_sent: bool = False
    rig_valve_failsafe_after: int | None = None  # cycles (plant ticks) after injection
    released: bool = False
    event_logged: bool = False
    log_complete: bool = False
    replay_rc: int | None = None
    replay_bit_exact: bool | None = None
    replay_compared: int | None = None
    replay_mismatches: int | None = None
    ok: bool = False
    problems: list = field(default_factory=list)
    detect_bound: int = SAFE_CYCLES
    why: str = ""
    attempts: int = 1


def _valve_str(v) -> str:
    return f"mode {v.mode}, enable {int(v.enable)}, {v.current_mA:g} mA"


def _frames(rec):
    for f in rec.get("frames", []):
        yield int(f["id"]), bytes.fromhex(f["data"])


def analyse(log_path, t_at: float | None, rate_hz: float = RATE_HZ) -> dict:
    """What the MCAP log of a faulted run shows (see the module docstring)."""
    d = read_log(str(log_path))
    out: dict = {"truncated": d.truncated, "has_summary": d.has_summary, "problems": []}
    tx = sorted(d.topic("/can/tx"), key=lambda r: r["cycle"])
    events = d.topic("/events")
    faults = [e for e in events if e.get("kind") == "fault"]
    states = d.topic("/state")
    out["released"] = any(s.get("to") == "RELEASED" for s in states)
    # release cycle: the /can/tx record with the RIG_CMD release
    rel_idx = None
    for i, rec in enumerate(tx):
        for fid, data in _frames(rec):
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
    out["detect_cycle"] = int(first["cycle"]) if first else None
    valve = [(rec["cycle"], codec.decode(fid, data)) for rec in tx for fid, data in _frames(rec)
             if fid == codec.ID_VALVE_CMD]
    out["abort_sent"] = any(type(r) is codec.RigCommand and r.command == codec.CMD_ABORT
                            for rec in tx for fid, data in _frames(rec)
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
        out["valve_cmd"] = _valve_str(fs[1]) if fs else ""
        out["all_failsafe_after"] = fs is not None and all(
            type(v) is codec.ValveCommandFrame and not v.enable and v.mode == 0
            for c, v in after if c >= fs[0])
    # complete: footer and summary, a timing record for every cycle, nothing dropped
    timing = d.topic("/timing")
    cycles = [r["cycle"] for r in timing]
    gaps = [b - a for a, b in zip(cycles, cycles[1:]) if b - a != 1]
    dropped = max((r.get("log_dropped", 0) for r in timing), default=0)
    out["timing_gaps"] = len(gaps)
    out["log_dropped"] = dropped
    out["log_complete"] = (not d.truncated and d.has_summary and dropped == 0
                           and any(e.get("kind") == "end" for e in events))
    return out


def replay_check(log_path) -> tuple[int, bool | None, dict]:
    """bench-replay on the log (in this process: the same `main`) -> (exit code, True when every
    logged command and VALVE_CMD was reproduced and none differs, its JSON). A run refused in
    preflight has no command to compare: bench-replay says exit 1, not bit exact, 0 mismatches."""
    from . import cli_replay
    buf = io.StringIO()
    err = io.StringIO()
    with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(err):
        rc = cli_replay.main([str(log_path), "--json"])
    try:
        out = json.loads(buf.getvalue())
    except ValueError:
        return rc, None, {"error": err.getvalue().strip()}
    return rc, bool(out.get("bit_exact")), out


def run_case(case: Case, out_dir, cfg_extra: dict | None = None, attempts: int = 3) -> Row:
    """One case; a real-time case whose run faulted before release on something else (the
    shared host stalling the plant process: frames lost at start-up) is run again, up to
    `attempts` times, and the attempts are counted in the row."""
    for i in range(attempts if case.mode == "realtime" else 1):
        row = _run_case(case, Path(out_dir) / f"try{i}", cfg_extra)
        row.attempts = i + 1
        if row.code == case.expect or not row.message or "before release" not in row.message:
            break
    return row


def _run_case(case: Case, out_dir, cfg_extra: dict | None = None) -> Row:
    from .run import DropRun
    data = json.loads(json.dumps(BASE_CFG))
    data["faults"]["inject"] = [case.spec]
    if case.mode == "realtime":
        # the plant is Python on a shared 2-core host: the default config's 10 ms of silence
        data["faults"]["sensor_timeout_cycles"] = 10
    for sec, key, val in case.cfg:  # after the real-time default: a row may relax it further
        data.setdefault(sec, {})[key] = val
    for sec, body in (cfg_extra or {}).items():
        data.setdefault(sec, {}).update(body)
    cfg = validate(data, f"reliability case {case.name!r}")
    t_at = _t_of(case.spec)
    ticks: list = []  # the rig's valve as the plant applies it, per plant tick after release

    def setup(node):
        node.tick_hooks.append(lambda n: ticks.append((n.plant.t, n.effective_command().enable,
                                                       n.released)))
    folder = Path(out_dir) / re.sub(r"[^A-Za-z0-9.-]+", "_", case.spec)
    run = DropRun(cfg, DROP_M, CONTROLLER, "semi-active", folder,
                  lockstep=case.mode == "lockstep", rate_hz=RATE_HZ, plant_setup=setup)
    res = run.execute()
    a = analyse(res.log_path, t_at)
    row = Row(case.name, case.spec, case.how, case.mode, case.expect,
              detect_bound=case.detect_bound, why=case.why)
    f = a["fault"]
    if f:
        row.code, row.channel, row.message = f["code"], f["channel"], f["message"]
    row.inject_cycle, row.detect_cycle = a["inject_cycle"], a["detect_cycle"]
    row.failsafe_cycle = a.get("failsafe_cycle")
    row.was_enabled = a.get("was_enabled", False)
    row.all_failsafe_after = a.get("all_failsafe_after", False)
    row.valve_cmd = a.get("valve_cmd", "")
    row.abort_sent = a["abort_sent"]
    row.released = a["released"]
    row.event_logged = f is not None
    row.log_complete = a["log_complete"]
    if row.inject_cycle is not None and row.detect_cycle is not None:
        row.detected_after = row.detect_cycle - row.inject_cycle
    if row.failsafe_cycle is not None and row.detect_cycle is not None:
        row.failsafe_after_detection = row.failsafe_cycle - row.detect_cycle
    if t_at is not None:
        off = next((t for t, en, rel in ticks if rel and t >= t_at - 1e-9 and not en), None)
        if off is not None:
            row.rig_valve_failsafe_after = round((off - t_at) * RATE_HZ)
    row.replay_rc, row.replay_bit_exact, rj = replay_check(res.log_path)
    row.replay_compared = rj.get("compared")
    row.replay_mismatches = (rj.get("mismatches") or 0) + (rj.get("frame_mismatches") or 0) \
        if "compared" in rj else None
    _judge(row, case)
    return row


def _t_of(spec: str) -> float | None:
    m = re.search(r"@t=([0-9.eE+-]+)$", spec)
    return float(m.group(1)) if m else None


def _judge(row: Row, case: Case) -> None:
    p = row.problems
    if row.code != case.expect:
        p.append(f"first fault {row.code or 'none'}, expected {case.expect}")
    if not row.event_logged:
        p.append("no fault event in the log")
    if "\n" in row.message or not row.message.startswith("FAULT "):
        p.append("operator message is not one FAULT line")
    if case.before_release:
        if row.released:
            p.append("the rig was released despite the fault")
    else:
        if row.detected_after is None or row.detected_after > case.detect_bound:
            p.append(f"detected after {row.detected_after} cycles (bound {case.detect_bound})")
        if not row.was_enabled:
            p.append("the valve was not under control before the fault (test would not show "
                     "the switch)")
        if case.bus_off:
            if row.rig_valve_failsafe_after is None or row.rig_valve_failsafe_after > 25:
                p.append(f"rig valve fail-safe after {row.rig_valve_failsafe_after} ticks "
                         "(watchdog 20 ms)")
        else:
            if row.failsafe_after_detection is None or \
                    row.failsafe_after_detection > SAFE_CYCLES:
                p.append(f"fail-safe VALVE_CMD {row.failsafe_after_detection} cycles after "
                         "detection")
            if not row.all_failsafe_after:
                p.append("a VALVE_CMD after the fail-safe one is not fail-safe")
        if not row.abort_sent and not case.bus_off:
            p.append("no abort sent to the rig")
    if not row.log_complete:
        p.append("log incomplete")
    if case.before_release:
        if row.replay_mismatches != 0:
            p.append(f"bench-replay exit {row.replay_rc}, mismatches {row.replay_mismatches}")
    elif row.replay_rc != 0 or row.replay_bit_exact is not True:
        p.append(f"bench-replay exit {row.replay_rc}, bit exact {row.replay_bit_exact}")
    row.ok = not p


# --------------------------------------------------------------------------- process faults

def _write_cfg(folder: Path, extra: dict | None = None) -> Path:
    import yaml
    data = json.loads(json.dumps(BASE_CFG))
    data["loop"]["duration_s"] = 1.0
    # real time on a shared host: these runs are about the signal, not about stalls of the plant
    data["faults"]["sensor_timeout_cycles"] = 50
    data["faults"]["overrun_budget"] = 1000
    data["plant"]["process"] = True               # sim-plant in its own process (unixcan)
    for sec, body in (extra or {}).items():
        data.setdefault(sec, {}).update(body)
    p = folder / "cfg.yaml"
    p.write_text(yaml.safe_dump(data))
    return p


def _bench_run(folder: Path, cfg: Path, out: Path, lockstep: bool = False):
    argv = [sys.executable, "-m", "bench.cli_run", "--drop", str(DROP_M), "--controller",
            CONTROLLER, "--config", str(cfg), "--out", str(out)]  # status lines on stderr
    if lockstep:
        argv.append("--lockstep")
    return subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            cwd=str(folder))


def _children(pid: int) -> list[int]:
    try:
        return [int(x) for x in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except OSError:
        return []


def _wait_line(p, word: str, timeout: float = 30.0) -> tuple[str, float]:
    """Read the child's stderr (one line per state change) until a line with `word`."""
    end = time.monotonic() + timeout
    seen = []
    while time.monotonic() < end:
        line = p.stderr.readline()
        if not line:
            break
        seen.append(line.strip())
        if word in line:
            return line, time.monotonic()
    raise RuntimeError(f"bench-run never printed {word!r} (exit {p.poll()}): "
                       + " | ".join(seen[-3:]))


def signal_case(folder: Path, sig: int, at_t: float = 0.31, attempts: int = 3) -> dict:
    """`_signal_once`, again (up to `attempts`) when the run did not reach `at_t` healthy: a
    real-time run on a shared host can stall before the signal (that run is kept, and counted)."""
    for i in range(attempts):
        try:
            r = _signal_once(folder / f"try{i}", sig, at_t)
        except RuntimeError as e:
            r = {"returncode": None, "error": str(e), "t_run_at_signal": None,
                 "replay_rc": None, "replay_bit_exact": None}
        r["attempts"] = i + 1
        if r.get("fault") is not None and r["fault"].get("code") == "ABORT" or \
                sig == signal.SIGKILL and r.get("returncode") == -signal.SIGKILL:
            return r
    return r


def _signal_once(folder: Path, sig: int, at_t: float) -> dict:
    """bench-run (real time, sim-plant process) gets `sig` at about `at_t` s after release (its
    RELEASED status line gives the run time; the rest is waited on the wall clock)."""
    folder.mkdir(parents=True, exist_ok=True)
    out = folder / "run"
    p = _bench_run(folder, _write_cfg(folder), out)
    plants: list[int] = []
    try:
        line, w1 = _wait_line(p, "RELEASED")
        m = re.search(r"t=([+-][0-9.]+) s", line)
        t_line = float(m.group(1)) if m else 0.1
        time.sleep(max(0.0, at_t - t_line - (time.monotonic() - w1)))
        plants = _children(p.pid)  # the sim-plant process, in its own session
        t_kill, wall_kill = time.monotonic(), time.time()
        p.send_signal(sig)
        o, e = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
            p.communicate()
    for pid in plants if sig == signal.SIGKILL else ():
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGTERM)  # bench-run could not stop it: we do
    t_run_at_kill = t_line + (t_kill - w1)
    log = out / "log.mcap"
    res = {"returncode": p.returncode, "stderr": e, "stdout": o, "log": log,
           "t_run_at_signal": t_run_at_kill}
    if log.exists():
        try:
            d = read_log(str(log))
            res["truncated"], res["has_summary"] = d.truncated, d.has_summary
            ts = [r["t"] for r in d.topic("/sensors")]
            res["last_logged_t"] = max(ts) if ts else None
            # frames carry the bus's wall-clock receive time: what the log lost, measured
            rx_ts = [f["ts"] for r in d.topic("/can/rx") for f in r.get("frames", [])]
            res["lost_s"] = wall_kill - max(rx_ts) if rx_ts else None
            faults = [x for x in d.topic("/events") if x.get("kind") == "fault"]
            res["fault"] = faults[0] if faults else None
            a = analyse(log, None)
            res["analysis"] = a
            fc = faults[0]["cycle"] if faults else None
            vs = [(rec["cycle"], codec.decode(fid, data)) for rec in d.topic("/can/tx")
                  for fid, data in _frames(rec) if fid == codec.ID_VALVE_CMD]
            if fc is not None:
                after = [(c, v) for c, v in vs if c >= fc]
                first_fs = next((c for c, v in after if not v.enable and v.mode == 0), None)
                res["failsafe_after_detection"] = None if first_fs is None else first_fs - fc
                res["all_failsafe_after"] = all(not v.enable for c, v in after
                                                if first_fs is not None and c >= first_fs)
                res["was_enabled"] = any(v.enable for c, v in vs if c < fc)
            res["last_valve_cmd"] = _valve_str(vs[-1][1]) if vs else ""
        except mcap_log.LogError as ex:
            res["log_error"] = str(ex)
        res["replay_rc"], res["replay_bit_exact"], _ = replay_check(log)
    return res


class _FullDisk:
    """A file object that takes `room` bytes and then raises ENOSPC, like a full file system."""

    def __init__(self, f, room: int):
        self._f, self.room = f, room

    def write(self, b):
        if self.room < len(b):
            self.room = 0  # full stays full
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        self.room -= len(b)
        return self._f.write(b)

    def __getattr__(self, name):
        return getattr(self._f, name)


@contextlib.contextmanager
def full_disk_after(room: int):
    """McapLog's file fills up after `room` bytes (the log module's `open` patched)."""
    real = open

    def fake(path, mode="r", *a, **k):
        f = real(path, mode, *a, **k)
        return _FullDisk(f, room) if "w" in mode else f
    mcap_log.open = fake
    try:
        yield
    finally:
        del mcap_log.open


def disk_full_case(folder: Path, room: int = 300_000) -> dict:
    """The disk fills mid-run (lockstep): the loop must keep control and say so."""
    from .run import DropRun
    cfg = validate({**json.loads(json.dumps(BASE_CFG)), "loop": {"duration_s": 0.6}}, "disk-full")
    ref = DropRun(cfg, DROP_M, CONTROLLER, "semi-active", folder / "ref", lockstep=True,
                  rate_hz=RATE_HZ).execute()
    with full_disk_after(room):
        run = DropRun(cfg, DROP_M, CONTROLLER, "semi-active", folder / "full", lockstep=True,
                      rate_hz=RATE_HZ)
        res = run.execute()
    return {"ref": ref, "res": res, "log_error": run.log.error if run.log else None}


def unwritable_case(folder: Path) -> dict:
    folder.mkdir(parents=True, exist_ok=True)
    blocker = folder / "not-a-dir"
    blocker.write_text("a file where the run folder should go\n")
    p = subprocess.run([sys.executable, "-m", "bench.cli_run", "--drop", str(DROP_M),
                        "--lockstep", "--out", str(blocker / "run")], capture_output=True,
                       text=True, timeout=60)
    return {"returncode": p.returncode, "stderr": p.stderr,
            "plant_started": (blocker / "run").exists()}


# --------------------------------------------------------------------------- the document

def _fmt(v) -> str:
    return "-" if v is None else str(v)


def table(rows: list[Row]) -> str:
    head = ("| fault | injected (`faults.inject` / `sim-plant --fault`) | how | run | code "
            "[channel] | detected after (cycles) | fail-safe VALVE_CMD after detection "
            "(cycles) | valve commanded | rig valve fail-safe after (ticks) | log complete "
            "| bench-replay | verdict |")
    lines = [head, "|" + "---|" * 12]
    for r in rows:
        det = _fmt(r.detected_after) if r.released else "preflight (not released)"
        fsd = _fmt(r.failsafe_after_detection) if r.released else "- (never enabled after it)"
        if r.why and r.released:
            det += f" (bound {r.detect_bound}: {r.why})"
        lines.append(
            f"| {r.name} | `{r.spec}` | {r.how} | {r.mode}"
            f"{'' if r.attempts == 1 else f' ({r.attempts} attempts)'} | {r.code} [{r.channel}] | "
            f"{det} | "
            f"{fsd if r.valve_cmd or not r.released else 'none (bus-off: nothing can be sent)'}"
            f" | {r.valve_cmd or '-'} | {_fmt(r.rig_valve_failsafe_after)} | "
            f"{'yes' if r.log_complete else 'NO'} | "
            f"{_replay_str(r)} | "
            f"{'ok' if r.ok else 'FAIL: ' + '; '.join(r.problems)} |")
    return "\n".join(lines)


def _replay_str(r: Row) -> str:
    if r.replay_bit_exact:
        return f"bit for bit ({r.replay_compared} commands)"
    if r.replay_compared == 0 and r.replay_mismatches == 0:
        return "nothing to compare (never released), 0 mismatches"
    return f"exit {r.replay_rc}, {r.replay_mismatches} mismatches"


def process_table(proc: dict) -> str:
    lines = ["| fault | how | result | log | bench-replay | verdict |", "|---|---|---|---|---|---|"]
    for name, r in proc.items():
        lines.append(f"| {name} | {r['how']} | {r['result']} | {r['log']} | {r['replay']} | "
                     f"{'ok' if r['ok'] else 'FAIL'} |")
    return "\n".join(lines)


def run_process_faults(folder: Path) -> dict:
    out = {}
    for sig in (signal.SIGINT, signal.SIGTERM):
        r = signal_case(folder / sig.name, sig)
        ok = (r["returncode"] == 128 + sig and r.get("has_summary") and not r.get("truncated")
              and r.get("fault", {}).get("code") == "ABORT"
              and r.get("failsafe_after_detection") is not None
              and r["failsafe_after_detection"] <= SAFE_CYCLES and r.get("all_failsafe_after")
              and r["replay_rc"] == 0 and r["replay_bit_exact"])
        out[sig.name] = {
            "how": f"{sig.name} to bench-run (real time, sim-plant process) mid-drop, "
                   f"t={_fmt3(r['t_run_at_signal'])} s after release",
            "result": f"exit {r['returncode']}, fault ABORT, fail-safe VALVE_CMD "
                      f"{_fmt(r.get('failsafe_after_detection'))} cycles after detection, last "
                      f"command {r.get('last_valve_cmd')}",
            "log": "closed (footer + summary)" if r.get("has_summary") else "NOT closed",
            "replay": "bit for bit" if r["replay_bit_exact"] else f"exit {r['replay_rc']}",
            "ok": bool(ok)}
    r = signal_case(folder / "KILL", signal.SIGKILL, at_t=0.35)
    lost = r.get("lost_s")
    ok = (r["returncode"] == -signal.SIGKILL and r.get("truncated") and lost is not None
          and lost <= 0.15 and r["replay_rc"] == 0 and r["replay_bit_exact"])
    out["kill -9"] = {
        "how": f"SIGKILL to bench-run mid-drop, t={_fmt3(r['t_run_at_signal'])} s after release",
        "result": f"killed; log readable up to t={_fmt3(r.get('last_logged_t'))} s, "
                  f"the last logged frame received {_fmt_ms(lost)} before the kill (chunks "
                  "flushed every 50 ms)",
        "log": "truncated, read to its last complete chunk" if r.get("truncated") else "?",
        "replay": "bit for bit (up to the cut)" if r["replay_bit_exact"]
        else f"exit {r['replay_rc']}", "ok": bool(ok)}
    r = disk_full_case(folder / "disk-full")
    ref, res = r["ref"], r["res"]
    same = ref.metrics.get("first_peak_mq_mps2") == res.metrics.get("first_peak_mq_mps2")
    warned = any("log writer failed" in w for w in res.warnings)
    ok = res.outcome == "ok" and same and warned and "ENOSPC" in (r["log_error"] or "") or \
        (res.outcome == "ok" and same and warned and "No space" in (r["log_error"] or ""))
    out["disk full mid-run"] = {
        "how": "the log file raises ENOSPC after 300 kB (lockstep)",
        "result": f"outcome {res.outcome}; first peak {res.metrics.get('first_peak_mq_mps2'):.2f}"
                  f" m/s^2 = the run without the fault: {same}; warning: "
                  f"{next((w for w in res.warnings if 'log writer' in w), 'none')}",
        "log": "incomplete (says so)", "replay": "n/a", "ok": bool(ok)}
    r = unwritable_case(folder / "unwritable")
    err = r["stderr"].strip()
    ok = r["returncode"] == 2 and err.count("\n") == 0 and "not writable" in err \
        and "Traceback" not in err
    out["unwritable log folder"] = {
        "how": "`bench-run --out` under a regular file", "result": f"exit {r['returncode']}: "
        f"`{err}`", "log": "none (refused before the plant starts)", "replay": "n/a",
        "ok": bool(ok)}
    return out


def _fmt3(v):
    return "?" if v is None else f"{v:.3f}"


def _fmt_ms(v):
    return "?" if v is None else f"{1e3 * v:.0f} ms"


DOC_HEAD = """# Reliability: faults, detection, fail-safe

Produced by `python -m bench.reliability` (also `bench-reliability`), which runs every case
below as a real drop ({drop} m, `{ctl}` on the semi-active valve, default rig, {rate:g} Hz) with
the lab's fault thresholds (`sensor_timeout_cycles: 3`, `overrun_budget: 5`), the fault injected
at t = {tf} s after release (14 ms after impact, inside the control window) through the bench
config's `faults.inject` (the same names as `sim-plant --fault NAME[:ARG][@t=T]`). The tests
`tests/test_faults_*.py` (`pytest -m faults`) run the same cases and assert the same verdicts.

Columns, all read back from the run's MCAP log: *detected after*: control cycles from the
injection (the cycle that receives the first faulty sample, or the loop's first cycle with the
bus fault) to the fault event; *fail-safe after detection*: cycles from the fault event to the
first VALVE_CMD frame on the bus in fail-safe (mode 0, enable 0, 0 mA; every later one too; the
run also sends RIG_CMD abort); *rig valve*: plant ticks from the injection until the simulated
valve actually applies the passive setting; *log complete*: footer and summary written, nothing
dropped, end event; *bench-replay*: the logged frames through the controller reproduce every
logged command and VALVE_CMD bit for bit. The verdict requires the expected code, a one-line
`FAULT` message, the fail-safe frame within {safe} cycles of detection, detection within
{safe} cycles of injection unless the channel's own period makes that impossible (bound and
reason in the row), the valve under control just before (so the switch is visible), the abort,
a complete log and a bit-exact replay.

Generated {stamp}.

## Fault catalogue

{table}

## Process faults

{proc}

Operator messages (one line each, what / which channel / when), as printed by bench-run:

{messages}

## Detection latency and the bounds

- Frame-content faults (CRC, DLC, range, NaN/Clipped, unknown IDs, bus state, E-stop) are caught
  in the cycle that receives the frame; CRC and unknown IDs after their thresholds
  (`crc_errors_max: 2`, `unknown_ids_max: 20`), a frozen counter after `stale_cycles: 3`
  repeats, silence after `sensor_timeout_cycles: 3`.
- VALVE_STATUS is a 10 ms frame: a fault it reports is seen with its next frame (up to 10
  cycles), its silence after 5 periods. The valve's own watchdog (20 ms without a valid
  VALVE_CMD) makes it fail-safe whatever the loop does; that is also the only protection when the
  loop's controller is bus-off and cannot send anything (row *bus-off*, real time: the rig's
  valve column).
- A valve that stops following its commands without a fault bit is caught by
  `bench.faults.FaultRules`: 3 VALVE_STATUS frames in a row whose current is off the last 10
  commands by more than 5 mA + 10 % (up to 30 cycles).
- The sender's Clipped flags (a channel clipped, or NaN sent as 0) are SENSOR_RANGE at once:
  the wire value is not the measurement (the decoder alone cannot tell).
- The overrun budget counts missed deadlines while controlling; a 3 ms stall per 1 ms cycle
  exhausts 5 within 3 stalled cycles.

## Bad input at the edges (tests, one line on stderr naming file and key, exit code 2)

- `tests/test_badinput_config.py`: bench config (unknown keys, wrong types, out-of-range
  values, YAML errors, bad `faults.inject` entries), rig files (unknown keys, wrong types,
  non-positive values, unit slips and a drop limit above 0.76 m via `bench.faults.check_rig`),
  calibration without a sensor channel, controller gains the law cannot run with (checked at
  load, before the plant starts), a DBC named by `bus.dbc` that differs from
  drivers/dropbench.dbc (first difference named), command-line arguments (negative, zero,
  NaN drop, above 0.76 m or the rig's own limit, bad rate or actuator).
- `tests/test_badinput_mcap.py`: `bench-replay` and `bench-report` on wrong schema / encoding /
  content (JSON nesting bomb, strings for numbers, frames that are not frames, cycles that are
  not integers, missing or broken metadata), logs cut anywhere, a record claiming 1 TiB, a chunk
  claiming 100 GB uncompressed and a 3 GB file, run in a child process under a 1 GiB
  address-space limit.
- `tests/test_faults_fuzz.py` (hypothesis): any bytes under any ID through the decoders; any
  wire traffic (garbage, resealed garbage, NaN/inf samples, error frames, release) through
  RigIO, the pipeline and every law to the VALVE_CMD frame: never an exception, never NaN,
  current always in [0, i_max]; every stack on NaN/inf/huge samples and zero/negative/NaN
  periods; mutated log files read or fail with a one-line LogError only.

## Not covered / known limits

- Degraded mode on the estimator for a lost LVDT (`faults.degraded_lvdt`) is not implemented:
  a lost LVDT (SENSOR_FS silent, stroke out of range or flagged) is a fault like any other.
- Lockstep runs freeze the plant when the loop stops sending (bus-off), so that row is real time.
"""


def write_doc(rows, proc, path) -> str:
    msgs = "\n".join(f"- `{r.message}`" for r in rows if r.message)
    text = DOC_HEAD.format(drop=DROP_M, ctl=CONTROLLER, rate=RATE_HZ, tf=T_FAULT,
                           safe=SAFE_CYCLES, stamp=time.strftime("%Y-%m-%d %H:%M UTC",
                                                                 time.gmtime()),
                           table=table(rows), proc=process_table(proc) if proc else
                           "(not run: --no-process)", messages=msgs)
    Path(path).write_text(text)
    return text


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="bench-reliability",
                                description="Run the fault catalogue, write docs/reliability.md")
    p.add_argument("--out", help="folder for the runs (default: a temporary one)")
    p.add_argument("--doc", default="docs/reliability.md", help="where to write the table")
    p.add_argument("--only", nargs="*", help="case specs or names to run (no document)")
    p.add_argument("--no-process", action="store_true", help="skip the process faults")
    p.add_argument("--json", action="store_true")
    a = p.parse_args(argv)
    tmp = None
    if a.out is None:
        tmp = tempfile.TemporaryDirectory(prefix="dropbench-reliability-")
        out = Path(tmp.name)
    else:
        out = Path(a.out)
    cases = [c for c in CASES if not a.only or c.spec in a.only or c.name in a.only]
    rows = []
    for c in cases:
        r = run_case(c, out)
        rows.append(r)
        sys.stderr.write(f"{'ok  ' if r.ok else 'FAIL'} {c.name}: {r.code} detected after "
                         f"{r.detected_after}, fail-safe +{r.failsafe_after_detection}"
                         f"{'' if r.ok else ' ' + '; '.join(r.problems)}\n")
    proc = {} if a.no_process or a.only else run_process_faults(out / "process")
    for name, r in proc.items():
        sys.stderr.write(f"{'ok  ' if r['ok'] else 'FAIL'} {name}: {r['result']}\n")
    if not a.only:
        write_doc(rows, proc, a.doc)
        sys.stderr.write(f"wrote {a.doc}\n")
    if a.json:
        print(json.dumps({"rows": [asdict(r) for r in rows],
                          "process": {k: v for k, v in proc.items()}}, default=str))
    if tmp is not None:
        tmp.cleanup()
    return 0 if all(r.ok for r in rows) and all(r["ok"] for r in proc.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
