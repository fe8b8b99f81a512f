"""bench-reliability: run the fault catalogue (and bench-run's process faults), write
docs/reliability.md.

    bench-reliability [--out DIR] [--doc docs/reliability.md | --only CASE ...] [--no-process]
                      [--json]
    bench-reliability --soak N [--warmup W] [--out DIR] [--doc docs/reliability.md] [--json]

A line per case on stderr as it finishes (progress); the summary (cases ok, the document
written) on stdout, or on stderr with --json (stdout is then the one JSON object).

Exit 1 if any row fails its bound, 2 on a bad argument (one line on stderr, before any case
runs: an unknown --only case, a --doc that is not a writable .md file, an --out that is not a
folder that can be made and written, an option that would do nothing: --doc or --soak with
--only, --warmup without --soak).
"""
from __future__ import annotations

import difflib
import json
import sys
import tempfile
from dataclasses import asdict
from pathlib import Path

from .cli_common import Parser, UsageError, output_file, output_folder, run_cli
from .reliability import CASES, run_case, run_process_faults, write_doc
from .reliability.lvdt import lvdt_rows
from .reliability.report import failsafe_text, later_faults, write_soak
from .reliability.soak import as_json, run_soak, soak_section


DOC = "docs/reliability.md"
WARMUP = 10  # soak drops before the RSS baseline


def _parser() -> Parser:
    p = Parser(prog="bench-reliability",
               description="Run the fault catalogue, write docs/reliability.md")
    p.add_argument("--out", metavar="DIR",
                   help="folder for the runs, made if need be (default: a temporary one)")
    p.add_argument("--doc", metavar="FILE.md",
                   help="where to write the table (default: docs/reliability.md; not with "
                        "--only)")
    p.add_argument("--only", nargs="+", metavar="CASE",
                   help="case specs or names to run (no document)")
    p.add_argument("--no-process", action="store_true", help="skip the process faults")
    p.add_argument("--soak", type=int, metavar="N",
                   help="instead: N consecutive real-time drops, figures into --doc (## Soak)")
    p.add_argument("--warmup", type=int, metavar="W",
                   help=f"soak drops before the RSS baseline (default {WARMUP}, at most N/2)")
    p.add_argument("--json", action="store_true")
    return p


def _body(argv: list) -> int:
    a = _parser().parse_args(argv)
    # (an option that would do nothing is refused: its user expects what it names)
    if a.only and a.soak is not None:
        raise UsageError("--only: the soak runs drops, not catalogue cases (one or the other)")
    if a.warmup is not None and a.soak is None:
        raise UsageError(f"--warmup {a.warmup}: only with --soak")
    if a.soak is not None:
        if a.warmup is None:  # a short soak measures its second half
            a.warmup = min(WARMUP, a.soak // 2)
        if not (a.soak >= 1 and 0 <= a.warmup < a.soak):
            raise UsageError(f"--soak {a.soak} --warmup {a.warmup}: need N >= 1 and 0 <= "
                             "warm-up < N")
    _check_only(a.only)
    if a.only and a.doc is not None:
        raise UsageError(f"--doc {a.doc}: --only runs a subset, which writes no document")
    a.doc = a.doc or DOC
    # every output checked before the first case runs (not a failure after 20 s of runs)
    if a.soak is not None or not a.only:  # --only writes no document
        output_file("--doc", a.doc, (".md",))
    if a.out is not None:  # (under a regular file the first case failed, with a traceback)
        output_folder("--out", a.out)
    with tempfile.TemporaryDirectory(prefix="dropbench-reliability-") as tmp:
        out = Path(a.out) if a.out is not None else Path(tmp)
        return _soak(a, out) if a.soak is not None else _run(a, out)


def _check_only(only) -> None:
    """--only: every entry a case's spec or its name, matched exactly (else a typo runs nothing
    and says ok); the error lists what can be given, one line: spec "name" per case."""
    known = {c.spec for c in CASES} | {c.name for c in CASES}
    unknown = [x for x in only or () if x not in known]
    if not unknown:
        return
    lower = {k.lower(): k for k in known}  # the hint ignores case and takes a part of a spec
    close = {lower[k] for x in unknown for k in
             difflib.get_close_matches(x.lower(), lower, n=3, cutoff=0.6)
             + [k for k in lower if len(x) >= 3 and x.lower() in k]}
    hint = ("did you mean " + " or ".join(_quote(k) for k in sorted(close)[:4]) + "? "
            if close else "")
    raise UsageError(f"--only {' '.join(_quote(x) for x in unknown)}: not a catalogue case; "
                     f"{hint}give a spec or a name: "
                     + ", ".join(f"{c.spec} {_quote(c.name, always=True)}" for c in CASES))


def _quote(x: str, always: bool = False) -> str:
    """As the shell needs it given: a name with spaces or parentheses in quotes."""
    return f'"{x}"' if always or any(ch in x for ch in " ()'") else x


def _summary(line: str, json_out: bool) -> None:
    """The run's result: stdout (what the tool produced; the per-case progress is stderr), or
    stderr with --json, where stdout is the one JSON object."""
    print(line, file=sys.stderr if json_out else sys.stdout)


def _soak(a, out: Path) -> int:
    def progress(f):
        sys.stderr.write(f"drop {f.i + 1}/{a.soak} {f.controller}: {f.outcome}"
                         f"{' ' + ','.join(x['code'] for x in f.faults) if f.faults else ''}, "
                         f"replay {'ok' if f.replay_ok else 'DIFFERS'}, rss {f.rss_mb:.1f} MB, "
                         f"fds {f.fds}, threads {f.threads}, children {f.children}\n")
    cmd = f"bench-reliability --soak {a.soak}" + (f" --warmup {a.warmup}" if a.warmup != WARMUP
                                                  else "")
    r = run_soak(a.soak, out / "soak", warmup=a.warmup, progress=progress,
                 checkpoint=lambda part: write_soak(soak_section(part, cmd), a.doc))
    write_soak(soak_section(r, cmd), a.doc)
    f = r.figures()
    _summary(f"soak {f['drops']} drops: {'ok' if r.ok() else 'FAIL'} ({f['faults']} with a "
             f"fault, {f['not_ok']} not ok, {f['replay_not_exact']} not replayed bit for bit); "
             f"wrote the soak figures into {a.doc}", a.json)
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
    bad = [r.name for r in rows if not r.ok] + [n for n, r in proc.items() if not r["ok"]]
    _summary(f"{sum(r.ok for r in rows)} of {len(rows)} cases ok"
             + (f", {sum(r['ok'] for r in proc.values())} of {len(proc)} process faults ok"
                if proc else "")
             + (f" (FAIL: {', '.join(bad)})" if bad else "")
             + ("" if a.only else f"; wrote {a.doc}"), a.json)
    if a.json:
        print(json.dumps({"rows": [asdict(r) for r in rows], "process": proc}, default=str))
    return 0 if all(r.ok for r in rows) and all(r["ok"] for r in proc.values()) else 1


def main(argv=None) -> int:
    return run_cli("bench-reliability", _body, argv)


if __name__ == "__main__":
    sys.exit(main())
