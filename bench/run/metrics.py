"""Drop metrics from decoded sensor samples (bench-run, replay and report)."""
from __future__ import annotations

import numpy as np

# CONTACT_MPS2: the tyre pushes above -g + this (kinematic, mns): the controller's own rule
from controller.impact import CONTACT_MPS2
from drivers.calibration import G  # (standard gravity: what an accelerometer reads at rest)
from sim_plant.metrics import drop_metrics, ends_in_first_peak, first_peak_end


def contact(t, acc_mns, g: float = G) -> tuple[int, float, float] | None:
    """First tyre contact from the unsprung mass's accelerometer (kinematic: -g in free fall)
    leaving free fall, located between the samples on the tyre force's ramp, and the speed then
    (the acceleration integrated from release): (index of the first contact sample, time,
    speed), or None when the trace shows no impact. bench-run's metrics and bench-identify's
    model-free estimates both read the impact here."""
    t = np.asarray(t, float)
    a = np.nan_to_num(np.asarray(acc_mns, float), nan=-g)
    free = np.flatnonzero((a < -g + CONTACT_MPS2) & (t > 0.0))
    hit = np.flatnonzero(a[free[0]:] > -g + CONTACT_MPS2) + free[0] if free.size else free
    if not hit.size:
        return None
    i = int(hit[0])
    dt = float(t[i] - t[i - 1])
    a_ff = float(np.mean(a[max(free[0], i - 20):i]))  # the free-fall reading just before
    if i + 1 < a.size and a[i + 1] > a[i]:
        # the tyre force ramps up from contact: back along the first two contact samples'
        # slope to the free-fall level (a threshold crossing reads it up to a sample early: the
        # ramp is steep, 50 m/s^2 per ms at 2.8 m/s)
        ti = float(t[i] - (a[i] - a_ff) / (a[i + 1] - a[i]) * dt)
    else:
        ti = float(t[i] - dt * (a[i] - (-g + CONTACT_MPS2)) / (a[i] - a[i - 1]))
    ti = min(max(ti, float(t[i - 1])), float(t[i]))
    # speed: the acceleration integrated from release up to the contact instant (the sample at
    # t = 0 is the hanging rig's; the fall starts right after it)
    a0 = a[:i].copy()
    a0[t[:i] <= 0.0] = a_ff
    trapz = np.trapezoid if hasattr(np, "trapezoid") else np.trapz
    v = -float(trapz(a0, t[:i]) + a_ff * (ti - t[i - 1]))
    return i, ti, v


def fault_in_first_peak(fault_t: float | None, impact_time: float | None, f_q: float) -> bool:
    """A fault at `fault_t` (s from release; None: none) before the first peak's window ended:
    from there the valve is fail-safe, so the window's maximum is not the law's first peak."""
    return fault_t is not None and (impact_time is None
                                    or fault_t <= first_peak_end(impact_time, f_q))


def frame_metrics(t, acc_mq, acc_mns, stroke, force, rest: dict, f_q: float, h: float,
                  g: float = G, fault_t: float | None = None, fault_channel: str = "") -> dict:
    """sim_plant.metrics from decoded sensor samples (what bench-run, replay and report use).

    Kinematic accelerations are the readings minus their mean at rest (tare: g + bias). The
    impact and the speed then: `contact`. Bounce cannot be told from these sensors (no tyre
    force), nor the suspension force (the transducer measures the damper's): None. `fault_t`,
    `fault_channel`: the run's first fault (s from release) and its channel: mq's accelerometer
    faulted before the first peak's window ended leaves no first peak (its readings from the
    fault on are not readings: a NaN is sent as 0, flagged, and read as free fall's g).
    """
    t = np.asarray(t, float)
    a_q = np.asarray(acc_mq, float) - rest["acc_mq"]
    # kinematic: the rest reading is g (+ bias) and reads -g in free fall
    a_n = np.asarray(acc_mns, float) - rest["acc_mns"]
    s = np.asarray(stroke, float) - rest["stroke"]
    f = np.asarray(force, float)
    c = contact(t, a_n, g)
    ti, speed = (None, None) if c is None else c[1:]
    contact_mask = t >= ti if ti is not None else np.zeros(t.shape, bool)
    # the transducer measures the damper: its peak, not the suspension force's (nor the double
    # bump, which is the suspension force's pulse)
    m = drop_metrics(t, a_q, s, contact_mask, f_q=f_q, h=h, damper_force=f, impact_time=ti,
                     impact_speed=speed)
    m["bounce"] = None
    # a log that ends inside the first peak's window (one upper period from the impact: a run
    # cut short) has no first peak: its maximum so far is not it (9.85 m/s^2 of a drop stopped
    # 7 ms after its impact)
    if ends_in_first_peak(t, ti, f_q) or (
            fault_channel == "acc_mq" and fault_in_first_peak(fault_t, ti, f_q)):
        m["first_peak_mq_mps2"] = None
    return m
