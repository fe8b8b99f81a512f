"""`unixcan`: a broadcast CAN bus among local processes over Unix domain sockets. No network.

    bus = can.Bus(interface="unixcan", channel="bench")      # via the can.interface entry point

Every node binds a SOCK_SEQPACKET listening socket in `<base>/<channel>/` and connects to every
other socket it finds there; each frame it sends goes to every peer (not to itself, like a CAN
controller without loopback). SEQPACKET rather than DGRAM: datagram receive queues are capped at
net.unix.max_dgram_qlen (often 10 packets), a seqpacket connection is limited by socket memory
(hundreds of frames), so a loop that stalls for a few ms does not lose frames.

A frame to a peer whose buffer is full is dropped for that peer and counted (`tx_dropped`), as a
real receiver's overflow would be: sending never blocks.

Discovery: a new node connects to every socket in the directory; the others notice the pending
connection on their listening socket (one epoll poll per send) and connect back. A peer that has
vanished is forgotten (its stale socket file removed).

Controller state (`drivers.canerr.CtrlState`: error-active, error-warning, error-passive, bus-off;
`bus.state` gives python-can's nearest BusState) can be simulated with `bus.set_state(...)` on this
node, or from any process with
`inject_bus_state(channel, state, node=...)`. Entering a state queues the SocketCAN-style error
frame (see drivers.canerr) for the node's own receiver. While BUS_OFF, `send` raises
can.CanOperationError and received data frames are discarded.

Time stamps: a frame carries the time it was put on the bus (`time.time()` in the sending
node, just before the send that puts it in every peer's receive queue), and a received frame's
`timestamp` is that time: its arrival, what a SocketCAN socket's kernel time stamp gives (and
python-can's virtual bus, which stamps at send), without a clock read per frame received.

Base directory: $DROPBENCH_UNIXCAN_DIR, else $XDG_RUNTIME_DIR/dropbench-unixcan, else
<tmp>/dropbench-unixcan-<uid>.
"""
from __future__ import annotations

import collections
import os
import re
import select
import socket
import struct
import tempfile
import time

import can
from can import BusState

from drivers.canerr import CtrlState, error_frame_for_state

_HDR = struct.Struct("<BdIBB")         # kind, timestamp, arbitration_id, flags, dlc
_HDR_SIZE = _HDR.size
_KIND_FRAME = 0
_KIND_STATE = 1
_F_EXT, _F_RTR, _F_ERR, _F_FD, _F_BRS, _F_ESI = (1 << i for i in range(6))
_STATE_CODE = {s: i for i, s in enumerate(CtrlState)}
_BUS_OFF = CtrlState.BUS_OFF  # (an enum member's class lookup costs more than the frame's test)
_CODE_STATE = {v: k for k, v in _STATE_CODE.items()}
_NAME_RE = re.compile(r"^[A-Za-z0-9_.-]{1,64}$")
_RESCAN_S = 0.5


def base_dir() -> str:
    d = os.environ.get("DROPBENCH_UNIXCAN_DIR")
    if d:
        return d
    rt = os.environ.get("XDG_RUNTIME_DIR")
    if rt and os.path.isdir(rt):
        return os.path.join(rt, "dropbench-unixcan")
    return os.path.join(tempfile.gettempdir(), f"dropbench-unixcan-{os.getuid()}")


def channel_dir(channel: str) -> str:
    if not isinstance(channel, str) or not _NAME_RE.match(channel):
        raise ValueError(f"unixcan: channel {channel!r} must be 1-64 characters of "
                         "letters, digits, '_', '.', '-'")
    return os.path.join(base_dir(), channel)


