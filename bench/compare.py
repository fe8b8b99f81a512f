"""`bench-compare`: the control laws side by side on one rig, offline (no CAN, no wall clock).

    bench-compare [--drop 0.4] [--actuator active|semi-active] [--rig FILE] [--config FILE]
                  [--duration 1.5] [--ideal-state] [--json] [--markdown]

Every run: closed loop at 1 kHz, zero-order hold, fixed-step RK4 plant (10 substeps), seeded sensor
models, through the controller's estimator (true states only with --ideal-state). The metric is
`first_peak_mq_mps2` from sim_plant.metrics; reductions are against the nominal passive damper.

Active table: passive, pid-ms, pid-mq, smc with the ideal force actuator bounded by
`active.force_max_N` of the controller config (3 kN by default).
Semi-active table: the servo valve (i) beside the stiff nominal damper (60/90 %: the rig's base
setting replaced by the nominal one), where it can only add dissipation, and (ii) beside the
softer base setting of the rig, tracking "nominal passive force + law target".
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import replace

import numpy as np

from controller.registry import ConfigError, load_config, validate_config
from controller.model import ModelError
from controller.valve_inverse import ValveModelError
from sim_plant.offline import run_drop
from sim_plant.rig import RigError, load_rig

from .offline import make_control

LAWS = ("passive", "pid-ms", "pid-mq", "smc")


def _row(label, res, ref, extra=None):
    m = res.metrics
    tr = res.traces
    ti = m["impact_time_s"]
    fp = m["first_peak_mq_mps2"]
    row = {"case": label, "first_peak_mq_mps2": fp,
           "reduction_pct": None if ref is None else 100.0 * (fp - ref) / ref,
           "max_stroke_m": m["max_stroke_m"], "bounce": bool(m["bounce"]),
           "endstop_hit": bool(res.info.get("endstop_hit")),
           "peak_suspension_force_N": m["peak_suspension_force_N"]}
    if ti is not None:
        w = (tr["t"] >= ti) & (tr["t"] <= ti + 1.0 / res.rig.f_q)
        row["first_peak_ms_mps2"] = float(np.max(np.abs(tr["acc_ms"][w])))
        row["peak_cmd_force_N"] = float(np.max(np.abs(tr["force_cmd_N"])))
        row["peak_current_mA"] = float(np.max(tr["current_mA"]))
    if extra:
        row.update(extra)
    return row


def _drop(rig, h, law, stack_actuator, plant_actuator, config, ideal, duration):
    ctl = None if law is None else make_control(law, stack_actuator, rig, config,
                                                ideal_state=ideal, drop_height=h)
    return run_drop(rig, h, control=ctl, actuator=plant_actuator, duration=duration)


def active_table(rig, h=0.4, config=None, ideal=False, duration=1.5,
                 with_bound=True) -> list[dict]:
    ref = _drop(rig, h, None, "active", "passive", config, ideal, duration)
    fp0 = ref.metrics["first_peak_mq_mps2"]
    rows = [_row("passive (nominal 60/90 %)", ref, fp0)]
    for law in LAWS[1:]:
        rows.append(_row(law, _drop(rig, h, law, "active", "active", config, ideal, duration), fp0))
    return _with_bound(rows, rig, h, "active", config, fp0) if with_bound else rows


def _with_bound(rows, rig, h, actuator, config, fp0) -> list[dict]:
    """Each row's reduction as a share of the bound's (bench-tune bound: the best open-loop
    force sequence over the window; 100 %: as good as a windowed law can be)."""
    from .tune.bound import bound
    b = bound(rig, h, actuator, config)
    if b.bound_first_peak_mq_mps2 is None:
        return rows
    red = 100.0 * (b.bound_first_peak_mq_mps2 - fp0) / fp0
    for r in rows:
        r["bound_first_peak_mq_mps2"], r["bound_reduction_pct"] = b.bound_first_peak_mq_mps2, red
        r["share_of_bound_pct"] = (None if r["reduction_pct"] is None or red == 0.0
                                   else 100.0 * r["reduction_pct"] / red)
    return rows


def semi_active_table(rig, h=0.4, config=None, ideal=False, duration=1.5,
                      with_bound=True) -> list[dict]:
    ref = _drop(rig, h, None, "semi-active", "passive", config, ideal, duration)
    fp0 = ref.metrics["first_peak_mq_mps2"]
    rows = [_row("passive (nominal 60/90 %)", ref, fp0)]
    # (i) valve beside the stiff nominal damper: it can only add dissipation
    stiff = replace(rig, valve=replace(rig.valve, base_xi_compression=rig.xi_compression,
                                       base_xi_extension=rig.xi_extension))
    for law in ("pid-mq", "smc"):
        res = _drop(stiff, h, law, "semi-active", "semi-active", config, ideal, duration)
        rows.append(_row(f"stiff 60/90 % + valve adding dissipation, {law}", res, fp0))
    # (ii) valve beside the softer base setting, tracking nominal + target
    vb = rig.valve
    base = f"{100 * vb.base_xi_compression:.0f}/{100 * vb.base_xi_extension:.0f} %"
    res = _drop(rig, h, None, "semi-active", "semi-active", config, ideal, duration)
    rows.append(_row(f"soft base {base}, valve off (fail-safe)", res, fp0))
    for law in LAWS:
        res = _drop(rig, h, law, "semi-active", "semi-active", config, ideal, duration)
        what = "valve emulating nominal" if law == "passive" else f"valve: nominal + {law}"
        rows.append(_row(f"soft base {base}, {what}", res, fp0))
    return _with_bound(rows, rig, h, "semi-active", config, fp0) if with_bound else rows


def step_timing(rig, h=0.4, config=None, repeat=3) -> list[dict]:
    """Per-step compute time of each stack (pure Python), replaying the sensor samples of a
    closed-loop drop through a fresh stack: p50 / p99 / max in microseconds."""
    import time

    from controller.registry import make_stack
    from controller.types import Measurement

    from .offline import plant_model_from_rig, tare_samples, valve_params_from_rig
    res = _drop(rig, h, "pid-mq", "active", "active", config, False, 0.6)
    tr = res.traces
    seq = [Measurement(float(t), float(a), float(b), float(c), float(f), float(s))
           for t, a, b, c, f, s in zip(tr["t"], tr["meas_acc_mq"], tr["meas_acc_ms"],
                                        tr["meas_acc_mns"], tr["meas_force"], tr["meas_stroke"])]
    model, vp = plant_model_from_rig(rig), valve_params_from_rig(rig)
    rest = tare_samples(rig, h)
    dt = float(tr["t"][1] - tr["t"][0])
    clock = time.perf_counter_ns
    rows = []
    for actuator in ("active", "semi-active"):
        for law in LAWS:
            ns = []
            for _ in range(repeat):
                st = make_stack(law, actuator, config, model, vp)
                st.tare(rest)
                st.release(0.0)
                step = st.step
                for m in seq:
                    t0 = clock()
                    step(m, dt)
                    ns.append(clock() - t0)
            ns.sort()
            rows.append({"law": law, "actuator": actuator, "n": len(ns),
                         "p50_us": ns[len(ns) // 2] / 1e3, "p99_us": ns[int(0.99 * len(ns))] / 1e3,
                         "max_us": ns[-1] / 1e3})
    return rows


def _fmt(v, nd):
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    return f"{v:.{nd}f}"


def _share(r: dict) -> str:
    sh = r.get("share_of_bound_pct")
    return "-" if sh is None else f"{round(sh)} % of {r['bound_reduction_pct']:+.0f} %"


def markdown(rows: list[dict]) -> str:
    head = ("| case | first peak mq (m/s^2) | vs passive | of the bound's | max stroke (m) "
            "| bounce | end stop | first peak ms (m/s^2) | peak force cmd (N) "
            "| peak current (mA) |")
    out = [head, "|" + "---|" * 10]
    for r in rows:
        red = r["reduction_pct"]
        out.append(f"| {r['case']} | {_fmt(r['first_peak_mq_mps2'], 1)} | "
                   f"{'-' if red is None else f'{red:+.0f} %'} | "
                   f"{_share(r)} | {_fmt(r['max_stroke_m'], 3)} | "
                   f"{_fmt(r['bounce'], 0)} | {_fmt(r['endstop_hit'], 0)} | "
                   f"{_fmt(r.get('first_peak_ms_mps2'), 1)} | {_fmt(r.get('peak_cmd_force_N'), 0)} | "
                   f"{_fmt(r.get('peak_current_mA'), 1)} |")
    return "\n".join(out)


def plain(rows: list[dict]) -> str:
    w = max(len(r["case"]) for r in rows)
    out = [f"{'case':<{w}}  peak_mq  vs_passive  of_the_bound's  stroke  bounce"]
    for r in rows:
        red = r["reduction_pct"]
        out.append(f"{r['case']:<{w}}  {r['first_peak_mq_mps2']:7.1f}  "
                   f"{'-' if red is None else f'{red:+.0f} %':>10}  "
                   f"{_share(r):>14}  {r['max_stroke_m']:6.3f}  "
                   f"{_fmt(r['bounce'], 0):>6}")
    return "\n".join(out)


def _sweep(rig, a, cfg) -> int:
    try:
        hs = [float(x) for x in a.sweep.split(",") if x.strip()]
    except ValueError:
        raise ValueError(f"--sweep: expected comma-separated heights in m, got {a.sweep!r}") \
            from None
    if not hs or any(not (math.isfinite(h) and 0 < h <= rig.drop_max) for h in hs):
        raise ValueError(f"--sweep: heights must be in (0, {rig.drop_max}] m, got {a.sweep!r}")
    out = {}
    for h in hs:
        dur = max(a.duration, 0.3 + math.sqrt(2 * h / rig.g))
        out[h] = active_table(rig, h, cfg, a.ideal_state, dur, with_bound=False)
    if a.json:
        print(json.dumps({"sweep": {str(h): rows for h, rows in out.items()}}, indent=1))
        return 0
    print("| drop (m) | " + " | ".join(LAWS) + " |\n|---|" + "---|" * len(LAWS))
    for h, rows in out.items():
        cells = []
        for r in rows:
            red = r["reduction_pct"]
            cells.append(f"{r['first_peak_mq_mps2']:.1f}" + ("" if r is rows[0] else
                         f" ({red:+.0f} %)") + f" / {r['max_stroke_m']:.3f}"
                         + (" B" if r["bounce"] else ""))
        print(f"| {h:g} | " + " | ".join(cells) + " |")
    return 0


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2, no usage dump
        sys.stderr.write(f"bench-compare: {message}\n")
        sys.exit(2)


def main(argv=None) -> int:
    p = _Parser(prog="bench-compare", description=__doc__.split("\n\n")[0])
    p.add_argument("--drop", type=float, default=0.4, help="drop height (m), default 0.4")
    p.add_argument("--actuator", choices=("active", "semi-active"), default=None,
                   help="one table only (default: both)")
    p.add_argument("--rig", default=None, help="rig YAML (default: the packaged default rig)")
    p.add_argument("--config", default=None, help="controller config YAML over the defaults")
    p.add_argument("--duration", type=float, default=1.5, help="simulated time after release (s)")
    p.add_argument("--ideal-state", action="store_true", help="laws on true states")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    p.add_argument("--markdown", action="store_true", help="markdown tables")
    p.add_argument("--sweep", default=None, metavar="H1,H2,...",
                   help="active laws at several drop heights: one compact table")
    p.add_argument("--timing", action="store_true",
                   help="also time each stack's step (p50/p99/max, microseconds)")
    a = p.parse_args(argv)
    try:
        rig = load_rig(a.rig)
        if not (math.isfinite(a.drop) and 0 < a.drop <= rig.drop_max):
            raise ValueError(f"--drop: must be in (0, {rig.drop_max}] m, got {a.drop!r}")
        if not (math.isfinite(a.duration) and a.duration >= 0.3 + math.sqrt(2 * a.drop / rig.g)):
            raise ValueError("--duration: must cover the impact and its first period "
                             f"(>= {0.3 + math.sqrt(2 * a.drop / rig.g):.2f} s), got {a.duration!r}")
        cfg = load_config(a.config) if a.config else validate_config(None)
        if a.sweep is not None:
            return _sweep(rig, a, cfg)
        tables = {}
        kw = dict(h=a.drop, config=cfg, ideal=a.ideal_state, duration=a.duration)
        if a.actuator in (None, "active"):
            tables["active"] = active_table(rig, **kw)
        if a.actuator in (None, "semi-active"):
            tables["semi-active"] = semi_active_table(rig, **kw)
        timing = step_timing(rig, a.drop, cfg) if a.timing else None
    except (RigError, ConfigError, ModelError, ValveModelError, ValueError) as e:
        sys.stderr.write(f"bench-compare: {e}\n")
        return 2
    if a.json:
        print(json.dumps({"drop_height_m": a.drop, "rig": rig.name,
                          "active_force_max_N": cfg["active"]["force_max_N"],
                          "ideal_state": a.ideal_state, "tables": tables,
                          "step_timing_us": timing}, indent=1))
        return 0
    for name, rows in tables.items():
        title = (f"{name}: {rig.name} rig, {a.drop} m drop, 1 kHz, "
                 + (f"active force <= {cfg['active']['force_max_N']:.0f} N"
                    if name == "active" else "servo valve"))
        print(f"\n### {title}\n" if a.markdown else f"\n{title}")
        print(markdown(rows) if a.markdown else plain(rows))
    if timing:
        print("\n### step time per law (pure Python, this machine)\n" if a.markdown
              else "\nstep time per law (pure Python, this machine)")
        if a.markdown:
            print("| law | actuator | p50 (us) | p99 (us) | max (us) |\n|---|---|---|---|---|")
        for r in timing:
            print(f"| {r['law']} | {r['actuator']} | {r['p50_us']:.1f} | {r['p99_us']:.1f} | "
                  f"{r['max_us']:.1f} |" if a.markdown else
                  f"{r['law']:<8} {r['actuator']:<12} p50 {r['p50_us']:6.1f}  "
                  f"p99 {r['p99_us']:6.1f}  max {r['max_us']:7.1f} us")
    return 0


if __name__ == "__main__":
    sys.exit(main())
