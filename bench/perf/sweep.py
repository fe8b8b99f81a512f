"""Section `sweep`: offline drops through the Dask sweep engine (bench.sweep) against a plain
process pool on the same work: N pid-mq semi-active drops at 0.4 m (a gain sweep, one seed per
drop, RK4 with `substeps` per 1 ms tick as section `offline`'s batch).

Both run warm: the Dask LocalCluster's start (and each worker's plant warm-up) is timed apart,
and the pool's workers load the kernel in their initializer before the clock starts. The pool is
`ProcessPoolExecutor.map` with section offline's chunking (n / (workers * 32)). The ratio
dask / pool of the wall times is the engine's overhead; `identical` says both gave the same rows.
`serial_drops_per_s` (one process, here, just before) tells what the machine gives right now:
workers x that is the ceiling of either.
"""
from __future__ import annotations

import os
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np


def cases(n: int, substeps: int) -> list[dict]:
    from controller.registry import default_config
    kp0 = float(default_config()["pid-mq"]["kp"])
    return [{"height_m": 0.4, "controller": "pid-mq", "actuator": "semi-active", "seed": i,
             "substeps": substeps, "config_overrides": {"pid-mq.kp": float(kp)}}
            for i, kp in enumerate(np.linspace(0.25, 2.0, n) * kp0)]


def _pool_init():
    from bench.sweep.cases import warm
    warm()


def _pid(_):
    return os.getpid()


def _pool_block(ex, work: list, workers: int) -> list:
    from bench.sweep.cases import run_case
    return list(ex.map(run_case, work, chunksize=max(1, len(work) // (workers * 32))))


def run(n_drops: int = 10_000, workers: int | None = None, substeps: int = 2,
        blocks: int = 4) -> dict:
    """Both warm and open at once; the work is cut into `blocks` blocks, each run by both in
    alternating order (D P, P D, D P, ...): load drifting on a shared machine hits both alike.
    The 10k figure is the Dask time over all blocks (n_drops drops)."""
    from bench.sweep import Engine, to_csv
    from bench.sweep.cases import run_case, warm
    workers = workers or os.cpu_count() or 1
    work = cases(n_drops, substeps)
    warm()
    t0 = time.perf_counter()
    for c in work[:20]:
        run_case(c)
    serial = (time.perf_counter() - t0) / 20
    size = -(-n_drops // blocks)
    parts = [work[i:i + size] for i in range(0, n_drops, size)]
    wall = {"dask": 0.0, "pool": 0.0}
    rows = {"dask": [], "pool": []}
    t0 = time.perf_counter()
    with Engine(workers=workers) as eng, \
            ProcessPoolExecutor(max_workers=workers, initializer=_pool_init) as ex:
        eng.map(_pid, range(workers), chunk=1)  # workers up and warm
        start = time.perf_counter() - t0
        list(ex.map(_pid, range(workers)))
        for k, part in enumerate(parts):
            for name in (("dask", "pool") if k % 2 == 0 else ("pool", "dask")):
                t1 = time.perf_counter()
                out = eng.run_cases(part) if name == "dask" else _pool_block(ex, part, workers)
                wall[name] += time.perf_counter() - t1
                rows[name] += out
    ok = sum(r["outcome"] == "ok" for r in rows["dask"])
    return {"drops": n_drops, "workers": workers, "substeps": substeps, "blocks": len(parts),
            "serial_drops_per_s": 1.0 / serial,
            "dask": {"start_s": start, "wall_s": wall["dask"],
                     "drops_per_s": n_drops / wall["dask"]},
            "pool": {"wall_s": wall["pool"], "drops_per_s": n_drops / wall["pool"]},
            "overhead_ratio": wall["dask"] / wall["pool"], "ok": ok,
            "identical": to_csv(rows["dask"]) == to_csv(rows["pool"])}


TARGETS = {
    "sweep_10k": "10,000 offline drops through the Dask engine in < 60 s on 2 cores",
    "sweep_overhead": "Dask engine / plain process pool wall time <= 1.15 on the same work",
}


def judge(s: dict, out: dict) -> None:
    per_10k = s["dask"]["wall_s"] * 10_000 / s["drops"]
    out["sweep_10k"].update(met=per_10k < 60.0 and s["ok"] == s["drops"],
                            value=f"{s['dask']['wall_s']:.1f} s for {s['drops']} drops "
                                  f"({s['dask']['drops_per_s']:.0f} drops/s, {s['workers']} "
                                  f"workers; cluster start {s['dask']['start_s']:.1f} s)")
    out["sweep_overhead"].update(met=s["overhead_ratio"] <= 1.15,
                                 value=f"{s['overhead_ratio']:.3f}x (pool {s['pool']['wall_s']:.1f}"
                                       f" s; identical rows: {s['identical']})")


def lines(s: dict) -> list[str]:
    return [f"\n[sweep] {s['drops']} pid-mq drops, RK4 x{s['substeps']}, {s['workers']} workers "
            f"(serial here {s['serial_drops_per_s']:.1f} drops/s)",
            f"  dask engine  {s['dask']['wall_s']:7.1f} s = {s['dask']['drops_per_s']:6.1f} "
            f"drops/s (+ {s['dask']['start_s']:.1f} s cluster start)",
            f"  process pool {s['pool']['wall_s']:7.1f} s = {s['pool']['drops_per_s']:6.1f} "
            f"drops/s; dask/pool {s['overhead_ratio']:.3f}x; same rows: {s['identical']}"]
