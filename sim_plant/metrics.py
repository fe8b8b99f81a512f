"""Drop metrics: the one implementation every tool uses (bench-sim, bench-run, replay, report).

Inputs are traces on a common time base; what a source cannot provide is passed as None and the
metrics that need it come out None (e.g. energy from CAN frames).
"""
from __future__ import annotations

import math

import numpy as np

METRIC_KEYS = ("drop_height_m", "impact_time_s", "impact_speed_mps", "first_peak_mq_mps2",
               "peak_suspension_force_N", "peak_damper_force_N", "max_stroke_m", "bounce",
               "double_bump_s", "energy_residual_J", "endstop_hit")


def first_peak_end(impact_time: float, f_q: float) -> float:
    """The first peak's window is one upper period from the impact: [ti, ti + 1/f_q]."""
    return impact_time + 1.0 / f_q


def ends_in_first_peak(t, impact_time: float | None, f_q: float) -> bool:
    """Samples `t` (a uniform grid) that stop inside the first peak's window: their maximum so
    far is not the first peak (9.8 m/s^2 of free fall for a drop cut just after its impact)."""
    if impact_time is None or len(t) == 0:
        return False
    step = float(t[-1] - t[-2]) if len(t) > 1 else 0.0
    return float(t[-1]) + step < first_peak_end(impact_time, f_q)


def first_peak_window(t, impact_time: float, f_q: float) -> tuple[np.ndarray, np.ndarray]:
    """The first peak's window and what follows it, as masks over `t`."""
    t = np.asarray(t, float)
    end = first_peak_end(impact_time, f_q)
    return (t >= impact_time) & (t <= end), t > end


def _impact_index(contact: np.ndarray) -> int | None:
    idx = np.flatnonzero(contact)
    return int(idx[0]) if idx.size else None


def _impact_time_from_force(t: np.ndarray, f: np.ndarray, i: int) -> float:
    """Contact starts between samples i-1 and i: extrapolate the force's rise back to 0."""
    if i == 0:
        return float(t[0])
    if i + 1 < len(f) and f[i + 1] > f[i]:
        tc = t[i] - f[i] * (t[i + 1] - t[i]) / (f[i + 1] - f[i])
        return float(min(max(tc, t[i - 1]), t[i]))
    return float(t[i - 1] + 0.5 * (t[i] - t[i - 1]))


def double_bump_duration(t: np.ndarray, force: np.ndarray, t_impact: float) -> float | None:
    """Duration of the impact pulse on the suspension force, from impact to the instant the force
    falls for good below half its maximum (after the last bump above half maximum).

    "For good": the force then stays below half maximum until the end of the trace or until it has
    been below for a pulse length again; the passive rig settles well below that level.
    """
    t, force = np.asarray(t, float), np.asarray(force, float)
    sel = t >= t_impact
    if not np.any(sel):
        return None
    ts, fs = t[sel], force[sel]
    fmax = float(fs.max())
    if fmax <= 0.0:
        return None
    above = fs >= 0.5 * fmax
    ipk = int(np.argmax(fs))
    # Walk forward from the maximum through every stretch above half maximum that starts before
    # the force has stayed below for as long as the pulse took so far.
    i = ipk
    n = len(fs)
    end = None
    while i < n:
        j = i
        while j < n and above[j]:
            j += 1
        if j >= n:
            return None  # still in the pulse at the end of the trace
        end = j
        gap_limit = ts[j] + (ts[j] - ts[0])
        k = j
        while k < n and not above[k] and ts[k] <= gap_limit:
            k += 1
        if k < n and above[k] and ts[k] <= gap_limit:
            i = k
            continue
        break
    j = end
    # Interpolate the half-maximum crossing between samples j-1 and j.
    f0, f1 = fs[j - 1], fs[j]
    w = (f0 - 0.5 * fmax) / (f0 - f1) if f0 != f1 else 0.0
    return float(ts[j - 1] + w * (ts[j] - ts[j - 1]) - t_impact)


