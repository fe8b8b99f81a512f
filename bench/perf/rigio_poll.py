"""What the frame-order checks (drivers/frame_order.py) cost RigIO.poll on a healthy stream.

    python -m bench.perf.rigio_poll [--polls 2000] [--repeat 7]

One sample (two sensor frames) per poll, as the 1 kHz loop sees it, through a list bus; RigIO
with its frame-order checks against the same RigIO with them switched off (no sensor ID
ordered), interleaved, best of `repeat`: a ratio, since the host is noisy.
"""
from __future__ import annotations

import argparse
import time

import can

from drivers.codec import Encoder, SensorSample
from drivers.rig_io import RigIO


class _Bus:
    def __init__(self, q):
        self.q, self.i, self.lim = q, 0, 0

    def recv(self, timeout=None):
        if self.i < self.lim:
            self.i += 1
            return self.q[self.i - 1]
        return None


def per_poll_us(frames, ordered: bool, polls: int) -> float:
    b = _Bus(frames)
    io = RigIO(b)
    if not ordered:
        io.order.ids = frozenset()
    t = time.perf_counter()
    for k in range(polls):
        b.lim = 2 * k + 2
        io.poll()
    return (time.perf_counter() - t) / polls * 1e6


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.perf.rigio_poll")
    p.add_argument("--polls", type=int, default=2000)
    p.add_argument("--repeat", type=int, default=7)
    a = p.parse_args(argv)
    enc = Encoder()
    frames = [can.Message(arbitration_id=f, data=d, is_extended_id=False)
              for k in range(a.polls) for f, d in enc.sensor(SensorSample(k, 9.8, 9.8, 9.8,
                                                                           1.0, 1e-3))]
    on, off = [], []
    for _ in range(a.repeat):
        off.append(per_poll_us(frames, False, a.polls))
        on.append(per_poll_us(frames, True, a.polls))
    print(f"RigIO.poll, 2 frames per poll: checks off {min(off):.2f} us, on {min(on):.2f} us, "
          f"ratio {min(on) / min(off):.3f} (best of {a.repeat} x {a.polls} polls)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
