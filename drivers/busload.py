"""Bus load of the DBC's frames at a loop rate and bitrate, with worst-case bit stuffing.

Classic CAN data frame with an 11-bit ID and n data bytes (Davis et al., "CAN schedulability
analysis refuted, revisited and revised", 2007): 34 + 8n bits are subject to stuffing (SOF to
CRC), at worst one stuff bit per 4 after the first, plus 13 fixed bits (CRC delimiter, ACK,
EOF, intermission):

    bits = 8n + 47 + floor((34 + 8n - 1) / 4)       (135 bits for 8 bytes)
    29-bit ID: 8n + 67 + floor((54 + 8n - 1) / 4)

Frames with DB_Timing "tick" are sent once per loop tick, "fixed" ones every GenMsgCycleTime ms
whatever the loop rate, "event" ones (RIG_CMD) are not periodic and left out (a few per run).

The `bench-busload` CLI: bench/cli_busload.py.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

from drivers.codec import LAYOUT, FrameLayout

WARN_LOAD = 0.70


def frame_bits(dlc: int, extended: bool = False) -> int:
    """Worst-case length in bits (stuffing included, interframe space included) of a classic
    CAN data frame."""
    if not 0 <= dlc <= 8:
        raise ValueError(f"classic CAN carries 0..8 data bytes, got {dlc}")
    if extended:
        return 8 * dlc + 67 + (54 + 8 * dlc - 1) // 4
    return 8 * dlc + 47 + (34 + 8 * dlc - 1) // 4


@dataclass
class FrameLoad:
    name: str
    frame_id: int
    timing: str
    bits: int
    per_s: float
    bits_per_s: float


@dataclass
class BusLoad:
    rate_hz: float
    bitrate: float
    frames: list[FrameLoad]
    bits_per_s: float
    load: float                # fraction of the bitrate
    max_rate_hz: float         # loop rate at 100 % load
    max_rate_70_hz: float      # loop rate at the 70 % warning threshold
    warning: str | None

    def to_dict(self) -> dict:
        return asdict(self)


def bus_load(rate_hz: float = 1000.0, bitrate: float = 1_000_000.0,
             layout: dict[str, FrameLayout] | None = None) -> BusLoad:
    if not rate_hz > 0 or not bitrate > 0:
        raise ValueError(f"rate and bitrate must be > 0 (got {rate_hz}, {bitrate})")
    layout = LAYOUT if layout is None else layout
    frames = []
    tick_bits = 0.0
    fixed_bps = 0.0
    for fl in sorted(layout.values(), key=lambda f: f.frame_id):
        bits = frame_bits(fl.length)
        if fl.timing == "tick":
            per_s = rate_hz
            tick_bits += bits
        elif fl.timing == "fixed" and fl.cycle_time_ms:
            per_s = 1000.0 / fl.cycle_time_ms
            fixed_bps += bits * per_s
        else:
            per_s = 0.0
        frames.append(FrameLoad(fl.name, fl.frame_id, fl.timing, bits, per_s, bits * per_s))
    total = tick_bits * rate_hz + fixed_bps
    load = total / bitrate
    max_rate = max(0.0, (bitrate - fixed_bps) / tick_bits) if tick_bits else float("inf")
    max_70 = max(0.0, (WARN_LOAD * bitrate - fixed_bps) / tick_bits) if tick_bits else float("inf")
    warning = None
    if load > 1.0:
        warning = (f"bus overloaded: {100 * load:.1f} % at {rate_hz:g} Hz, {bitrate:.0f} bit/s "
                   f"(max {max_rate:.0f} Hz)")
    elif load > WARN_LOAD:
        warning = (f"bus load {100 * load:.1f} % above {100 * WARN_LOAD:.0f} % at {rate_hz:g} Hz "
                   f"(keep the loop below {max_70:.0f} Hz at {bitrate:.0f} bit/s)")
    return BusLoad(rate_hz, bitrate, frames, total, load, max_rate, max_70, warning)
