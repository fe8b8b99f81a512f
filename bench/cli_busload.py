"""bench-busload: CAN bus load of the dropbench frames at a loop rate and bitrate.

    bench-busload [--rate HZ] [--bitrate BPS] [--config FILE] [--json]

Worst-case bit stuffing, frames from the DBC (drivers/busload.py has the formula). `--config`
takes the loop rate and the bitrate of a bench config (the flags override them). Bad arguments:
one line on stderr, exit code 2.
"""
from __future__ import annotations

import json
import sys

from .cli_common import Parser, add_config, add_json, number, run_cli


def build_parser() -> Parser:
    p = Parser(prog="bench-busload", description="CAN bus load of the dropbench frames")
    p.add_argument("--rate", type=number(gt=0), default=None,
                   help="loop rate in Hz (1000, or the config's loop.rate_hz)")
    p.add_argument("--bitrate", type=number(gt=0), default=None,
                   help="bit/s (1000000, or the config's bus.bitrate)")
    add_config(p, "bench")
    add_json(p)
    return p


def _run(argv) -> int:
    a = build_parser().parse_args(argv)
    from drivers.busload import bus_load
    rate, bitrate = 1000.0, 1_000_000.0
    if a.config:
        from .config import load_config
        cfg = load_config(a.config)
        rate, bitrate = cfg["loop"]["rate_hz"], float(cfg["bus"]["bitrate"])
    r = bus_load(a.rate or rate, a.bitrate or bitrate)
    if a.json:
        print(json.dumps(r.to_dict(), indent=1))
    else:
        print(f"{'frame':<14}{'id':>6}{'timing':>8}{'bits':>6}{'frames/s':>10}{'bit/s':>10}")
        for f in r.frames:
            print(f"{f.name:<14}{f.frame_id:>#6x}{f.timing:>8}{f.bits:>6}{f.per_s:>10.1f}"
                  f"{f.bits_per_s:>10.0f}")
        print(f"total {r.bits_per_s:.0f} bit/s = {100 * r.load:.1f} % of {r.bitrate:.0f} bit/s at "
              f"{r.rate_hz:g} Hz; max loop rate {r.max_rate_hz:.0f} Hz (100 %), "
              f"{r.max_rate_70_hz:.0f} Hz (70 %)")
    if r.warning:
        print(f"bench-busload: warning: {r.warning}", file=sys.stderr)
    return 0


def main(argv=None) -> int:
    return run_cli("bench-busload", _run, argv)


if __name__ == "__main__":
    sys.exit(main())
