"""Judge the SocketCAN tier from the junit XML the guest pytest wrote.

    python junit_summary.py RESULT.xml

Prints one line with the counts; exit 0 only when at least one test ran, none failed or errored,
and none was skipped for lack of vcan0 (a tier that skips itself has not run). Stdlib only.
"""

from __future__ import annotations

import sys
import xml.etree.ElementTree as ET

NO_VCAN = "no SocketCAN vcan0"


def summarize(path: str) -> tuple[bool, str]:
    try:
        root = ET.parse(path).getroot()
    except FileNotFoundError:
        return False, f"no result file {path}: the guest pytest did not run"
    except ET.ParseError as e:
        return False, f"{path}: unreadable junit XML ({e})"
    cases = list(root.iter("testcase"))
    failed = sum(1 for c in cases if c.find("failure") is not None)
    errors = sum(1 for c in cases if c.find("error") is not None)
    skips = [c.find("skipped") for c in cases if c.find("skipped") is not None]
    no_vcan = sum(1 for s in skips if NO_VCAN in (s.get("message") or ""))
    ran = len(cases) - len(skips)
    passed = ran - failed - errors
    line = (f"{ran} SocketCAN tests ran: {passed} passed, {failed} failed, {errors} errors, "
            f"{len(skips)} skipped ({no_vcan} for lack of vcan0)")
    for s in skips:
        line += f"\n  skipped: {s.get('message')}"
    ok = ran > 0 and failed == 0 and errors == 0 and no_vcan == 0
    if ran == 0:
        line += "\n  no SocketCAN test ran"
    return ok, line


def main(argv: list[str]) -> int:
    if len(argv) != 2:
        print("usage: junit_summary.py RESULT.xml", file=sys.stderr)
        return 2
    ok, line = summarize(argv[1])
    print(line)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv))
