"""The degraded-LVDT rows of docs/reliability.md: the LVDT alone flagged invalid before the impact,
per law, with and without `faults.degraded_lvdt` (bench/degraded.py), lockstep, from the log."""
from __future__ import annotations

import json
from pathlib import Path

from ..config import validate
from ..mcap_read import read_log
from .analyse import analyse, replay_check
from .cases import BASE_CFG, DROP_M, PEAK_DURATION_S, RATE_HZ

T_LOST = 0.2   # s after release: before the impact (0.286 s), so the impact needs the fallback
DURATION_S = PEAK_DURATION_S  # (the table gives each run's first peak)
SPEC = f"nan:stroke@t={T_LOST:g}"
RUNS = (("pid-mq", True), ("pid-ms", True), ("smc", True), ("pid-mq", False))


def run_lvdt(controller: str, degraded: bool, folder, spec: str | None = SPEC) -> dict:
    """One lockstep drop with the LVDT flagged from T_LOST; what its log shows."""
    from ..run import DropRun
    data = json.loads(json.dumps(BASE_CFG))
    data["faults"].update(degraded_lvdt=degraded, inject=[spec] if spec else [])
    data["loop"]["duration_s"] = DURATION_S
    cfg = validate(data, f"degraded-lvdt {controller}")
    res = DropRun(cfg, DROP_M, controller, "semi-active",
                  Path(folder) / f"{controller}-{'degraded' if degraded else 'strict'}",
                  lockstep=True, rate_hz=RATE_HZ).execute()
    a = analyse(res.log_path, T_LOST if spec else None)
    d = read_log(str(res.log_path))
    ctl = d.topic("/controller")
    k_rel = _release_cycle(d)
    hit = next((r["internals"] for r in ctl if r["internals"]["impact"]), None)
    rc, exact, _ = replay_check(res.log_path)
    return {"controller": controller, "degraded": degraded, "result": res, "analysis": a,
            "controller_log": ctl, "impact_time": hit["impact_time"] if hit else None,
            "impact_fallback": bool(hit and hit["impact_fallback"]),
            "lvdt_lost": [bool(r["internals"].get("lvdt_lost")) for r in ctl
                          if r["t"] > T_LOST + 1.5 / RATE_HZ],
            # the valve on the bus (not what the law wanted) driven by the law after the loss
            "law_on": any(r.get("sent", {}).get("enable") for r in d.topic("/can/tx")
                          if k_rel is not None
                          and r["cycle"] - k_rel > (T_LOST + 0.05) * RATE_HZ),
            "warnings": [w for w in res.warnings if "degraded" in w],
            "replay_rc": rc, "replay_exact": exact}


def _release_cycle(d) -> int | None:
    """The loop cycle of the release (the /state record entering RELEASED)."""
    return next((r["cycle"] for r in d.topic("/state") if r.get("to") == "RELEASED"), None)


def lvdt_rows(folder) -> list[dict]:
    return [run_lvdt(c, d, folder) for c, d in RUNS]


def lvdt_table(rows: list[dict]) -> str:
    lines = ["| law | `degraded_lvdt` | outcome | fault | impact detected by | law drives the "
             "valve after | first peak of mq (m/s^2) | warning | log complete | bench-replay |",
             "|" + "---|" * 10]
    for r in rows:
        a, f = r["analysis"], r["analysis"]["fault"]
        src = "-" if r["impact_time"] is None else (
            f"{'accelerometer' if r['impact_fallback'] else 'stroke'} at "
            f"t={r['impact_time']:.3f} s")
        fault = f"`{f['message']}` (detected +{a['detect_cycle'] - a['inject_cycle']}, "\
                f"fail-safe +{a['failsafe_cycle'] - a['detect_cycle']} cycles)" if f else "none"
        fp = r["result"].metrics.get("first_peak_mq_mps2")  # None: the log ends inside its window
        lines.append(f"| {r['controller']} | {str(r['degraded']).lower()} | "
                     f"{r['result'].outcome} | {fault} | {src} | "
                     f"{'yes' if r['law_on'] else 'no (fail-safe)'} | "
                     f"{'n/a' if fp is None else f'{fp:.2f}'} | "
                     f"{r['warnings'][0] if r['warnings'] else '-'} | "
                     f"{'yes' if a['log_complete'] else 'NO'} | "
                     f"{'bit for bit' if r['replay_exact'] else 'exit %s' % r['replay_rc']} |")
    return "\n".join(lines)
