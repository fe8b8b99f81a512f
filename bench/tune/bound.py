"""The bound: the best open-loop force sequence over the control window, by sequential LP.

One value per control tick (held over the tick, as the laws' commands are), with the constraints
the laws work under. Active actuator: the force u from the first tick in contact to one proper
period of mq after the impact plus 40 ms (the laws' window starts at their impact detection, up
to 10 ms late, and may fade out over 30 ms: the bound's covers theirs), |u| <= active.force_max_N, the relief u >=
-relief_fraction x nominal damper force at the impact speed, the suspension never pulling
(passive + u >= min_suspension_force_N), u = 0 after the window. Semi-active: the valve's spool
held per tick, as a coefficient kappa in [0, Kc] of its force kappa v|v| (open .. closed: always
dissipative), from the tick the contact is in (a spool preset before the impact acts from the
contact itself) over the window, then the laws' after-window behaviour (the valve emulating the
nominal damper, within its range); the spool's own dynamics are left out (a relaxation). The
tuning's hard constraints hold on every tick to the end of the drop: the tyre on the ground,
stroke <= stroke_max - 0.02 m, |a_mq| after the window <= 1.005 x the first peak. Minimised:
the first peak of |a_mq| over the ticks of the metric's window (`sim_plant.metrics`), as an
epigraph variable.

The linear model is linear but for the damper's direction (compression/extension rates) and the
valve's kappa v|v|. Sequential linear programming: fix the damper's direction per tick from a
reference trajectory and linearise the valve's force and the position term around it,
discretise each tick exactly (matrix exponential, input held; a tick where the reference
changes direction in two pieces), solve the LP with `scipy.optimize.linprog` (HiGHS) by row
generation, re-simulate the inputs in the RK4 plant (the valve's force following v_rel every
0.1 ms), take that trajectory as the next reference; stop when the LP, on its own solution's
directions, predicts the plant. The figure reported is the re-simulated first peak of the best
feasible iterate, measured as the laws' is. With the pattern fixed the LP is exact (a global
optimum for that pattern); over the patterns it is a local search: the bound is the best
open-loop sequence found, checked against every law on the same scenario (tests).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.linalg import expm
from scipy.optimize import linprog

from controller.registry import validate_config
from sim_plant.metrics import first_peak_window
from sim_plant.offline import run_drop
from sim_plant.rig import Rig
from sim_plant.sensors import SensorSuite
from sim_plant.valve import ActuatorCommand

from .objective import PEAK_RATIO, STROKE_MARGIN_M
from .scenarios import DEFAULT_AFTER_S, Scenario
from .targets import HANDOVER_MAX_S

_NX = 6   # [zq, zs, zn, vq, vs, vn]
_EDGE = 2.0e-5  # m: the LP's margin to the ground and to the stroke limit


@dataclass
class BoundResult:
    actuator: str
    drop_height_m: float
    ms_scale: float
    passive_first_peak_mq_mps2: float
    bound_first_peak_mq_mps2: float | None
    reduction: float | None          # (bound - passive) / passive, < 0 is better
    force_N: list = field(default_factory=list)   # one per tick from t0_s
    t0_s: float = 0.0
    iterations: int = 0
    feasible: bool = False
    max_stroke_m: float | None = None
    after_window_peak_mq_mps2: float | None = None
    lp_first_peak_mq_mps2: float | None = None   # the LP's own prediction (exact discretisation)

    def as_dict(self) -> dict:
        return dict(self.__dict__)


def _model_rig(rig: Rig, actuator: str) -> Rig:
    """The plant the LP's force acts on: the nominal damper + an ideal force (active), or the
    base damper + the valve's force through the same ideal-force input (semi-active)."""
    if actuator == "active":
        return rig
    v = rig.valve
    return replace(rig, xi_compression=v.base_xi_compression, xi_extension=v.base_xi_extension,
                   active_force_max=1.0e12)


