"""Benchmark: fixed-step RK4 Plant vs solve_ivp RK23 on a 1.5 s drop, at equal accuracy.

    python -m bench.perf.plant_speed [--drop 0.4] [--model linear|nonlinear] [--repeat 3]

First prints the time of one Plant.step (the real-time plant node's budget is 1 ms) per model and
actuator.

Accuracy of a run = max |d2Zq/dt2 - reference| on the 1 kHz tick grid, relative to the reference's
peak, the reference being DOP853 at rtol 1e-12. The RK4 Plant runs at 1 kHz with 10 substeps; RK23
is run over a ladder of tolerances and the loosest one at least as accurate as RK4 is "equal
accuracy". The RK4 drop is one `Plant.advance` call (the passive drop has no control); RK23 is timed
twice: one continuous solve (passive: restarted only at contact/end-stop events) and restarted every
tick (what a control callback needs). Prints figures, asserts nothing.
"""
from __future__ import annotations

import sys
import time

import numpy as np

from sim_plant.models import System, initial_state
from sim_plant.offline import AdaptivePlant
from sim_plant.rig import load_rig
from sim_plant.stepper import Plant
from sim_plant.valve import FAILSAFE

from ..cli_common import Parser, number, run_cli
from ..schema import PLANT_MODELS


def _acc_mq(system: System, states) -> np.ndarray:
    return np.array([system.deriv(tuple(x))[3] for x in states])


def _rk4(rig, h, model, duration, rate, substeps):
    """The passive drop in one `Plant.advance` call (no control: RK23's continuous solve is the
    same problem), states at every tick."""
    p = Plant(rig, h, model=model, substeps=substeps)
    n = int(round(duration * rate))
    x0 = p.x
    p.advance(0, 1.0 / rate)  # the loop compiles / loads from numba's cache at its first call
    t0 = time.perf_counter()
    ys = p.advance(n, 1.0 / rate, FAILSAFE)
    wall = time.perf_counter() - t0
    return wall, [x0] + [tuple(r) for r in ys.tolist()], p


def _rk23(rig, h, model, duration, rate, rtol, atol, per_tick, method="RK23"):
    p = AdaptivePlant(rig, h, model=model, rtol=rtol, atol=atol, method=method)
    n = int(round(duration * rate))
    grid = np.arange(1, n + 1) / rate
    t0 = time.perf_counter()
    if per_tick:
        states = [p.x]
        for k in range(n):
            p.step(1.0 / rate, FAILSAFE)
            states.append(p.x)
    else:
        ys = p.advance_to(grid[-1], t_eval=grid)
        states = [initial_state(h)] + [tuple(r) for r in ys]
    wall = time.perf_counter() - t0
    return wall, states, p


def step_times(rig, batches: int = 7, steps: int = 300) -> list[tuple[str, str, float, float]]:
    """Best-of-batches wall time of one Plant.step(1 ms, 10 substeps) and of building .truth,
    per model and actuator, through a whole drop (free fall, impact, settling)."""
    from .valve import ActuatorCommand
    out = []
    for model in ("linear", "nonlinear"):
        for act in ("passive", "semi-active", "active"):
            cmd = ActuatorCommand(current_mA=20.0, force_N=100.0, enable=act != "passive")
            best_step = best_truth = float("inf")
            p = Plant(rig, 0.4, model=model, actuator=act)
            for _ in range(batches):
                t0 = time.perf_counter()
                for _ in range(steps):
                    p.step(1e-3, cmd)
                t1 = time.perf_counter()
                for _ in range(steps):
                    p._truth = None
                    p.truth
                t2 = time.perf_counter()
                best_step = min(best_step, (t1 - t0) / steps)
                best_truth = min(best_truth, (t2 - t1) / steps)
            out.append((model, act, best_step, best_truth))
    return out


def main(argv=None) -> int:
    return run_cli("plant_speed", _main, argv)


