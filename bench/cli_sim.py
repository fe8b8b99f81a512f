"""bench-sim: one offline simulated drop (no CAN, no wall clock), metrics, plot, CSV.

    bench-sim --drop 0.4 [--rig FILE] [--model linear|nonlinear] [--controller NAME]
              [--actuator active|semi-active] [--config FILE] [--ideal-state]
              [--integrator rk23|rk4] [--rate HZ] [--json] [--plot FILE.png] [--csv FILE.csv]

--config: a controller config over controller/defaults.yaml (e.g. a file of controller/tuned/),
as bench-compare reads it.

A run that ends before the impact, or inside the first peak's window (one upper period from the
impact, as bench-run decides), has no first peak (null, "n/a" in the plot) and a warning on stderr
saying why and which metrics cover the short run only.

Bad arguments, input files or output names (--plot, --csv: checked before the drop runs):
one line on stderr, exit code 2.
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import sys

from sim_plant.metrics import ends_in_first_peak, first_peak_end
from sim_plant.offline import INTEGRATORS, TRACE_KEYS, run_drop
from sim_plant.rig import load_rig
from sim_plant.sensors import SensorSuite

from .cli_common import (PLOT_SUFFIXES, Parser as _Parser, UsageError as _UsageError, add_actuator,
                         add_config, add_controller, add_drop, add_json, add_rig, number,
                         output_file, run_cli)
from .schema import PLANT_MODELS, STACK_ACTUATORS, SUBSTEPS


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="bench-sim", description="Offline simulated drop of the test rig.")
    add_drop(p, limit="the rig's limit (tyre bottom to ground)")
    add_rig(p)
    p.add_argument("--model", choices=PLANT_MODELS, default="linear")
    add_controller(p, default="passive")
    add_actuator(p, STACK_ACTUATORS, help="default: semi-active with a controller; the nominal "
                                          "passive damper with --controller passive")
    add_config(p, "controller")
    p.add_argument("--ideal-state", action="store_true",
                   help="feed the true state to the control law (simulation only)")
    p.add_argument("--integrator", choices=INTEGRATORS, default="rk23")
    p.add_argument("--rate", type=number(gt=0), default=1000.0, metavar="HZ",
                   help="control rate (Hz), also the trace sample rate")
    p.add_argument("--substeps", type=number(ge=SUBSTEPS[0], le=SUBSTEPS[1], integer=True),
                   default=10, help="RK4 substeps per control tick")
    p.add_argument("--duration", type=number(gt=0), default=1.5, metavar="S")
    p.add_argument("--seed", type=int, default=0, help="sensor noise seed")
    p.add_argument("--perfect-sensors", action="store_true")
    add_json(p)
    p.add_argument("--plot", metavar="FILE.png", help=f"plot ({', '.join(PLOT_SUFFIXES)})")
    p.add_argument("--csv", metavar="FILE.csv", help="the traces, one row per sample")
    return p


def _plot(path: str, res, title: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tr, m = res.traces, res.metrics
    fig, ax = plt.subplots(3, 1, sharex=True, figsize=(8, 8))
    ax[0].plot(tr["t"], tr["acc_mq"], lw=1)
    ax[0].set_ylabel("mq acceleration (m/s²)")
    ax[1].plot(tr["t"], tr["suspension_force"], lw=1, label="suspension (spring+damper)")
    ax[1].plot(tr["t"], tr["damper_force"], lw=1, ls=":", label="damper (transducer)")
    ax[1].set_ylabel("force (N)")
    ax[1].legend(loc="upper right", fontsize=8)
    ax[2].plot(tr["t"], tr["stroke"], lw=1)
    ax[2].set_ylabel("stroke (m)")
    ax[2].set_xlabel("time since release (s)")
    if m["impact_time_s"] is not None:
        for a in ax:
            a.axvline(m["impact_time_s"], ls="--", color="k", lw=0.8)
    for a in ax:
        a.grid(True, alpha=0.3)
    ax[0].set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _write_csv(path: str, res) -> None:
    tr = res.traces
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(TRACE_KEYS)
        cols = [tr[k] for k in TRACE_KEYS]
        for row in zip(*cols):
            w.writerow([repr(float(v)) for v in row])


def _short_run(res, duration: float) -> str | None:
    """Why the run is too short for its metrics (None: it is not). As bench-run's frame_metrics,
    samples that end inside the first peak's window (one upper period from the impact) have no
    first peak: their maximum so far is not it (9.81 m/s^2 of free fall for a 0.4 m drop cut at
    0.3 s), so res.metrics' first_peak_mq_mps2 is set to None."""
    m, t = res.metrics, res.traces["t"]
    ti = m["impact_time_s"]
    if ti is None:
        fall = math.sqrt(2.0 * m["drop_height_m"] / res.rig.g)
        return (f"no impact: --duration {duration:g} s ends before the tyre meets the ground "
                f"(the free fall takes {fall:.3f} s): no first peak, forces nor bounce; "
                "max_stroke_m and endstop_hit are of the free fall only")
    if ends_in_first_peak(t, ti, res.rig.f_q):
        end = first_peak_end(ti, res.rig.f_q)
        m["first_peak_mq_mps2"] = None
        ms = f"{1e3 * (float(t[-1]) - ti):.0f} ms"
        return (f"no first peak: the samples end {ms} after the impact, inside the first peak's "
                f"window (one upper period, {1e3 / res.rig.f_q:.0f} ms): a --duration of at "
                f"least {math.ceil(100 * end) / 100:g} s gives it; max_stroke_m, bounce, "
                f"endstop_hit and the peak forces are of those {ms} only")
    return None


