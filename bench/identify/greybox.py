"""Grey-box fit: the linear model's parameters by nonlinear least squares of the simulated sensor
channels against the measured ones, every log at once, with each log's valve commands replayed.

A candidate is simulated with `sim_plant.offline.run_drop` (the compiled fixed-step RK4 plant, at
the log's sample rate, from release at the log's drop height); the residuals are the five
channels (accelerometers as kinematic accelerations, force transducer, LVDT) from just before
the impact to the log's end, each divided by its noise level measured in the free fall (so the
fit weighs the channels by what they can tell, and the reduced chi-square is 1 when the model
explains the data to the noise). The unknowns are the logarithms of the parameters over their
start values (positive, and alike in scale); scipy's `least_squares` (Levenberg-Marquardt:
12 iterations on the benchmark where the bounded trust-region method took 15) finds the minimum;
standard errors and correlations come from its Jacobian there: cov = s^2 (J^T J)^-1, s^2 the
reduced chi-square (so a model that does not fit widens them rather than hiding it), mapped to
the parameters by dp = p d(ln p).
"""
from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares

from sim_plant.metrics import drop_metrics
from sim_plant.offline import run_drop
from sim_plant.rig import Rig

from .logdata import CHANNELS, DropLog, IdentifyError

SIM_CHANNEL = {"acc_mq": "acc_mq", "acc_ms": "acc_ms", "acc_mns": "acc_mns",
               "force": "damper_force", "stroke": "stroke"}
PRE_IMPACT_S = 0.01      # the fit window starts this long before the impact
CORRELATED = 0.95        # |correlation| above which a pair is named
SUBSTEPS = 10            # the replay's RK4 substeps a tick (run_drop's, the plant node's default):
#                          a command delay acts from one of them, so it is resolved to 1/10 tick


def _set_valve(rig: Rig, **kw) -> Rig:
    return dataclasses.replace(rig, valve=dataclasses.replace(rig.valve, **kw))


# key path -> (get(rig), set(rig, value)); the names are the rig file's keys
PARAMS = {
    "upper.f_q": (lambda r: r.f_q,
                  lambda r, v: dataclasses.replace(r, kq=r.mq * (2.0 * math.pi * v) ** 2)),
    "upper.kq": (lambda r: r.kq, lambda r, v: dataclasses.replace(r, kq=v)),
    "upper.xi": (lambda r: r.xi_q, lambda r, v: dataclasses.replace(r, xi_q=v)),
    "suspension.ks": (lambda r: r.ks, lambda r, v: dataclasses.replace(r, ks=v)),
    "suspension.xi_compression": (lambda r: r.xi_compression,
                                  lambda r, v: dataclasses.replace(r, xi_compression=v)),
    "suspension.xi_extension": (lambda r: r.xi_extension,
                                lambda r, v: dataclasses.replace(r, xi_extension=v)),
    "tire.kp": (lambda r: r.kp, lambda r, v: dataclasses.replace(r, kp=v)),
    "valve.base_xi_compression": (lambda r: r.valve.base_xi_compression,
                                  lambda r, v: _set_valve(r, base_xi_compression=v)),
    "valve.base_xi_extension": (lambda r: r.valve.base_xi_extension,
                                lambda r, v: _set_valve(r, base_xi_extension=v)),
}
# The damper rates in effect: the semi-active rig runs on the valve's base setting, the nominal
# rates (suspension.xi_*) act only without the valve (the active actuator's rig).
DAMPER_KEYS = {"semi-active": ("valve.base_xi_compression", "valve.base_xi_extension"),
               "active": ("suspension.xi_compression", "suspension.xi_extension")}


def default_free(logs: list[DropLog], upper_key: str = "upper.f_q") -> list[str]:
    names = [upper_key, "upper.xi", "suspension.ks"]
    for act in ("semi-active", "active"):
        if any(lg.actuator == act for lg in logs):
            names += list(DAMPER_KEYS[act])
    return names + ["tire.kp"]