class _Valve:
    """The semi-active force range at v_rel, [0, Kc v^2] in the dissipative direction, and what
    the laws' valve does after the window: emulate the nominal damper, (c_nom - c_base) v, within
    that range."""

    def __init__(self, rig: Rig):
        v = rig.valve
        self.kc = v.K * (1.0 / v.area_min_m2 ** 2 - 1.0 / v.area_open_m2 ** 2)
        self.dc = rig.cs_compression - rig.cs(v.base_xi_compression)
        self.de = rig.cs_extension - rig.cs(v.base_xi_extension)

    def clip(self, f: float, v: float) -> float:
        fc = self.kc * v * v
        if v > 0.0:
            return min(max(f, 0.0), fc)
        if v < 0.0:
            return max(min(f, 0.0), -fc)
        return 0.0

    def emulate(self, v: float) -> float:
        return self.clip((self.dc if v > 0.0 else self.de) * v, v)

    def emulate_linear(self, v0: float) -> tuple[float, float]:
        """(dF/dv, F - dF/dv v) of `emulate` at v0: the nominal difference where the valve
        reaches it, else the closed valve's sgn kc v^2 linearised; 0 where the difference is
        negative (the valve cannot go below open)."""
        d = self.dc if v0 > 0.0 else self.de
        if d <= 0.0 or v0 == 0.0:
            return 0.0, 0.0
        if d * abs(v0) <= self.kc * v0 * v0:
            return d, 0.0
        sgn = 1.0 if v0 > 0.0 else -1.0
        return 2.0 * self.kc * abs(v0), -sgn * self.kc * v0 * v0


_SUB = 10   # the valve's re-simulation: control ticks per 1 ms tick (F = kappa v|v| each 0.1 ms)


def _simulate(pb: "_Problem", h: float, duration: float, inputs: dict, k_after: int):
    """RK4 drop on the model rig with an open-loop input per tick index: the active force held
    over the tick (as the laws' command); or the valve's coefficient kappa, its force
    kappa v|v| following v_rel every 0.1 ms (a held spool), and from tick k_after on the laws'
    after-window emulation of the nominal damper. Returns the DropResult with its traces on
    the 1 ms ticks."""
    dt, valve = pb.dt, pb.valve
    if valve is None:
        def control(t, reading, truth):
            return ActuatorCommand(0.0, inputs.get(int(round(t / dt)), 0.0), True)

        return run_drop(pb.rig, h, control=control, actuator="active", duration=duration,
                        rate_hz=1.0 / dt, sensors=SensorSuite(pb.rig, perfect=True))

    def control(t, reading, truth):
        k = int(t / dt + 1e-6)
        v = truth.v_rel
        if k >= k_after:
            f = valve.emulate(v)
        else:
            f = inputs.get(k, 0.0) * v * abs(v)
        return ActuatorCommand(0.0, f, True)

    res = run_drop(pb.rig, h, control=control, actuator="active", duration=duration,
                   rate_hz=_SUB / dt, substeps=1, sensors=SensorSuite(pb.rig, perfect=True))
    res.traces = {k: v[::_SUB] for k, v in res.traces.items()}
    return res


def _peaks(res, ti: float, f_q: float) -> tuple[float, float]:
    t, a = res.traces["t"], res.traces["acc_mq"]
    win, after = first_peak_window(t, ti, f_q)
    return float(np.max(np.abs(a[win]))), float(np.max(np.abs(a[after]))) if np.any(after) else 0.0


