"""bench-replay LOG [--controller NAME] [--json] [--csv FILE]
   bench-replay LOG --live [HOST:PORT] [--speed X] [--live-rate HZ]

Feeds a bench-run log's received frames through the controller stack offline. With the logged
controller the commands must match the log bit for bit (exit 0; the first mismatch is reported and
the exit code is 1); with another controller it shows what that one would have commanded.
A truncated log (crash, kill -9) replays up to its last complete record. Bad input: exit 2.
"""
from __future__ import annotations

import csv
import json
import math
import sys

from .cli_common import (Parser as _Parser, UsageError, add_controller, add_json, number,
                         run_cli)


def build_parser():
    p = _Parser(prog="bench-replay", description="Replay a bench-run log through a controller.")
    p.add_argument("log", metavar="LOG", help="a bench-run log (log.mcap, or its run folder)")
    add_controller(p, help="controller to replay (default: the logged one: bit-for-bit check)")
    add_json(p)
    p.add_argument("--csv", metavar="FILE", help="write every replayed step as CSV")
    from .live import add_arguments as add_live_arguments
    add_live_arguments(p)  # --live [HOST:PORT], --live-rate HZ (bench/live.py)
    p.add_argument("--speed", type=number(gt=0.0), default=None, metavar="X",
                   help="--live: X times the log's own pace (default 1)")
    p.add_argument("--wait", type=number(ge=0.0), default=None, metavar="S",
                   help="--live: wait up to S s for a client to subscribe before playing "
                        "(default: until one does; 0: do not wait)")
    return p


def _stream(a) -> int:
    """--live: the log streamed to Foxglove at its pace (a recorded drop plays like a live one)."""
    from .live import open_live, play
    from .mcap_read import RUN_METADATA, read_log
    speed = 1.0 if a.speed is None else a.speed
    log = read_log(a.log, require=RUN_METADATA)
    view = open_live(a)
    try:
        if a.wait is None or a.wait > 0:
            print("waiting for a Foxglove client to subscribe...", file=sys.stderr)
        if a.wait != 0 and not view.wait_for_client(a.wait):
            print(f"no client within {a.wait:g} s: streaming anyway", file=sys.stderr)
        st = play(log, view, speed)
    finally:
        vs = view.close()
    print(json.dumps({"log": log.path, **st, "live": vs}) if a.json else _played(st, vs, a))
    return 0


def _played(st: dict, vs: dict, a) -> str:
    """The --live summary: the log's messages played, and what of them the view sent (it keeps
    one per topic every 1/--live-rate of log time, /state and /events all)."""
    lost = "".join(f", {n} {what}" for n, what in (
        (vs["dropped"], "dropped (the server fell behind)"),
        (vs["unsent_bytes"], "bytes unsent at the end")) if n)
    return (f"played       {st['messages']} log messages ({st['log_s']:.3f} s of log) in "
            f"{st['wall_s']:.3f} s: {vs['sent']} sent to {vs['url']} (decimated to "
            f"{a.live_rate:g} per topic and second; /state, /events: all){lost}"
            + (f"; {vs['error']}" if vs["error"] else ""))


def _num(v):
    return None if v is None or (isinstance(v, float) and not math.isfinite(v)) else v


