"""Percentiles, ratios and the machine description shared by the bench-perf sections."""
from __future__ import annotations

import os
import platform
import sys
import time

import numpy as np


def pcts(xs_s, scale: float = 1e6) -> dict:
    """p50 / p99 / p99.9 / p99.99 / max of `xs_s` (seconds) in microseconds (scale), n; None
    entries when empty (a tail percentile beyond the sample's size is its maximum, as numpy
    interpolates it: p99.99 needs 10,000 values to mean anything)."""
    a = np.asarray(xs_s, float) * scale
    if a.size == 0:
        return {"n": 0, "p50": None, "p99": None, "p999": None, "p9999": None, "max": None}
    q = np.percentile(a, (50, 99, 99.9, 99.99))
    return {"n": int(a.size), "p50": float(q[0]), "p99": float(q[1]), "p999": float(q[2]),
            "p9999": float(q[3]), "max": float(a.max())}


def late_per_hour(late: int, cycles: int, rate_hz: float) -> float | None:
    """Late cycles (half a period or more after the deadline, skipped deadlines included) per
    hour at `rate_hz`, from `late` of `cycles`."""
    return None if not cycles else late / cycles * rate_hz * 3600.0


def ratio(a, b):
    """a / b, None when either is missing; a tiny floor keeps a 0 us reference finite."""
    if a is None or b is None:
        return None
    return float(a) / max(float(b), 1e-3)


def machine() -> dict:
    cpu = platform.processor() or ""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.lower().startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    try:
        load = os.getloadavg()
    except OSError:
        load = None
    return {"date_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "nproc": os.cpu_count(), "cpu": cpu, "kernel": platform.release(),
            "python": sys.version.split()[0], "loadavg": load}
