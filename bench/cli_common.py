"""What every console script shares: the one-line error (exit 2) and the shared arguments.

    p = Parser(prog="bench-x", description="...")
    add_drop(p); add_rig(p); add_config(p, "bench"); add_bus(p); add_json(p)
    def body(argv): a = p.parse_args(argv); ...; return 0
    def main(argv=None): return run_cli("bench-x", body, argv)

Bad arguments (`--no-such-flag`, `--drop x`) and bad input files (any `bench.schema.SchemaError`:
bench config, rig, calibration, controller config, bus; plus the `input_errors` given) are one
line on stderr, `PROG: error: ...`, and exit code 2, never a usage block or a traceback.
"""
from __future__ import annotations

import argparse
import math
import os
import signal
import sys
from typing import Callable, Sequence

from .schema import CONTROLLERS, STACK_ACTUATORS, SchemaError

__all__ = ["CONTROLLERS", "UsageError", "Parser", "run_cli", "number", "add_drop", "add_rig",
           "add_config", "add_bus", "add_json", "add_controller", "add_actuator",
           "output_file", "PLOT_SUFFIXES", "YAML_SUFFIXES"]


class UsageError(Exception):
    """A bad argument or input: printed as one line, exit code 2."""


class Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, no usage dump
        raise UsageError(message)

    def parse_args(self, args=None, namespace=None):
        # an unknown option is named before a missing required one: `--dorp 0.4` says so,
        # not only that --drop is missing (argparse checks the required ones first)
        argv = list(sys.argv[1:] if args is None else args)
        options = self._option_string_actions
        subs = (self._subparsers._group_actions[0].choices if self._subparsers is not None
                else {})
        for a in argv:
            if a == "--":
                break
            if a in subs:  # the subcommand: the options after it are its own
                options, subs = subs[a]._option_string_actions, {}
                continue
            name = a.split("=", 1)[0]
            if name.startswith("--") and not any(o.startswith(name) for o in options):
                self.error(f"unrecognized arguments: {a}")
        return super().parse_args(argv, namespace)


EXIT_READER_LEFT = 141

def run_cli(prog: str, body: Callable[[list], int], argv: Sequence[str] | None,
            input_errors: tuple[type[BaseException], ...] = ()) -> int:
    """Run a CLI body; UsageError, every SchemaError and the given input-file errors become
    `prog: error: <first line>` on stderr and exit 2, never a traceback."""
    try:
        return body(list(sys.argv[1:] if argv is None else argv))
    except BrokenPipeError:
        # the reader left (`| head`): nothing to report, and nothing more to write at exit;
        # the status of a tool SIGPIPE ended (128 + 13), not 1: bench-run's 1 is a fault
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_READER_LEFT
    except UsageError as e:
        print(f"{prog}: error: {e}", file=sys.stderr)
        return 2
    except (SchemaError, *input_errors) as e:
        msg = str(e).splitlines()[0] if str(e) else type(e).__name__
        print(f"{prog}: error: {msg}", file=sys.stderr)
        return 2


def number(gt: float | None = None, ge: float | None = None, le: float | None = None,
           integer: bool = False) -> Callable[[str], float]:
    """argparse type: a finite number (an integer with `integer`), > gt / >= ge, <= le
    (argparse names the argument: `argument --drop: must be > 0, got '-1'`)."""
    def conv(text: str):
        try:
            v = int(text) if integer else float(text)
        except ValueError:
            kind = "an integer" if integer else "a number"
            raise argparse.ArgumentTypeError(f"expected {kind}, got {text!r}") from None
        if not math.isfinite(v) or (gt is not None and v <= gt) or (ge is not None and v < ge):
            bound = f"> {gt:g}" if gt is not None else f">= {ge:g}" if ge is not None else "finite"
            raise argparse.ArgumentTypeError(f"must be {bound}, got {text!r}")
        if le is not None and v > le:
            raise argparse.ArgumentTypeError(f"must be <= {le:g}, got {text!r}")
        return v
    return conv


def add_drop(p: argparse.ArgumentParser, required: bool = True, default: float | None = None,
             limit: str = "the rig's limit") -> None:
    p.add_argument("--drop", type=number(gt=0.0), required=required, default=default,
                   metavar="M", help=f"drop height in m, up to {limit}"
                   + (f" (default {default:g})" if default is not None else ""))