def _run(argv) -> int:
    args = build_parser().parse_args(argv)
    # refused before the drop runs, not by matplotlib or open() once it has
    inputs = [f for f in (args.rig, args.config) if f]
    if args.plot:
        output_file("--plot", args.plot, PLOT_SUFFIXES, inputs)
    if args.csv:
        output_file("--csv", args.csv, (".csv",), inputs)
    rig = load_rig(args.rig)
    if args.drop > rig.drop_max:
        raise _UsageError(f"--drop {args.drop:g}: above the rig's limit of {rig.drop_max:g} m "
                          f"({rig.source}: limits.drop_max)")
    nominal = args.controller == "passive" and args.actuator is None
    if nominal and args.config is not None:
        # the nominal passive damper runs no controller: the file would be read for nothing
        raise _UsageError(f"--config {args.config}: the nominal passive damper has no "
                          "controller (give --controller or --actuator)")
    config = None
    if args.config is not None:
        from controller.registry import load_config
        config = load_config(args.config)
    if nominal:
        actuator = "passive"  # the nominal passive damper, no valve fitted
        control = None
    else:
        # an explicit actuator goes through the control stack even for `passive`, so that
        # bench-sim and bench-run mean the same thing by "passive on the valve"
        actuator = args.actuator or "semi-active"
        try:
            from bench.offline import make_control
        except ImportError as e:
            raise _UsageError(f"--controller {args.controller}: controller wiring unavailable "
                              f"({e})") from None
        control = make_control(args.controller, actuator, rig, config,
                               ideal_state=args.ideal_state, drop_height=args.drop,
                               rate_hz=args.rate)
    sensors = SensorSuite(rig, seed=args.seed, perfect=args.perfect_sensors)
    res = run_drop(rig, args.drop, model=args.model, integrator=args.integrator, control=control,
                   rate_hz=args.rate, substeps=args.substeps, duration=args.duration,
                   actuator=actuator, sensors=sensors)
    warning = _short_run(res, args.duration)
    out = dict(res.metrics)
    out.update({"rig": rig.source, "model": args.model, "controller": args.controller,
                "actuator": actuator, "config": args.config, "integrator": args.integrator,
                "rate_hz": args.rate, "ideal_state": args.ideal_state, "f_q_hz": rig.f_q})
    fp = out["first_peak_mq_mps2"]  # (None: see `warning`)
    title = (f"{args.drop:g} m drop, {args.model}, {args.controller} ({actuator}), "
             f"{args.integrator}: first peak " + ("n/a" if fp is None else f"{fp:.1f} m/s²"))
    for opt, path, write in (("--csv", args.csv, lambda p: _write_csv(p, res)),
                             ("--plot", args.plot, lambda p: _plot(p, res, title))):
        if path:
            try:
                write(path)
            except OSError as e:
                raise _UsageError(f"{opt} {path}: cannot write: {e.strerror or e}") from None
    if args.json:
        print(json.dumps(out))
    else:
        for k, v in out.items():
            print(f"{k:26s} {v:.6g}" if isinstance(v, float) else f"{k:26s} {v}")
    if warning:
        print(f"bench-sim: warning: {warning}", file=sys.stderr)
    return 0


def main(argv=None) -> int:
    try:
        # RigError and the controller's ConfigError are ValueErrors
        return run_cli("bench-sim", _run, argv, (ValueError,))
    except OSError as e:
        print(f"bench-sim: error: {e.filename or ''}: {e.strerror or e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
