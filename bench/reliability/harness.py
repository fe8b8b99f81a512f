"""Run one catalogue case as a real drop and judge its row (bench/reliability/cases.py)."""
from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from pathlib import Path

from ..config import validate
from ..monitor import ORDER_FAULTS
from drivers import codec

from .analyse import analyse, replay_check
from .cases import BASE_CFG, CONTROLLER, DROP_M, RATE_HZ, SAFE_CYCLES, Case, t_of
from .host import SILENCE_S, ChildExitWatch, PlantTrace, exit_bound


ORDER_CODES = tuple(c.name for c in ORDER_FAULTS.values())  # intact frames read as not new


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
    failsafe_bound: int = SAFE_CYCLES  # real time: + the deadlines the loop missed
    why: str = ""
    attempts: int = 1
    fault_t: float | None = None       # the first fault's time (s after release)
    alt_expected: bool = False         # another code is the right first fault, measured (why)
    watchdog_ok: bool | None = None    # host "watchdog" rows: the rig's own protection held
    watchdog: str = ""                 # ... and what was measured
    later_faults: list = field(default_factory=list)  # (code, channel) after the first



def run_case(case: Case, out_dir, cfg_extra: dict | None = None, attempts: int = 5) -> Row:
    """One case; a real-time case whose run faulted on something else before the fault was
    injected (the shared host stalling the plant: frames lost at start-up, a silence before t)
    tested nothing: it is run again, up to `attempts` times, and the attempts are counted in the
    row."""
    t_at = t_of(case.spec)
    for i in range(attempts if case.mode == "realtime" else 1):
        row = _run_case(case, Path(out_dir) / f"try{i}", cfg_extra)
        row.attempts = i + 1
        early = "before release" in row.message or (
            t_at is not None and row.fault_t is not None and row.fault_t < t_at - 1e-9)
        if row.code == case.expect or not row.message or not early:
            break
    return row


def _config(case: Case, cfg_extra: dict | None) -> dict:
    data = json.loads(json.dumps(BASE_CFG))
    data["faults"]["inject"] = [case.spec]
    if case.mode == "realtime":
        # the plant is Python on a shared 2-core host: the default config's 10 ms of silence,
        # and a preflight that only asks for the plant to be there (these rows are not about
        # its rate: a starved plant thread would refuse the release, and the row test nothing)
        data["faults"]["sensor_timeout_cycles"] = 10
        data["preflight"]["min_rate_fraction"] = 0.3
    for sec, key, val in case.cfg:  # after the real-time default: a row may relax it further
        data.setdefault(sec, {})[key] = val
    for sec, body in (cfg_extra or {}).items():
        data.setdefault(sec, {}).update(body)
    return validate(data, f"reliability case {case.name!r}")


def _run_case(case: Case, out_dir, cfg_extra: dict | None = None) -> Row:
    from ..run import DropRun
    cfg = _config(case, cfg_extra)
    t_at = t_of(case.spec)
    trace = PlantTrace(codec.ID_VALVE_CMD)  # the rig's valve as the plant applies it
    folder = Path(out_dir) / re.sub(r"[^A-Za-z0-9.-]+", "_", case.spec)
    run = DropRun(cfg, DROP_M, CONTROLLER, "semi-active", folder,
                  lockstep=case.mode == "lockstep", rate_hz=RATE_HZ, plant_setup=trace.install)
    with ChildExitWatch() as child:
        res = run.execute()
    a = analyse(res.log_path, t_at)
    row = Row(case.name, case.spec, case.how, case.mode, case.expect,
              detect_bound=case.detect_bound, why=case.why)
    _fill(row, a)
    if t_at is not None:
        row.rig_valve_failsafe_after = trace.failsafe_after(t_at, RATE_HZ)
    if case.mode == "realtime":
        _starvation(row, case, a, child)
    if case.host == "watchdog" and t_at is not None:
        row.watchdog_ok, row.watchdog = trace.watchdog(t_at)
    row.replay_rc, row.replay_bit_exact, rj = replay_check(res.log_path)
    row.replay_compared = rj.get("compared")
    row.replay_mismatches = (rj.get("mismatches") or 0) + (rj.get("frame_mismatches") or 0) \
        if "compared" in rj else None
    judge(row, case)
    return row