def _tick_systems(pb: "_Problem", X: np.ndarray, kappa0: dict):
    """Exact ZOH discretisation per tick k in [pb.ks, pb.K) of the dynamics linearised along
    the reference X: x+ = Ad x + Bd w + cd, the suspension force on ms Fs = ks_eff s + cv v_rel
    + f0 + (input). The input is the active force w (N), or on the valve its held coefficient
    kappa (F_v = kappa v|v|, 0 <= kappa <= Kc: the spool held over the tick), linearised at the
    reference's v0 and kappa0: F_v = kappa v0|v0| + 2 kappa0 |v0| (v - v0). A tick in which the
    reference's v_rel changes sign is two pieces, each with its damper direction, split where
    the reference crosses; the contact tick (semi-active) is free fall, then contact. Returns
    [(Ad, Bd, cd, (ks_eff, cv, f0) at the tick's start)]."""
    rig, valve, dt = pb.rig, pb.valve, pb.dt
    cache: dict = {}

    def law(s0, v0, k):
        c = rig.cs_compression if v0 > 0.0 else rig.cs_extension
        pg = rig.position_gain
        m0 = 1.0 + pg * s0
        if pg == 0.0 or m0 <= 0.0:
            ks_eff, cv, f0 = rig.ks, (c if m0 > 0.0 else 0.0), 0.0
        else:  # c v (1 + pg s) linearised at (s0, v0)
            ks_eff, cv, f0 = rig.ks + c * pg * v0, c * m0, -c * pg * v0 * s0
        gain = 1.0
        if valve is not None and k >= pb.kwin:
            dv, df = valve.emulate_linear(v0)
            cv, f0, gain = cv + dv, f0 + df, 0.0
        elif valve is not None:
            b = 2.0 * kappa0.get(k, 0.0) * abs(v0)
            cv, f0, gain = cv + b, f0 - b * v0, v0 * abs(v0)
        return ks_eff, cv, f0, gain

    def flow(key, tau, contact=True):
        hit = cache.get((key, tau, contact))
        if hit is None:
            hit = cache[(key, tau, contact)] = expm(_augmented(rig, *key, contact) * tau)
        return hit

    out = []
    for k in range(pb.ks, pb.K):
        s0, v0 = X[k, 2] - X[k, 1], X[k, 5] - X[k, 4]
        v1 = X[k + 1, 5] - X[k + 1, 4]
        if k < pb.k0:   # the contact tick: free fall to ti, then in contact
            tau = pb.ti - k * dt
            key = law(X[k + 1, 2] - X[k + 1, 1], 0.5 * v1, k)
            E = flow(key, dt - tau) @ flow(key, tau, contact=False)
        elif (v0 > 0.0) != (v1 > 0.0):
            key = law(s0, v0, k)
            tau = dt * v0 / (v0 - v1)   # the reference's crossing, linearly interpolated
            w = tau / dt
            key2 = law(s0 + w * (X[k + 1, 2] - X[k + 1, 1] - s0), v1, k)
            E = flow(key2, dt - tau) @ flow(key, tau)
        else:
            key = law(s0, v0, k)
            E = flow(key, dt)
        out.append((E[:6, :6], E[:6, 6], E[:6, 7], key))
    return out


def _augmented(rig: Rig, ks_eff: float, cv: float, f0: float, gain: float,
               contact: bool = True) -> np.ndarray:
    """d/dt [x, input, 1] of the dynamics with Fs = ks_eff s + cv v_rel + f0 + gain input (in
    free fall, contact False, the rig falls rigidly: no tyre, and no suspension force)."""
    g, mq, ms, mns = rig.g, rig.mq, rig.ms, rig.mns
    kq, cq, kp = rig.kq, rig.cq, rig.kp
    if not contact:
        ks_eff = cv = f0 = gain = kp = 0.0
    A = np.zeros((8, 8))
    A[0:3, 3:6] = np.eye(3)
    A[3, :] = [-kq / mq, kq / mq, 0, -cq / mq, cq / mq, 0, 0, -g]
    A[4, :] = [kq / ms, (-kq - ks_eff) / ms, ks_eff / ms, cq / ms, (-cq - cv) / ms, cv / ms,
               gain / ms, f0 / ms - g]
    A[5, :] = [0, ks_eff / mns, (-ks_eff - kp) / mns, 0, cv / mns, -cv / mns, -gain / mns,
               -f0 / mns - g]
    return A


@dataclass
class _Problem:
    """One scenario's LP data besides the reference trajectory."""
    rig: Rig            # the model rig (what the force acts on)
    k0: int             # first tick in contact
    ks: int             # the LP's first tick: k0, or on the valve the tick the contact is in
    kwin: int           # first tick after the control window
    K: int              # last tick
    dt: float
    ti: float           # impact time
    f_q: float
    lim: float          # stroke limit
    wlo: float          # active force range
    whi: float
    f_min: float        # the suspension's floor (active)
    valve: _Valve | None
    after_ratio: float | None   # after-window peak <= this x the first peak (None: free)


