"""Model-free estimates from one drop's sensor data (no simulation): impact time and speed against
free fall, the upper mode's frequency and damping ratio from the ringing of mq (logarithmic
decrement and a damped-sinusoid fit with standard errors), the static stroke after the drop, and
the damper's rates from the force transducer against the stroke rate.

They are what a lab reads off the traces by hand; `greybox` starts its fit from them.
"""
from __future__ import annotations

import math

import numpy as np
from scipy.optimize import curve_fit
from scipy.signal import cont2discrete, find_peaks, lfilter, savgol_filter

from ..run.metrics import contact
from .logdata import DropLog, IdentifyError

RING_DELAY_S = 0.15   # the ringing is read from this long after impact (the impact pulse is over)
MIN_RING_CYCLES = 3.0  # fewer decaying cycles than this after the delay: no estimate
SETTLE_TAIL_S = 0.2   # the static stroke is the mean over the log's last 0.2 s


def impact(t: np.ndarray, acc_mns: np.ndarray, g: float, h: float, where: str = "") -> dict:
    """First tyre contact and the speed then (bench.run.metrics.contact: what bench-run reports
    too), against free fall. Raises IdentifyError when the log shows no impact."""
    c = contact(t, acc_mns, g)
    if c is None:
        raise IdentifyError(f"{where}: no impact: the unsprung mass's accelerometer never leaves "
                            f"free fall in the log's {t[-1]:.3f} s after release")
    i, ti, v = c
    t_ff, v_ff = math.sqrt(2.0 * h / g), math.sqrt(2.0 * g * h)
    return {"time_s": ti, "speed_mps": v, "index": i,
            "free_fall_time_s": t_ff, "free_fall_speed_mps": v_ff,
            "time_error_s": ti - t_ff, "speed_error_pct": 100.0 * (v / v_ff - 1.0)}


def _damped(t, amp, zeta, f, phi, c0, c1):
    w = 2.0 * math.pi * f
    return amp * np.exp(-zeta * w * t) * np.cos(w * math.sqrt(max(1.0 - zeta * zeta, 1e-12)) * t
                                                + phi) + c0 + c1 * t


def ringing(t: np.ndarray, acc_mq: np.ndarray, t_impact: float, where: str = "",
            f_guess: float | None = None) -> dict:
    """The upper mode's frequency and damping ratio from mq's acceleration after the impact
    pulse: a damped-sinusoid fit (offset and drift free; curve_fit, standard errors from its
    covariance) and the logarithmic decrement over the successive peaks. The frequency is that
    of the mode as it rings on the moving ms (not the fixed-base f_q)."""
    sel = (t >= t_impact + RING_DELAY_S) & np.isfinite(acc_mq)
    tt, y = t[sel] - (t_impact + RING_DELAY_S), acc_mq[sel]
    if tt.size < 20:
        raise IdentifyError(f"{where}: cut before the ringing: the log ends "
                            f"{t[-1] - t_impact:.3f} s after the impact, the ringing of mq is read "
                            f"from {RING_DELAY_S:g} s after it")
    y0 = y - y.mean()
    if f_guess is None:  # the spectrum's peak above the body mode
        spec = np.abs(np.fft.rfft(y0 * np.hanning(y0.size), n=8 * y0.size))
        fr = np.fft.rfftfreq(8 * y0.size, tt[1] - tt[0])
        band = fr > 3.0
        f_guess = float(fr[band][np.argmax(spec[band])])
    if tt[-1] * f_guess < MIN_RING_CYCLES:
        raise IdentifyError(f"{where}: cut before the ringing: {tt[-1] * f_guess:.1f} cycles of "
                            f"mq's ringing logged, {MIN_RING_CYCLES:g} needed")
    p0 = [np.max(np.abs(y0[: max(3, int(0.5 / f_guess / (tt[1] - tt[0])))])), 0.05, f_guess,
          0.0, y.mean(), 0.0]
    best = None
    for phi in (0.0, math.pi / 2, math.pi, -math.pi / 2):  # the phase: a few starts
        p0[3] = phi
        try:
            p, cov = curve_fit(_damped, tt, y, p0=p0, maxfev=4000,
                               bounds=([0.0, 0.0, 0.5 * f_guess, -10.0, -np.inf, -np.inf],
                                       [np.inf, 0.9, 2.0 * f_guess, 10.0, np.inf, np.inf]))
        except (RuntimeError, ValueError):
            continue
        r = float(np.sum((_damped(tt, *p) - y) ** 2))
        if best is None or r < best[0]:
            best = (r, p, cov)
    if best is None:
        raise IdentifyError(f"{where}: mq's ringing after the impact does not fit a damped "
                            "sinusoid")
    _, p, cov = best
    se = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    out = {"frequency_hz": float(p[2]), "frequency_se_hz": float(se[2]),
           "damping_ratio": float(p[1]), "damping_ratio_se": float(se[1]),
           "amplitude_mps2": float(p[0]), "window_s": [float(t_impact + RING_DELAY_S),
                                                       float(t[sel][-1])]}
    out.update(log_decrement(tt, y - p[4] - p[5] * tt, float(p[2])))
    return out


