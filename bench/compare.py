"""The control laws side by side on one rig, offline (no CAN, no wall clock): the tables of
`bench-compare` (its CLI: bench/cli_compare.py).

Every run: closed loop at 1 kHz, zero-order hold, fixed-step RK4 plant (10 substeps), seeded sensor
models, through the controller's estimator (true states only with --ideal-state). The metric is
`first_peak_mq_mps2` from sim_plant.metrics; reductions are against the nominal passive damper.

Active table: passive, pid-ms, pid-mq, smc with the ideal force actuator bounded by
`active.force_max_N` of the controller config (3 kN by default).
Semi-active table: the servo valve (i) beside the nominal damper (the rig's base setting replaced
by the nominal one), where it can only add dissipation, and (ii) beside the base setting of the
rig, tracking "nominal passive force + law target". The labels give the rig's damping rates
(`suspension.xi_*`, `valve.base_xi_*`, compression/extension in % of critical) and its stroke
term (`suspension.position_gain`, on every row's damper); "stiff" / "soft base" only when the
base setting is softer than the nominal one (the default rig: 30/90 % against 60/90 %).
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from sim_plant.metrics import first_peak_window
from sim_plant.offline import run_drop

from .offline import make_control
from .schema import CONTROLLERS as LAWS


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
        w = first_peak_window(tr["t"], ti, res.rig.f_q)[0]
        row["first_peak_ms_mps2"] = float(np.max(np.abs(tr["acc_ms"][w])))
        row["peak_cmd_force_N"] = float(np.max(np.abs(tr["force_cmd_N"])))
        row["peak_current_mA"] = float(np.max(tr["current_mA"]))
    if extra:
        row.update(extra)
    return row


def _rates(xc: float, xe: float) -> str:
    return f"{round(100 * xc, 1):g}/{round(100 * xe, 1):g} %"


def _labels(rig) -> dict[str, str]:
    """The rows' labels from the rig's own damper: the nominal and base rates, and the words
    "stiff" / "soft" only where they are true (a rig of `bench-tune passive-law` can have a
    nominal damper softer than the base setting)."""
    nom = (rig.xi_compression, rig.xi_extension)
    base = (rig.valve.base_xi_compression, rig.valve.base_xi_extension)
    soft = base != nom and all(b <= n for b, n in zip(base, nom))
    term = f", stroke term {rig.position_gain:g}/m" if rig.position_gain else ""
    return {"passive": f"passive (nominal {_rates(*nom)}{term})",
            "nominal": f"stiff {_rates(*nom)}" if soft else f"nominal {_rates(*nom)} as base",
            "base": ("soft base " if soft else "base ") + _rates(*base)}


def _drop(rig, h, law, stack_actuator, plant_actuator, config, ideal, duration):
    ctl = None if law is None else make_control(law, stack_actuator, rig, config,
                                                ideal_state=ideal, drop_height=h)
    return run_drop(rig, h, control=ctl, actuator=plant_actuator, duration=duration)


def active_table(rig, h=0.4, config=None, ideal=False, duration=1.5,
                 with_bound=True) -> list[dict]:
    ref = _drop(rig, h, None, "active", "passive", config, ideal, duration)
    fp0 = ref.metrics["first_peak_mq_mps2"]
    rows = [_row(_labels(rig)["passive"], ref, fp0)]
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
    label = _labels(rig)
    rows = [_row(label["passive"], ref, fp0)]
    # (i) valve beside the nominal damper: it can only add dissipation
    on_nominal = replace(rig, valve=replace(rig.valve, base_xi_compression=rig.xi_compression,
                                            base_xi_extension=rig.xi_extension))
    for law in ("pid-mq", "smc"):
        res = _drop(on_nominal, h, law, "semi-active", "semi-active", config, ideal, duration)
        rows.append(_row(f"{label['nominal']} + valve adding dissipation, {law}", res, fp0))
    # (ii) valve beside the rig's base setting, tracking nominal + target
    base = label["base"]
    res = _drop(rig, h, None, "semi-active", "semi-active", config, ideal, duration)
    rows.append(_row(f"{base}, valve off (fail-safe)", res, fp0))
    for law in LAWS:
        res = _drop(rig, h, law, "semi-active", "semi-active", config, ideal, duration)
        what = "valve emulating nominal" if law == "passive" else f"valve: nominal + {law}"
        rows.append(_row(f"{base}, {what}", res, fp0))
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


SWEEP_LEGEND = "(first peak mq in m/s^2 (vs passive) / max stroke in m; B: bounce)"


def _sweep_cell(r: dict, first: bool) -> str:
    red = "" if first else f" ({r['reduction_pct']:+.0f} %)"
    return (f"{r['first_peak_mq_mps2']:.1f}{red} / {r['max_stroke_m']:.3f}"
            + (" B" if r["bounce"] else ""))


def sweep_markdown(by_height: dict[float, list[dict]]) -> str:
    """One actuator's sweep: a row per drop height, a column per case."""
    cases = [r["case"] for r in next(iter(by_height.values()))]
    out = ["| drop (m) | " + " | ".join(cases) + " |", "|---|" + "---|" * len(cases)]
    for h, rows in by_height.items():
        out.append(f"| {h:g} | " + " | ".join(_sweep_cell(r, i == 0) for i, r in enumerate(rows))
                   + " |")
    return "\n".join(out)


def sweep_plain(by_height: dict[float, list[dict]]) -> str:
    """The same as text, a row per case as `plain` (the case names are too long for columns)."""
    hs = list(by_height)
    # the bounce mark in a column of its own: right-aligned with the figures it shifted them
    cells = [[(_sweep_cell(by_height[h][i], i == 0).removesuffix(" B"),
               bool(by_height[h][i]["bounce"])) for h in hs]
             for i in range(len(by_height[hs[0]]))]
    cases = [r["case"] for r in by_height[hs[0]]]
    w = max(len(c) for c in ["case", *cases])
    cw = [max(len(f"{h:g} m"), *(len(row[j][0]) for row in cells)) for j, h in enumerate(hs)]
    out = [f"{'case':<{w}}" + "".join(f"  {f'{h:g} m':>{cw[j]}}  " for j, h in enumerate(hs))]
    for case, row in zip(cases, cells):
        out.append(f"{case:<{w}}" + "".join(f"  {text:>{cw[j]}}{' B' if b else '  '}"
                                            for j, (text, b) in enumerate(row)))
    return "\n".join(line.rstrip() for line in out)