def _rows(pb: _Problem, X: np.ndarray, kappa0: dict, tight=(0.0, 0.0)):
    """The LP, condensed: the states are affine in the inputs, x_k = P_k + G_k w (exact per-tick
    discretisation), so the variables are the window's inputs w (forces, or the valve's
    coefficients) and the epigraph z. Returns (A, b, bounds, the first working set, the
    margin's coefficients) for `_solve`. tight: (stroke, ratio) taken off the stroke limit and
    the after-window ratio."""
    ks, K, nw = pb.ks, pb.K, pb.kwin - pb.ks
    sysk = _tick_systems(pb, X, kappa0)
    n_t = K - ks + 1
    P = np.empty((n_t, _NX))
    G = np.zeros((n_t, _NX, nw))
    P[0] = X[ks, :_NX]
    for j in range(n_t - 1):
        Ad, Bd, cd, _ = sysk[j]
        P[j + 1] = Ad @ P[j] + cd
        G[j + 1] = Ad @ G[j]
        if j < nw:
            G[j + 1, :, j] += Bd
    r = pb.rig
    acc = np.array([-r.kq / r.mq, r.kq / r.mq, 0.0, -r.cq / r.mq, r.cq / r.mq, 0.0])
    t = (ks + np.arange(n_t)) * pb.dt
    a_P, a_G = P @ acc - r.g, np.einsum("j,tjw->tw", acc, G)
    inwin, after = first_peak_window(t, pb.ti, pb.f_q)
    after &= pb.after_ratio is not None
    sel = inwin | after
    bz = np.where(inwin, 1.0, (pb.after_ratio or 0.0) - 1e-4 - tight[1])[sel]
    zero = np.zeros((n_t, 1))
    s_G, s_P = G[:, 2] - G[:, 1], P[:, 2] - P[:, 1]
    rows = [np.hstack([a_G[sel], -bz[:, None]]), np.hstack([-a_G[sel], -bz[:, None]]),
            np.hstack([s_G, zero]), np.hstack([G[:, 2], zero])]
    # |a_k| <= bz z; stroke <= lim; the tyre on the ground (zn <= 0) once in contact; the last
    # two with a hair of margin (_EDGE) from the second tick in contact on: an optimum that
    # touches them exactly would cross them by 1e-8 m in the re-simulation
    edge = np.where(t > pb.k0 * pb.dt + 1e-9, _EDGE, 0.0)
    ground = np.where(t >= pb.k0 * pb.dt - 1e-9, -edge - P[:, 2], 1.0)
    rhs = [-a_P[sel], a_P[sel], pb.lim - tight[0] - edge - s_P, ground]
    bounds = [(None, None)] * nw + [(0.0, None)]
    n_pass = 0
    if pb.valve is not None:
        bounds[:nw] = [(0.0, pb.valve.kc)] * nw   # the spool between open and closed
    else:
        bounds[:nw] = [(pb.wlo, pb.whi)] * nw
        # the suspension never pulls: ks s + c v + f0 + w >= f_min
        v_G, v_P = G[:nw, 5] - G[:nw, 4], P[:nw, 5] - P[:nw, 4]
        ke, cv, f0 = (np.array([sysk[j][3][i] for j in range(nw)]) for i in range(3))
        rows.append(np.hstack([-(np.eye(nw) + ke[:, None] * s_G[:nw] + cv[:, None] * v_G),
                               np.zeros((nw, 1))]))
        rhs.append(ke * s_P[:nw] + cv * v_P + f0 - pb.f_min)
        n_pass = nw
    n_acc = 2 * int(sel.sum())
    first = np.zeros(sum(len(x) for x in rhs), bool)
    first[:n_acc] = np.tile(inwin[sel], 2)
    # the margin mu (m) of the second LP: on the ground and the stroke rows, and (1 m/s^2 per
    # mm) on the after-window acceleration rows
    aft = np.where(inwin[sel], 0.0, 1.0e3)
    mu = np.concatenate([aft, aft, np.ones(2 * n_t), np.zeros(n_pass)])
    return np.vstack(rows), np.concatenate(rhs), bounds, first, mu


def _cutting_planes(A: np.ndarray, b: np.ndarray, c: np.ndarray, bounds, first: np.ndarray,
                    tol: float = 1e-7):
    """min c x s.t. A x <= b, by row generation: solve on a working set of rows (`first` to
    start), add every violated row and its neighbours in time (a binding tick moves), repeat
    until none is violated: the optimum of the full LP (few of its thousands of rows bind) in a
    fraction of its time. None if an LP fails."""
    active = first.copy()
    while True:
        res = linprog(c, A_ub=A[active], b_ub=b[active], bounds=bounds, method="highs")
        if res.status != 0:
            return None
        bad = (A @ res.x - b > tol * np.maximum(1.0, np.abs(b))) & ~active
        if not bad.any():
            return res.x, active
        active |= bad | np.roll(bad, 1) | np.roll(bad, -1) | np.roll(bad, 2) | np.roll(bad, -2)