def upper_on_base(t: np.ndarray, acc_mq: np.ndarray, acc_ms: np.ndarray, t_impact: float,
                  f_guess: float, g: float, where: str = "") -> dict:
    """The upper system alone (fixed-base f_q and damping ratio) from the accelerometer pair: mq
    is a one-degree-of-freedom oscillator driven by the motion of ms, so its specific force
    (kinematic acceleration + g, what the accelerometer reads) is ms's through H(s) =
    (2 xi w s + w^2) / (s^2 + 2 xi w s + w^2), from rest (0 in free fall: the relative motion
    starts at rest). curve_fit of (f_q, xi) with the measured acc_ms as the
    input; whatever the suspension, tyre or valve do, they act through acc_ms."""
    ok = np.isfinite(acc_mq) & np.isfinite(acc_ms)
    u = np.interp(t, t[ok], acc_ms[ok]) + g
    u[t <= 0.0] = 0.0  # (the sample at release is the hanging rig's; the fall starts from rest)
    sel = ok & (t >= t_impact)
    y_meas = acc_mq[sel] + g

    dt = float(t[1] - t[0])

    def model(_, f, xi):
        # exact for an input linear between samples (first-order hold): lsim's answer, as a
        # recursive filter
        w = 2.0 * math.pi * f
        num, den, _ = cont2discrete(([2.0 * xi * w, w * w], [1.0, 2.0 * xi * w, w * w]), dt,
                                    method="foh")
        return lfilter(np.ravel(num), den, u)[sel]

    try:
        p, cov = curve_fit(model, t[sel], y_meas, p0=[f_guess, 0.05],
                           bounds=([0.3 * f_guess, 0.0], [3.0 * f_guess, 0.9]))
    except (RuntimeError, ValueError) as e:
        raise IdentifyError(f"{where}: the upper system does not fit mq's response to ms: "
                            f"{e}") from None
    se = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    return {"f_q_hz": float(p[0]), "f_q_se_hz": float(se[0]), "xi": float(p[1]),
            "xi_se": float(se[1])}


