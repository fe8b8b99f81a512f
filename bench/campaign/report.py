"""`bench-campaign report`: statistics per cell and against the baseline, Markdown, PNG figures.

Everything comes from the campaign index (DIR/campaign.sqlite) and its stored plan, so a report
depends only on the recorded drops: a resumed campaign reports exactly as an uninterrupted one.
The metric is `first_peak_mq_mps2`; failed drops (outcome fault / error) are counted per cell
and left out of the statistics.

Mean-trace figure (mq acceleration, mean +- SD, one curve per configuration at report_height):
lockstep / realtime / rig drops are read back from their logs (bench.replay.load_run); offline
drops kept no traces, so they are re-simulated here from the plan and each drop's seed (the same
drop, bit for bit: the report checks the re-simulated first peak against the index and says so
if a file changed since). At most figures.TRACE_CAP drops per configuration go into a band.
The report also writes every recorded drop to DIR/drops.csv (bench.sweep.write_table).
It opens the index read-only and changes nothing in it (bench/campaign/index.py); in a folder it
cannot write (a campaign copied to read-only media) drops.csv and the figures are skipped with a
warning, the statistics are reported all the same.
"""
from __future__ import annotations

import errno
import json
import math
import os
from pathlib import Path

import numpy as np

from .index import INDEX_NAME, Index
from .stats import describe, hedges_g, holm, identical, welch

METRIC = "first_peak_mq_mps2"
ALPHA = 0.05
TRACE_CAP = 100
FIG_DIR = "figures"
DROPS_CSV = "drops.csv"


class ReportError(RuntimeError):
    """No campaign index in the folder, or an unreadable one (one line)."""


def load(out_dir) -> tuple[dict, list[dict]]:
    """(meta with the parsed plan, recorded rows) of a campaign folder."""
    path = Path(out_dir) / INDEX_NAME
    if not path.is_file():
        raise ReportError(f"{out_dir}: no campaign index ({INDEX_NAME}); run bench-campaign run "
                          "first")
    idx = Index(path, readonly=True)
    try:
        plan = idx.meta("plan")
        if plan is None:
            raise ReportError(f"{path}: no campaign plan stored (not a campaign index?)")
        meta = {"plan": json.loads(plan), "name": idx.meta("name"),
                "baseline": idx.meta("baseline"),
                "report_height": float(idx.meta("report_height"))}
        rows = idx.rows()
    finally:
        idx.close()
    return meta, rows


def _values(rows, key=METRIC):
    return [r[key] for r in rows if r["outcome"] == "ok" and r.get(key) is not None]


def _mean(rows, key):
    v = _values(rows, key)
    return float(np.mean(v)) if v else None


def cells(meta: dict, rows: list[dict]) -> list[dict]:
    plan = meta["plan"]
    out = []
    for conf in plan["configurations"]:
        for h in plan["heights"]:
            cell = [r for r in rows if r["configuration"] == conf["name"]
                    and r["height_m"] == h]
            d = describe(_values(cell))
            failed = [r for r in cell if r["outcome"] != "ok"]
            reasons: dict = {}
            for r in failed:
                reasons[r.get("reason") or r["outcome"]] = reasons.get(
                    r.get("reason") or r["outcome"], 0) + 1
            out.append({"configuration": conf["name"], "height_m": h, "n": d["n"],
                        "failed": len(failed), "recorded": len(cell),
                        "mean_first_peak_mq_mps2": d["mean"], "sd": d["sd"],
                        "ci95_t": d["ci95_t"], "ci95_bca": d["ci95_bca"],
                        "mean_max_stroke_m": _mean(cell, "max_stroke_m"),
                        "mean_after_window_ratio": _mean(cell, "after_window_ratio"),
                        "bounces": sum(bool(r.get("bounce")) for r in cell
                                       if r["outcome"] == "ok"),
                        "endstop_hits": sum(bool(r.get("endstop_hit")) for r in cell
                                            if r["outcome"] == "ok"),
                        "failure_reasons": reasons})
    return out


