"""The 7-bit sample counter's bound on the sensor-silence timeout (checked with the config).

The counter (SENSOR_ACC/FS.Sample, mod 128 from the DBC) cannot tell 128 lost samples from none,
and RigIO reads a counter up to half its range behind the last sample as an old frame replayed
(drivers/frame_order.py): a gap is only unambiguous below 64. Nothing but the sensor-silence
fault (`faults.sensor_timeout_cycles`) ends a run in which frames stop, so it must fire before
the gap can reach that: with the loop at `rate` Hz and the sensors at `fs` Hz, the fault comes
at most one loop period after the timeout (`max(N / rate, 2 / fs)`, the monitor's floor), and
the first frame after the silence is then ceil((timeout + 1 / rate) * fs) + 1 samples on.
"""
from __future__ import annotations

import math

from drivers.codec import SAMPLE_MODULO

LIMIT = SAMPLE_MODULO // 2  # a jump this large or more is not read as forward


def jump_after_silence(cycles: int, rate_hz: float, fs_hz: float) -> int:
    """The sample counter's jump from the last sample before a silence to the first one the
    loop could see after the silence fault."""
    timeout = max(cycles / rate_hz, 2.0 / fs_hz)
    return math.ceil((timeout + 1.0 / rate_hz) * fs_hz - 1e-9) + 1


def max_timeout_cycles(rate_hz: float, fs_hz: float) -> int:
    n = 0
    while jump_after_silence(n + 1, rate_hz, fs_hz) < LIMIT:
        n += 1
    return n


def check(cfg: dict, where: str, fs_hz: float | None = None) -> str | None:
    """None, or the one-line reason why `faults.sensor_timeout_cycles` would let the counter
    wrap. The sensor rate is the rig's (`fs_hz`) and, lockstep, the loop's: the larger."""
    rate = cfg["loop"]["rate_hz"]
    fs = max(rate, fs_hz or 0.0)
    n = cfg["faults"]["sensor_timeout_cycles"]
    if jump_after_silence(n, rate, fs) < LIMIT:
        return None
    return (f"{where}: faults.sensor_timeout_cycles: {n} at loop.rate_hz {rate:g} lets the "
            f"7-bit sample counter ({fs:g} Hz sensors) jump {jump_after_silence(n, rate, fs)} "
            f"samples before the silence fault (must stay below {LIMIT}): at most "
            f"{max_timeout_cycles(rate, fs)}")


def rig_sample_rate(cfg: dict, where: str) -> float | None:
    """The sensors' rate of the rig the config names (None: not readable here; the rig loader
    reports that itself)."""
    import os

    from sim_plant.rig import load_rig
    path = cfg.get("rig") or (cfg.get("plant") or {}).get("rig")
    if path and not os.path.isabs(path) and os.path.dirname(where):
        path = os.path.join(os.path.dirname(where), path)
    try:
        return float(load_rig(path).sensors.sample_rate_hz)
    except Exception:  # a bad rig file is the rig loader's error, not this check's
        return None