def check_free(names: list[str], logs: list[DropLog]) -> None:
    """Refuse (one line) a parameter that is not in the model or that no given log exercises."""
    acts = {lg.actuator for lg in logs}
    if "upper.f_q" in names and "upper.kq" in names:
        raise IdentifyError("--free: upper.f_q and upper.kq are the same parameter: give one")
    for n in names:
        if n not in PARAMS:
            hint = " (masses are weighed, not fitted)" if n.startswith("masses") else ""
            raise IdentifyError(f"--free: {n}: not a fittable rig key{hint} (known: "
                                f"{', '.join(PARAMS)})")
        for act, keys in DAMPER_KEYS.items():
            if n in keys and act not in acts:
                rig = "the semi-active rig runs on" if act == "active" else "these logs tell"
                other = DAMPER_KEYS["semi-active" if act == "active" else "active"]
                raise IdentifyError(f"--free: {n}: no {act} log given, and only those run on "
                                    f"it ({rig} {', '.join(other)})")
    if len(set(names)) != len(names):
        raise IdentifyError("--free: a parameter is named twice")


def with_values(rig: Rig, values: dict) -> Rig:
    for k, v in values.items():
        rig = PARAMS[k][1](rig, float(v))
    return rig


def values_of(rig: Rig, names) -> dict:
    return {k: float(PARAMS[k][0](rig)) for k in names}


class _Replay:
    """The logged commands as run_drop's control: tick k gets the command in force after
    sample k (`step_values` lets run_drop keep its compiled tick loop)."""

    def __init__(self, commands: list, rate_hz: float):
        self.cmds, self.rate = commands, rate_hz
        self.k = 0

    def step_values(self, t, *values):
        k = self.k
        self.k += 1
        return self.cmds[k] if k < len(self.cmds) else self.cmds[-1]

    def __call__(self, t, reading, truth):
        return self.step_values(t)


def simulate(rig: Rig, log: DropLog, model: str = "linear", delay_s: float = 0.0) -> dict:
    """The model's sensor channels for this log's drop and commands (tared, like the log's);
    `delay_s`: each command acts that long after its sample (run_drop's command_delay_s)."""
    passive = not log.commanded
    res = run_drop(rig, log.drop_height, model=model,
                   control=None if passive else _Replay(log.commands, log.rate_hz),
                   rate_hz=log.rate_hz, duration=log.duration, actuator=log.actuator,
                   substeps=SUBSTEPS, command_delay_s=0.0 if passive else delay_s)
    return {k: res.traces[SIM_CHANNEL[k]] for k in CHANNELS}


@dataclass
class _Target:
    log: DropLog
    sel: np.ndarray          # samples in the fit window with every channel finite
    sigma: dict              # channel -> noise level (free fall)
    t_impact: float


def target(log: DropLog, t_impact: float) -> _Target:
    ch = log.channels
    ok = np.ones(log.n, bool)
    for k in CHANNELS:
        ok &= np.isfinite(ch[k])
    sel = ok & (log.t >= t_impact - PRE_IMPACT_S)
    free = ok & (log.t > 0.02) & (log.t < t_impact - 0.005)
    sigma = {}
    for k in CHANNELS:
        span = float(np.ptp(ch[k][sel]))
        s = float(np.std(ch[k][free])) if free.sum() > 10 else 0.0
        # floor: a perfect or coarse sensor still gets a finite weight
        sigma[k] = max(s, 1e-4 * span, 1e-12)
    return _Target(log, sel, sigma, t_impact)


@dataclass
class FitResult:
    names: list
    start: dict
    seed: dict
    values: dict
    stderr: dict
    correlation: np.ndarray
    correlated: list
    rig: Rig
    reduced_chi2: float
    nfev: int
    seconds: float
    status: str
    blind: list = field(default_factory=list)  # parameters the residuals do not depend on
    converged: bool = True
    fits: int = 1  # least-squares fits run for it (bench-identify's command delay search)


