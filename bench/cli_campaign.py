"""bench-campaign: many drops (configurations x heights x repeats), kept, resumable, reported.

    bench-campaign run FILE --out DIR [--resume] [--workers N | --scheduler ADDRESS] [--yes]
                       [--json] [--quiet]
    bench-campaign report DIR [--json] [--out REPORT.md] [--no-figures]

run: every drop of the campaign file (bench/campaign/file.py) not yet in DIR's index; offline on
the sweep engine (a Dask LocalCluster of N workers, or the cluster at ADDRESS), the loop modes one
drop at a time through DropRun (mode rig asks before each release unless --yes). Exit 0 when the
campaign is complete (failed drops are results, counted in the summary), 1 when it is but every
recorded drop failed, 3 when it stopped early (the operator declined a release, the index could
not be written, a drop could not run for a reason not its own: the bus, the plant process, the
disk; that drop unrecorded, --resume continues), 130/143 on SIGINT/SIGTERM. report: the
statistics and figures of bench/campaign/report.py; Markdown to REPORT.md (default
DIR/report.md) and stdout, or one JSON object with --json. Bad arguments or campaign file: one
line on stderr, exit 2; so is an index that is not a SQLite database. A report on a read-only
folder (a campaign copied to read-only media) needs --out elsewhere; drops.csv and figures are
then skipped with a warning.
"""
from __future__ import annotations

import json
import os
import signal
import sys
from pathlib import Path

from .cli_common import Parser, UsageError, ask_operator, run_cli
from .live import LiveError, add_arguments as add_live_arguments, open_live

EXIT_ALL_FAILED = 1  # the campaign ran to its end and no recorded drop succeeded
EXIT_STOPPED = 3     # stopped early (a declined release, the index or the drop's environment)


def build_parser() -> Parser:
    p = Parser(prog="bench-campaign", description="Drop campaigns: run, resume, report.")
    sub = p.add_subparsers(dest="cmd", required=True, parser_class=Parser)
    r = sub.add_parser("run", help="run (or --resume) a campaign file into DIR")
    r.add_argument("file", metavar="FILE", help="campaign YAML")
    r.add_argument("--out", required=True, metavar="DIR", help="campaign folder (index, runs)")
    r.add_argument("--resume", action="store_true", help="continue the campaign in DIR")
    g = r.add_mutually_exclusive_group()
    g.add_argument("--workers", type=int, metavar="N",
                   help="offline: local Dask workers (default: the CPU count; 0: in-process)")
    g.add_argument("--scheduler", metavar="ADDRESS",
                   help="offline: an existing Dask scheduler, e.g. tcp://10.0.0.5:8786")
    r.add_argument("--yes", action="store_true", help="rig: do not ask before each release")
    r.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    r.add_argument("--quiet", action="store_true", help="no progress bar or drop lines")
    add_live_arguments(r)  # loop modes: every drop streamed to Foxglove, one server for all
    q = sub.add_parser("report", help="statistics and figures of a campaign folder")
    q.add_argument("dir", metavar="DIR")
    q.add_argument("--json", action="store_true", help="print the report as one JSON object")
    q.add_argument("--out", metavar="REPORT.md", help="Markdown file (default: DIR/report.md)")
    q.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    return p


def _run(a) -> int:
    from .campaign.file import load_campaign
    from .campaign.runner import CampaignStateError, Runner
    c = load_campaign(a.file)
    if c.mode != "offline" and (a.workers is not None or a.scheduler):
        raise UsageError(f"--workers/--scheduler: only for mode offline (the campaign is "
                         f"{c.mode}: one drop at a time)")
    if a.workers is not None and a.workers < 0:
        raise UsageError(f"--workers: must be >= 0, got {a.workers}")
    if a.live is not None and c.mode == "offline":
        raise UsageError("--live: only for the loop modes (lockstep, realtime, rig); offline "
                         "drops log nothing to stream")
    confirm = None
    if c.mode == "rig" and not a.yes:
        if not sys.stdin.isatty():
            raise UsageError("mode rig asks before each release: run it on a terminal or pass "
                             "--yes")
        confirm = ask_operator
    runner = Runner(c, Path(a.out), resume=a.resume, workers=a.workers, scheduler=a.scheduler,
                    progress=not a.quiet, confirm=confirm)
    live = None
    try:
        # every check before anything is made: --out's state, --scheduler, the bench config,
        # the --live port; the folder and its index come with the first drop's engine up
        runner.prepare()
        runner.live = live = open_live(a)  # port taken: LiveError, exit 2
        s = runner.run()
    except CampaignStateError as e:
        raise UsageError(str(e)) from None
    finally:
        if live is not None:
            live.close()
    if a.json:
        print(json.dumps(s))
    else:
        print(f"campaign {s['campaign']} ({s['mode']}): {s['recorded']}/{s['planned']} drops "
              f"recorded ({s['ran']} now, {s['failed']} failed), {s['remaining']} remaining; "
              f"index {s['index']}")
    if s["stopped"]:
        print(f"bench-campaign: stopped: {s['stopped']}; `bench-campaign run {a.file} --out "
              f"{a.out} --resume` continues", file=sys.stderr)
        if s["stopped"].startswith("interrupted"):
            name = s["stopped"].split("(")[-1].rstrip(")")
            return 128 + int(getattr(signal, name, signal.SIGINT))
        return EXIT_STOPPED
    if s["recorded"] and s["failed"] == s["recorded"]:
        print(f"bench-campaign: every drop failed ({s['failed']} of {s['recorded']}): see the "
              "reasons in the index or the report before drawing conclusions", file=sys.stderr)
        return EXIT_ALL_FAILED
    return 0


def _report(a) -> int:
    from .campaign.report import build, jsonable, markdown
    rep = build(a.dir, figures=not a.no_figures)
    md_path = Path(a.out) if a.out else Path(a.dir) / "report.md"
    # figure links relative to where the Markdown lands
    rel = os.path.relpath(Path(a.dir), md_path.parent)
    text = markdown({**rep, "figures": [os.path.join(rel, f) if rel != "." else f
                                        for f in rep["figures"]]})
    try:
        md_path.write_text(text)
    except OSError as e:
        where = f"--out {md_path}" if a.out else f"{md_path} (--out REPORT.md writes elsewhere)"
        raise UsageError(f"{where}: not writable: {e.strerror or e}") from None
    if a.json:
        print(json.dumps(jsonable(rep)))
    else:
        sys.stdout.write(text)
    return 0


def _main(argv) -> int:
    a = build_parser().parse_args(argv)
    return _run(a) if a.cmd == "run" else _report(a)


def main(argv=None) -> int:
    from controller.registry import ConfigError as ControllerConfigError
    from sim_plant.rig import RigError

    from .campaign.file import CampaignError
    from .campaign.index import IndexFileError
    from .campaign.report import ReportError
    from .config import ConfigError
    return run_cli("bench-campaign", _main, argv, (CampaignError, IndexFileError, ReportError,
                                                    ConfigError, LiveError, RigError,
                                                    ControllerConfigError))


if __name__ == "__main__":
    sys.exit(main())