def _solve(A, b, bounds, first, mu, mu_max: float = 5.0e-4):
    """The LP (min z), then, z held at its optimum, the same rows with the largest margin mu
    <= mu_max (m) to the ground, the stroke limit and the after-window peak: the optimum's
    forces are not unique after the first peak, and the robust ones survive the re-simulation
    (whose damper directions differ a little from the LP's). -> (w, z) or None."""
    n = A.shape[1]
    c = np.zeros(n)
    c[-1] = 1.0
    sol = _cutting_planes(A, b, c, bounds, first)
    if sol is None:
        return None
    x, active = sol
    z = float(x[-1])
    A2 = np.hstack([A, mu[:, None]])
    c2 = np.zeros(n + 1)
    c2[-1] = -1.0
    b2 = list(bounds[:-1]) + [(0.0, z * (1.0 + 1e-7) + 1e-9), (0.0, mu_max)]
    sol2 = _cutting_planes(A2, b, c2, b2, active)
    x = x if sol2 is None else sol2[0]
    return x[:n - 1], z


def _states(res) -> np.ndarray:
    tr = res.traces
    return np.column_stack([tr[k] for k in ("zq", "zms", "zmns", "vq", "vms", "vmns")])


def bound(rig: Rig, scenario: Scenario | float, actuator: str = "active", config=None,
          window_s: float | None = None, after_ratio: float | None = PEAK_RATIO,
          max_iter: int = 12, dt: float = 1.0e-3) -> BoundResult:
    """The bound on one scenario (a Scenario, or a drop height at nominal ms). window_s: the
    force's window from the first tick in contact (None: one period of mq + 40 ms);
    after_ratio: the after-window peak's limit relative to the first peak (None: not imposed,
    a bound for laws that do not keep the first peak the largest)."""
    if not isinstance(scenario, Scenario):
        scenario = Scenario(float(scenario), 1.0, 0, DEFAULT_AFTER_S)
    if actuator not in ("active", "semi-active"):
        raise ValueError(f"actuator: expected active or semi-active, got {actuator!r}")
    cfg = validate_config(config)
    plant = scenario.rig(rig)
    h = scenario.height_m
    dur = round(scenario.duration(plant) / dt) * dt   # whole ticks: the 0.1 ms runs align
    passive = run_drop(plant, h, actuator="passive", duration=dur, rate_hz=1.0 / dt,
                       sensors=SensorSuite(plant, perfect=True))
    fp0 = passive.metrics["first_peak_mq_mps2"]
    ti, vi = passive.metrics["impact_time_s"], passive.metrics["impact_speed_mps"]
    valve = _Valve(plant) if actuator == "semi-active" else None
    model = _model_rig(plant, actuator)
    fmax = cfg["active"]["force_max_N"]
    k0 = int(math.ceil(ti / dt - 1e-9))
    # the valve acts from the contact itself (a preset spool): its LP starts at the tick the
    # contact is in; the active force from the first tick in contact (the laws': after impact)
    ks = k0 - 1 if (valve is not None and k0 * dt > ti + 1e-12) else k0
    # the laws' window: one period from their impact detection (< 10 ms late) and the fade
    win = (1.0 / plant.f_q + (ti - k0 * dt) + 0.01 + HANDOVER_MAX_S if window_s is None
           else window_s)
    pb = _Problem(model, k0, ks, k0 + max(1, int(round(win / dt))),
                  len(passive.traces["t"]) - 1, dt, ti, plant.f_q,
                  plant.stroke_max - STROKE_MARGIN_M,
                  max(-fmax, -cfg["active"]["relief_fraction"] * plant.cs_compression * vi),
                  fmax, cfg["active"]["min_suspension_force_N"], valve, after_ratio)
    # the first reference: the passive damper; on the valve, the valve emulating the nominal
    # damper from the contact on (the laws' passive: a trajectory within the stroke)
    ref = passive if valve is None else _simulate(pb, h, dur, {}, pb.ks)
    return _iterate(pb, ref, BoundResult(actuator, h, scenario.ms_scale, fp0, None, None), h,
                    dur, max_iter)


