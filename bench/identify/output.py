"""What bench-identify hands over: the fitted rig file (the start rig's text with the fitted
values, a header naming the logs, the date and the residuals; `sim_plant.rig.load_rig` reads it
as any rig) and the JSON report."""
from __future__ import annotations

import dataclasses
import math
import os
import time
from pathlib import Path

import yaml

from sim_plant.rig import Rig, default_rig_path

from . import greybox
from .procedure import Identification


def _start_doc(start: Rig) -> dict:
    path = Path(start.source) if start.source else default_rig_path()
    doc = yaml.safe_load(path.read_text())
    return doc if isinstance(doc, dict) else {}


def upper_key(start: Rig) -> str:
    """`upper.kq` if the start rig file gives kq, else `upper.f_q`."""
    up = _start_doc(start).get("upper")
    return "upper.kq" if isinstance(up, dict) and "kq" in up else "upper.f_q"


def pm(v: float, se: float | None, min_digits: int = 4) -> str:
    """`v +/- se`, se to 2 significant digits and v to the same decimal place (at least
    `min_digits` decimals: a tiny se is not printed as 0.0000)."""
    if se is None or not math.isfinite(se) or se <= 0.0:
        return f"{v:.{min_digits}g} +/- n/a"
    d = 1 - math.floor(math.log10(se))  # the decimal of se's second significant digit
    if d < 0:  # (an se of 100 or more: v and se to its tens, hundreds...)
        return f"{round(v, d):.0f} +/- {round(se, d):.0f}"
    return f"{v:.{d}f} +/- {se:.{d}f}"


def _sig(v: float) -> float:
    return float(f"{v:.6g}")


def rig_yaml(idn: Identification) -> str:
    start = idn.start
    doc = _start_doc(start)
    vals = idn.fit.values
    for key, v in vals.items():
        sec, name = key.split(".")
        if sec == "valve" and not isinstance(doc.get("valve"), dict):
            # a section given is validated in full: write all of it
            doc["valve"] = {f.name: getattr(start.valve, f.name)
                            for f in dataclasses.fields(start.valve)}
        section = doc.setdefault(sec, {})
        if sec == "upper" and name in ("kq", "f_q"):  # exactly one of kq / f_q
            section.pop("kq" if name == "f_q" else "f_q", None)
        section[name] = _sig(v)
    nl = doc.get("nonlinear")
    if isinstance(nl, dict) and start.nonlinear_dir:
        local = Path(start.nonlinear_dir) / str(nl.get("tire_table", ""))
        if local.is_file():  # a table next to the start rig: keep pointing at it
            nl["tire_table"] = str(local.resolve())
    doc["name"] = f"{doc.get('name', start.name)}-fitted"
    return header(idn) + yaml.safe_dump(doc, sort_keys=False, default_flow_style=None)


def header(idn: Identification) -> str:
    f = idn.fit
    lines = [f"Fitted by bench-identify, {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, "
             f"from the start rig {idn.start.source or idn.start.name}",
             "logs: " + ", ".join(os.path.abspath(lg.path) for lg in idn.logs),
             "fitted: " + ", ".join(f"{k} = {pm(v, f.stderr[k], 6)}"
                                    for k, v in f.values.items()),
             delay_text(idn),
             f"reduced chi-square {f.reduced_chi2:.3g}; NRMSE start -> fitted: "
             + ", ".join(f"{k} {idn.nrmse_start[k]:.4f} -> {idn.nrmse[k]:.4f}"
                         for k in idn.nrmse if idn.nrmse[k] is not None)]
    if idn.first_peak_error is not None:
        lines.append(f"first peak of mq, fitted vs measured: {100 * idn.first_peak_error:+.2f} % "
                     "(worst log)")
    lines += [f"warning: {w}" for w in idn.warnings]
    lines.append("Everything not fitted (masses, valve, sensors, ...) is the start rig's.")
    return "".join(f"# {ln}\n" for ln in lines)


def delay_text(idn: Identification) -> str:
    """The command delays the replay used, in one line (a delay acts from a substep: it is
    resolved to a tenth of a tick, 0.1 ms at 1 kHz)."""
    parts = []
    grid = f"{1e3 / (min(lg.rate_hz for lg in idn.logs) * greybox.SUBSTEPS):g} ms"
    fitted = [d for d, src in zip(idn.delays, idn.delay_source) if src == "fitted"]
    if fitted:
        parts.append(f"{fitted[0] * 1e3:.3g} ms for the real-time logs, fitted on a {grid} grid "
                     "(reduced chi-square " + ", ".join(f"{c:.3g} at {d * 1e3:.3g}"
                                                         for d, c in idn.delay_trials) + " ms)")
    given = [d for d, src in zip(idn.delays, idn.delay_source) if src == "given"]
    if given:
        parts.append(f"{given[0] * 1e3:.3g} ms for the real-time logs (--command-delay, on the "
                     f"replay's {grid} grid)")
    own = sorted({d for d, src in zip(idn.delays, idn.delay_source) if src == "log"})
    if own:
        parts.append("the lockstep logs' own (" + ", ".join(f"{d * 1e3:.3g}" for d in own)
                     + " ms)")
    if "none" in idn.delay_source:
        parts.append("none for the logs without commands")
    return "command delay (sample -> its command acting): " + "; ".join(parts)


def report(idn: Identification) -> dict:
    f = idn.fit
    return {
        "parameters": dict(f.values),
        "stderr": dict(f.stderr),
        "correlated": [{"parameters": [a, b], "correlation": r} for a, b, r in f.correlated],
        "model_free": idn.model_free,
        "fit": {"nrmse": dict(idn.nrmse), "first_peak_error": idn.first_peak_error,
                "nrmse_start": dict(idn.nrmse_start), "reduced_chi2": f.reduced_chi2,
                "start": dict(f.start), "seed": dict(f.seed), "evaluations": f.nfev, "fits": f.fits,
                "seconds": f.seconds, "termination": f.status, "logs": idn.validation,
                "warnings": list(idn.warnings),
                "command_delays": [{"log": lg.path, "delay_s": d, "source": src} for lg, d, src
                                   in zip(idn.logs, idn.delays, idn.delay_source)],
                "command_delay_trials": [{"delay_s": d, "reduced_chi2": c}
                                         for d, c in idn.delay_trials]},
    }
