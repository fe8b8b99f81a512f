"""The identification as a lab runs it: read the logs, the model-free estimates of each, seed the
grey-box fit from them, fit all logs together, then validate (start and fitted rig simulated
against every log: NRMSE per channel, the first peak of mq measured vs predicted)."""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from sim_plant.offline import delay_substep
from sim_plant.rig import Rig

from . import greybox
from .logdata import CHANNELS, DropLog, load_drop_log
from .modal import model_free

CHI2_MISMATCH = 4.0  # reduced chi-square above this: the model does not explain the data
MAX_DELAY_STEPS = 9  # the real-time logs' command delay is looked for up to 9/10 of a tick


@dataclass
class Identification:
    logs: list
    start: Rig
    model_free: dict            # log path -> estimates
    fit: greybox.FitResult
    validation: list            # per log: nrmse start / fitted, first peaks
    nrmse_start: dict
    nrmse: dict
    first_peak_error: float | None
    warnings: list = field(default_factory=list)
    sims: dict = field(default_factory=dict)  # "start" / "fitted" -> [channels per log]
    # sample -> command acting, per log (s), and how it was had: "log" (a lockstep log's own
    # plant setting), "given" (--command-delay), "fitted" (the real-time logs' best), "none" (a
    # log without valve commands); the fitted one's trials: [(delay s, reduced chi-square)]
    delays: list = field(default_factory=list)
    delay_source: list = field(default_factory=list)
    delay_trials: list = field(default_factory=list)


def read_logs(paths: list[str]) -> list[DropLog]:
    """The logs, each refused (IdentifyError, one line) if it faulted or cannot serve."""
    return [load_drop_log(p) for p in paths]


def seed_values(names: list[str], start: Rig, mfs: list[dict], logs: list[DropLog]) -> dict:
    """Start values: the model-free estimates where they measure the parameter, else the start
    rig's values."""
    seed = greybox.values_of(start, names)
    base = [m["upper_on_base"] for m in mfs]
    f_q = float(np.mean([b["f_q_hz"] for b in base]))
    if "upper.f_q" in seed:
        seed["upper.f_q"] = f_q
    if "upper.kq" in seed:
        seed["upper.kq"] = start.mq * (2.0 * math.pi * f_q) ** 2
    if "upper.xi" in seed:
        seed["upper.xi"] = max(1e-3, float(np.mean([b["xi"] for b in base])))
    ks = [m["static"]["ks_static_N_per_m"] for m in mfs
          if m["static"]["settled"] and m["static"]["ks_static_N_per_m"]]
    if "suspension.ks" in seed and ks:
        seed["suspension.ks"] = float(np.mean(ks))
    ks_seed = seed.get("suspension.ks", start.ks)
    for act, keys in greybox.DAMPER_KEYS.items():
        for key, phase in zip(keys, ("compression", "extension")):
            cs = [m["damper"][f"c_{phase}_Ns_per_m"] for m, lg in zip(mfs, logs)
                  if lg.actuator == act and m["damper"][f"{phase}_samples"] >= 10]
            if key in seed and cs and np.mean(cs) > 0:
                seed[key] = float(np.mean(cs)) / (2.0 * math.sqrt(ks_seed * start.ms))
    return seed


def identify(paths: list[str], start: Rig, names: list[str] | None = None,
             upper_key: str = "upper.f_q", command_delay_s: float | None = None
             ) -> Identification:
    """`command_delay_s`: the real-time logs' sample -> command acting (None: fitted, the best
    of the replay's substeps); a lockstep log has its own."""
    logs = read_logs(paths)
    names = names or greybox.default_free(logs, upper_key)
    greybox.check_free(names, logs)
    mfs = [model_free(lg, start) for lg in logs]
    warnings = []
    for lg, m in zip(logs, mfs):
        dt = m["impact"]["time_error_s"]
        if abs(dt) > 2.0 / lg.rate_hz:
            warnings.append(f"{lg.path}: impact {dt * 1e3:+.1f} ms off the free fall from "
                            f"{lg.drop_height:g} m: release timing or drop height off, the "
                            "model's impact does not line up with the log's")
        if lg.truncated:
            warnings.append(f"{lg.path}: the file is cut (no footer, a crash?): fitted on its "
                            f"{lg.duration:.3f} s after release")
    impacts = [m["impact"]["time_s"] for m in mfs]
    seed = seed_values(names, start, mfs, logs)
    res, delays, source, trials = _fit_delays(logs, start, names, seed, impacts, command_delay_s,
                                              warnings)
    idn = Identification(logs, start, {lg.path: m for lg, m in zip(logs, mfs)}, res, [], {}, {},
                         None, warnings, delays=delays, delay_source=source, delay_trials=trials)
    _validate(idn, impacts)
    if res.reduced_chi2 > CHI2_MISMATCH:
        models = sorted({lg.plant_model for lg in logs if lg.plant_model})
        why = f" (the logs' plant: {', '.join(models)} model)" if models and models != [
            "linear"] else ""
        warnings.append(f"the linear model does not explain these logs to the sensor noise "
                        f"(reduced chi-square {res.reduced_chi2:.3g}){why}: the values are its "
                        "best linear equivalent, and their standard errors are scaled up by "
                        "the misfit")
    if not res.converged:
        warnings.append(f"the fit stopped before converging ({res.status}): the values are "
                        "where it stopped")
    for n in res.blind:
        warnings.append(f"{n}: these logs do not depend on it (not identifiable): left at its "
                        "start value, no standard error")
    for a, b, r in res.correlated:
        warnings.append(f"{a} and {b} cannot be told apart by these logs (correlation "
                        f"{r:+.3f}): fix one (--free) or add drops that separate them")
    return idn