def _iterate(pb: _Problem, ref, out: BoundResult, h: float, dur: float,
             max_iter: int) -> BoundResult:
    """The SLP loop: LP on the reference, re-simulate, next reference; a re-simulated iterate
    that misses a constraint (its damper directions differ from the LP's) is not kept; the best
    kept one is the result."""
    X = _states(ref)
    best, seen, trail = None, set(), []
    ref_pattern = tuple(bool(v) for v in (X[pb.k0:pb.K, 5] - X[pb.k0:pb.K, 4]) > 0.0)
    kappa0 = {}
    if pb.valve is not None:  # the reference's valve coefficient: emulating the nominal damper
        for k in range(pb.ks, pb.kwin):
            v = X[k, 5] - X[k, 4] if k >= pb.k0 else 0.5 * (X[pb.k0, 5] - X[pb.k0, 4])
            d = pb.valve.dc if v > 0.0 else pb.valve.de
            kappa0[k] = min(max(d, 0.0) / abs(v), pb.valve.kc) if abs(v) > 1e-6 else 0.0
    tight = [0.0, 0.0]
    for it in range(1, max_iter + 1):
        sol = _solve(*_rows(pb, X, kappa0, tuple(tight)))
        if sol is None:
            break
        w, z = sol
        inputs = {pb.ks + j: float(f) for j, f in enumerate(w)}
        kappa0 = inputs
        res = _simulate(pb, h, dur, inputs, pb.kwin)
        m = res.metrics
        peak, after = _peaks(res, pb.ti, pb.f_q)
        X = _states(res)
        out.iterations = it
        ok = (not m["bounce"] and not m["endstop_hit"] and m["max_stroke_m"] <= pb.lim
              and (pb.after_ratio is None or after <= pb.after_ratio * peak))
        # the re-simulation crosses the stroke limit or the after-window ratio where the LP's
        # directions were off (near the stroke's maximum): take that much off the LP's limit
        if m["max_stroke_m"] > pb.lim and tight[0] < 0.01:
            tight[0] += m["max_stroke_m"] - pb.lim + 2e-4
        if pb.after_ratio is not None and after > pb.after_ratio * peak and tight[1] < 0.05:
            tight[1] += after / peak - pb.after_ratio + 1e-4
        if ok and (best is None or peak < best[0]):
            applied = res.traces["force_cmd_N"]
            best = (peak, z, [float(applied[k]) for k in range(pb.ks, pb.kwin)], m, after)
        pattern = tuple(bool(v) for v in (X[pb.k0:pb.K, 5] - X[pb.k0:pb.K, 4]) > 0.0)
        if ok and pattern == ref_pattern and abs(peak - z) <= 1e-3 * z:
            break  # the LP, on its own solution's directions, predicts the plant: converged
        if pattern in seen and best is not None and it >= 4:
            break  # a cycle
        trail.append(best[0] if best is not None else math.inf)
        if len(trail) >= 3 and trail[-3] - trail[-1] <= 1e-4 * trail[-1]:
            break  # the directions still move late in the drop, the peak no longer does
        seen.add(pattern)
        ref_pattern = pattern
    if best is not None:
        peak, z, f, m, after = best
        out.bound_first_peak_mq_mps2, out.lp_first_peak_mq_mps2 = peak, z
        out.reduction = (peak - out.passive_first_peak_mq_mps2) / out.passive_first_peak_mq_mps2
        out.force_N, out.t0_s = f, pb.ks * pb.dt
        out.feasible, out.max_stroke_m = True, m["max_stroke_m"]
        out.after_window_peak_mq_mps2 = after
    return out


def _bound_task(task: tuple) -> BoundResult:
    rig, scenario, actuator, config = task
    return bound(rig, scenario, actuator, config)


def bound_scenarios(rig: Rig, scenarios, actuator: str, config=None, workers=None
                    ) -> list[BoundResult]:
    """The bound on each distinct (height, ms) of the scenarios (the sensor seed does not enter
    an open-loop sequence on the true state), mapped over `workers` (a map-like callable)."""
    uniq = list(dict.fromkeys(Scenario(s.height_m, s.ms_scale, 0, s.after_impact_s)
                              for s in scenarios))
    mapper = workers or (lambda f, it: list(map(f, it)))
    return list(mapper(_bound_task, [(rig, s, actuator, config) for s in uniq]))