def _pack(msg: can.Message) -> bytes:
    if msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame or msg.is_fd \
            or msg.bitrate_switch or msg.error_state_indicator:
        flags = ((_F_EXT if msg.is_extended_id else 0) | (_F_RTR if msg.is_remote_frame else 0)
                 | (_F_ERR if msg.is_error_frame else 0) | (_F_FD if msg.is_fd else 0)
                 | (_F_BRS if msg.bitrate_switch else 0)
                 | (_F_ESI if msg.error_state_indicator else 0))
    else:
        flags = 0  # a classic standard data frame (every frame of the bench's): no flag to add
    # the bus's own time, not the message's: a frame sent again (a replay) arrives now
    return _HDR.pack(_KIND_FRAME, time.time(), msg.arbitration_id, flags,
                     msg.dlc) + bytes(msg.data)


class UnixCanBus(can.BusABC):
    """python-can interface `unixcan` (see module docstring)."""

    def __init__(self, channel: str = "default", can_filters=None, node: str = "node",
                 receive_own_messages: bool = False, **kwargs):
        self._dir = channel_dir(channel)
        if not _NAME_RE.match(node):
            raise ValueError(f"unixcan: node name {node!r} must be letters, digits, '_.-'")
        self.channel_info = f"unixcan {channel} ({self._dir})"
        self.channel = channel
        self.node = node
        self._own = receive_own_messages
        self._name = f"{node}-{os.getpid()}-{os.urandom(3).hex()}.sock"
        self._path = os.path.join(self._dir, self._name)
        if len(self._path.encode()) > 107:     # sun_path limit
            raise can.CanInitializationError(
                f"unixcan: socket path {self._path} is longer than 107 bytes; "
                "set DROPBENCH_UNIXCAN_DIR to a shorter directory")
        self._listen = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        # bind under a name scans ignore, listen, then rename into place: a peer never finds a
        # socket that is not listening yet (it would take it for a dead node's and remove it)
        tmp = self._path[:-len(".sock")] + ".new"
        try:
            for attempt in range(3):
                os.makedirs(self._dir, mode=0o700, exist_ok=True)
                try:
                    self._listen.bind(tmp)
                    break
                except FileNotFoundError:  # the last node to leave took the folder away
                    if attempt == 2:
                        raise
            self._listen.listen(64)
            os.rename(tmp, self._path)
        except OSError as e:
            self._listen.close()
            try:
                os.unlink(tmp)
            except OSError:
                pass
            raise can.CanInitializationError(f"unixcan: cannot bind {self._path}: {e}") from e
        self._listen.setblocking(False)
        self._listen_fd = self._listen.fileno()
        self._ep = select.epoll()
        self._ep.register(self._listen.fileno(), select.EPOLLIN)
        self._lep = select.epoll()          # listening socket alone: cheap newcomer check
        self._lep.register(self._listen.fileno(), select.EPOLLIN)
        self._in: dict[int, socket.socket] = {}        # fd -> accepted connection
        self._out: dict[str, socket.socket] = {}       # peer path -> connection
        # frames read from peers, handed out by the same recv call
        self._rx: collections.deque[can.Message] = collections.deque()
        # local frames (own messages, simulated state changes): an eventfd makes the epoll fd
        # (fileno()) readable while any is waiting
        self._pending: collections.deque[can.Message] = collections.deque()
        self._efd = os.eventfd(0, os.EFD_NONBLOCK | os.EFD_CLOEXEC)
        self._ep.register(self._efd, select.EPOLLIN)
        self._last_scan = 0.0
        self._state = CtrlState.ACTIVE
        self.tx_dropped = 0
        self.rx_count = 0
        self.tx_count = 0
        super().__init__(channel, can_filters=can_filters, **kwargs)
        self._scan()

    # ---------------------------------------------------------------- peers
    def _scan(self) -> None:
        self._last_scan = time.monotonic()
        try:
            names = [n for n in os.listdir(self._dir) if n.endswith(".sock") and n != self._name]
        except FileNotFoundError:
            return
        for n in names:
            p = os.path.join(self._dir, n)
            if p not in self._out:
                self._connect(p)

    def _check_peers(self) -> None:
        # A newcomer connects to every node when it starts, so a pending connection on our
        # listening socket is the signal to rescan; a slow periodic rescan is the fallback.
        if self._lep.poll(0):
            self._accept()
            self._scan()
        elif time.monotonic() - self._last_scan > _RESCAN_S:
            self._scan()

    def _connect(self, path: str) -> socket.socket | None:
        s = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        s.setblocking(False)
        try:
            s.connect(path)
        except (ConnectionRefusedError, FileNotFoundError):
            s.close()
            try:    # nobody listens: a crashed node's leftover
                os.unlink(path)
            except OSError:
                pass
            return None
        except BlockingIOError:   # listen backlog full: try again on the next scan
            s.close()
            return None
        except OSError:
            s.close()
            return None
        self._out[path] = s
        return s

    def peers(self) -> list[str]:
        self._accept()
        self._scan()
        return sorted(os.path.basename(p) for p in self._out)

    # ---------------------------------------------------------------- tx
    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self._is_shutdown:
            raise can.CanOperationError("unixcan: bus is shut down")
        if self._state is _BUS_OFF:
            raise can.CanOperationError("unixcan: bus-off (simulated)")
        self._check_peers()
        pkt = _pack(msg)
        self._broadcast(pkt)
        self.tx_count += 1
        if self._own:
            self._push_local(_unpack(pkt))

    def _broadcast(self, pkt: bytes, only=None) -> None:
        dead = []
        for path, s in self._out.items():
            if only is not None and not only(path):
                continue
            try:
                s.send(pkt, socket.MSG_DONTWAIT)
            except BlockingIOError:
                self.tx_dropped += 1
            except OSError:
                dead.append(path)
        for path in dead:
            self._out.pop(path).close()

    # ---------------------------------------------------------------- rx
    def recv(self, timeout: float | None = None) -> can.Message | None:
        """python-can's `recv`, without its per-frame debug-logging call and clock reads:
        `_recv_internal` filters and keeps the time limit itself (the loop calls this a few
        times per cycle, 1-5 kHz)."""
        rx = self._rx
        while rx:  # frames already read off the sockets: no syscall
            m = rx.popleft()
            if self._matches_filters(m):
                return m
        return self._recv_internal(timeout)[0]

    def _recv_internal(self, timeout):
        # (a zero timeout reads what is there: no clock)
        deadline = None if timeout is None else 0.0 if timeout == 0 else \
            time.monotonic() + timeout
        listen_fd = self._listen_fd
        while True:
            while self._rx:
                m = self._rx.popleft()
                if self._matches_filters(m):
                    return m, True
            while self._pending:
                m = self._pending.popleft()
                if not self._pending:
                    self._clear_local()
                if self._matches_filters(m):
                    return m, True
            wait = -1 if deadline is None else 0.0 if timeout == 0 else \
                max(0.0, deadline - time.monotonic())
            events = self._ep.poll(wait)
            got = False
            for fd, _ev in events:
                if fd == self._efd:
                    continue             # local frames: served from _pending above
                if fd == listen_fd:
                    self._accept()
                    self._scan()     # so that we can also send to the newcomer
                    got = True
                    continue
                s = self._in.get(fd)
                if s is None:
                    continue
                # one packet per ready peer: what stays queued stays in the kernel, so that
                # select() on fileno() keeps telling the truth
                try:
                    pkt = s.recv(128, socket.MSG_DONTWAIT)
                except BlockingIOError:
                    continue
                except OSError:
                    pkt = b""
                if not pkt:
                    self._ep.unregister(fd)
                    self._in.pop(fd).close()
                    continue
                got = True
                self._handle(pkt)
                break                    # the other ready peers stay readable in epoll
            if self._rx or self._pending:
                continue
            if not got and deadline is not None and (timeout == 0
                                                     or time.monotonic() >= deadline):
                return None, True

    def _accept(self) -> None:
        while True:
            try:
                c, _ = self._listen.accept()
            except (BlockingIOError, OSError):
                return
            c.setblocking(False)
            self._in[c.fileno()] = c
            self._ep.register(c.fileno(), select.EPOLLIN)

    def _handle(self, pkt: bytes) -> None:
        if len(pkt) < _HDR.size:
            return
        if pkt[0] == _KIND_STATE:
            state = _CODE_STATE.get(_HDR.unpack_from(pkt)[4])
            if state is not None:
                self.set_state(state)
            return
        if self._state is _BUS_OFF:
            return
        self.rx_count += 1
        self._rx.append(_unpack(pkt))

    # ---------------------------------------------------------------- state
    @property
    def controller_state(self) -> CtrlState:
        return self._state

    @property
    def state(self) -> BusState:
        return self._state.bus_state

    @state.setter
    def state(self, new_state: BusState) -> None:
        # python-can vocabulary: ERROR -> error-passive, anything else -> error-active
        self.set_state(CtrlState.PASSIVE if new_state == BusState.ERROR else CtrlState.ACTIVE)

    def set_state(self, new_state) -> None:
        """Simulate a controller state change on this node (CtrlState or its name, e.g.
        "bus-off"); queues the matching error frame for this node's receiver."""
        new_state = CtrlState.parse(new_state)
        if new_state == self._state:
            return
        self._state = new_state
        self._push_local(error_frame_for_state(new_state, time.time()))

    def _push_local(self, m: can.Message) -> None:
        if not self._pending:
            os.eventfd_write(self._efd, 1)
        self._pending.append(m)

    def _clear_local(self) -> None:
        try:
            os.eventfd_read(self._efd)
        except BlockingIOError:
            pass

    def fileno(self) -> int:
        return self._ep.fileno()

    def shutdown(self) -> None:
        if self._is_shutdown:
            return
        super().shutdown()
        for s in list(self._out.values()) + list(self._in.values()):
            s.close()
        self._out.clear()
        self._in.clear()
        self._ep.close()
        self._lep.close()
        os.close(self._efd)
        self._listen.close()
        try:
            os.unlink(self._path)
            # the last node of a channel removes its folder (a campaign's drops each use their
            # own channel: they would leave one empty folder each); not empty: another node's
            os.rmdir(self._dir)
        except OSError:
            pass

    @staticmethod
    def _detect_available_configs():
        return [{"interface": "unixcan", "channel": "default"}]