def _run(argv) -> int:
    a = build_parser().parse_args(argv)
    if a.live is not None:
        return _stream(a)
    if a.speed is not None:
        raise UsageError("--speed: only with --live")
    from .replay import load_run, replay
    lr = load_run(a.log)
    res = replay(lr, a.controller)
    steps = res.steps
    cur = [c.current_mA for _, _, c, _ in steps]
    t = [m.t for _, m, _, _ in steps]
    active = [tt for tt, c in zip(t, cur) if c > 0.0 and tt >= 0.0]
    out = {
        "log": lr.path, "controller": res.controller, "logged_controller": lr.run["controller"],
        "actuator": lr.run["actuator"], "same_controller": res.same,
        "controller_config": "logged" if lr.controller_config_logged else "today's defaults",
        "truncated": res.truncated, "ended": lr.ended, "cycles": res.cycles,
        "steps": len(steps),
        "last_t_s": t[-1] if t else None,
        "compared": res.compared, "mismatches": res.mismatches,
        "first_mismatch": res.first_mismatch, "frames_compared": res.frames_compared,
        "frame_mismatches": res.frame_mismatches,
        "first_frame_mismatch": res.first_frame_mismatch,
        "bit_exact": res.bit_exact if res.same else None,
        "max_current_mA": max(cur) if cur else None,
        "first_current_t_s": active[0] if active else None,
        "first_peak_mq_mps2": _num(lr.metrics.get("first_peak_mq_mps2")),
        "impact_time_s": _num(lr.metrics.get("impact_time_s")),
    }
    if a.csv:
        try:
            with open(a.csv, "w", newline="") as f:
                w = csv.writer(f)
                w.writerow(["cycle", "t", "acc_mq", "acc_ms", "acc_mns", "force", "stroke",
                            "current_mA", "force_N", "target_force_N", "enable", "mode",
                            "logged_current_mA", "logged_target_force_N"])
                for k, m, c, lg in steps:
                    w.writerow([k, repr(m.t), repr(m.acc_mq), repr(m.acc_ms), repr(m.acc_mns),
                                repr(m.force), repr(m.stroke), repr(c.current_mA),
                                repr(c.force_N), repr(c.target_force_N), int(c.enable), c.mode,
                                "" if lg is None else repr(lg.get("current_mA")),
                                "" if lg is None else repr(lg.get("target_force_N"))])
        except BrokenPipeError:
            raise  # (--csv /dev/stdout | head): the reader left, run_cli's exit 141
        except OSError as e:
            raise UsageError(f"--csv {a.csv}: {e.strerror or e}") from None
    # a run refused or cut before release logged no command: no mismatch, nothing to vouch for
    nothing = res.same and res.compared == 0 and res.mismatches == 0 \
        and res.frame_mismatches == 0
    if a.json:
        print(json.dumps(out))
    else:
        trunc = " (truncated log: replayed up to its last complete record)" if res.truncated \
            else ""
        trunc += "" if lr.ended else " (the run did not end)"
        print(f"log          {lr.path}{trunc}")
        if not lr.controller_config_logged:
            print("config       the log holds its controller section only (a log from before "
                  "the effective config was recorded): replayed over today's defaults.yaml")
        print(f"replayed     {res.cycles} cycles, {len(steps)} controller steps"
              + (f" up to t={out['last_t_s']:.3f} s" if out["last_t_s"] is not None
                 else " (the log ends before the release)"))
        if res.same:
            verdict = ("nothing to compare (the log holds no controller command)" if nothing
                       else "bit for bit" if res.bit_exact else "MISMATCH")
            print(f"controller   {res.controller} (as logged): {res.compared} commands compared, "
                  f"{res.mismatches} mismatches; {res.frames_compared} VALVE_CMD frames, "
                  f"{res.frame_mismatches} mismatches: {verdict}")
            if res.first_mismatch:
                print(f"first mismatch: {json.dumps(res.first_mismatch)}")
            if res.first_frame_mismatch:
                print(f"first frame mismatch: {json.dumps(res.first_frame_mismatch)}")
        else:
            print(f"controller   {res.controller} instead of {lr.run['controller']} "
                  f"(counterfactual: the plant did not respond to these commands)")
            print(f"would have   max current {out['max_current_mA'] or 0.0:.1f} mA, first "
                  f"current at t={out['first_current_t_s'] if active else float('nan'):.4f} s")
        fp, ti = out["first_peak_mq_mps2"], out["impact_time_s"]
        print("logged drop  " + ("no impact in the log" if ti is None else
                                 f"impact t={ti:.4f} s, first peak "
                                 + ("n/a" if fp is None else f"{fp:.2f} m/s^2")))
    if res.same and not res.bit_exact and not nothing:
        return 1
    return 0


def main(argv=None) -> int:
    from .mcap_read import LogError
    from .live import LiveError
    return run_cli("bench-replay", _run, argv, (LogError, LiveError))


if __name__ == "__main__":
    sys.exit(main())
