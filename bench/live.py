"""The live view: the run's records streamed to Foxglove while it runs, off the loop's path.

    view = LiveView("127.0.0.1", 8765, rate_hz=100.0)   # LiveError if the port is taken
    DropRun(..., log_tee=view)   # McapLog(tee=view): its writer thread hands each record over
    ...
    view.close()

The Foxglove WebSocket server (`foxglove-sdk`) runs in a process of its own
(`python -m bench.live_server`): its threads never share the loop's GIL or scheduling class, and a
client that connects, stalls or leaves touches only that process. This side is the tee McapLog's
writer thread calls with each record written (topic, log_time ns, the JSON bytes already encoded
for the log): it keeps one record per topic every 1/rate_hz of log time (/state and /events all),
and writes it, framed, to the server's stdin without ever blocking: a full pipe keeps the frames
in a bounded buffer, beyond that they are dropped and counted (the log is never affected). The
server exits when that pipe closes, so a bench-run killed -9 leaves no server behind.
"""
from __future__ import annotations

import heapq
import os
import select
import struct
import subprocess
import sys
import time

from .log_schema import TOPICS
from .mcap_file import encode

DEFAULT_ADDRESS = "127.0.0.1:8765"
DEFAULT_RATE_HZ = 100.0
UNDECIMATED = frozenset(("/state", "/events"))
TOPIC_LIST = tuple(TOPICS)
FRAME = struct.Struct("<BQI")  # topic index in TOPIC_LIST, log_time (ns), payload bytes
PENDING_MAX = 4 << 20  # frames kept while the server's pipe is full (bytes)


class LiveError(Exception):
    """The live view cannot start (bad address, port taken, no server): one line, exit 2."""


def parse_address(text: str, what: str = "--live") -> tuple[str, int]:
    """`HOST:PORT` (`[v6]:PORT`), `:PORT` or `PORT` (host 127.0.0.1)."""
    host, sep, port = str(text).rpartition(":")
    if not sep:
        host, port = "", text
    host = host.strip("[]") or "127.0.0.1"
    try:
        p = int(port)
    except ValueError:
        raise LiveError(f"{what} {text}: expected HOST:PORT, got port {port!r}") from None
    if not 0 <= p <= 65535:
        raise LiveError(f"{what} {text}: port {p} outside 0..65535")
    return host, p


class Decimator:
    """`keep(topic, log_ns)`: at most one record per topic per `period_ns` of log time, on a
    grid (back on it after a gap of more than a period). A record more than a period older than
    the grid's next slot is a new run's (a campaign's next drop: lockstep drops run faster than
    their log time, so the next one's log starts before the last one's ended): the grid starts
    again there, rather than dropping that run's records until its time catches up."""

    def __init__(self, period_ns: int):
        self.period = int(period_ns)
        self._next: dict[str, int] = {}

    def __call__(self, topic: str, log_ns: int) -> bool:
        nxt, p = self._next.get(topic), self.period
        if nxt is not None and nxt - p <= log_ns < nxt:
            return False
        self._next[topic] = log_ns + p if nxt is None or log_ns >= nxt + p or log_ns < nxt - p \
            else nxt + p
        return True


