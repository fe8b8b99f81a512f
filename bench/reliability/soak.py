"""Soak: hundreds of consecutive real-time drops against the simulated plant (a sim-plant process
per drop, as bench-run runs them), mixed controllers, in this process. What must hold: no fault
that was not injected, every log replays bit for bit (bench-replay), and the process does not
grow: resident memory flat after the warm-up (drift < 5 MB), no file descriptor, thread or child
process left behind by any drop.

    bench-reliability --soak 300         # figures into docs/reliability.md (## Soak)

The config is the packaged default (bench/default.yaml: what `bench-run` uses, real time, the
shared-host fault thresholds) with a shorter drop (`loop.duration_s`); each drop's log is
replayed, then deleted (`keep_logs` keeps them).
"""
from __future__ import annotations

import gc
import glob
import os
import shutil
import threading
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

from drivers.codec import ValveFaultBits

from ..config import load_config
from .analyse import replay_check

CONTROLLERS = ("passive", "pid-ms", "pid-mq", "smc")
DROP_M = 0.4
RSS_DRIFT_MAX_MB = 5.0


def rss_mb() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def open_fds() -> int:
    return len(os.listdir("/proc/self/fd"))


def children() -> list[int]:
    out = []
    for f in glob.glob(f"/proc/{os.getpid()}/task/*/children"):
        try:
            out += [int(x) for x in Path(f).read_text().split()]
        except OSError:
            pass
    return out


# what a starved plant process or loop produces: silence, never a wrong frame
STARVATION_CODES = ("SENSOR_SILENT", "VALVE_SILENT", "PLANT_LOST", "OVERRUN_BUDGET")


def _silence(f: dict) -> bool:
    """A fault that says something went quiet (a starved host's, when the drop measured
    starvation): a silent channel, a lost plant, missed cycles, or the valve's own command
    watchdog and nothing else (the loop's commands silent, seen from the valve)."""
    code = f.get("code")
    return code in STARVATION_CODES or (code == "VALVE_FAULT"
                                        and f.get("bits") == int(ValveFaultBits.WATCHDOG))


@dataclass
class DropFigure:
    i: int
    controller: str
    outcome: str
    faults: list
    replay_ok: bool
    compared: int | None
    rss_mb: float
    fds: int
    threads: int
    children: int
    wall_s: float
    # the host's starvation measured in the drop: the plant's late ticks, the loop's missed
    # deadlines (a silence fault with either is the shared host's, not the bench's)
    plant_overruns: int = 0
    missed: int = 0

    @property
    def starved_fault(self) -> bool:
        """The drop's first fault is a silence its own starvation figures explain. Judged on
        the faults of the first faulting cycle alone: the later ones follow from the safe state
        it entered (failsafe forced, commands stopped, so the valve's and the rig's watchdogs
        trip; a plant starved on its way down skips counters)."""
        if not self.faults or not (self.plant_overruns > 0 or self.missed > 0):
            return False
        first = self.faults[0].get("cycle")
        return all(_silence(f) for f in self.faults if f.get("cycle") == first)


@dataclass
class SoakResult:
    n: int
    warmup: int
    drops: list = field(default_factory=list)

    @property
    def after(self) -> list:
        return self.drops[self.warmup:] or self.drops

    def figures(self) -> dict:
        d, after = self.drops, self.after
        rss = [x.rss_mb for x in after]
        base = d[0] if d else None
        return {
            "drops": len(d), "warmup": self.warmup,
            "controllers": {c: sum(x.controller == c for x in d) for c in CONTROLLERS},
            "faults": sum(bool(x.faults) for x in d),
            # of those, a first fault the drop's measured starvation explains (DropFigure.starved_fault)
            "faults_starved": sum(x.starved_fault for x in d),
            "fault_codes": sorted({f["code"] for x in d for f in x.faults}),
            "not_ok": sum(x.outcome != "ok" for x in d),
            # a drop refused before release has nothing to replay (bench-replay: 0 compared)
            "replay_not_exact": sum(not x.replay_ok for x in d if x.compared),
            "not_released": sum(not x.compared for x in d),
            "rss_first_mb": d[0].rss_mb if d else None,
            "rss_after_warmup_mb": rss[0] if rss else None,
            "rss_last_mb": rss[-1] if rss else None,
            "rss_drift_mb": (rss[-1] - rss[0]) if rss else None,
            "rss_range_mb": (max(rss) - min(rss)) if rss else None,
            "fds": sorted({x.fds for x in d}), "threads": sorted({x.threads for x in d}),
            "children_max": max((x.children for x in d), default=0),
            "fds_before": base and self.start["fds"], "threads_before": self.start["threads"],
            "drop_wall_s_mean": sum(x.wall_s for x in d) / len(d) if d else None,
            "drop_wall_s_max": max((x.wall_s for x in d), default=None),
        }

    def ok(self) -> bool:
        f = self.figures()
        return (f["faults"] == 0 and f["not_ok"] == 0 and f["replay_not_exact"] == 0
                and f["not_released"] == 0
                and f["rss_drift_mb"] is not None and abs(f["rss_drift_mb"]) < RSS_DRIFT_MAX_MB
                and f["children_max"] == 0 and f["fds"] == [self.start["fds"]]
                and f["threads"] == [self.start["threads"]])