def add_rig(p: argparse.ArgumentParser) -> None:
    p.add_argument("--rig", metavar="FILE", default=None,
                   help="rig YAML (default: the packaged sim_plant/rigs/default.yaml)")


_CONFIG_HELP = {"bench": "bench YAML over bench/default.yaml (default: bench/default.yaml)",
                "controller": "controller config YAML over controller/defaults.yaml"}


def add_config(p: argparse.ArgumentParser, kind: str = "bench") -> None:
    """`--config FILE`: a bench config (bench-run) or a controller config (offline tools)."""
    p.add_argument("--config", metavar="FILE", default=None, help=_CONFIG_HELP[kind])


def add_bus(p: argparse.ArgumentParser, default: str | None = None) -> None:
    p.add_argument("--bus", metavar="INTERFACE:CHANNEL", default=default,
                   help="unixcan / virtual / socketcan and a channel"
                   + (f" (default {default})" if default else ""))


def add_json(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", action="store_true", help="print one JSON object")


def add_controller(p: argparse.ArgumentParser, default: str | None = None, help: str = "") -> None:
    p.add_argument("--controller", choices=CONTROLLERS, default=default,
                   help=help or "control law")


def add_actuator(p: argparse.ArgumentParser, choices: Sequence[str] = STACK_ACTUATORS,
                 default: str | None = None, help: str = "") -> None:
    p.add_argument("--actuator", choices=tuple(choices), default=default, help=help or None)


PLOT_SUFFIXES = (".png", ".pdf", ".svg")
YAML_SUFFIXES = (".yaml", ".yml")


def output_file(opt: str, path: str | os.PathLike, suffixes: Sequence[str],
                inputs: Sequence[str | os.PathLike] = ()) -> None:
    """Refuse, before any work, an output file the tool would fail on or should not write: a
    name without one of `suffixes`, one of the tool's `inputs` (a log or rig it reads), a
    folder, or a place that cannot be written. A file made for the check is removed again; an
    existing one is opened to append, not changed."""
    name = os.fspath(path)
    if not name.lower().endswith(tuple(suffixes)):
        kinds = ", ".join(suffixes[:-1]) + (" or " if len(suffixes) > 1 else "") + suffixes[-1]
        raise UsageError(f"{opt} {name}: expected a {kinds} file name")
    for src in inputs:
        try:
            if os.path.samefile(name, src):
                raise UsageError(f"{opt} {name}: is an input of this run ({os.fspath(src)}): "
                                 "it would be overwritten")
        except OSError:  # either missing: not the same file
            pass
    try:
        try:
            with open(name, "x"):
                pass
        except FileExistsError:
            with open(name, "a"):
                pass
            return
    except OSError as e:
        raise UsageError(f"{opt} {name}: cannot write: {e.strerror or e}") from None
    os.unlink(name)


def output_folder(opt: str, path: str | os.PathLike) -> bool:
    """Make, before any work, the folder a tool writes its runs into, and refuse one it cannot
    use (a file of that name, a place it cannot be made or written). -> True if it was made."""
    p = os.fspath(path)
    if os.path.exists(p) and not os.path.isdir(p):
        raise UsageError(f"{opt} {p}: a file, not a folder")
    made = not os.path.exists(p)
    try:
        os.makedirs(p, exist_ok=True)
        if not os.access(p, os.W_OK | os.X_OK):
            raise PermissionError(13, "Permission denied")
    except OSError as e:
        raise UsageError(f"{opt} {p}: folder not writable: {e.strerror or e}") from None
    return made


def ask_operator(prompt: str) -> bool:
    """y/yes on the terminal before a release (bench-run's lab config, bench-campaign's rig
    mode). Ctrl-C at the question means no: the run's handler only sets a flag, and input()
    would keep waiting for Enter."""
    sys.stderr.write("\n")
    old_int = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        return input(prompt).strip().lower() in ("y", "yes")
    except (EOFError, KeyboardInterrupt):
        return False
    finally:
        signal.signal(signal.SIGINT, old_int)