def log_decrement(t: np.ndarray, y: np.ndarray, f: float) -> dict:
    """delta = ln(x_0 / x_N) / N over the successive maxima of |y| (half cycles, N in cycles),
    zeta = delta / sqrt(4 pi^2 + delta^2); only peaks well above the noise (5 x the residual of
    the last quarter) count."""
    dt = t[1] - t[0]
    noise = float(np.std(np.diff(y[-max(10, y.size // 4):]))) / math.sqrt(2.0)
    pk, _ = find_peaks(np.abs(y), distance=max(1, int(0.35 / f / dt)), height=5.0 * noise)
    if pk.size < 3:
        return {"log_decrement": None, "log_decrement_damping_ratio": None, "peaks": int(pk.size)}
    amp = np.abs(y[pk])
    cycles = (t[pk] - t[pk[0]]) * f
    # least squares of ln|x| on the cycle count: the decrement of every peak, not two of them
    slope = float(np.polyfit(cycles, np.log(amp), 1)[0])
    delta = -slope
    return {"log_decrement": delta, "peaks": int(pk.size),
            "log_decrement_damping_ratio": delta / math.sqrt(4.0 * math.pi ** 2 + delta ** 2),
            "peak_frequency_hz": float((pk.size - 1) / (2.0 * (t[pk[-1]] - t[pk[0]])))}


def static_stroke(t: np.ndarray, stroke: np.ndarray, m_sprung: float, g: float,
                  tol_m: float = 0.5e-3) -> dict:
    """The stroke at rest after the drop (mean over the last SETTLE_TAIL_S), whether it has
    settled (its 20 ms means within `tol_m` of each other there: else the body mode still
    swings and the mean is no static value), and the suspension stiffness it implies with the
    masses known: (mq + ms) g / stroke."""
    tail = (t >= t[-1] - SETTLE_TAIL_S) & np.isfinite(stroke)
    s = stroke[tail]
    w = max(1, int(round(0.02 / (t[1] - t[0]))))
    means = np.convolve(s, np.ones(w) / w, mode="valid") if s.size >= w else s
    settled = bool(s.size >= 2 * w and np.ptp(means) < tol_m)
    mean = float(s.mean()) if s.size else float("nan")
    return {"static_stroke_m": mean, "settled": settled,
            "ks_static_N_per_m": m_sprung * g / mean if mean > 0 else None}


def damper_rates(log: DropLog, deadband_mA: float, v_min: float = 0.05,
                 quiet_s: float = 0.05) -> dict:
    """The damper's coefficients (N s/m) by least squares of the force transducer on the stroke
    rate (Savitzky-Golay derivative of the LVDT), compression and extension apart, on the
    samples where the valve had been fail-safe for `quiet_s` (its spool back open: the force is
    the passive damper's alone)."""
    s, f = log.channels["stroke"], log.channels["force"]
    ok = np.isfinite(s) & np.isfinite(f)
    s_f = np.interp(log.t, log.t[ok], s[ok])
    v = savgol_filter(s_f, 15, 2, deriv=1, delta=1.0 / log.rate_hz)
    on = ~log.valve_open(deadband_mA)
    quiet = np.ones(log.n, bool)
    k_q = int(round(quiet_s * log.rate_hz))
    for k in np.flatnonzero(on):
        quiet[k:k + k_q + 1] = False
    out = {}
    for name, sel in (("compression", v > v_min), ("extension", v < -v_min)):
        m = sel & quiet & ok
        c = float(np.dot(v[m], f[m]) / np.dot(v[m], v[m])) if m.sum() >= 10 else None
        out[f"c_{name}_Ns_per_m"] = c
        out[f"{name}_samples"] = int(m.sum())
    return out


def model_free(log: DropLog, rig) -> dict:
    """All the model-free estimates of one log (a JSON-able dict); of the rig, only g, the
    masses and the valve's dead band are used."""
    g, m_sprung = rig.g, rig.mq + rig.ms
    imp = impact(log.t, log.channels["acc_mns"], g, log.drop_height, log.path)
    ring = ringing(log.t, log.channels["acc_mq"], imp["time_s"], log.path)
    imp.pop("index")
    base = upper_on_base(log.t, log.channels["acc_mq"], log.channels["acc_ms"], imp["time_s"],
                         ring["frequency_hz"], g, log.path)
    return {"impact": imp, "upper_mode": ring, "upper_on_base": base,
            "static": static_stroke(log.t, log.channels["stroke"], m_sprung, g),
            "damper": damper_rates(log, rig.valve.i_deadband_mA)}
