"""bench-identify: fit the rig's linear model to its drop logs (docs/physics.md, "Identification").

    bench-identify LOG [LOG...] --rig START.yaml [--out FITTED.yaml] [--json] [--plot FILE.png]
                   [--free PARAM,...] [--command-delay S]

Reads only what the rig's sensors gave and the valve commands sent. Prints the model-free
estimates per log, the fitted parameters with standard errors, the correlated pairs and the
residuals (or one JSON object with --json); --out writes the fitted rig file, --plot the
validation plot. Bad arguments, logs or rig files: one line on stderr, exit code 2.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys

from .cli_common import PLOT_SUFFIXES, YAML_SUFFIXES, Parser, UsageError, output_file, run_cli


def build_parser() -> Parser:
    p = Parser(prog="bench-identify",
               description="Fit the rig's linear model to bench-run drop logs.")
    p.add_argument("logs", nargs="+", metavar="LOG",
                   help="bench-run logs (log.mcap, or the run folders)")
    p.add_argument("--rig", required=True, metavar="START.yaml",
                   help="start rig: masses and everything not fitted are taken from it")
    p.add_argument("--out", metavar="FITTED.yaml", help="write the fitted rig file")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--plot", metavar="FILE.png", help="validation plot")
    p.add_argument("--free", metavar="PARAM,...", action="append",
                   help="rig keys to fit (default: upper.f_q (or upper.kq), upper.xi, "
                        "suspension.ks, the damper rates in effect, tire.kp); repeatable")
    p.add_argument("--command-delay", type=_delay, metavar="S",
                   help="real-time logs: a valve command acts this long after its sample, "
                        "e.g. 0.0002 (default: fitted, to 1/10 of a sample period; a lockstep "
                        "log has its own)")
    return p


def _delay(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number of seconds: {text!r}") from None
    if not (math.isfinite(v) and v >= 0.0):
        raise argparse.ArgumentTypeError(f"must be a finite number of seconds >= 0, got {text}")
    return v


def _print(idn, rep: dict) -> None:
    from .identify import output
    from .identify.output import pm
    f = idn.fit
    for path, m in rep["model_free"].items():
        imp, ring, base, st = m["impact"], m["upper_mode"], m["upper_on_base"], m["static"]
        print(f"{path}")
        print(f"  impact       t = {imp['time_s']:.4f} s ({imp['time_error_s'] * 1e3:+.2f} ms vs "
              f"free fall), {imp['speed_mps']:.3f} m/s ({imp['speed_error_pct']:+.2f} % vs "
              f"sqrt(2gh))")
        ld = ring["log_decrement_damping_ratio"]
        print(f"  upper mode   {pm(ring['frequency_hz'], ring['frequency_se_hz'])} Hz, zeta "
              f"{pm(ring['damping_ratio'], ring['damping_ratio_se'])} (zeta from the log "
              f"decrement: {'n/a' if ld is None else f'{ld:.4f}'}), as it rings on ms")
        print(f"  upper system f_q {pm(base['f_q_hz'], base['f_q_se_hz'])} Hz, xi "
              f"{pm(base['xi'], base['xi_se'])} (mq's response to ms)")
        ks = st["ks_static_N_per_m"]
        print(f"  static       stroke {st['static_stroke_m'] * 1e3:.2f} mm"
              f"{'' if st['settled'] else ' (not settled)'}"
              + (f" -> ks {ks:.0f} N/m" if ks else ""))
        dm = m["damper"]
        print("  damper       " + ", ".join(
            f"{ph} " + ("n/a" if dm[f"c_{ph}_Ns_per_m"] is None
                        else f"{dm[f'c_{ph}_Ns_per_m']:.0f} N s/m") + f" ({dm[f'{ph}_samples']} "
            "samples)" for ph in ("compression", "extension")) + " (the valve fail-safe)")
    print(output.delay_text(idn))
    fits = f" in {f.fits} fits" if f.fits > 1 else ""
    print(f"fit ({f.nfev} simulations{fits}, {f.seconds:.1f} s, reduced chi-square "
          f"{f.reduced_chi2:.3g}; the standard errors are the residuals' scatter alone, as")
    print("     white noise: the model's and the logs' own errors, e.g. the commands' timing "
          "jitter in real time, are not in them):")
    for k, v in f.values.items():
        val, se = pm(v, f.stderr[k], 6).split(" +/- ")
        print(f"  {k:28s} {val:>14} +/- {se:<10} (start {f.start[k]:.6g})")
    for c in rep["correlated"]:
        a, b = c["parameters"]
        print(f"  correlated: {a} / {b} ({c['correlation']:+.3f})")
    print("NRMSE start -> fitted: " + ", ".join(
        f"{k} {idn.nrmse_start[k]:.4f} -> {v:.4f}" for k, v in idn.nrmse.items()
        if v is not None))
    for row in idn.validation:
        if row["first_peak_error"] is not None:
            print(f"first peak   {row['first_peak_measured_mps2']:.2f} m/s^2 measured, "
                  f"{row['first_peak_predicted_mps2']:.2f} predicted "
                  f"({100 * row['first_peak_error']:+.2f} %)  {row['log']}")
    for w in idn.warnings:
        print(f"warning: {w}")


def _run(argv) -> int:
    a = build_parser().parse_args(argv)
    from sim_plant.rig import load_rig

    from .identify import output, plot, procedure
    start = load_rig(a.rig)
    names = None
    if a.free is not None:  # --free a,b --free c: all of them (the last alone dropped a, b)
        names = [n.strip() for text in a.free for n in text.split(",")]
        if not all(names):
            raise UsageError(f"--free: an empty name in {','.join(a.free)!r}")
        twice = sorted({n for n in names if names.count(n) > 1})
        if twice:
            raise UsageError(f"--free: {', '.join(twice)} named twice")
    logs = _log_files(a.logs)
    # before the fit: an output that would fail, or overwrite a log or the start rig, is refused
    if a.out:
        output_file("--out", a.out, YAML_SUFFIXES, inputs=[a.rig, *logs])
    if a.plot:
        output_file("--plot", a.plot, PLOT_SUFFIXES, inputs=[a.rig, *logs])
    idn = procedure.identify(a.logs, start, names, output.upper_key(start), a.command_delay)
    rep = output.report(idn)
    if a.out:
        text = output.rig_yaml(idn)
        try:
            with open(a.out, "w") as fh:
                fh.write(text)
        except OSError as e:
            raise UsageError(f"--out {a.out}: cannot write: {e.strerror or e}") from None
    if a.plot:
        try:
            plot.plot_validation(idn, a.plot)
        except OSError as e:
            raise UsageError(f"--plot {a.plot}: cannot write: {e.strerror or e}") from None
    if a.json:
        print(json.dumps(rep, default=float))
    else:
        _print(idn, rep)
    for w in idn.warnings if a.json else ():
        print(f"bench-identify: warning: {w}", file=sys.stderr)
    return 0


def _log_files(paths: list[str]) -> list[str]:
    """The logs' files (a run folder's log.mcap); one given twice is refused: it would count as
    two independent drops and narrow the standard errors."""
    from .mcap_read import log_file
    seen: dict = {}
    out = []
    for p in paths:
        f = log_file(p)
        try:  # the file itself (a link, hard or symbolic, to the same log is the same log)
            st = os.stat(f)
            key = (st.st_dev, st.st_ino)
        except OSError:  # missing: read_log names it
            key = os.path.realpath(f)
        if key in seen:
            raise UsageError(f"{p}: the same log as {seen[key]}, given twice")
        seen[key] = p
        out.append(f)
    return out


def main(argv=None) -> int:
    from sim_plant.rig import RigError

    from .identify.logdata import IdentifyError
    from .mcap_read import LogError
    return run_cli("bench-identify", _run, argv, (RigError, LogError, IdentifyError))


if __name__ == "__main__":
    sys.exit(main())
