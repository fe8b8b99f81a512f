"""A minimal Foxglove WebSocket protocol client (ws-protocol v1), on `websockets` (test extra):
it subscribes to every channel advertised and keeps what arrives. The live view's tests use it,
and bench-perf's live stall variant runs it as the viewer (`python -m bench.perf.ws_client PORT`:
one JSON line of counts when its server ends).

The protocol is `foxglove.websocket.v1`; foxglove-sdk's server (0.30) accepts it only under its
newer name `foxglove.sdk.v1` (the same messages): the client offers both, like the Foxglove app."""
from __future__ import annotations

import json
import socket
import struct
import threading
import time

from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
OP_MESSAGE_DATA = 0x01


def free_port() -> int:
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


class Client(threading.Thread):
    """Connects to ws://127.0.0.1:port (retrying until `timeout_s`), subscribes to everything.
    `stall_after`: stop reading after that many messages (a stalled client), `leave_after`:
    disconnect after that many."""

    def __init__(self, port: int, timeout_s: float = 60.0, stall_after: int | None = None,
                 leave_after: int | None = None):
        super().__init__(daemon=True)
        self.url = f"ws://127.0.0.1:{port}"
        self.timeout_s = timeout_s
        self.stall_after, self.leave_after = stall_after, leave_after
        self.channels: dict[int, dict] = {}  # channel id -> advertisement
        self.subs: dict[int, int] = {}  # subscription id -> channel id
        self.messages: dict[str, list] = {}  # topic -> [(log_time_ns, obj)]
        self.received_at: dict[str, list] = {}  # topic -> [time.monotonic() at reception]
        self.n = 0
        self.connected = threading.Event()
        self.stop = threading.Event()
        self.error: str | None = None
        self.subprotocol = None

    def _connect(self):
        t_end = time.monotonic() + self.timeout_s
        while True:
            try:
                return connect(self.url, subprotocols=SUBPROTOCOLS, open_timeout=5,
                               max_size=None)
            except (OSError, TimeoutError) as e:
                if time.monotonic() > t_end or self.stop.is_set():
                    raise TimeoutError(f"{self.url}: {e}") from None
                time.sleep(0.05)

    def run(self):
        try:
            with self._connect() as ws:
                self.subprotocol = ws.subprotocol
                self.connected.set()
                while not self.stop.is_set():
                    if self.stall_after is not None and self.n >= self.stall_after:
                        self.stop.wait()  # connected, reading nothing
                        break
                    if self.leave_after is not None and self.n >= self.leave_after:
                        break
                    try:
                        msg = ws.recv(timeout=0.2)
                    except TimeoutError:
                        continue
                    self._handle(ws, msg)
        except ConnectionClosed:
            pass  # the server went away (end of the run)
        except Exception as e:  # reported to the test
            self.error = f"{type(e).__name__}: {e}"

    def _handle(self, ws, msg):
        if isinstance(msg, str):
            d = json.loads(msg)
            if d.get("op") == "advertise":
                new = []
                for ch in d["channels"]:
                    self.channels[ch["id"]] = ch
                    sid = len(self.subs) + 1
                    self.subs[sid] = ch["id"]
                    new.append({"id": sid, "channelId": ch["id"]})
                ws.send(json.dumps({"op": "subscribe", "subscriptions": new}))
            return
        if msg[0] != OP_MESSAGE_DATA:
            return
        sid, log_ns = struct.unpack_from("<IQ", msg, 1)
        topic = self.channels[self.subs[sid]]["topic"]
        self.messages.setdefault(topic, []).append((log_ns, json.loads(msg[13:])))
        self.received_at.setdefault(topic, []).append(time.monotonic())
        self.n += 1

    def topics(self) -> set:
        return {ch["topic"] for ch in self.channels.values()}


def main(argv=None) -> int:
    import sys
    port = int((argv or sys.argv[1:])[0])
    c = Client(port)
    c.run()  # (in this thread: until the server ends)
    print(json.dumps({"messages": c.n, "topics": sorted(c.topics()), "error": c.error}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
