"""Section 4: bus budget from the DBC (drivers.busload) and the achieved loop rate against it."""
from __future__ import annotations

from drivers.busload import bus_load


def run(rate_hz: float = 1000.0, bitrate: float = 1_000_000.0) -> dict:
    b = bus_load(rate_hz, bitrate)
    tick = [f for f in b.frames if f.timing == "tick"]
    fixed = [f for f in b.frames if f.timing == "fixed"]
    return {"rate_hz": rate_hz, "bitrate": bitrate,
            "frames_per_cycle": len(tick),
            "tick_frames": [f.name for f in tick],
            "fixed_frames_per_s": sum(f.per_s for f in fixed),
            "bits_per_cycle": sum(f.bits for f in tick),
            "load": b.load, "bits_per_s": b.bits_per_s,
            "max_rate_hz": b.max_rate_hz, "max_rate_70_hz": b.max_rate_70_hz,
            "warning": b.warning}


def achieved(busb: dict, loop_run: dict | None) -> dict | None:
    """Achieved cycle rate of a loop run at the bus-limited rate, as a share of that rate."""
    if not loop_run or not loop_run.get("achieved_hz"):
        return None
    rate = loop_run["achieved_hz"]   # executed deadlines per second of loop time
    return {"requested_hz": loop_run["rate_hz"], "achieved_hz": rate,
            "share_of_bus_limit": rate / busb["max_rate_hz"]}