def _starvation(row: Row, case: Case, a: dict, child: ChildExitWatch) -> None:
    """Real time: cycles are deadline indices, and a starved loop skips deadlines; the bounds
    take the deadlines it missed in each window (from the log's /timing), said in the row."""
    def missed(c0, c1):
        if c0 is None or c1 is None:
            return 0
        return sum(n for c, n in a["skipped"].items() if c0 < c <= c1)
    sk = missed(row.inject_cycle, row.detect_cycle)
    if case.host == "exit" and row.detect_cycle is not None and row.inject_cycle is not None:
        bound, why, os_s = exit_bound(child.exit_wall, a["last_rx_ts"], sk, RATE_HZ,
                                      SAFE_CYCLES)
        if bound is not None:
            row.detect_bound, row.why = bound, why
        if os_s is not None and os_s > SILENCE_S and row.code in ("VALVE_SILENT",
                                                                 "SENSOR_SILENT"):
            # torn down slower than the silence timeout: the silence is the first thing the
            # loop can see (and the right fault), the exit report comes after it
            row.alt_expected = True
            row.why += f"; the silence ({1e3 * SILENCE_S:g} ms) came before the kernel's report"
    elif sk:
        row.detect_bound = case.detect_bound + sk
        row.why = "; ".join(filter(None, (case.why, f"{case.detect_bound} + {sk} deadline(s) "
                                          "the loop missed (host starvation, /timing)")))
    sf = missed(row.detect_cycle, row.failsafe_cycle)
    if sf:
        row.failsafe_bound = SAFE_CYCLES + sf
        row.why = "; ".join(filter(None, (row.why, f"fail-safe bound {SAFE_CYCLES} + {sf} "
                                          "deadline(s) missed")))


def _fill(row: Row, a: dict) -> None:
    """The row's columns from the log's analysis."""
    f = a["fault"]
    if f:
        row.code, row.channel, row.message = f["code"], f["channel"], f["message"]
        row.fault_t = f.get("t")
    row.later_faults = a.get("later_faults", [])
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


def judge(row: Row, case: Case) -> None:
    p = row.problems
    if row.code != case.expect and not row.alt_expected:
        p.append(f"first fault {row.code or 'none'}, expected {case.expect}")
    if not row.event_logged:
        p.append("no fault event in the log")
    if "\n" in row.message or not row.message.startswith("FAULT "):
        p.append("operator message is not one FAULT line")
    if case.before_release:
        if row.released:
            p.append("the rig was released despite the fault")
    else:
        if row.detected_after is None or row.detected_after > row.detect_bound:
            p.append(f"detected after {row.detected_after} cycles (bound {row.detect_bound})")
        if not row.was_enabled:
            p.append("the valve was not under control before the fault (test would not show "
                     "the switch)")
        if case.bus_off:
            if not row.watchdog_ok:
                p.append(f"rig valve not fail-safe by its watchdog: {row.watchdog}")
        else:
            if row.failsafe_after_detection is None or \
                    row.failsafe_after_detection > row.failsafe_bound:
                p.append(f"fail-safe VALVE_CMD {row.failsafe_after_detection} cycles after "
                         "detection")
            if not row.all_failsafe_after:
                p.append("a VALVE_CMD after the fail-safe one is not fail-safe")
        if not row.abort_sent and not case.bus_off:
            p.append("no abort sent to the rig")
    # the fault's consequences are silences and the rig's own faults; intact frames read as
    # not new would be a false alarm (one silent channel once made the other's read as replays)
    order = sorted({c for c, _ in row.later_faults} & set(ORDER_CODES) - {case.expect})
    if order:
        p.append(f"later fault {', '.join(order)}: frames read as not new")
    if not row.log_complete:
        p.append("log incomplete")
    if case.before_release:
        if row.replay_mismatches != 0:
            p.append(f"bench-replay exit {row.replay_rc}, mismatches {row.replay_mismatches}")
    elif row.replay_rc != 0 or row.replay_bit_exact is not True:
        p.append(f"bench-replay exit {row.replay_rc}, bit exact {row.replay_bit_exact}")
    row.ok = not p

