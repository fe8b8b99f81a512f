"""Section 5: offline speed. The fixed-step RK4 `Plant` against `solve_ivp` RK23 at equal accuracy,
and the throughput of a batch of closed-loop drops (a gain sweep) on a process pool.

Accuracy (as `bench.perf.plant_speed`, whose integration helpers this reuses): max |d2Zq/dt2 - ref|
on the 1 kHz tick grid relative to the reference's peak; reference DOP853 at rtol 1e-12. Each RK4
setting (substeps per 1 ms tick) is compared with RK23 (one continuous solve, restarted only at the
contact / end-stop events: its most favourable mode) interpolated log-log on its tolerance ladder to
exactly the RK4 error. Wall times are the best of `repeat`.
"""
from __future__ import annotations

import os
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from sim_plant.models import System
from sim_plant.rig import load_rig

from . import plant_speed as bs

RATE = 1000.0


def _interp_time(ladder, e):
    """RK23 wall time at error e, log-log between the bracketing ladder runs (None outside)."""
    pts = sorted(ladder)
    for (e_lo, w_lo), (e_hi, w_hi) in zip(pts, pts[1:]):
        if e_lo <= e <= e_hi and e_hi > e_lo:
            f = (np.log(e) - np.log(e_lo)) / (np.log(e_hi) - np.log(e_lo))
            return float(np.exp(np.log(w_lo) + f * (np.log(w_hi) - np.log(w_lo))))
    return None


def integrator_speed(drop: float = 0.4, model: str = "linear", duration: float = 1.5,
                     substeps=(1, 2, 10), rtols=(1e-4, 1e-5, 1e-6, 1e-7, 1e-8, 1e-9),
                     repeat: int = 2) -> dict:
    rig = load_rig()
    sysm = System(rig, model)
    _, ref_states, _ = bs._rk23(rig, drop, model, duration, RATE, 1e-12, 1e-15, False,
                                method="DOP853")
    ref = bs._acc_mq(sysm, ref_states)
    scale = float(np.max(np.abs(ref)))

    def err(states):
        return float(np.max(np.abs(bs._acc_mq(sysm, states) - ref)) / scale)

    ladder = []
    rk23 = []
    for rtol in rtols:
        w = min(bs._rk23(rig, drop, model, duration, RATE, rtol, rtol * 1e-3, False)[0]
                for _ in range(repeat))
        _, st, p = bs._rk23(rig, drop, model, duration, RATE, rtol, rtol * 1e-3, False)
        e = err(st)
        ladder.append((e, w))
        rk23.append({"rtol": rtol, "wall_ms": w * 1e3, "rel_error": e, "nfev": p.n_fev})
    rk4 = []
    for n in substeps:
        w = min(bs._rk4(rig, drop, model, duration, RATE, n)[0] for _ in range(repeat))
        _, st, _ = bs._rk4(rig, drop, model, duration, RATE, n)
        e = err(st)
        w23 = _interp_time(ladder, e)
        rk4.append({"substeps": n, "wall_ms": w * 1e3, "rel_error": e,
                    "us_per_tick": w / (duration * RATE) * 1e6,
                    "rk23_equal_accuracy_ms": None if w23 is None else w23 * 1e3,
                    "speedup_vs_rk23": None if w23 is None else w23 / w})
    return {"drop_m": drop, "model": model, "duration_s": duration, "ref_peak_mps2": scale,
            "rk4": rk4, "rk23": rk23}


# --- batch: a pid-mq gain sweep, one closed-loop drop per gain --------------------------------

_RIG = None


def _init():
    global _RIG
    _RIG = load_rig()


def sweep_drop(kp: float, substeps: int = 10) -> float:
    """One closed-loop pid-mq semi-active drop at gain kp -> first peak of mq (m/s^2)."""
    from sim_plant.offline import run_drop

    from ..offline import make_control
    rig = _RIG if _RIG is not None else load_rig()
    ctl = make_control("pid-mq", "semi-active", rig, config={"pid-mq": {"kp": float(kp)}},
                       drop_height=0.4)
    res = run_drop(rig, 0.4, control=ctl, actuator="semi-active", duration=1.5,
                   substeps=substeps)
    return float(res.metrics["first_peak_mq_mps2"])


def batch(n_drops: int = 1000, workers: int | None = None, serial_drops: int = 3,
          substeps: int = 2) -> dict:
    """n_drops over a process pool of `workers` (default: the CPU count) with `substeps` RK4
    substeps per 1 ms tick, and `serial_drops` in this process at `substeps` and at the plant
    node's 10 as the same-run references (speed, and the metric's deviation from 10 substeps)."""
    workers = workers or os.cpu_count() or 1
    from controller.registry import default_config
    kp0 = float(default_config()["pid-mq"]["kp"])
    gains = np.linspace(0.25, 2.0, n_drops) * kp0
    _init()
    sweep_drop(gains[0], substeps)  # untimed: the process's first-drop costs (JIT cache load, tare)
    ref = {}
    for n in sorted({substeps, 10}):
        t0 = time.perf_counter()
        pk = [sweep_drop(kp, n) for kp in gains[:serial_drops]]
        ref[n] = ((time.perf_counter() - t0) / len(pk), pk)
    serial = ref[substeps][0]
    dev = max(abs(a - b) / abs(b) for a, b in zip(ref[substeps][1], ref[10][1]))
    t0 = time.perf_counter()
    # Small chunks (32 per worker): the last one is all a worker can idle at the end.
    with ProcessPoolExecutor(max_workers=workers, initializer=_init) as ex:
        peaks = list(ex.map(sweep_drop, gains, [substeps] * n_drops,
                            chunksize=max(1, n_drops // (workers * 32))))
    wall = time.perf_counter() - t0
    best = int(np.argmin(peaks))
    return {"drops": n_drops, "workers": workers, "substeps": substeps,
            "wall_s": wall, "drops_per_s": n_drops / wall,
            "serial_s_per_drop": serial, "serial_drops_per_s": 1.0 / serial,
            "serial_drops_per_s_10_substeps": 1.0 / ref[10][0],
            "first_peak_rel_dev_vs_10_substeps": dev,
            "pool_speedup": (n_drops / wall) * serial,
            "best_kp": float(gains[best]), "best_first_peak_mps2": float(peaks[best]),
            "all_finite": bool(np.all(np.isfinite(peaks)))}


def run(n_drops: int = 1000, repeat: int = 2, substeps=(1, 2, 10),
        rtols=(1e-4, 1e-5, 1e-6, 1e-7, 1e-8, 1e-9), sweep_substeps: int = 2) -> dict:
    return {"integrators": integrator_speed(substeps=substeps, rtols=rtols, repeat=repeat),
            "batch": batch(n_drops, substeps=sweep_substeps)}
