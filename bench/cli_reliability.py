"""bench-reliability: run the fault catalogue (and bench-run's process faults), write
docs/reliability.md.

    bench-reliability [--out DIR] [--doc docs/reliability.md] [--only NAME ...] [--no-process]
                      [--json]

Exit 1 if any row fails its bound, 2 on a bad argument (one line).
"""
from __future__ import annotations

import json
import sys
import tempfile
from dataclasses import asdict
from pathlib import Path

from .cli_common import Parser, UsageError, run_cli
from .reliability import CASES, run_case, run_process_faults, write_doc
from .reliability.lvdt import lvdt_rows
from .reliability.report import failsafe_text, later_faults, write_soak
from .reliability.soak import as_json, run_soak, soak_section


def _parser() -> Parser:
    p = Parser(prog="bench-reliability",
               description="Run the fault catalogue, write docs/reliability.md")
    p.add_argument("--out", help="folder for the runs (default: a temporary one)")
    p.add_argument("--doc", default="docs/reliability.md", help="where to write the table")
    p.add_argument("--only", nargs="+", metavar="CASE",
                   help="case specs or names to run (no document)")
    p.add_argument("--no-process", action="store_true", help="skip the process faults")
    p.add_argument("--soak", type=int, metavar="N",
                   help="instead: N consecutive real-time drops, figures into --doc (## Soak)")
    p.add_argument("--warmup", type=int, default=10, help="soak drops before the RSS baseline")
    p.add_argument("--json", action="store_true")
    return p


def _body(argv: list) -> int:
    a = _parser().parse_args(argv)
    if a.soak is not None and not (a.soak >= 1 and 0 <= a.warmup < a.soak):
        raise UsageError(f"--soak {a.soak} --warmup {a.warmup}: need N >= 1 and 0 <= warm-up < N")
    known = {c.spec for c in CASES} | {c.name for c in CASES}
    unknown = [x for x in a.only or () if x not in known]
    if unknown:  # (else a typo runs nothing and says ok)
        raise UsageError(f"--only {' '.join(unknown)}: not a catalogue case (specs: "
                         f"{', '.join(c.spec for c in CASES)})")
    with tempfile.TemporaryDirectory(prefix="dropbench-reliability-") as tmp:
        out = Path(a.out) if a.out is not None else Path(tmp)
        return _soak(a, out) if a.soak is not None else _run(a, out)


def _soak(a, out: Path) -> int:
    def progress(f):
        sys.stderr.write(f"drop {f.i + 1}/{a.soak} {f.controller}: {f.outcome}"
                         f"{' ' + ','.join(x['code'] for x in f.faults) if f.faults else ''}, "
                         f"replay {'ok' if f.replay_ok else 'DIFFERS'}, rss {f.rss_mb:.1f} MB, "
                         f"fds {f.fds}, threads {f.threads}, children {f.children}\n")
    cmd = f"bench-reliability --soak {a.soak}" + (f" --warmup {a.warmup}" if a.warmup != 10
                                                  else "")
    r = run_soak(a.soak, out / "soak", warmup=a.warmup, progress=progress,
                 checkpoint=lambda part: write_soak(soak_section(part, cmd), a.doc))
    write_soak(soak_section(r, cmd), a.doc)
    sys.stderr.write(f"wrote the soak figures into {a.doc}\n")
    if a.json:
        print(json.dumps(as_json(r), default=str))
    return 0 if r.ok() else 1


def _run(a, out: Path) -> int:
    cases = [c for c in CASES if not a.only or c.spec in a.only or c.name in a.only]
    rows = []
    for c in cases:
        r = run_case(c, out)
        rows.append(r)
        fs = failsafe_text(r)
        sys.stderr.write(f"{'ok  ' if r.ok else 'FAIL'} {c.name}: {r.code} [{r.channel}]"
                         f"{later_faults(r.later_faults)} detected after "
                         f"{r.detected_after}, fail-safe {'+' + fs if fs.isdigit() else fs}"
                         f"{'' if r.ok else ' ' + '; '.join(r.problems)}\n")
    proc = {} if a.no_process or a.only else run_process_faults(out / "process")
    for name, r in proc.items():
        sys.stderr.write(f"{'ok  ' if r['ok'] else 'FAIL'} {name}: {r['result']}\n")
    lvdt = [] if a.only else lvdt_rows(out / "lvdt")
    if not a.only:
        write_doc(rows, proc, a.doc, lvdt)
        sys.stderr.write(f"wrote {a.doc}\n")
    if a.json:
        print(json.dumps({"rows": [asdict(r) for r in rows], "process": proc}, default=str))
    return 0 if all(r.ok for r in rows) and all(r["ok"] for r in proc.values()) else 1


def main(argv=None) -> int:
    return run_cli("bench-reliability", _body, argv)


if __name__ == "__main__":
    sys.exit(main())
