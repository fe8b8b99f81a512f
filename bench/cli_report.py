"""bench-report LOG [LOG...] [--out FILE.png] [--json]

Plots the runs (mq acceleration around impact, stroke, damper force, valve current) and prints a
comparison table of first peaks, with the reduction of each against the first log (the paper's
Figs 10-12). Bad input: one line on stderr, exit 2.
"""
from __future__ import annotations

import json
import os
import sys

from drivers.calibration import G

from .cli_common import Parser as _Parser, UsageError, add_json, output_file, run_cli


def build_parser():
    p = _Parser(prog="bench-report", description="Compare bench-run logs.")
    p.add_argument("logs", nargs="+", metavar="LOG",
                   help="bench-run logs (log.mcap, or the run folders)")
    p.add_argument("--out", metavar="FILE.png",
                   help="plot file (default: report.png next to the first log)")
    add_json(p)
    return p


def _f(v, spec):
    return "n/a" if v is None else format(v, spec)


def _run(argv) -> int:
    a = build_parser().parse_args(argv)
    from .replay import load_run
    from .report import plot_runs
    runs = [load_run(p) for p in a.logs]
    rows = []
    base = runs[0].metrics.get("first_peak_mq_mps2")
    for lr in runs:
        m = lr.metrics
        peak = m.get("first_peak_mq_mps2")
        red = None if base in (None, 0) or peak is None else 100.0 * (1.0 - peak / base)
        rows.append({"log": lr.path, "controller": lr.run["controller"],
                     "actuator": lr.run["actuator"], "outcome": lr.outcome,
                     "faults": lr.faults,
                     "lockstep": lr.run.get("lockstep", "").lower() == "true",
                     "drop_height_m": m.get("drop_height_m"),
                     "impact_time_s": m.get("impact_time_s"),
                     "first_peak_mq_mps2": peak, "reduction_vs_first_pct": red,
                     "max_stroke_m": m.get("max_stroke_m"),
                     "peak_damper_force_N": m.get("peak_damper_force_N"),
                     "truncated": lr.truncated, "ended": lr.ended})
    out = a.out or os.path.join(os.path.dirname(os.path.abspath(runs[0].path)), "report.png")
    output_file("--out", out, (".png",), inputs=[lr.path for lr in runs])
    series = []
    for lr, r in zip(runs, rows):
        tr = lr.traces
        sel = tr["t"] >= 0.0
        rest = lr.rest or {"acc_mq": G}
        series.append({"label": f"{r['controller']} ({r['actuator']})",
                       "t": tr["t"][sel], "acc_mq": tr["acc_mq"][sel] - rest["acc_mq"],
                       "stroke": tr["stroke"][sel], "force": tr["force"][sel],
                       "current": tr["current"][sel] if len(tr["current"]) == len(sel)
                       else tr["current"][:int(sel.sum())],
                       "impact_time_s": r["impact_time_s"], "f_q": lr.rig.f_q})
    try:
        plot_runs(series, out, title="first peak of mq acceleration: " + ", ".join(
            f"{r['controller']} {r['first_peak_mq_mps2']:.1f}" for r in rows
            if r["first_peak_mq_mps2"] is not None))
    except OSError as e:
        raise UsageError(f"--out {out}: {e.strerror or e}") from None
    f = runs[0].fault_before_first_peak
    warn = None if f is None else (
        f"{runs[0].path}: the first run, which the others are compared with, faulted ({f['code']} "
        f"at t={f['t']:+.3f} s) before its first peak's window ended: its first peak is not its "
        "law's, nor the reductions against it")
    if warn:
        print(f"bench-report: warning: {warn}", file=sys.stderr)
    if a.json:
        print(json.dumps({"plot": out, "runs": rows, "warnings": [warn] if warn else []}))
        return 0
    def outcome(r):  # the first fault named: which one tells runs apart
        f = r["faults"]
        return f"{f[0]['code']} [{f[0]['channel']}]" if f else r["outcome"]
    w = max(7, *(len(outcome(r)) for r in rows))
    print(f"{'controller':12s} {'actuator':12s} {'outcome':{w}s} {'first peak':>11s} "
          f"{'vs first':>9s} {'impact':>8s} {'max stroke':>10s}  log")
    for r in rows:
        red = r["reduction_vs_first_pct"]
        cut = "" if r["ended"] or r["outcome"] == "not ended" else " (the run did not end)"
        print(f"{r['controller']:12s} {r['actuator']:12s} {outcome(r):{w}s} "
              f"{_f(r['first_peak_mq_mps2'], '.2f'):>11s} "
              f"{'n/a' if red is None else format(red, '+.1f') + ' %':>9s} "
              f"{_f(r['impact_time_s'], '.4f'):>8s} {_f(r['max_stroke_m'], '.4f'):>10s}  "
              f"{r['log']}{' (truncated)' if r['truncated'] else ''}{cut}")
    print(f"plot         {out}")
    return 0


def main(argv=None) -> int:
    from .mcap_read import LogError
    return run_cli("bench-report", _run, argv, (LogError,))


if __name__ == "__main__":
    sys.exit(main())