def soak_config(duration_s: float = 0.6) -> dict:
    cfg = load_config()
    cfg["loop"]["duration_s"] = duration_s
    cfg["loop"]["settle_s"] = min(cfg["loop"]["settle_s"], duration_s / 2)
    return cfg


def run_soak(n: int, folder, warmup: int = 10, cfg: dict | None = None, keep_logs: bool = False,
             progress=None, checkpoint=None, every: int = 25) -> SoakResult:
    """`n` real-time drops in a row; figures after each (this process's RSS, fds, threads,
    children, once the drop's plant is gone and its log replayed). A drop that raises is
    recorded (outcome `error`) and the soak goes on; `checkpoint(result)` every `every` drops."""
    from ..run import DropRun
    cfg = cfg or soak_config()
    folder = Path(folder)
    out = SoakResult(n, min(warmup, max(0, n - 1)))
    gc.collect()
    out.start = {"fds": open_fds(), "threads": threading.active_count()}
    # children this process had before the soak (a multiprocessing resource tracker, a pytest
    # run's earlier servers) are not the drops': only new ones count as left behind
    before = set(children())
    for i in range(n):
        ctl = CONTROLLERS[i % len(CONTROLLERS)]
        t0 = time.monotonic()
        run_dir = folder / f"drop{i:04d}"
        try:
            res = DropRun(cfg, DROP_M, ctl, "semi-active", run_dir, lockstep=False).execute()
            outcome, faults = res.outcome, list(res.faults)
            starve = (int(res.loop.get("plant_overruns") or 0), int(res.loop.get("missed") or 0))
            rc, exact, rj = replay_check(res.log_path)
        except Exception as e:  # the soak records it and goes on, as a campaign must
            outcome, faults = "error", [{"code": type(e).__name__, "message": str(e)}]
            rc, exact, rj = None, False, {}
            starve = (0, 0)
        if not keep_logs:
            shutil.rmtree(run_dir, ignore_errors=True)
        gc.collect()
        fig = DropFigure(i, ctl, outcome, faults, rc == 0 and bool(exact),
                         rj.get("compared"), rss_mb(), open_fds(), threading.active_count(),
                         len(set(children()) - before), time.monotonic() - t0, *starve)
        out.drops.append(fig)
        if progress:
            progress(fig)
        if checkpoint and (i + 1) % every == 0 and i + 1 < n:
            checkpoint(out)
    return out


def soak_section(r: SoakResult, command: str) -> str:
    f = r.figures()
    mix = ", ".join(f"{c} {k}" for c, k in f["controllers"].items())
    lines = [
        f"`{command}`, {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}: {f['drops']}"
        f"{'' if f['drops'] == r.n else f' of {r.n} (so far)'} "
        f"consecutive real-time drops ({DROP_M} m, 1 kHz, a sim-plant process per drop, the "
        f"packaged default config with a {soak_config()['loop']['duration_s']:g} s drop; "
        f"controllers {mix}), in one process.",
        "",
        "| figure | value | requirement |", "|---|---|---|",
        f"| drops with a fault (none injected) | {f['faults']}"
        f"{' (' + ', '.join(f['fault_codes']) + ')' if f['fault_codes'] else ''} | 0 |",
        f"| of those, a first fault that is a silence (a channel, the plant, cycles over "
        f"budget, the valve's watchdog) with the plant's late ticks or the loop's missed "
        f"deadlines measured in the same drop (the host's starvation) | {f['faults_starved']} | - |",
        f"| outcome not ok | {f['not_ok']} | 0 |",
        f"| logs not replayed bit for bit (bench-replay), of the drops released | "
        f"{f['replay_not_exact']} ({f['not_released']} never released: nothing to replay) | 0 |",
        f"| resident memory: first drop / after {f['warmup']} drops of warm-up / last | "
        f"{f['rss_first_mb']:.1f} / {f['rss_after_warmup_mb']:.1f} / {f['rss_last_mb']:.1f} MB"
        f" | - |",
        f"| resident memory drift after the warm-up (range) | {f['rss_drift_mb']:+.2f} MB "
        f"({f['rss_range_mb']:.2f} MB) | < {RSS_DRIFT_MAX_MB:g} MB |",
        f"| open file descriptors after each drop (before the first) | "
        f"{', '.join(map(str, f['fds']))} ({f['fds_before']}) | unchanged |",
        f"| threads after each drop (before the first) | "
        f"{', '.join(map(str, f['threads']))} ({f['threads_before']}) | unchanged |",
        f"| child processes left after a drop (max) | {f['children_max']} | 0 |",
        f"| wall time per drop, mean / max (plant start, drop, replay) | "
        f"{f['drop_wall_s_mean']:.2f} / {f['drop_wall_s_max']:.2f} s | - |",
        "",
        f"Verdict: {'ok' if r.ok() else 'FAIL'}.",
    ]
    bad = [x for x in r.drops if x.faults or x.outcome != "ok"]
    if bad:
        lines += ["", "Drops that did not end ok (drop number, law: first fault):", ""]
        lines += [f"- {x.i + 1} {x.controller}: `{x.faults[0].get('message', x.faults[0])}`"
                  if x.faults else f"- {x.i + 1} {x.controller}: outcome {x.outcome}"
                  for x in bad[:20]]
    return "\n".join(lines)


def as_json(r: SoakResult) -> dict:
    return {"figures": r.figures(), "ok": r.ok(), "drops": [asdict(x) for x in r.drops]}
