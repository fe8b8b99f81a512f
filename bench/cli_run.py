"""bench-run: one drop test on the rig or the simulated plant.

    bench-run --drop 0.4 [--controller passive|pid-ms|pid-mq|smc] [--actuator semi-active|active]
              [--config FILE] [--lockstep] [--rate HZ] [--out DIR] [--json] [--yes]
              [--baseline LOG] [--live [HOST:PORT]] [--live-rate HZ]

Writes one run folder (log.mcap, plot.png, summary.json), prints a summary (or one JSON object with
--json). Bad arguments or config: one line on stderr, exit code 2. A fault during the run: the
valve goes fail-safe, the log is kept, exit code 1. Ctrl-C / SIGTERM: fail-safe, log closed,
exit code 130 / 143.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import signal
import sys
import time
from pathlib import Path

from drivers.calibration import G

from .cli_common import (Parser as _Parser, UsageError, add_actuator, add_config, add_controller,
                         add_drop, add_json, ask_operator, number, output_folder, run_cli)
from .config import MAX_DROP_M, load_config
from .mcap_read import LOG_NAME


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="bench-run", description="One drop test (rig or simulated plant).")
    add_drop(p, limit=f"the rig's limit ({MAX_DROP_M} m)")
    add_controller(p, help="control law (default: the config's run.controller)")
    add_actuator(p, help="semi-active valve (the rig) or ideal active force (simulation only)")
    add_config(p, "bench")
    p.add_argument("--lockstep", action="store_true",
                   help="simulated time, in-process plant: deterministic")
    p.add_argument("--rate", type=number(gt=0.0), metavar="HZ", help="loop rate")
    p.add_argument("--out", metavar="DIR",
                   help="run folder (default: <run.out_dir>/<UTC timestamp>-<controller>)")
    add_json(p)
    p.add_argument("--yes", action="store_true", help="do not ask before release (real rig)")
    p.add_argument("--baseline", metavar="LOG",
                   help="a previous run's log.mcap (or its run folder) to compare with")
    from .live import add_arguments as add_live_arguments
    add_live_arguments(p)  # --live [HOST:PORT], --live-rate HZ (bench/live.py)
    return p


def _status_writer(enabled: bool):
    tty = sys.stderr.isatty()
    last = {"state": None}
    on = [enabled]

    def status(line, final=False):
        if not on[0]:
            return
        try:
            _write(line, final)
        except OSError:  # the reader left (`| head`, a closed terminal): the drop goes on
            on[0] = False

    def _write(line, final):
        if line is None:
            if tty:
                sys.stderr.write("\n")
            return
        if final:
            sys.stderr.write(("\n" if tty else "") + line + "\n")
            return
        if tty:
            sys.stderr.write("\r" + line[:160].ljust(100))
            sys.stderr.flush()
        else:  # a log file gets one line per state change, not a stream of carriage returns
            state = line.split(" ", 1)[0]
            if state != last["state"]:
                last["state"] = state
                sys.stderr.write(line + "\n")
    return status


def _baseline_peak(path: str, drop: float) -> float:
    from .mcap_read import LogError
    from .replay import load_run
    try:
        run = load_run(path)
    except LogError as e:
        raise UsageError(f"--baseline: {e}") from None
    f = run.fault_before_first_peak
    if f is not None:
        raise UsageError(f"--baseline {path}: the run faulted ({f['code']} at t={f['t']:+.3f} "
                         "s, before its first peak's window ended): not a baseline")
    peak = run.metrics.get("first_peak_mq_mps2")
    if peak is None:
        why = ("no impact logged" if run.metrics.get("impact_time_s") is None else
               "its log ends inside the first peak's window")
        raise UsageError(f"--baseline {path}: the run has no first peak ({why})")
    h = run.metrics.get("drop_height_m")
    if h is not None and abs(h - drop) > 1e-9:
        # a reduction against another height would mean nothing
        raise UsageError(f"--baseline {path}: a {h:g} m drop, this one is {drop:g} m")
    return peak


def _fmt(v, unit="", spec=".4g"):
    return "n/a" if v is None else f"{v:{spec}}{unit}"


def _print_summary(s: dict) -> None:
    m = s
    h = m["drop_height_m"]
    v_ff = math.sqrt(2 * G * h)
    print(f"run          {s['run_dir']}  ({s['controller']}, {s['actuator']}, "
          f"{'lockstep' if s['lockstep'] else 'real time'}, {s['outcome']})")
    print(f"drop         {h:g} m: free fall to impact {math.sqrt(2 * h / G):.4f} s at "
          f"{v_ff:.3f} m/s (sqrt(2gh))")
    print(f"impact       t = {_fmt(m['impact_time_s'], ' s', '.4f')}, speed "
          f"{_fmt(m['impact_speed_mps'], ' m/s', '.3f')}")
    line = f"first peak   {_fmt(m['first_peak_mq_mps2'], ' m/s^2', '.2f')} (mq, kinematic)"
    if s.get("reduction_vs_baseline_pct") is not None:
        line += (f", {s['reduction_vs_baseline_pct']:+.1f} % reduction vs baseline "
                 f"{s['baseline_first_peak_mq_mps2']:.2f}")
    print(line)
    print(f"max stroke   {_fmt(m['max_stroke_m'], ' m', '.4f')}   bounce "
          f"{_fmt(m['bounce'], '', '')}   peak damper force "
          f"{_fmt(m['peak_damper_force_N'], ' N', '.0f')}")
    tm = s.get("truth")
    if tm:
        print(f"plant truth  first peak {_fmt(tm.get('first_peak_mq_mps2'), ' m/s^2', '.2f')}, "
              f"impact {_fmt(tm.get('impact_time_s'), ' s', '.4f')} at "
              f"{_fmt(tm.get('impact_speed_mps'), ' m/s', '.3f')}, bounce "
              f"{_fmt(tm.get('bounce'), '', '')}, max stroke "
              f"{_fmt(tm.get('max_stroke_m'), ' m', '.4f')}")
    lp = s["loop"]
    if s["lockstep"]:  # simulated time: no lateness, no compute time to speak of
        print(f"loop         {lp['rate_hz']:g} Hz, {lp['cycles']} cycles (lockstep: simulated "
              "time, no wall-clock timing)")
    else:
        print(f"loop         {lp['rate_hz']:g} Hz, {lp['cycles']} cycles, {lp['missed']} missed"
              + ("" if lp.get("missed_after_fault") is None else
                 f" (+{lp['missed_after_fault']} after the fault)") + "; "
              f"lateness p50/p99/max {_fmt(lp['lateness_p50_us'], '', '.0f')}/"
              f"{_fmt(lp['lateness_p99_us'], '', '.0f')}/"
              f"{_fmt(lp['lateness_max_us'], '', '.0f')} us; "
              f"compute p50/p99 {_fmt(lp['compute_p50_us'], '', '.0f')}/"
              f"{_fmt(lp['compute_p99_us'], '', '.0f')} us"
              + (" (to the fault)" if lp.get("late_samples_after_fault")
                 is not None else ""))
    if lp.get("trigger") == "sample":
        drift = lp.get("rig_drift_ppm")
        after = ("" if lp.get("late_samples_after_fault") is None else
                 f" ({lp['late_samples_after_fault']} late, {lp['lost_samples_after_fault']} "
                 "lost from the fault on)")
        print(f"             sample-locked: {lp['late_samples']} late, {lp['lost_samples']} "
              f"lost samples{after}; rig period {_fmt(lp.get('rig_period_us'), ' us', '.3f')}"
              + (f" ({round(drift) or 0:+d} ppm)" if drift is not None else ""))
    if lp.get("rx_max_gap_ms") is not None:
        po = lp.get("plant_overruns")
        stall = lp.get("stall_max_ms") or 0.0
        print(f"             longest wait for a sample {lp['rx_max_gap_ms']:.0f} ms"
              + (f", plant overruns {po}" if po is not None else "")
              + (f"; the loop itself stalled up to {stall:.1f} ms ({lp['missed_in_control']} "
                 "cycles missed while controlling)" if stall else ""))
    print(f"log          {s['log']} ({s['log_records']} records, {s['log_dropped']} dropped)")
    for f in s["faults"]:
        print(f["message"])
    for w in s["warnings"]:
        print(f"warning: {w}")


def _out_dir(a, cfg, controller, rate) -> tuple[Path, bool]:
    """The run folder, made and checked writable with room for the log: refused (UsageError)
    before anything starts; and whether it was made here."""
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
    out = Path(a.out) if a.out else Path(cfg["run"]["out_dir"]) / f"{stamp}-{controller}"
    if a.out is None and out.exists():
        out = out.with_name(f"{out.name}-{os.getpid()}")
    if (out / LOG_NAME).exists():  # a run's record is not overwritten by the next
        raise UsageError(f"--out {out}: holds a run already ({LOG_NAME}): choose another folder "
                         "or remove it")
    made = output_folder("--out", out)  # (an unwritable one: refused before anything starts)
    # a full disk is refused before anything moves: ~1.5 kB of log per cycle, twice over
    need = 3e3 * rate * (cfg["preflight"]["window_s"] + cfg["loop"]["duration_s"] + 2.0)
    free = shutil.disk_usage(out).free
    if free < need:
        _drop_if_empty(out, made)
        raise UsageError(f"--out {out}: {free / 1e6:.1f} MB free on its file system, a run "
                         f"logs up to {need / 1e6:.0f} MB")
    return out, made


def _drop_if_empty(out: Path, made: bool) -> None:
    """A refusal before the drop leaves no empty run folder behind (one it made)."""
    if made:
        try:
            out.rmdir()  # (only if empty: a log written before the refusal stays)
        except OSError:
            pass


def _confirm(cfg, yes: bool):
    """The question before release (the lab config asks), or None."""
    if not cfg["run"]["confirm_arm"] or yes:
        return None
    if not sys.stdin.isatty():
        raise UsageError("the lab config asks before release: run it on a terminal or pass "
                         "--yes")
    return ask_operator


def _run(argv) -> int:
    a = build_parser().parse_args(argv)
    cfg = load_config(a.config)
    if a.drop > cfg["preflight"]["max_drop_m"]:
        raise UsageError(f"--drop {a.drop:g}: above the rig's limit of "
                         f"{cfg['preflight']['max_drop_m']:g} m")
    controller = a.controller or cfg["run"]["controller"]
    actuator = a.actuator or cfg["run"]["actuator"]
    if actuator == "active" and cfg["plant"] is None:
        raise UsageError("--actuator active: the ideal active actuator exists only in simulation")
    lockstep = a.lockstep or cfg["loop"]["lockstep"]
    rate = a.rate or cfg["loop"]["rate_hz"]
    if not 50 <= rate <= 10_000:
        raise UsageError(f"--rate {rate:g}: outside 50..10000 Hz")
    baseline = _baseline_peak(a.baseline, a.drop) if a.baseline else None
    from sim_plant.rig import load_rig
    # (its rig files checked by load_config: unit slips too, bench.faults.check_rig)
    rig = load_rig(cfg["rig"] or (cfg["plant"] or {}).get("rig"))
    if a.drop > rig.drop_max:
        raise UsageError(f"--drop {a.drop:g}: above the rig's limit of {rig.drop_max:g} m "
                         f"({rig.source}: limits.drop_max)")
    out, made = _out_dir(a, cfg, controller, rate)
    live = None
    try:
        confirm = _confirm(cfg, a.yes)
        from .live import open_live
        live = open_live(a)  # a port taken: LiveError, exit 2, before the drop starts
        return _execute(a, cfg, out, controller, actuator, lockstep, rate, confirm, baseline,
                        live)
    except BaseException:
        _drop_if_empty(out, made)
        raise
    finally:
        if live is not None:
            st = live.close()
            if st["error"] or st["dropped"]:
                print(f"bench-run: live view: {st['error'] or ''} {st['dropped']} messages "
                      "dropped (the log is complete)", file=sys.stderr)


def _execute(a, cfg, out, controller, actuator, lockstep, rate, confirm, baseline, live) -> int:
    from .run import DropRun, RunError
    status = _status_writer(not a.json)
    run = DropRun(cfg, a.drop, controller, actuator, out, lockstep=lockstep, rate_hz=rate,
                  confirm=confirm, status=status, log_tee=live)

    def on_signal(signum, frame):
        run.interrupt(signal.Signals(signum).name)

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        res = run.execute()
    except RunError as e:
        print(f"bench-run: error: {e}", file=sys.stderr)
        return 1
    finally:
        for s, h in old.items():
            signal.signal(s, h)
    summary = build_summary(res, lockstep, baseline)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    try:
        from .report import plot_runs
        plot_runs([summary_trace(res)], str(out / "plot.png"))
    except Exception as e:  # a plot failure must not hide the run's result
        summary["warnings"].append(f"plot not written: {e}")
    if a.json:
        print(json.dumps(summary))
    else:
        _print_summary(summary)
    if res.interrupted:
        print(f"bench-run: interrupted by {res.interrupted}: valve set to fail-safe, log closed: "
              f"{res.log_path}", file=sys.stderr)
        return 128 + int(signal.Signals[res.interrupted])
    return 1 if res.faults else 0


def summary_trace(res) -> dict:
    rest = res.rest or {"acc_mq": G}
    tr = res.traces
    return {"label": f"{res.controller} ({res.actuator})", "t": tr["t"],
            "acc_mq": tr["acc_mq"] - rest["acc_mq"], "stroke": tr["stroke"],
            "force": tr["force"], "current": tr["current"],
            "impact_time_s": res.metrics.get("impact_time_s"), "f_q": res.f_q_hz}


def build_summary(res, lockstep, baseline) -> dict:
    s = dict(res.metrics)
    if baseline is not None and s.get("first_peak_mq_mps2") is not None:
        s["baseline_first_peak_mq_mps2"] = baseline
        s["reduction_vs_baseline_pct"] = 100.0 * (1.0 - s["first_peak_mq_mps2"] / baseline)
    s.update({
        "controller": res.controller, "actuator": res.actuator, "lockstep": lockstep,
        "rate_hz": res.rate_hz, "rig": res.rig, "f_q_hz": res.f_q_hz,
        "free_fall_speed_mps": res.free_fall_speed_mps,
        "outcome": res.outcome,
        "loop": res.loop, "faults": res.faults, "warnings": res.warnings,
        "run_dir": str(res.out_dir), "log": str(res.log_path),
        "log_records": res.log_records,
        "log_dropped": res.log_dropped,
        "truth": (res.truth or {}).get("truth_metrics"),
        "rig_io": res.rig_io,
    })
    return s


def main(argv=None) -> int:
    from .mcap_read import LogError
    from .live import LiveError
    # config, rig, calibration, controller and bus errors are bench.schema.SchemaErrors
    return run_cli("bench-run", _run, argv, (LogError, LiveError))


if __name__ == "__main__":
    sys.exit(main())