def comparisons(meta: dict, rows: list[dict]) -> list[dict]:
    """Each configuration against the baseline at each height; Holm over those with a p-value."""
    plan, base = meta["plan"], meta["baseline"]
    out = []
    for conf in plan["configurations"]:
        if conf["name"] == base:
            continue
        for h in plan["heights"]:
            a = _values([r for r in rows if r["configuration"] == conf["name"]
                         and r["height_m"] == h])
            b = _values([r for r in rows if r["configuration"] == base and r["height_m"] == h])
            w = welch(a, b)
            out.append({"configuration": conf["name"], "baseline": base, "height_m": h,
                        "n": len(a), "n_baseline": len(b), "difference_mps2": w["difference"],
                        "reduction_pct": (None if w["difference"] is None or not np.mean(b)
                                          else -100.0 * w["difference"] / float(np.mean(b))),
                        "t": w["t"], "df": w["df"], "p": w["p"], "p_holm": None,
                        "hedges_g": hedges_g(a, b), "note": _no_spread(conf["name"], a, base, b)})
    for c, p in zip(out, holm([c["p"] for c in out])):
        c["p_holm"] = p
        c["significant"] = None if p is None else p < ALPHA
    return out


def _no_spread(name, a, base, b) -> str | None:
    """Why the test reads as it does when a group's drops are all identical (offline drops
    without noise): both, no t, p or g (no spread to measure a difference in); one, Welch's t on
    the other group's spread alone (df = its n - 1), g on the pooled SD."""
    flat = [n for n, x in ((name, a), (base, b)) if len(x) >= 2 and identical(x)]
    if len(flat) == 2:
        return (f"every drop of {name} and of {base} identical: no spread, so no t-test and no "
                "effect size")
    if flat:
        return f"every drop of {flat[0]} identical (SD 0): t and g from the other's spread alone"
    return None


def build(out_dir, figures: bool = True) -> dict:
    meta, rows = load(out_dir)
    plan = meta["plan"]
    rep = {"campaign": {"name": meta["name"], "mode": plan["mode"], "repeats": plan["repeats"],
                        "heights": plan["heights"], "baseline": meta["baseline"],
                        "configurations": [c["name"] for c in plan["configurations"]],
                        "planned": plan["repeats"] * len(plan["heights"])
                        * len(plan["configurations"]),
                        "recorded": len(rows),
                        "failed": sum(r["outcome"] != "ok" for r in rows)},
           "metric": METRIC, "alpha": ALPHA,
           "cells": cells(meta, rows), "comparisons": comparisons(meta, rows),
           "figures": [], "warnings": []}
    readonly = not_writable(out_dir)
    if readonly:
        rep["warnings"].append(f"{out_dir}: not writable ({readonly}): {DROPS_CSV} and the "
                               "figures not written")
        return rep
    from bench.sweep import write_table
    first = ("configuration", "height_m", "repeat", "seed", "outcome", "reason")
    write_table([{**{k: r.get(k) for k in first}, **r} for r in rows],
                Path(out_dir) / DROPS_CSV)  # every recorded drop, for pandas & co.
    if figures:
        from .figures import first_peak_figure, mean_trace_figure
        fig_dir = Path(out_dir) / FIG_DIR
        fig_dir.mkdir(exist_ok=True)
        rep["figures"].append(first_peak_figure(meta, rows, fig_dir))
        name, warnings = mean_trace_figure(meta, rows, fig_dir, out_dir)
        rep["figures"] += [name] if name else []
        rep["warnings"] += warnings
    return rep


def not_writable(folder) -> str | None:
    """Why files cannot be written into `folder` (the report's, a campaign's), or None.
    access(2) answers EROFS on read-only media even for root."""
    return None if os.access(folder, os.W_OK | os.X_OK) else os.strerror(
        errno.EROFS if _read_only_fs(folder) else errno.EACCES)


def _read_only_fs(folder) -> bool:
    return bool(os.statvfs(folder).f_flag & os.ST_RDONLY)