def _fit_delays(logs, start, names, seed, impacts, given, warnings):
    """The fit, with each log's command delay: a lockstep log's own; for the real-time logs
    with commands `given` (on the replay's grid: a tenth of a tick), else the delay on that
    grid, common to them, whose fit has the lowest reduced chi-square, tried upwards from 0
    until it rises; a log without commands has none. -> (fit, delays, sources, trials), the
    fit's nfev and seconds those of all the fits run."""
    rate = max(lg.rate_hz for lg in logs)  # (its tenth of a tick: the finest grid)
    step = 1.0 / (rate * greybox.SUBSTEPS)
    if given is not None:
        if given >= 1.0 / rate:
            raise greybox.IdentifyError(f"--command-delay {given:g} s: not under the logs' "
                                        f"sample period ({1e3 / rate:g} ms)")
        given = round(delay_substep(given, rate, greybox.SUBSTEPS) * step, 9)  # as applied
    own = [lg.command_delay_s if lg.command_delay_s is not None
           else 0.0 if not lg.commanded else None for lg in logs]
    source = ["log" if lg.command_delay_s is not None else "none" if d is not None else
              "given" if given is not None else "fitted" for lg, d in zip(logs, own)]
    if given is not None and "given" not in source:
        warnings.append("--command-delay: no real-time log with valve commands among these: "
                        "not used (a lockstep log has its own)")
    fits = []

    def run(d):
        delays = [o if o is not None else d for o in own]
        fits.append(greybox.fit(logs, start, names, seed, impacts, delays=delays))
        return fits[-1], delays
    trials = []
    if given is not None or "fitted" not in source:
        res, delays = run(0.0 if given is None else given)
    else:
        best = None
        for j in range(MAX_DELAY_STEPS + 1):
            res, delays = run(round(j * step, 9))
            trials.append((delays[source.index("fitted")], res.reduced_chi2))
            if best is not None and res.reduced_chi2 >= best[0].reduced_chi2:
                break
            best = (res, delays)
        else:
            warnings.append(f"the command delay is at the end of its search "
                            f"({trials[-1][0] * 1e3:g} ms), its reduced chi-square still "
                            "falling: the real-time logs' delay may be longer (--command-delay "
                            "fixes one)")
        res, delays = best
    res.nfev, res.seconds = sum(f.nfev for f in fits), sum(f.seconds for f in fits)
    res.fits = len(fits)
    return res, delays, source, trials


def _validate(idn: Identification, impacts: list[float]) -> None:
    """Start and fitted rig against every log; pooled NRMSE per channel (the range of each
    channel over all logs); the first peak of mq, measured vs predicted by the fitted rig."""
    f_q = idn.fit.rig.f_q
    pooled = {"start": {k: [] for k in CHANNELS}, "fitted": {k: [] for k in CHANNELS}}
    meas_all = {k: [] for k in CHANNELS}
    worst = None
    for lg, ti, delay in zip(idn.logs, impacts, idn.delays):
        sel = greybox.target(lg, ti).sel
        row = {"log": lg.path, "actuator": lg.actuator, "controller": lg.controller}
        for label, rig in (("start", idn.start), ("fitted", idn.fit.rig)):
            sim = greybox.simulate(rig, lg, delay_s=delay)
            idn.sims.setdefault(label, []).append(sim)
            row[f"nrmse_{label}"] = greybox.nrmse(lg.channels, sim, sel)
            for k in CHANNELS:
                pooled[label][k].append(sim[k][sel] - lg.channels[k][sel])
            if label == "fitted":
                pred = greybox.first_peak(lg.t, sim["acc_mq"], sim["stroke"], ti, f_q,
                                          lg.drop_height)
        for k in CHANNELS:
            meas_all[k].append(lg.channels[k][sel])
        meas = greybox.first_peak(lg.t, lg.channels["acc_mq"], lg.channels["stroke"], ti, f_q,
                                  lg.drop_height)
        err = (pred / meas - 1.0) if meas and pred is not None else None
        row.update(first_peak_measured_mps2=meas, first_peak_predicted_mps2=pred,
                   first_peak_error=err)
        if err is not None and (worst is None or abs(err) > abs(worst)):
            worst = err
        idn.validation.append(row)
    for label, out in (("start", idn.nrmse_start), ("fitted", idn.nrmse)):
        for k in CHANNELS:
            r = np.concatenate(pooled[label][k])
            span = float(np.ptp(np.concatenate(meas_all[k])))
            out[k] = float(np.sqrt(np.mean(r * r)) / span) if span > 0 else None
    idn.first_peak_error = worst
