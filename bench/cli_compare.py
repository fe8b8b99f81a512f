"""bench-compare: the control laws side by side on one rig, offline (no CAN, no wall clock).

    bench-compare [--drop 0.4] [--actuator active|semi-active] [--rig FILE] [--config FILE]
                  [--duration 1.5] [--ideal-state] [--json] [--markdown] [--sweep H1,H2,...]
                  [--timing]

The tables and what each row means: bench/compare.py. `--config` is a controller config over
controller/defaults.yaml. `--sweep`: the same cases at each height (in (0, the rig's limit], as
--drop), a compact table per actuator (both unless --actuator), titled with it. Tables are plain
text (a row per case), markdown with --markdown.
Bad arguments or input files: one line on stderr, exit code 2.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys

from .cli_common import (Parser, UsageError, add_actuator, add_config, add_drop, add_json, add_rig,
                         number, run_cli)
from .schema import STACK_ACTUATORS


def build_parser() -> Parser:
    p = Parser(prog="bench-compare", description="The control laws side by side on one rig, "
                                                 "offline.")
    add_drop(p, required=False, default=0.4)
    p.set_defaults(drop=None)  # (0.4 unless given: --sweep refuses a --drop it would ignore)
    add_actuator(p, STACK_ACTUATORS, help="one table only (default: both)")
    add_rig(p)
    add_config(p, "controller")
    p.add_argument("--duration", type=number(gt=0), default=1.5,
                   help="simulated time after release (s)")
    p.add_argument("--ideal-state", action="store_true", help="laws on true states")
    add_json(p)
    p.add_argument("--markdown", action="store_true",
                   help="markdown tables (default: plain text, a row per case)")
    p.add_argument("--sweep", type=_heights, default=None, metavar="H1,H2,...",
                   help="the laws at several drop heights: a compact table per actuator "
                        "(--actuator: that one only)")
    p.add_argument("--timing", action="store_true",
                   help="also time each stack's step (p50/p99/max, microseconds)")
    return p


def _heights(text: str) -> list[float]:
    """argparse type of --sweep: comma-separated heights, each a number > 0 (the rig's limit is
    checked once the rig is loaded, as for --drop); an empty or repeated item is refused."""
    conv, hs = number(gt=0.0), []
    for i, item in enumerate(text.split(","), 1):
        if not item.strip():
            raise argparse.ArgumentTypeError(f"item {i} is empty in {text!r}")
        try:
            h = conv(item.strip())
        except argparse.ArgumentTypeError as e:
            raise argparse.ArgumentTypeError(f"item {i}: {e}") from None
        if h in hs:
            raise argparse.ArgumentTypeError(f"item {i}: {item.strip()} m given twice")
        hs.append(h)
    return hs


def _title(name: str, rig, cfg, drop: str) -> str:
    # the rig's file too: a copied, edited rig keeps the `name:` it was copied with
    src = f" ({os.path.basename(rig.source)})" if rig.source else ""
    return (f"{name}: {rig.name} rig{src}, {drop}, 1 kHz, "
            + (f"active force <= {cfg['active']['force_max_N']:.0f} N" if name == "active"
               else "servo valve"))


def _sweep(rig, a, cfg) -> int:
    from .compare import SWEEP_LEGEND, active_table, semi_active_table, sweep_markdown, sweep_plain
    for h in a.sweep:
        if h > rig.drop_max:
            raise UsageError(f"--sweep: must be in (0, {rig.drop_max}] m, got {h!r}")
    tables = {"active": active_table, "semi-active": semi_active_table}
    out = {}
    for name in ([a.actuator] if a.actuator else list(tables)):  # as the tables: active first
        out[name] = {}
        for h in a.sweep:
            dur = max(a.duration, 0.3 + math.sqrt(2 * h / rig.g))
            out[name][h] = tables[name](rig, h, cfg, a.ideal_state, dur, with_bound=False)
    if a.json:
        print(json.dumps({"rig": rig.name, "ideal_state": a.ideal_state,
                          "sweep": {name: {str(h): rows for h, rows in t.items()}
                                    for name, t in out.items()}}, indent=1))
        return 0
    for name, t in out.items():
        title = _title(name, rig, cfg, "drops " + ", ".join(f"{h:g}" for h in t) + " m")
        print(f"\n### {title}\n" if a.markdown else f"\n{title}")
        print(sweep_markdown(t) if a.markdown else sweep_plain(t))
    print(f"\n{SWEEP_LEGEND}")
    return 0


def _run(argv) -> int:
    a = build_parser().parse_args(argv)
    from controller.registry import load_config, validate_config
    from sim_plant.rig import load_rig

    from .compare import active_table, semi_active_table, step_timing
    rig = load_rig(a.rig)
    if a.sweep is not None:
        for opt, given, why in (("--drop", a.drop is not None, "its heights are the drops"),
                                ("--timing", a.timing, "it times nothing")):
            if given:
                raise UsageError(f"{opt}: not with --sweep ({why})")
        cfg = load_config(a.config) if a.config else validate_config(None)
        return _sweep(rig, a, cfg)
    a.drop = 0.4 if a.drop is None else a.drop
    if a.drop > rig.drop_max:
        raise UsageError(f"--drop: must be in (0, {rig.drop_max}] m, got {a.drop!r}")
    need = 0.3 + math.sqrt(2 * a.drop / rig.g)
    if a.duration < need:
        # the first peak's window and the stroke's maximum after it (up to ~170 ms on)
        raise UsageError("--duration: must cover the impact and 0.3 s after it, the first "
                         f"peak and the largest stroke (>= {need:.2f} s), got {a.duration!r}")
    cfg = load_config(a.config) if a.config else validate_config(None)
    tables = {}
    kw = dict(h=a.drop, config=cfg, ideal=a.ideal_state, duration=a.duration)
    if a.actuator in (None, "active"):
        tables["active"] = active_table(rig, **kw)
    if a.actuator in (None, "semi-active"):
        tables["semi-active"] = semi_active_table(rig, **kw)
    timing = step_timing(rig, a.drop, cfg) if a.timing else None
    if a.json:
        print(json.dumps({"drop_height_m": a.drop, "rig": rig.name,
                          "active_force_max_N": cfg["active"]["force_max_N"],
                          "ideal_state": a.ideal_state, "tables": tables,
                          "step_timing_us": timing}, indent=1))
        return 0
    _print_tables(a, rig, cfg, tables, timing)
    return 0


def _print_tables(a, rig, cfg, tables, timing) -> None:
    from .compare import markdown, plain
    for name, rows in tables.items():
        title = _title(name, rig, cfg, f"{a.drop} m drop")
        print(f"\n### {title}\n" if a.markdown else f"\n{title}")
        print(markdown(rows) if a.markdown else plain(rows))
    if timing:
        print("\n### step time per law (pure Python, this machine)\n" if a.markdown
              else "\nstep time per law (pure Python, this machine)")
        if a.markdown:
            print("| law | actuator | p50 (us) | p99 (us) | max (us) |\n|---|---|---|---|---|")
        for r in timing:
            print(f"| {r['law']} | {r['actuator']} | {r['p50_us']:.1f} | {r['p99_us']:.1f} | "
                  f"{r['max_us']:.1f} |" if a.markdown else
                  f"{r['law']:<8} {r['actuator']:<12} p50 {r['p50_us']:6.1f}  "
                  f"p99 {r['p99_us']:6.1f}  max {r['max_us']:7.1f} us")


def main(argv=None) -> int:
    # bad rig / controller config: SchemaError; a model the laws cannot use: ValueError
    return run_cli("bench-compare", _run, argv, (ValueError,))


if __name__ == "__main__":
    sys.exit(main())