def _peak_after(t: np.ndarray, trace, ti: float, what: str) -> tuple[np.ndarray, float | None]:
    """(the trace as an array, its maximum from the impact on, or None)."""
    f = np.asarray(trace, dtype=float)
    if f.shape != t.shape:
        raise ValueError(f"drop_metrics: {what} trace must match t")
    after = t >= ti
    return f, float(f[after].max()) if np.any(after) else None


def drop_metrics(t, acc_mq_kinematic, stroke, contact_or_tyre_force=None, *, f_q: float,
                 h: float, suspension_force=None, damper_force=None,
                 impact_time: float | None = None,
                 impact_speed: float | None = None, energy_residual_J: float | None = None,
                 endstop_hit: bool | None = None, bounced: bool | None = None) -> dict:
    """Metrics of one drop.

    t: sample times (s, t = 0 at release); acc_mq_kinematic: d2Zq/dt2 (m/s^2, no +g);
    stroke (m); contact_or_tyre_force: tyre force (N) or contact booleans; without it the impact
    is where the stroke first becomes positive (the rig's own detector) and bounce is None.
    impact_time / impact_speed: exact values when the source knows them (the plant does).
    suspension_force: total force on ms (spring + damper + end stop, N) for its peak and the
    double bump; damper_force: the damper's (what the rig's force transducer measures) for its
    peak. A source with only the transducer (bench-run's frames) gives the second alone: two
    names for two forces, so that bench-run and bench-sim never differ under one name.
    """
    t = np.asarray(t, dtype=float)
    a = np.asarray(acc_mq_kinematic, dtype=float)
    s = np.asarray(stroke, dtype=float)
    if t.ndim != 1 or a.shape != t.shape or s.shape != t.shape:
        raise ValueError("drop_metrics: t, acc_mq and stroke must be 1-D traces of equal length")
    out = {k: None for k in METRIC_KEYS}
    out["drop_height_m"] = float(h)
    out["max_stroke_m"] = float(s.max()) if s.size else None
    if endstop_hit is not None:
        out["endstop_hit"] = bool(endstop_hit)
    elif s.size:
        out["endstop_hit"] = None
    out["energy_residual_J"] = None if energy_residual_J is None else float(energy_residual_J)

    tyre = None
    if contact_or_tyre_force is not None:
        c = np.asarray(contact_or_tyre_force)
        if c.shape != t.shape:
            raise ValueError("drop_metrics: contact/tyre force trace must match t")
        if c.dtype == bool:
            contact = c
        else:
            tyre = c.astype(float)
            contact = tyre > 0.0
    else:
        contact = s > 0.0
    i = _impact_index(contact)
    if i is None:
        return out
    if impact_time is not None:
        ti = float(impact_time)
    elif tyre is not None:
        ti = _impact_time_from_force(t, tyre, i)
    else:
        ti = float(t[i])
    out["impact_time_s"] = ti
    out["impact_speed_mps"] = None if impact_speed is None else float(impact_speed)

    win = first_peak_window(t, ti, f_q)[0]
    if np.any(win):
        out["first_peak_mq_mps2"] = float(np.max(np.abs(a[win])))
    if contact_or_tyre_force is not None:
        lost = ~contact[i:]
        out["bounce"] = bool(bounced) if bounced is not None else bool(np.any(lost))
    elif bounced is not None:
        out["bounce"] = bool(bounced)
    if damper_force is not None:
        out["peak_damper_force_N"] = _peak_after(t, damper_force, ti, "damper force")[1]
    if suspension_force is not None:
        fs, out["peak_suspension_force_N"] = _peak_after(t, suspension_force, ti,
                                                         "suspension force")
        db = double_bump_duration(t, fs, ti)
        out["double_bump_s"] = None if db is None or not math.isfinite(db) else db
    return out
