"""The live view's server process: `python -m bench.live_server --host H --port P`.

Started by bench.live.LiveView. Serves the Foxglove WebSocket protocol (foxglove-sdk) with one
channel per log topic, advertised with the log's own JSON schemas (bench/log_schema.py), and
publishes the frames read from stdin (bench.live.FRAME + the JSON payload). First line on stdout:
`ready PORT`, or one error line and exit 2 (port taken); then `subscribed` when a client first
subscribes. Ends when stdin closes (the run's process closed it, or died), or when the parent
process is gone; Ctrl-C at the terminal does not end it.
"""
from __future__ import annotations

import argparse
import os
import select
import signal
import sys
import time

LINGER_S = 0.5  # after the end of the stream, before the server stops (no flush in the SDK)


def _serve(fd: int, channels: list, parent: int) -> None:
    from .live import FRAME
    buf = bytearray()
    head = FRAME.size
    while True:
        # a timeout to notice a parent that died with the pipe still open somewhere
        if not select.select([fd], [], [], 1.0)[0]:
            if parent and os.getppid() != parent:
                return
            continue
        chunk = os.read(fd, 1 << 16)
        if not chunk:
            time.sleep(LINGER_S)  # the last messages still on their way to the clients
            return
        buf += chunk
        pos = 0
        while len(buf) - pos >= head:
            idx, log_ns, n = FRAME.unpack_from(buf, pos)
            if len(buf) - pos - head < n:
                break
            data = bytes(buf[pos + head:pos + head + n])
            pos += head + n
            if idx < len(channels):
                channels[idx].log(data, log_time=log_ns)
        del buf[:pos]


def serve(argv=None) -> int:
    p = argparse.ArgumentParser(prog="bench.live_server")
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, default=8765)
    p.add_argument("--parent", type=int, default=0)
    a = p.parse_args(argv)
    # Ctrl-C at the terminal reaches the whole group: the run goes fail-safe and keeps logging,
    # and the view must keep showing it; this process ends when the run closes its pipe
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:  # never in the way of the run's processes: lowest priority, any CPU
        os.nice(10)
        os.sched_setaffinity(0, range(os.cpu_count() or 1))
    except (OSError, AttributeError):
        pass
    import foxglove

    from .log_schema import TOPICS
    foxglove.set_log_level("ERROR")
    class Listener:  # the first subscription: one line (bench-replay waits for a viewer)
        told = False

        def on_subscribe(self, client, channel):
            if not Listener.told:
                Listener.told = True
                try:
                    print("subscribed", flush=True)
                except OSError:
                    pass  # (nobody reads it)
    try:
        server = foxglove.start_server(name="dropbench", host=a.host, port=a.port,
                                       server_listener=Listener())
    except Exception as e:  # FoxgloveError: "Failed to bind port: Address already in use"
        msg = str(e).splitlines()[0] if str(e) else type(e).__name__
        print(f"cannot serve the live view: {msg.replace('FoxgloveError: ', '')}", flush=True)
        return 2
    print(f"ready {server.port}", flush=True)  # (first: no subscription before the channels)
    # from here nobody reads our stderr (it told the run why a start failed)
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 2)
    channels = [foxglove.Channel(topic, schema=schema) for topic, (_, schema) in TOPICS.items()]
    try:
        _serve(sys.stdin.fileno(), channels, a.parent)
    finally:
        server.stop()
    return 0


if __name__ == "__main__":
    sys.exit(serve())
