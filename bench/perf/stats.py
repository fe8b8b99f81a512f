"""Percentiles, ratios and the machine description shared by the bench-perf sections."""
from __future__ import annotations

import os
import platform
import sys
import time

import numpy as np


def pcts(xs_s, scale: float = 1e6) -> dict:
    """p50 / p99 / max of `xs_s` (seconds) in microseconds (scale), n; None entries when empty."""
    a = np.asarray(xs_s, float) * scale
    if a.size == 0:
        return {"n": 0, "p50": None, "p99": None, "max": None}
    return {"n": int(a.size), "p50": float(np.percentile(a, 50)),
            "p99": float(np.percentile(a, 99)), "max": float(a.max())}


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
