"""bench-perf: performance figures of the stack against the machine's own limits.

    bench-perf [--json] [--seconds N] [--only SECTION] [--priority P] [--drops N]
    bench-perf --load A.json [B.json ...]     # merge and print results saved with --json

Sections (docs/performance.md has the method, the targets and recorded results):
  loop     bench loop lateness / misses at 1, 2 and 5 kHz with the plant in another process
           (unixcan: bench-run's layout, judged) and with the plant as a thread of the loop's
           process (virtual bus), each next to its floors measured right before it: cyclictest (if installed), a minimal Python sleep-until loop, the bench clock with
           an empty cycle; our/floor ratios. Also gives the e2e figures of those runs.
  e2e      end-to-end latency (plant sends a sample -> loop -> command sent -> the plant takes
           in the valve command the loop computed from it), unixcan 1 kHz, trigger sample and
           clock, without the floors (`--seconds 60`: the 60 s run of the targets).
  compute  per-cycle compute budget by stage and law (a drop replayed through the loop's path).
  bus      bus budget from the DBC at 1 Mbit/s and a loop run (unixcan, plant process) at the
           bus-limited rate.
  offline  fixed-step RK4 vs solve_ivp RK23 at equal accuracy; a gain sweep on a process pool.
  log      MCAP writer throughput and the stall the writer imposes on the loop.
  sweep    offline drops (--drops, 10000 for the target) through the Dask sweep engine against
           a plain process pool on the same work (bench/perf/sweep.py); not in the default run.
Prints figures and which targets are met; exit 0 whatever the figures (a benchmark, not a test).
"""
from __future__ import annotations

import argparse
import json
import math
import sys

from .cli_common import Parser, add_json, run_cli
from .perf.sweep import TARGETS as _SWEEP_TARGETS

SECTIONS = ("loop", "e2e", "compute", "bus", "offline", "log", "sweep")
DEFAULT_SECTIONS = SECTIONS[:-1]  # sweep (minutes of CPU) runs only with --only sweep

# (name, text) of the targets; judged in `judge`
TARGETS = {
    "loop_p50": "loop lateness p50 <= 1.5x the floor's",
    "loop_p99": "loop lateness p99 <= 1.5x the floor's",
    "loop_miss": "loop miss rate <= floor + 0.5 pp",
    "compute_p99": "per-cycle compute p99 <= 50 us for every law",
    "e2e_sent_p99": "1 kHz, plant process: sample to command sent p99 <= 0.25 ms",
    "e2e_applied_p50": "1 kHz, plant process: sample to command applied by the plant p50 "
                       "<= 0.4 ms",
    "samples_missed": "1 kHz, plant process: 0 missed samples (lost, late or skipped)",
    "log_stall": "logging adds no stall (no deadline missed because of the writer, nothing "
                 "dropped, enqueue max < 1 period, lateness p99 up by < 10 % of the period)",
    "live_stall": "the live view (--live, a viewer subscribed) adds no stall either (same "
                  "rule as the log's, against the same reference)",
    "bus_rate": "achieved rate >= 90 % of the bus-limited rate",
    "rk4_vs_rk23": "fixed-step drop >= 50x faster than RK23 at equal accuracy",
    "batch": ">= 100 drops/s in a batch on 2 cores",
}
TARGETS.update(_SWEEP_TARGETS)


def _judge_stall(s: dict) -> dict:
    """The log stall rule (with or without the live view): met and the figures."""
    # Absolute, not a ratio: the reference p99 can be 0.1 us (a spinning loop on an idle
    # machine), where any GIL hand-over is a large ratio and still no stall.
    period_us = 1e6 / s["rate_hz"]
    a, b = s["lateness_without_writer_us"], s["lateness_with_writer_us"]
    added = b["p99"] - a["p99"]
    ok = (s["missed_with"] <= s["missed_without"] and s["dropped"] == 0
          and s["enqueue_us"]["max"] < period_us and added < 0.1 * period_us)
    return {"met": ok, "value": f"p99 {a['p99']:.1f} -> {b['p99']:.1f} us, missed "
                                f"{s['missed_without']} -> {s['missed_with']}, enqueue max "
                                f"{s['enqueue_us']['max']:.0f} us, dropped {s['dropped']}"
                                + _live_value(s.get("live"))}


