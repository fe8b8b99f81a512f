"""What every bench CLI shares: bad arguments and bad input files are one line and exit 2."""
from __future__ import annotations

import argparse
import sys
from typing import Callable, Sequence

from controller.registry import NAMES as CONTROLLERS  # noqa: F401  (the CLIs' --controller choices)


class UsageError(Exception):
    """A bad argument or input: printed as one line, exit code 2."""


class Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, no usage dump
        raise UsageError(message)


def run_cli(prog: str, body: Callable[[list], int], argv: Sequence[str] | None,
            input_errors: tuple[type[BaseException], ...] = ()) -> int:
    """Run a CLI body; UsageError and the given input-file errors become `prog: error: <first
    line>` on stderr and exit 2, never a traceback."""
    try:
        return body(list(sys.argv[1:] if argv is None else argv))
    except UsageError as e:
        print(f"{prog}: error: {e}", file=sys.stderr)
        return 2
    except input_errors as e:
        msg = str(e).splitlines()[0] if str(e) else type(e).__name__
        print(f"{prog}: error: {msg}", file=sys.stderr)
        return 2