def fit(logs: list[DropLog], start: Rig, names: list[str], seed: dict, impacts: list[float],
        max_nfev: int = 60, delays: list[float] | None = None) -> FitResult:
    """Least squares of `names` (rig key paths) from `seed` over all logs; `delays`: each log's
    command delay (s; None: 0)."""
    delays = delays or [0.0] * len(logs)
    t0 = time.perf_counter()
    targets = [target(lg, ti) for lg, ti in zip(logs, impacts)]
    scale = np.array([seed[n] for n in names], float)
    if np.any(scale <= 0):
        raise IdentifyError(f"start values must be > 0: {dict(zip(names, scale.tolist()))}")
    n_fev = [0]

    def resid(u):
        rig = with_values(start, dict(zip(names, (np.exp(u) * scale).tolist())))
        n_fev[0] += 1
        out = []
        for tg, d in zip(targets, delays):
            sim = simulate(rig, tg.log, delay_s=d)
            for k in CHANNELS:
                out.append((sim[k][tg.sel] - tg.log.channels[k][tg.sel]) / tg.sigma[k])
        r = np.concatenate(out)
        return np.where(np.isfinite(r), r, 1e6)

    sol = least_squares(resid, np.zeros(len(names)), diff_step=1e-6, max_nfev=max_nfev,
                        method="lm")
    cov, corr, chi2 = covariance(sol.jac, sol.fun)
    se_u = np.sqrt(np.diag(cov))
    p = np.exp(sol.x) * scale
    values = dict(zip(names, p.tolist()))
    stderr = dict(zip(names, (se_u * p).tolist()))  # d p = p d(ln p)
    col = np.linalg.norm(sol.jac, axis=0)
    blind = [n for n, c in zip(names, col) if not c > 1e-9 * col.max()]
    for n in blind:  # the data do not depend on it: no value, no error bar
        stderr[n] = None
    pairs = [[names[i], names[j], float(corr[i, j])] for i in range(len(names))
             for j in range(i + 1, len(names)) if abs(corr[i, j]) > CORRELATED]
    rig = with_values(start, values)
    return FitResult(names, values_of(start, names), dict(seed), values, stderr, corr, pairs,
                     rig, chi2, n_fev[0], time.perf_counter() - t0, sol.message, blind=blind,
                     converged=sol.status > 0)


def covariance(jac: np.ndarray, fun: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """(cov, correlation, reduced chi-square) of a least-squares solution from its Jacobian and
    residuals: cov = s^2 (J^T J)^-1 (pseudo-inverse when singular), s^2 = |r|^2 / (m - n)."""
    m, n = jac.shape
    chi2 = float(np.dot(fun, fun) / max(1, m - n))
    jtj = jac.T @ jac
    try:
        cov = np.linalg.inv(jtj) * chi2
    except np.linalg.LinAlgError:
        cov = np.linalg.pinv(jtj) * chi2
    se = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    cov[np.diag_indices(n)] = se ** 2
    d = np.where(se > 0, se, 1.0)
    return cov, np.clip(cov / np.outer(d, d), -1.0, 1.0), chi2


def nrmse(meas: dict, sim: dict, sel: np.ndarray) -> dict:
    """RMS of (simulated - measured) over the window, over the measured channel's range."""
    out = {}
    for k in CHANNELS:
        m, s = meas[k][sel], sim[k][sel]
        span = float(np.ptp(m))
        out[k] = float(np.sqrt(np.mean((s - m) ** 2)) / span) if span > 0 else None
    return out


def first_peak(t: np.ndarray, acc_mq: np.ndarray, stroke: np.ndarray, t_impact: float,
               f_q: float, h: float) -> float | None:
    """The metric (sim_plant.metrics) on tared traces, the impact given."""
    ok = np.isfinite(acc_mq) & np.isfinite(stroke)
    m = drop_metrics(t[ok], acc_mq[ok], stroke[ok], t[ok] >= t_impact, f_q=f_q, h=h,
                     impact_time=t_impact)
    return m.get("first_peak_mq_mps2")