def _print_log(lg: dict) -> None:
    t = lg["throughput"]
    print(f"\n[log] {t['records_per_s']:.0f} records/s, {t['cycles_per_s']:.0f} cycles/s, "
          f"{t['MB_per_s']:.2f} MB/s ({t['bytes_per_cycle']:.0f} B per cycle)")
    for what, s in (("", lg["stall"]), (" live", lg.get("stall_live"))):
        if not s:
            continue
        a, b = s["lateness_without_writer_us"], s["lateness_with_writer_us"]
        print(f"  1 kHz loop lateness p50/p99/max without writer {a['p50']:.1f}/"
              f"{a['p99']:.1f}/{a['max']:.1f} us, with{what} {b['p50']:.1f}/{b['p99']:.1f}/"
              f"{b['max']:.1f} us; missed {s['missed_without']} / {s['missed_with']}; "
              f"enqueue p50/p99/max {s['enqueue_us']['p50']:.1f}/{s['enqueue_us']['p99']:.1f}"
              f"/{s['enqueue_us']['max']:.1f} us; dropped {s['dropped']}"
              + _live_value(s.get("live")))


def _live_value(lv) -> str:
    if not lv:
        return ""
    seen = (lv.get("viewer") or {}).get("messages")
    return (f"; live: {lv['sent']} sent, {lv['dropped']} dropped, viewer "
            + ("none (no websockets package)" if lv.get("viewer") is None
               else f"received {seen}"))


