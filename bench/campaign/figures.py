"""The campaign report's PNG figures: first peak per configuration and height (box + points), and
the mean mq acceleration +- SD per configuration at one height (the paper's Figs 10-12 with
error bands). Traces: see bench/campaign/report.py."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from drivers.calibration import G

FIRST_PEAK_PNG = "first_peak.png"
TRACE_CAP = 100


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def first_peak_figure(meta: dict, rows: list[dict], fig_dir: Path) -> str:
    plt = _plt()
    plan = meta["plan"]
    confs = [c["name"] for c in plan["configurations"]]
    heights = plan["heights"]
    fig, ax = plt.subplots(figsize=(max(6.0, 1.2 * len(confs) * len(heights)), 4.5))
    rng = np.random.default_rng(0)  # fixed jitter: the same figure every time
    width = 0.8 / len(confs)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for j, name in enumerate(confs):
        pos, data = [], []
        for i, h in enumerate(heights):
            v = [r["first_peak_mq_mps2"] for r in rows if r["configuration"] == name
                 and r["height_m"] == h and r["outcome"] == "ok"
                 and r.get("first_peak_mq_mps2") is not None]
            x = i + (j - (len(confs) - 1) / 2) * width
            if v:
                pos.append(x)
                data.append(v)
                ax.plot(x + rng.uniform(-0.3, 0.3, len(v)) * width, v, ".", ms=3,
                        color=colors[j % len(colors)], alpha=0.6)
        if data:
            ax.boxplot(data, positions=pos, widths=0.7 * width, showfliers=False,
                       medianprops={"color": colors[j % len(colors)]})
        ax.plot([], [], "s", color=colors[j % len(colors)], label=name)
    ax.set_xticks(range(len(heights)), [f"{h:g} m" for h in heights])
    ax.set_xlabel("drop height")
    ax.set_ylabel("first peak of mq acceleration (m/s²)")
    ax.set_title(f"{meta['name']}: first peak per configuration and height", fontsize=9)
    ax.grid(True, axis="y", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(fig_dir / FIRST_PEAK_PNG, dpi=110)
    plt.close(fig)
    return f"figures/{FIRST_PEAK_PNG}"


def cell_traces(meta: dict, rows: list[dict], name: str, h: float, folder="."):
    """([t arrays], [kinematic acc_mq arrays], [warnings]) of a cell's ok drops (<= TRACE_CAP);
    `folder`: the campaign's, the logs' paths in the index are relative to it."""
    plan = meta["plan"]
    cell = sorted((r for r in rows if r["configuration"] == name and r["height_m"] == h
                   and r["outcome"] == "ok"), key=lambda r: r["repeat"])[:TRACE_CAP]
    ts, accs, warn = [], [], []
    if plan["mode"] == "offline":
        from bench.sweep.cases import check_case, drop
        conf = next(c for c in plan["configurations"] if c["name"] == name)
        for r in cell:
            try:
                case = check_case({"height_m": h, "controller": conf["controller"],
                                   "actuator": conf["actuator"], "rig": conf["rig"],
                                   "rig_overrides": conf["rig_overrides"] or None,
                                   "config": conf["config"],
                                   "config_overrides": conf["config_overrides"] or None,
                                   "seed": r["seed"], **plan["offline"]})
                res = drop(case)
            except Exception as e:  # noqa: BLE001 - a rig or config file gone (the campaign
                # folder moved without it) must not sink the report: the statistics need the
                # index alone
                warn.append(f"{name} at {h:g} m: not re-simulated ({str(e).splitlines()[0]})")
                break
            if res.metrics["first_peak_mq_mps2"] != r["first_peak_mq_mps2"] and not warn:
                warn.append(f"{name} at {h:g} m: the re-simulated drops differ from the index "
                            "(a rig or config file changed since the campaign ran?)")
            ts.append(res.traces["t"])
            accs.append(res.traces["acc_mq"])
    else:
        from bench.replay import load_run

        from .loopdrop import drop_path
        for r in cell:
            log = drop_path(folder, r)
            try:
                run = load_run(str(log))
            except Exception as e:  # noqa: BLE001 - a missing log must not sink the report
                warn.append(f"{log}: not read ({str(e).splitlines()[0]})")
                continue
            rest = (run.rest or {}).get("acc_mq", G)
            sel = run.traces["t"] >= 0
            ts.append(run.traces["t"][sel])
            accs.append(run.traces["acc_mq"][sel] - rest)
    return ts, accs, warn


def mean_trace_figure(meta: dict, rows: list[dict], fig_dir: Path, folder="."):
    """-> (figure path or None, warnings); `folder`: the campaign's (cell_traces)."""
    plt = _plt()
    h = meta["report_height"]
    fig, ax = plt.subplots(figsize=(8, 4.5))
    warnings, drawn = [], 0
    for c in meta["plan"]["configurations"]:
        ts, accs, warn = cell_traces(meta, rows, c["name"], h, folder)
        warnings += warn
        if not ts:
            continue
        end = min(t[-1] for t in ts)
        grid = np.arange(0.0, end + 1e-9, 1e-3)
        a = np.array([np.interp(grid, t, x) for t, x in zip(ts, accs)])
        m, sd = a.mean(axis=0), a.std(axis=0, ddof=1) if len(a) > 1 else np.zeros(len(grid))
        line, = ax.plot(grid, m, lw=1, label=f"{c['name']} (n={len(a)})")
        ax.fill_between(grid, m - sd, m + sd, color=line.get_color(), alpha=0.25, lw=0)
        drawn += 1
    if not drawn:
        plt.close(fig)
        return None, warnings
    ax.set_xlabel("time since release (s)")
    ax.set_ylabel("mq acceleration (m/s², kinematic)")
    ax.set_title(f"{meta['name']}: mean +- SD at {h:g} m", fontsize=9)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    name = f"mean_mq_{h:g}m.png"
    fig.savefig(fig_dir / name, dpi=110)
    plt.close(fig)
    return f"figures/{name}", warnings