def _main(argv) -> int:
    ap = Parser(prog="python -m bench.perf.plant_speed")
    ap.add_argument("--drop", type=number(gt=0, le=0.76), default=0.4)
    ap.add_argument("--model", choices=PLANT_MODELS, default="linear")
    ap.add_argument("--duration", type=number(gt=0), default=1.5)
    ap.add_argument("--repeat", type=number(ge=1, integer=True), default=3,
                    help="best of N wall times")
    a = ap.parse_args(argv)
    rig = load_rig()
    rate, substeps = 1000.0, 10
    print("Plant.step(1 ms, 10 substeps), best of 7 batches of 300 steps over a drop:")
    for model, act, ts, tt in step_times(rig):
        print(f"  {model:9s} {act:11s} step {ts * 1e6:6.1f} us   truth {tt * 1e6:5.1f} us")
    sysm = System(rig, a.model)

    _, ref_states, _ = _rk23(rig, a.drop, a.model, a.duration, rate, 1e-12, 1e-15, False,
                             method="DOP853")
    ref = _acc_mq(sysm, ref_states)
    scale = np.max(np.abs(ref))

    def err(states):
        acc = _acc_mq(sysm, states)
        return float(np.max(np.abs(acc - ref)) / scale), float(np.max(np.abs(acc)))

    best = min(_rk4(rig, a.drop, a.model, a.duration, rate, substeps)[0] for _ in range(a.repeat))
    _, st, plant = _rk4(rig, a.drop, a.model, a.duration, rate, substeps)
    e4, pk4 = err(st)
    steps = int(round(a.duration * rate))
    print(f"drop {a.drop} m, {a.model} model, {a.duration} s, passive, reference DOP853 rtol 1e-12: "
          f"first-peak window max |a_q| {scale:.4f} m/s^2")
    print(f"RK4 Plant 1 kHz x {substeps} substeps: wall {best * 1e3:8.2f} ms "
          f"({best / steps * 1e6:6.1f} us per 1 ms step, {a.duration / best:6.0f}x real time), "
          f"rel. error {e4:.2e}")
    print(f"{'RK23':>6s} {'rtol':>8s} {'mode':>10s} {'wall ms':>9s} {'nfev':>7s} {'rel.err':>9s}")
    chosen, ladders = {}, {}
    for per_tick in (False, True):
        mode = "per-tick" if per_tick else "continuous"
        for rtol in (1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-8, 1e-9):
            atol = rtol * 1e-3
            w = min(_rk23(rig, a.drop, a.model, a.duration, rate, rtol, atol, per_tick)[0]
                    for _ in range(a.repeat))
            _, st23, p23 = _rk23(rig, a.drop, a.model, a.duration, rate, rtol, atol, per_tick)
            e23, _ = err(st23)
            print(f"{'':>6s} {rtol:8.0e} {mode:>10s} {w * 1e3:9.2f} {p23.n_fev:7d} {e23:9.2e}")
            ladders.setdefault(mode, []).append((e23, w))
            if e23 <= e4 and mode not in chosen:
                chosen[mode] = (rtol, w, e23)
    for mode, (rtol, w, e23) in chosen.items():
        print(f"equal accuracy ({mode}): RK23 rtol {rtol:.0e} takes {w * 1e3:.2f} ms = "
              f"{w / best:.1f}x the RK4 Plant's {best * 1e3:.2f} ms (errors {e23:.1e} vs {e4:.1e})")
    for mode, pts in ladders.items():
        # Wall time at exactly the RK4 error: log-log interpolation between the bracketing runs.
        pts = sorted(pts)
        for (e_lo, w_lo), (e_hi, w_hi) in zip(pts, pts[1:]):
            if e_lo <= e4 <= e_hi:
                f = (np.log(e4) - np.log(e_lo)) / (np.log(e_hi) - np.log(e_lo))
                w_eq = float(np.exp(np.log(w_lo) + f * (np.log(w_hi) - np.log(w_lo))))
                print(f"interpolated to the RK4 error ({mode}): RK23 {w_eq * 1e3:.1f} ms = "
                      f"{w_eq / best:.1f}x the RK4 Plant")
    for mode in ("continuous", "per-tick"):
        if mode not in chosen:
            print(f"equal accuracy ({mode}): not reached on the tolerance ladder")
    return 0


if __name__ == "__main__":
    sys.exit(main())