class LiveView:
    """The server process and the decimating tee that feeds it (callable: McapLog's `tee`)."""

    def __init__(self, host: str = "127.0.0.1", port: int = 8765,
                 rate_hz: float = DEFAULT_RATE_HZ, startup_timeout_s: float = 60.0):
        if not rate_hz > 0:
            raise LiveError(f"--live-rate {rate_hz!r}: must be > 0")
        self.host, self.rate_hz = host, float(rate_hz)
        self._keep = Decimator(int(round(1e9 / self.rate_hz)))
        self._index = {t: i for i, t in enumerate(TOPIC_LIST)}
        self._pending = bytearray()
        self.sent = self.dropped = self.skipped = self.unsent = 0
        self.error: str | None = None
        where = f"--live {host}:{port}"
        try:
            self.proc = subprocess.Popen(
                [sys.executable, "-m", "bench.live_server", "--host", host, "--port", str(port),
                 "--parent", str(os.getpid())],
                stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        except OSError as e:
            raise LiveError(f"{where}: cannot start the live server: {e}") from None
        line = self._first_line(startup_timeout_s)
        if not line.startswith("ready "):
            self._reap()
            err = [ln for ln in self.proc.stderr.read().decode(errors="replace").splitlines()
                   if ln.strip()]
            self.proc.stderr.close()
            raise LiveError(f"{where}: {line or 'the live server did not start'}"
                            + (f": {err[-1].strip()}" if err and not line else ""))
        self.proc.stderr.close()  # (the server sends it to /dev/null from here)
        self.port = int(line.split()[1])
        self.url = f"ws://{f'[{host}]' if ':' in host else host}:{self.port}"
        self._fd = self.proc.stdin.fileno()
        os.set_blocking(self._fd, False)

    def _first_line(self, timeout_s: float) -> str:
        fd = self.proc.stdout.fileno()
        buf = b""
        t_end = time.monotonic() + timeout_s
        while b"\n" not in buf:
            left = t_end - time.monotonic()
            if left <= 0 or not select.select([fd], [], [], left)[0]:
                return "the live server did not answer within %g s" % timeout_s
            chunk = os.read(fd, 4096)
            if not chunk:
                break
            buf += chunk
        self._rest = buf[buf.index(b"\n") + 1:] if b"\n" in buf else b""
        return buf.decode(errors="replace").strip().splitlines()[0] if buf.strip() else ""

    def wait_for_client(self, timeout_s: float | None = None, settle_s: float = 0.5) -> bool:
        """Until a client subscribes to a channel (True), then `settle_s` more (a client
        subscribes to its topics one after the other), or `timeout_s` (None: no limit)."""
        fd = self.proc.stdout.fileno()
        t_end = None if timeout_s is None else time.monotonic() + timeout_s
        while b"subscribed" not in self._rest:
            left = None if t_end is None else max(0.0, t_end - time.monotonic())
            if not select.select([fd], [], [], left)[0]:
                return False
            chunk = os.read(fd, 4096)
            if not chunk:
                return False  # the server ended
            self._rest += chunk
        time.sleep(settle_s)
        return True

    # --- the tee (McapLog's writer thread) ------------------------------------------------------
    def __call__(self, topic: str, log_ns: int, data: bytes) -> None:
        if topic not in UNDECIMATED and not self._keep(topic, log_ns):
            self.skipped += 1
            return
        if self.error is not None:
            return
        if len(self._pending) > PENDING_MAX:
            self.dropped += 1  # the server does not keep up: the live view loses, not the run
            return
        self._pending += FRAME.pack(self._index[topic], log_ns, len(data))
        self._pending += data
        self.sent += 1
        self._flush()

    def _flush(self) -> None:
        try:
            n = os.write(self._fd, self._pending)
        except BlockingIOError:
            return
        except OSError as e:  # the server process is gone: the run goes on without it
            self.error = f"live server lost: {e.strerror or e}"
            self._pending.clear()
            return
        del self._pending[:n]

    # --- end --------------------------------------------------------------------------------------
    def close(self, timeout_s: float = 5.0) -> dict:
        """Send what is left (briefly), close the pipe (the server then exits), reap it."""
        if self.proc.stdin is not None and not self.proc.stdin.closed:
            t_end = time.monotonic() + 1.0
            while self._pending and self.error is None and time.monotonic() < t_end:
                self._flush()
                if self._pending:
                    select.select([], [self._fd], [], 0.05)
            self.unsent = len(self._pending)  # bytes the server did not take in time
            try:
                self.proc.stdin.close()
            except OSError:
                pass
        self._reap(timeout_s)
        self.proc.stdout.close()
        return self.stats()

    def _reap(self, timeout_s: float = 5.0) -> None:
        try:
            if self.proc.stdin and not self.proc.stdin.closed:
                self.proc.stdin.close()
        except OSError:
            pass
        try:
            self.proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()

    def stats(self) -> dict:
        return {"url": getattr(self, "url", None), "sent": self.sent, "dropped": self.dropped,
                "decimated": self.skipped, "unsent_bytes": self.unsent, "error": self.error}

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


# --- the CLIs' side -----------------------------------------------------------------------------

def add_arguments(p) -> None:
    """`--live [HOST:PORT]` and `--live-rate HZ` (bench-run, bench-replay, bench-campaign)."""
    p.add_argument("--live", nargs="?", const=DEFAULT_ADDRESS, default=None, metavar="HOST:PORT",
                   help=f"stream to Foxglove over WebSocket (default {DEFAULT_ADDRESS})")
    from .cli_common import number
    p.add_argument("--live-rate", type=number(gt=0.0), default=DEFAULT_RATE_HZ, metavar="HZ",
                   help="live messages per topic and second (/state, /events: all); default "
                        f"{DEFAULT_RATE_HZ:g}")


def open_live(args) -> LiveView | None:
    """The LiveView the parsed `args` ask for (None without --live); LiveError if it cannot
    serve (port taken): raised before anything else starts."""
    if args.live is None:
        return None
    host, port = parse_address(args.live)
    view = LiveView(host, port, args.live_rate)
    print(f"live view: {view.url} (Foxglove: Open connection, Foxglove WebSocket)",
          file=sys.stderr)
    if not _loopback(host):  # asked for, so served; but the run's data now leave the machine
        print(f"live view: warning: {host} is not a loopback address: anyone who can reach it "
              "can watch the run (no authentication)", file=sys.stderr)
    return view


def _loopback(host: str) -> bool:
    import ipaddress
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:  # a host name: it may resolve anywhere
        return False


def play(log, view: LiveView, speed: float = 1.0, sleep=time.sleep,
         clock=time.perf_counter) -> dict:
    """Stream a read log (bench.mcap_read.LogData) to `view` at its own pace (`speed` times it):
    every channel merged in log_time order, each message sent when its log time comes, with
    its log time (so Foxglove shows the drop's own clock). `messages`: the log's messages
    handed to `view`, not what it sent on (a LiveView decimates: its `stats()["sent"]`)."""
    if not (speed > 0 and speed < float("inf")):
        raise LiveError(f"--speed {speed!r}: must be a positive number")

    def stream(topic, msgs):
        return ((ns, topic, obj) for ns, obj in msgs)
    streams = [stream(topic, msgs) for topic, msgs in log.messages.items() if topic in TOPICS]
    n, t0, ns0 = 0, None, None
    for ns, topic, obj in heapq.merge(*streams, key=lambda r: r[0]):
        if t0 is None:
            t0, ns0 = clock(), ns
        wait = t0 + (ns - ns0) * 1e-9 / speed - clock()
        if wait > 0:
            sleep(wait)
        view(topic, ns, encode(obj))
        n += 1
    return {"messages": n, "wall_s": clock() - t0 if t0 is not None else 0.0,
            "log_s": (ns - ns0) * 1e-9 if n else 0.0, "speed": speed}
