"""Process faults of bench-run itself: signals mid-drop, kill -9, a full disk, an unwritable run
folder; bench-run runs as a child process (the disk-full case in this process)."""
from __future__ import annotations

import contextlib
import errno
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

from drivers import codec

from .. import mcap_file
from ..config import validate
from ..mcap_read import LOG_NAME, LogError, read_log
from .analyse import analyse, frames, replay_check, valve_str
from .cases import BASE_CFG, CONTROLLER, DROP_M, PEAK_DURATION_S, RATE_HZ, SAFE_CYCLES
from .report import fmt


LOST_S = 0.15  # kill -9: what the log may lose on an idle host (2 flush periods + the rx path)


FLUSH_S = 0.05  # bench-run's log flush period (log.flush_ms default)
WRITER_LAG_S = 0.1  # the newest data's age when written, idle host: a flush period + the rx path


def _sleep_watching(log: Path, until: float, step: float = 0.002) -> float | None:
    """Sleep to `until` (time.monotonic) watching the log file grow; -> the wall time (time.time)
    it last grew (None: never during the wait)."""
    last_size, grew = -1, None
    while True:
        now = time.monotonic()
        try:
            size = log.stat().st_size
        except OSError:
            size = -1
        if size != last_size:
            last_size, grew = size, (time.time() if last_size >= 0 or size > 0 else None)
        if now >= until:
            return grew
        time.sleep(min(step, until - now))


def _write_cfg(folder: Path, extra: dict | None = None) -> Path:
    import yaml
    data = json.loads(json.dumps(BASE_CFG))
    data["loop"]["duration_s"] = 1.0
    # real time on a shared host: these runs are about the signal, not about stalls of the plant
    data["faults"]["sensor_timeout_cycles"] = 50
    data["faults"]["overrun_budget"] = 1000
    data["plant"]["process"] = True               # sim-plant in its own process (unixcan)
    # the SCHED_FIFO priorities bench-run has by default (bench/default.yaml; warned about and
    # run without where refused): a CPU hog beside the run must not stall its plant into a
    # silence fault before the signal, these rows are about the signal
    data["plant"]["priority"], data["realtime"]["priority"] = 40, 50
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


def signal_case(folder: Path, sig: int, at_t: float = 0.31, attempts: int = 5) -> dict:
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
    grew = None
    try:
        line, w1 = _wait_line(p, "RELEASED")
        m = re.search(r"t=([+-][0-9.]+) s", line)
        t_line = float(m.group(1)) if m else 0.1
        grew = _sleep_watching(out / LOG_NAME, w1 + max(0.0, at_t - t_line
                                                          - (time.monotonic() - w1)))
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
    log = out / LOG_NAME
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
            # what was lost = the time since the file last grew (the flush cadence: the bound)
            # + how old the newest data was when it was written (the writer's lag behind the
            # plant: a starved host's, measured, not bounded here)
            last = max(rx_ts) if rx_ts else None
            res["final_gap_s"] = None if grew is None else wall_kill - grew
            res["writer_lag_s"] = None if grew is None or last is None else max(0.0, grew - last)
            res["starved_s"] = max(0.0, (res["writer_lag_s"] or 0.0) - WRITER_LAG_S)
            res["lost_bound_s"] = LOST_S + res["starved_s"]
            faults = d.events("fault")
            res["fault"] = faults[0] if faults else None
            a = analyse(log, None)
            res["analysis"] = a
            fc = faults[0]["cycle"] if faults else None
            vs = [(rec["cycle"], codec.decode(fid, data)) for rec in d.topic("/can/tx")
                  for fid, data in frames(rec) if fid == codec.ID_VALVE_CMD]
            if fc is not None:
                after = [(c, v) for c, v in vs if c >= fc]
                first_fs = next((c for c, v in after if not v.enable and v.mode == 0), None)
                res["failsafe_after_detection"] = None if first_fs is None else first_fs - fc
                res["all_failsafe_after"] = all(not v.enable for c, v in after
                                                if first_fs is not None and c >= first_fs)
                res["was_enabled"] = any(v.enable for c, v in vs if c < fc)
            res["last_valve_cmd"] = valve_str(vs[-1][1]) if vs else ""
        except LogError as ex:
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
    """McapLog's file fills up after `room` bytes (bench.mcap_file's `open` patched)."""
    real = open

    def fake(path, mode="r", *a, **k):
        f = real(path, mode, *a, **k)
        return _FullDisk(f, room) if "w" in mode else f
    mcap_file.open = fake
    try:
        yield
    finally:
        del mcap_file.open


def disk_full_case(folder: Path, room: int = 300_000) -> dict:
    """The disk fills mid-run (lockstep): the loop must keep control and say so."""
    from ..run import DropRun
    cfg = validate({**json.loads(json.dumps(BASE_CFG)), "loop": {"duration_s": PEAK_DURATION_S}},
                   "disk-full")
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
                      f"{fmt(r.get('failsafe_after_detection'))} cycles after detection, last "
                      f"command {r.get('last_valve_cmd')}",
            "log": "closed (footer + summary)" if r.get("has_summary") else "NOT closed",
            "replay": "bit for bit" if r["replay_bit_exact"] else f"exit {r['replay_rc']}",
            "ok": bool(ok)}
    r = signal_case(folder / "KILL", signal.SIGKILL, at_t=0.35)
    lost = r.get("lost_s")
    ok = (r["returncode"] == -signal.SIGKILL and r.get("truncated") and lost is not None
          and lost <= r["lost_bound_s"] and r["replay_rc"] == 0 and r["replay_bit_exact"])
    out["kill -9"] = {
        "how": f"SIGKILL to bench-run mid-drop, t={_fmt3(r['t_run_at_signal'])} s after release",
        "result": f"killed; log readable up to t={_fmt3(r.get('last_logged_t'))} s, "
                  f"the last logged frame received {_fmt_ms(lost)} before the kill (chunks "
                  f"flushed every 50 ms; bound {_fmt_ms(r.get('lost_bound_s'))}: "
                  f"{_fmt_ms(LOST_S)} + the writer's lag beyond {_fmt_ms(WRITER_LAG_S)}, "
                  f"measured {_fmt_ms(r.get('writer_lag_s'))} at its last write, "
                  f"{_fmt_ms(r.get('final_gap_s'))} before the kill)",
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