def _unpack(pkt: bytes) -> can.Message:
    _kind, rx_time, aid, flags, dlc = _HDR.unpack_from(pkt)
    if not flags:  # a classic standard data frame: python-can's defaults are the other flags
        return can.Message(timestamp=rx_time, arbitration_id=aid, is_extended_id=False, dlc=dlc,
                           data=pkt[_HDR_SIZE:], check=False)
    return can.Message(timestamp=rx_time, arbitration_id=aid, is_extended_id=bool(flags & _F_EXT),
                       is_remote_frame=bool(flags & _F_RTR), is_error_frame=bool(flags & _F_ERR),
                       is_fd=bool(flags & _F_FD), bitrate_switch=bool(flags & _F_BRS),
                       error_state_indicator=bool(flags & _F_ESI), dlc=dlc,
                       data=pkt[_HDR_SIZE:], check=False)


def inject_bus_state(channel: str, state, node: str | None = None) -> int:
    """From any process: put the nodes of `channel` (those named `node`, or all) into `state`
    (CtrlState or name: "error-passive", "bus-off", "error-active" to recover).
    Returns how many nodes were told."""
    code = _STATE_CODE[CtrlState.parse(state)]
    d = channel_dir(channel)
    pkt = _HDR.pack(_KIND_STATE, time.time(), 0, 0, code)
    told = 0
    try:
        names = os.listdir(d)
    except FileNotFoundError:
        return 0
    for n in names:
        if not n.endswith(".sock") or (node is not None and not n.startswith(node + "-")):
            continue
        s = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        try:
            s.connect(os.path.join(d, n))
            s.send(pkt)
            told += 1
        except OSError:
            pass
        finally:
            s.close()
    return told