def _seconds(s: str) -> float:
    try:
        v = float(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of seconds, got {s!r}") from None
    if not (math.isfinite(v) and 0.1 < v <= 120.0):
        raise argparse.ArgumentTypeError(f"must be in (0.1, 120] s (a loop run's duration), "
                                         f"got {s!r}")
    return v


def _count(s: str) -> int:
    try:
        v = int(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {s!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {s!r}")
    return v


def _prio(s: str) -> int:
    try:
        v = int(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer 0..99, got {s!r}") from None
    if not 0 <= v <= 99:
        raise argparse.ArgumentTypeError(f"must be 0..99 (0 = normal scheduler), got {s!r}")
    return v


def judge(res: dict) -> dict:
    """target name -> {"met": bool | None, "value": ..., "text": ...} (None = not measured)."""
    out = {k: {"met": None, "value": None, "text": t} for k, t in TARGETS.items()}
    lp = res.get("loop")
    if lp:
        # Judged on every run marked `judged` (bench-run's layout: the plant in its own process,
        # the config's spin and priority; one per rate: 1, 2, 5 kHz): the target holds only if
        # it holds at every rate. Older result files have no mark: their first run is judged.
        # Every other run is listed with its figure and verdict.
        lims = {"loop_p50": 1.5, "loop_p99": 1.5, "loop_miss": 0.5}
        runs = lp["runs"]
        marked = any("judged" in r for r in runs)
        vals = {k: ([], []) for k in lims}   # (judged, others) of (value, label)
        for i, r in enumerate(runs):
            # the OS floor: cyclictest where installed, else the Python sleep-until loop
            f = r["vs_floor"].get("cyclictest") or r["vs_floor"].get("python_sleep")
            if f is None:
                continue
            label = (f"{r['bus']} {r['rate_hz']:g} Hz" + (f" {r['trigger']}" if "trigger" in r
                                                           else "")
                     + f" spin {r.get('spin_us', 0):g}")
            if r.get("priority", lp.get("priority")) != lp.get("priority"):
                label += f" priority {r['priority']}"
            starved = bool(r.get("plant_starved"))
            if starved:
                label += ", plant starved: not valid"
            judged = r.get("judged") if marked else i == 0
            for key, v in (("loop_p50", f["p50_ratio"]), ("loop_p99", f["p99_ratio"]),
                           ("loop_miss", f["miss_rate_minus_floor_pp"])):
                if v is not None:
                    vals[key][0 if judged else 1].append((v, label, starved))
        for key, lim in lims.items():
            judged, others = vals[key]
            if not judged:
                continue
            unit = " pp" if key == "loop_miss" else "x"

            def fmt(items):
                return ", ".join(f"{x:.2f}{unit} ({lbl}{'' if x <= lim and not st else ', miss'})"
                                 for x, lbl, st in items)
            out[key].update(met=all(x <= lim and not st for x, _, st in judged),
                            value=fmt(judged) + ("; others: " + fmt(others) if others else ""))
    _judge_e2e(res, out)
    cp = res.get("compute")
    if cp:
        worst = max((s["cycle"]["p99"], n) for n, s in cp["stacks"].items())
        out["compute_p99"].update(met=worst[0] <= 50.0, value=f"worst {worst[0]:.1f} us "
                                  f"({worst[1]})")
    lg = res.get("log")
    for key, sk in (("log_stall", "stall"), ("live_stall", "stall_live")):
        if (lg or {}).get(sk):
            out[key].update(_judge_stall(lg[sk]))
    bb = res.get("bus")
    if bb and bb.get("achieved"):
        a = bb["achieved"]
        out["bus_rate"].update(met=a["share_of_bus_limit"] >= 0.9,
                               value=f"{100 * a['share_of_bus_limit']:.1f} % "
                                     f"({a['achieved_hz']:.0f} of {bb['max_rate_hz']:.0f} Hz)")
    off = res.get("offline")
    if off:
        sp = [(r["speedup_vs_rk23"], r["substeps"]) for r in off["integrators"]["rk4"]
              if r["speedup_vs_rk23"] is not None]
        if sp:
            best = max(sp)
            out["rk4_vs_rk23"].update(met=best[0] >= 50.0,
                                      value=f"best {best[0]:.1f}x (substeps {best[1]}); "
                                            + ", ".join(f"{v:.1f}x@{n}" for v, n in sp))
        b = off["batch"]
        out["batch"].update(met=b["drops_per_s"] >= 100.0,
                            value=f"{b['drops_per_s']:.1f} drops/s ({b['drops']} drops, "
                                  f"{b['workers']} workers)")
    if res.get("sweep"):
        from .perf import sweep
        sweep.judge(res["sweep"], out)
    return out


def _judge_e2e(res: dict, out: dict) -> None:
    """The 1 kHz sample-locked plant-process run (the e2e section's, else the loop section's
    judged one): sample -> command sent p99, sample -> command applied p50, samples missed."""
    runs = [r for sec in ("e2e", "loop") for r in (res.get(sec) or {}).get("runs", [])
            if r.get("bus") == "unixcan" and r.get("rate_hz") == 1000.0
            and r.get("trigger", "clock") == "sample" and r.get("e2e")
            and (sec == "e2e" or r.get("judged"))]
    if not runs:
        return
    r = runs[0]
    e = r["e2e"]
    label = f" (unixcan 1000 Hz sample, {r['seconds']:g} s)"
    sent = (e.get("sample_to_sent") or {}).get("p99")
    if sent is not None:
        out["e2e_sent_p99"].update(met=sent <= 250.0, value=f"{sent:.0f} us" + label)
    app = e["plant_to_plant"]["p50"]
    if app is not None:
        out["e2e_applied_p50"].update(met=app <= 400.0, value=f"{app:.0f} us" + label)
    lost, late = r.get("lost_samples") or 0, r.get("late_samples") or 0
    n = lost + late + r["missed"]
    out["samples_missed"].update(met=n == 0, value=f"{lost} lost, {late} late, {r['missed']} "
                                                   f"skipped" + label)


def _f(v, fmt="{:.1f}"):
    return "-" if v is None else fmt.format(v)


def _lat(d: dict) -> str:
    return " / ".join(_f(d.get(k)) for k in ("p50", "p99", "p999", "p9999", "max"))


def _print(res: dict, targets: dict) -> None:
    m = res["machine"]
    print(f"bench-perf  {m['date_utc']}  {m['nproc']} CPUs  {m['cpu']}  kernel {m['kernel']}  "
          f"python {m['python']}  load {m['loadavg']}")
    if res.get("loop"):
        _print_loop(res["loop"])
    _print_e2e(res)
    if res.get("compute"):
        _print_compute(res["compute"])
    if res.get("bus"):
        _print_bus(res["bus"])
    if res.get("offline"):
        _print_offline(res["offline"])
    if res.get("log"):
        _print_log(res["log"])
    if res.get("sweep"):
        from .perf import sweep
        print("\n".join(sweep.lines(res["sweep"])))
    print("\n[targets]")
    for k, t in targets.items():
        mark = {True: "MET ", False: "MISS", None: "n/a "}[t["met"]]
        print(f"  {mark} {t['text']}: {t['value'] or 'not measured'}")


def _print_loop(lp: dict) -> None:
    """Each loop run with its floors under it."""
    print(f"\n[loop] lateness p50 / p99 / p99.9 / p99.99 / max (us), miss rate, late cycles "
          f"(>= half a period) per hour; {lp['seconds']:g} s per run; "
          f"priority {lp['priority']}\n  lateness: the wake after the deadline (clock), after "
          f"the sample's arrival on the bus (sample; its arrivals against the phase lock's "
          f"expected ones beside it); cyclictest's: its timer wake-up")
    for r in lp["runs"]:
        _print_loop_run(r, lp["priority"])
        for name, f in r["floors"].items():
            if f is None:
                print(f"  {'':36s}{name}: not available")
                continue
            v = r["vs_floor"][name]
            print(f"  {'':43s}{name:18s} {_lat(f)}  "
                  f"miss {100 * f['miss_rate']:.2f} %  late/h "
                  f"{_f(f.get('late_per_hour'), '{:.0f}')}  -> ratio p50 "
                  f"{_f(v['p50_ratio'], '{:.2f}')} p99 {_f(v['p99_ratio'], '{:.2f}')}  "
                  f"miss {_f(v['miss_rate_minus_floor_pp'], '{:+.2f}')} pp")


def _print_loop_run(r: dict, priority) -> None:
    """One loop run's line: ours (lateness, misses, compute, the trigger's samples, outcome)."""
    pr = "" if r.get("priority", priority) == priority else f" PRIORITY {r['priority']}"
    cs = r["compute"].get("share_p99")
    print(f"  {r['bus']:8s} {r['rate_hz']:6.0f} Hz {r.get('trigger', 'clock'):6s} spin "
          f"{r.get('spin_us', 0):3.0f} us{pr}  ours   {_lat(r['lateness'])}  miss "
          f"{_f(100 * r['miss_rate'] if r['miss_rate'] is not None else None, '{:.2f}')}"
          f" %  late/h {_f(r.get('late_per_hour'), '{:.0f}')}"
          f"  compute p50/p99 {_f(r['compute']['p50'])}/{_f(r['compute']['p99'])} us"
          + (f" ({100 * cs:.0f} % of the period)" if cs is not None else "")
          + (f"  late/lost samples {r['late_samples']}/{r['lost_samples']}, rig drift "
             f"{_f(r.get('rig_drift_ppm'), '{:+.0f}')} ppm"
             if r.get("late_samples") is not None else "")
          + (f", arrivals vs expected p50/p99 {_f(r['arrival_vs_expected_p50_us'])}/"
             f"{_f(r.get('arrival_vs_expected_p99_us'))} us"
             if r.get("arrival_vs_expected_p50_us") is not None else "")
          + f"  ({r['outcome']}" + (", judged" if r.get("judged") else "")
          + (", PLANT STARVED: the loop's figures are not valid" if r.get("plant_starved")
             else "") + ")")


def _print_e2e(res: dict) -> None:
    """The e2e figures of every run that has them (loop and e2e sections)."""
    runs = [r for sec in ("loop", "e2e") for r in (res.get(sec) or {}).get("runs", [])]
    if not any("e2e" in r for r in runs):
        return
    print("\n[e2e] plant sends sample -> loop -> command sent -> plant takes in (applies) "
          "the command computed from it (p50 / p99 us)")
    for r in runs:
        e = r.get("e2e")
        if not e:
            continue
        parts = "  ".join(f"{k} {_f(e[k]['p50'])}/{_f(e[k]['p99'])}"
                          for k in ("plant_to_plant", "sensor_to_loop", "loop_rx_to_tx",
                                    "sample_to_sent", "command_to_plant") if k in e)
        top = (res.get("loop") or {}).get("priority")
        pr = f" PRIORITY {r['priority']}" if "priority" in r and top is not None \
            and r["priority"] != top else ""
        print(f"  {r['bus']:8s} {r['rate_hz']:6.0f} Hz {r.get('trigger', 'clock'):6s} spin "
              f"{r.get('spin_us', 0):3.0f} us{pr}  {r.get('seconds', 0):g} s  "
              f"n={e['samples']}  {parts}")


def _print_compute(cp: dict) -> None:
    print(f"\n[compute] p50 / p99 us per stage (share of the {cp['period_us']:.0f} us period "
          f"at p99); paced {cp['paced']}; timer overhead p50 "
          f"{cp['timer_overhead_us']['p50']:.2f} us")
    for name, st in cp["stacks"].items():
        hot = st.get("cycle_hot")
        print(f"  {name:20s} " + "  ".join(
            f"{k} {v['p50']:.1f}/{v['p99']:.1f}" for k, v in st.items()
            if k not in ("cycle", "cycle_hot"))
            + f"  | cycle {st['cycle']['p50']:.1f}/{st['cycle']['p99']:.1f} "
              f"({100 * st['cycle']['share_p99']:.1f} %)"
            + (f"; back to back, no writer {hot['p50']:.1f}/{hot['p99']:.1f}" if hot else ""))


def _print_bus(bb: dict) -> None:
    print(f"\n[bus] {bb['frames_per_cycle']} frames per cycle ({', '.join(bb['tick_frames'])})"
          f" + {bb['fixed_frames_per_s']:.0f} fixed-rate frames/s; load "
          f"{100 * bb['load']:.1f} % at {bb['rate_hz']:g} Hz, {bb['bitrate']:.0f} bit/s; "
          f"bus-limited loop rate {bb['max_rate_hz']:.0f} Hz")
    a = bb.get("achieved")
    if a:
        print(f"  loop run at {a['requested_hz']:.0f} Hz achieved {a['achieved_hz']:.0f} Hz ="
              f" {100 * a['share_of_bus_limit']:.1f} % of the bus limit")


def _print_offline(off: dict) -> None:
    """The integrator ladder (RK23 rtols, RK4 substeps) and the batch sweep."""
    it = off["integrators"]
    print(f"\n[offline] {it['duration_s']} s drop from {it['drop_m']} m, {it['model']}; "
          "RK23 continuous ladder:")
    for r in it["rk23"]:
        print(f"  RK23 rtol {r['rtol']:.0e}: {r['wall_ms']:8.1f} ms  "
              f"error {r['rel_error']:.1e}")
    for r in it["rk4"]:
        print(f"  RK4 x{r['substeps']:<3d}: {r['wall_ms']:8.1f} ms  error {r['rel_error']:.1e}"
              f"  RK23 at that error {_f(r['rk23_equal_accuracy_ms'])} ms -> "
              f"{_f(r['speedup_vs_rk23'])}x")
    b = off["batch"]
    print(f"  batch: {b['drops']} pid-mq drops, RK4 x{b['substeps']}, on {b['workers']} workers"
          f" in {b['wall_s']:.1f} s = {b['drops_per_s']:.1f} drops/s (serial "
          f"{b['serial_drops_per_s']:.2f} drops/s, at 10 substeps "
          f"{b['serial_drops_per_s_10_substeps']:.2f}; first peak within "
          f"{100 * b['first_peak_rel_dev_vs_10_substeps']:.3f} % of 10 substeps; pool speedup "
          f"{b['pool_speedup']:.2f}); best kp {b['best_kp']:.4g}")


def run_sections(only: str | None, seconds: float, priority: int, drops: int) -> dict:
    from .perf import busbudget, compute, logbench, looptiming, offline
    from .perf.stats import machine
    want = DEFAULT_SECTIONS if only is None else (only,)
    res: dict = {"machine": machine()}
    if "loop" in want:
        res["loop"] = looptiming.run(seconds, priority)
    if "e2e" in want:
        res["e2e"] = {"runs": [looptiming.loop_run("unixcan", 1000.0, seconds, priority,
                                                   trigger=t) for t in ("sample", "clock")]}
    if "compute" in want:
        res["compute"] = compute.run(duration=min(1.5, max(0.5, seconds)), priority=priority)
    if "bus" in want:
        b = busbudget.run()
        lim = math.floor(b["max_rate_hz"])
        # bench-run's configuration (plant in its own process) at the bus-limited rate
        run = looptiming.loop_run("unixcan", float(lim), seconds, priority)
        b["achieved"] = busbudget.achieved(b, run)
        if b["achieved"] is not None:
            b["achieved"]["bus"] = run["bus"]
        res["bus"] = b
    if "offline" in want:
        res["offline"] = offline.run(n_drops=drops)
    if "log" in want:
        res["log"] = logbench.run(seconds=min(seconds, 10.0), priority=priority)
    if "sweep" in want:
        from .perf import sweep
        res["sweep"] = sweep.run(n_drops=drops)
    return res


def _unreadable(sub: dict) -> str | None:
    """Why a loaded output's sections cannot be judged and printed (a hand-edited or cut file),
    or None: tried on the file alone, so that the error names it."""
    import contextlib
    import io
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            _print(sub, judge(sub))
    except (KeyError, TypeError, ValueError, AttributeError, IndexError) as e:
        return f"{type(e).__name__}: {e}"
    return None


def main(argv=None) -> int:
    return run_cli("bench-perf", _main, argv)


def _main(argv: list) -> int:
    p = Parser(prog="bench-perf", description="performance figures against the machine's limits")
    add_json(p)
    p.add_argument("--seconds", type=_seconds, default=5.0,
                   help="duration of each timed loop run and its floors (5; at most 120)")
    p.add_argument("--only", choices=SECTIONS, help="run one section")
    p.add_argument("--priority", type=_prio, default=None,
                   help="SCHED_FIFO priority of the loop and the floors (0 = normal; default: "
                        "realtime.priority of bench/default.yaml, as bench-run)")
    p.add_argument("--drops", type=_count, default=1000, help="drops in the batch sweep (1000)")
    p.add_argument("--load", nargs="+", metavar="FILE",
                   help="measure nothing: merge the sections of saved --json outputs and print")
    a = p.parse_args(argv)
    if a.load:
        res = {}
        for path in a.load:
            try:
                with open(path) as f:
                    doc = json.load(f)
            except OSError as e:
                p.error(f"--load {path}: cannot read: {e.strerror or e}")
            except ValueError as e:
                p.error(f"--load {path}: not JSON: {e}")
            if not isinstance(doc, dict) or "machine" not in doc:
                p.error(f"--load {path}: not a bench-perf --json output (no 'machine')")
            sub = {k: v for k, v in doc.items() if k in SECTIONS or k == "machine"}
            why = _unreadable(sub)
            if why:
                p.error(f"--load {path}: not a complete bench-perf --json output ({why})")
            commands = res.get("commands", []) + [doc.get("command", "")]
            res.update(sub)
            res["commands"] = commands
    else:
        from .perf.looptiming import config_priority
        prio = config_priority() if a.priority is None else a.priority
        from .run import RunError
        try:
            res = run_sections(a.only, a.seconds, prio, a.drops)
        except (RunError, RuntimeError, OSError) as e:
            # a run that could not start (bus, plant probe, temp dir): one line, no figures
            sys.stderr.write(f"bench-perf: error: {type(e).__name__}: {e}\n")
            return 1
        res["command"] = "bench-perf " + " ".join(argv)
    targets = judge(res)
    res["targets"] = targets
    if a.json:
        print(json.dumps(res, indent=1, default=str))
    else:
        _print(res, targets)
    return 0


if __name__ == "__main__":
    sys.exit(main())