def _f(v, spec=".2f", none="-"):
    if v is None:
        return none
    text = f"{v:{spec}}"
    # -0.004 is "-0.00": a zero, printed without a sign
    return text[1:] if text.startswith("-") and float(text) == 0 else text


def _pct(v):
    return "-" if v is None else f"{_f(v, '.1f')} %"


def _ci(ci):
    return "-" if ci is None else f"[{_f(ci[0])}, {_f(ci[1])}]"


def _family(comps: list) -> str:
    """Holm's m as stats.holm counts it: the comparisons with a p-value (not those without)."""
    m, n = sum(x["p"] is not None for x in comps), len(comps)
    if m == 0:
        return "no comparison with a p-value" + (f" (of {n})" if n else "")
    noun = "comparison" if m == 1 else "comparisons"
    return f"Holm over the {m} {noun}" + ("" if m == n else f" with a p-value (of {n})")


def markdown(rep: dict) -> str:
    c = rep["campaign"]
    lines = [f"# Campaign {c['name']}", "",
             f"Mode {c['mode']}, {len(c['configurations'])} configurations x "
             f"{len(c['heights'])} heights x {c['repeats']} repeats: {c['recorded']} of "
             f"{c['planned']} drops recorded, {c['failed']} failed. Metric: first peak of the "
             f"mq acceleration (m/s²); baseline `{c['baseline']}`.", "",
             "## Cells", "",
             "| configuration | height (m) | n | failed | mean | SD | 95 % t | 95 % BCa "
             "| max stroke (m) | after/first | bounces | end stop |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for x in rep["cells"]:
        lines.append(f"| {x['configuration']} | {x['height_m']:g} | {x['n']} | {x['failed']} | "
                     f"{_f(x['mean_first_peak_mq_mps2'])} | {_f(x['sd'])} | {_ci(x['ci95_t'])} "
                     f"| {_ci(x['ci95_bca'])} | {_f(x['mean_max_stroke_m'], '.4f')} | "
                     f"{_f(x['mean_after_window_ratio'], '.3f')} | {x['bounces']} | "
                     f"{x['endstop_hits']} |")
    fails = [(x, r, k) for x in rep["cells"] for r, k in x["failure_reasons"].items()]
    if fails:
        lines += ["", "Failed drops:", ""]
        lines += [f"- {x['configuration']} at {x['height_m']:g} m: {k} x {r}"
                  for x, r, k in fails]
    lines += ["", f"## Against `{c['baseline']}` (Welch's t-test, {_family(rep['comparisons'])}, "
              f"alpha {rep['alpha']:g})", "",
              "| configuration | height (m) | difference (m/s²) | reduction | p | p (Holm) | "
              "Hedges' g | significant |", "|---|---|---|---|---|---|---|---|"]
    for x in rep["comparisons"]:
        na = "n/a" if x.get("note") else "-"  # undefined, said why below, not just missing
        sig = na if x["significant"] is None else ("yes" if x["significant"] else "no")
        lines.append(f"| {x['configuration']} | {x['height_m']:g} | "
                     f"{_f(x['difference_mps2'])} | {_pct(x['reduction_pct'])} | "
                     f"{_f(x['p'], '.3g', na)} | {_f(x['p_holm'], '.3g', na)} | "
                     f"{_f(x['hedges_g'], '.2f', na)} | {sig} |")
    notes = [x for x in rep["comparisons"] if x.get("note")]
    if notes:
        lines += [""] + [f"- {x['configuration']} at {x['height_m']:g} m: {x['note']}"
                         for x in notes]
    if rep["figures"]:
        lines += ["", "## Figures", ""] + [f"![{f}]({f})" for f in rep["figures"]]
    for w in rep["warnings"]:
        lines += ["", f"Warning: {w}"]
    return "\n".join(lines) + "\n"


def jsonable(rep: dict) -> dict:
    def fix(v):
        if isinstance(v, float) and not math.isfinite(v):
            return None
        if isinstance(v, dict):
            return {k: fix(x) for k, x in v.items()}
        if isinstance(v, list):
            return [fix(x) for x in v]
        return v
    return fix(rep)
