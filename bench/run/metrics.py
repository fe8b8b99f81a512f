"""Drop metrics from decoded sensor samples (bench-run, replay and report)."""
from __future__ import annotations

import numpy as np

from sim_plant.metrics import drop_metrics


def frame_metrics(t, acc_mq, acc_mns, stroke, force, rest: dict, f_q: float, h: float,
                  contact_mps2: float = 3.0) -> dict:
    """sim_plant.metrics from decoded sensor samples (what bench-run, replay and report use).

    Kinematic accelerations are the readings minus their mean at rest (tare: g + bias). The
    impact is where the unsprung mass's accelerometer leaves free fall (reading above
    `contact_mps2`): the tyre force appears at once there, while the stroke lags behind it; the
    time is interpolated between the two samples around the crossing. Speed at impact: the
    integral of the unsprung mass's kinematic acceleration from release (t = 0) to the impact.
    Bounce cannot be told from these sensors (no tyre force): None.
    """
    t = np.asarray(t, float)
    a_q = np.asarray(acc_mq, float) - rest["acc_mq"]
    a_n_meas = np.asarray(acc_mns, float)
    a_n = a_n_meas - rest["acc_mns"]
    s = np.asarray(stroke, float) - rest["stroke"]
    f = np.asarray(force, float)
    # first contact after the free fall has begun (the hanging rig at t = 0 reads +g)
    ff = np.flatnonzero((a_n_meas < contact_mps2) & (t > 0.0))
    hit = np.flatnonzero(a_n_meas[ff[0]:] > contact_mps2) + ff[0] if ff.size else ff
    ti = None
    speed = None
    if hit.size:
        i = int(hit[0])
        if i > 0:
            y0, y1 = a_n_meas[i - 1], a_n_meas[i]
            w = (contact_mps2 - y0) / (y1 - y0) if y1 != y0 else 1.0
            ti = float(t[i - 1] + w * (t[i] - t[i - 1]))
        else:
            ti = float(t[0])
        pre = t <= ti
        if pre.sum() >= 2:
            v = np.trapezoid(a_n[pre], t[pre]) if hasattr(np, "trapezoid") else \
                np.trapz(a_n[pre], t[pre])
            speed = float(abs(v))
    contact = t >= ti if ti is not None else np.zeros(t.shape, bool)
    m = drop_metrics(t, a_q, s, contact, f_q=f_q, h=h, suspension_force=f, impact_time=ti,
                     impact_speed=speed)
    m["bounce"] = None
    return m
