"""Buses from config, and the unixcan interface: broadcast among OS processes, state injection."""
import multiprocessing as mp
import os
import time

import can
import pytest

from drivers import codec
from drivers.bus import BusConfigError, filters_for, open_bus, parse_bus_spec
from drivers.canerr import CtrlState, state_from_error_frame
from drivers.unixbus import UnixCanBus, inject_bus_state


def _recv_all(bus, timeout=1.0, n=1):
    out = []
    end = time.monotonic() + timeout
    while len(out) < n and time.monotonic() < end:
        m = bus.recv(0.05)
        if m is not None:
            out.append(m)
    return out


@pytest.mark.parametrize("spec,err", [
    ("vcan0", "INTERFACE:CHANNEL"),
    ("udp_multicast:x", "not one of"),
    ("unixcan:", "empty channel"),
])
def test_bad_bus_spec(spec, err):
    with pytest.raises(BusConfigError, match=err):
        parse_bus_spec(spec)


@pytest.mark.parametrize("cfg,err", [
    ({"interface": "pcan", "channel": "x"}, "interface"),
    ({"interface": "virtual"}, "channel"),
    ({"interface": "virtual", "channel": "x", "bitrat": 5}, "bench.yaml: bus: bitrat: unknown key"),
    ({"interface": "virtual", "channel": "x", "fd": True}, "fd: unknown key \\(known: interface, "
                                                          "channel, receive_own_messages, bitrate\\)"),
    ({"interface": "virtual", "channel": ""}, "channel: expected a non-empty string"),
    ({"interface": "virtual", "channel": "x", "bitrate": -5}, "bitrate: must be >= 10000, got -5"),
    ({"interface": "socketcan", "channel": "vcan0", "fd": "yes"}, "fd: expected true or false"),
    ({"interface": "unixcan", "channel": "a/b"}, "channel"),
    ("not a mapping", "INTERFACE:CHANNEL"),
])
def test_bad_bus_config_names_the_key(cfg, err, ucan_dir):
    with pytest.raises(BusConfigError, match=err) as ei:
        open_bus(cfg, where="bench.yaml: bus")
    assert "\n" not in str(ei.value)


def test_filters_per_role():
    loop = {f["can_id"] for f in filters_for("loop")}
    rig = {f["can_id"] for f in filters_for("rig")}
    assert codec.ID_SENSOR_ACC in loop and codec.ID_VALVE_CMD not in loop
    assert codec.ID_VALVE_CMD in rig and codec.ID_RIG_CMD in rig and codec.ID_SENSOR_FS not in rig
    assert loop | rig == set(codec.BENCH_IDS) and not loop & rig
    assert all(f["can_mask"] == 0x7FF and not f["extended"] for f in filters_for(None))


def test_socketcan_gets_kernel_filters_and_fd(monkeypatch):
    # no vcan here (the SocketCAN tier runs in deploy/vcan-vm): check what python-can is given
    seen = {}

    def fake_bus(**kw):
        seen.update(kw)
        return "bus"

    monkeypatch.setattr(can, "Bus", fake_bus)
    assert open_bus({"interface": "socketcan", "channel": "vcan0", "fd": True,
                     "bitrate": 1000000}, role="loop") == "bus"
    assert seen["interface"] == "socketcan" and seen["channel"] == "vcan0" and seen["fd"] is True
    assert {f["can_id"] for f in seen["can_filters"]} == set(codec.RIG_TO_LOOP_IDS)
    open_bus({"interface": "socketcan", "channel": "can0", "filters": False})
    assert seen["can_filters"] is None and seen["fd"] is False


def test_virtual_bus_from_config():
    a = open_bus({"interface": "virtual", "channel": "tvirt"})
    b = open_bus("virtual:tvirt")
    try:
        a.send(can.Message(arbitration_id=0x100, data=bytes(8), is_extended_id=False))
        m = b.recv(1.0)
        assert m is not None and m.arbitration_id == 0x100
        assert a.recv(0) is None           # no loopback of own frames
    finally:
        a.shutdown()
        b.shutdown()


def test_unixcan_via_python_can_entry_point(ucan_dir):
    a = can.Bus(interface="unixcan", channel="ep")
    b = can.Bus(interface="unixcan", channel="ep")
    c = can.Bus(interface="unixcan", channel="other")
    try:
        assert isinstance(a, UnixCanBus)
        a.send(can.Message(arbitration_id=0x123, data=b"\x01\x02", is_extended_id=False))
        m = _recv_all(b)[0]
        assert (m.arbitration_id, bytes(m.data), m.dlc) == (0x123, b"\x01\x02", 2)
        assert a.recv(0) is None and c.recv(0.05) is None   # not to itself, not across channels
        # broadcast: a newcomer receives from both others, in order
        d = can.Bus(interface="unixcan", channel="ep")
        try:
            for i in range(5):
                a.send(can.Message(arbitration_id=0x200 + i, data=[i], is_extended_id=False))
                b.send(can.Message(arbitration_id=0x300 + i, data=[i], is_extended_id=False))
            got = _recv_all(d, n=10)
            assert sorted(m.arbitration_id for m in got) == sorted(
                [0x200 + i for i in range(5)] + [0x300 + i for i in range(5)])
            assert [m.arbitration_id for m in got if m.arbitration_id < 0x300] == \
                [0x200 + i for i in range(5)]
        finally:
            d.shutdown()
    finally:
        for bus in (a, b, c):
            bus.shutdown()
    # sockets removed on shutdown, and the channel's folder with its last node (a campaign's
    # drops each on a channel of their own would leave a folder each)
    assert os.listdir(ucan_dir) == []


def test_unixcan_channel_folder_kept_while_a_node_remains_and_remade(ucan_dir):
    a = can.Bus(interface="unixcan", channel="keep")
    b = can.Bus(interface="unixcan", channel="keep")
    a.shutdown()
    assert len(os.listdir(os.path.join(ucan_dir, "keep"))) == 1   # b's socket, b's folder
    b.shutdown()
    assert not os.path.exists(os.path.join(ucan_dir, "keep"))
    c = can.Bus(interface="unixcan", channel="keep")  # a new node makes it again
    d = can.Bus(interface="unixcan", channel="keep")
    try:
        c.send(can.Message(arbitration_id=0x123, data=b"\x01", is_extended_id=False))
        assert _recv_all(d)[0].arbitration_id == 0x123
    finally:
        c.shutdown()
        d.shutdown()


def test_unixcan_filters_and_fd_frames(ucan_dir):
    loop = open_bus({"interface": "unixcan", "channel": "f"}, role="loop")
    rig = open_bus({"interface": "unixcan", "channel": "f", "filters": False}, role="rig")
    try:
        rig.send(can.Message(arbitration_id=0x555, data=bytes(8), is_extended_id=False))
        rig.send(can.Message(arbitration_id=codec.ID_SENSOR_ACC, data=bytes(8),
                             is_extended_id=False))
        rig.send(can.Message(arbitration_id=0x1ABCDE, data=bytes(range(12)), is_fd=True,
                             is_extended_id=True))
        got = _recv_all(loop, timeout=0.3, n=3)
        assert [m.arbitration_id for m in got] == [codec.ID_SENSOR_ACC]
        loop.send(can.Message(arbitration_id=0x1ABCDE, data=bytes(range(12)), is_fd=True,
                              bitrate_switch=True, is_extended_id=True))
        m = _recv_all(rig)[0]
        assert m.is_fd and m.bitrate_switch and m.is_extended_id and bytes(m.data) == bytes(range(12))
    finally:
        loop.shutdown()
        rig.shutdown()


_FLAGS = ("is_extended_id", "is_remote_frame", "is_error_frame", "is_fd", "bitrate_switch",
          "error_state_indicator")


def test_unixcan_frames_arrive_with_every_flag_as_sent(ucan_dir):
    """A plain data frame (the bench's own, on the short path both ways) and each flag alone
    arrive as sent: id, dlc, data and all six flags."""
    a, b = UnixCanBus("fl", node="a"), UnixCanBus("fl", node="b")
    try:
        a.peers(), b.peers()
        sent = [can.Message(arbitration_id=0x123, data=bytes(range(1, 9)), is_extended_id=False)]
        for flag in _FLAGS:
            kw = {"is_extended_id": False, flag: True}
            sent.append(can.Message(arbitration_id=0x1ABCDE if flag == "is_extended_id" else 0x124,
                                    data=b"" if flag == "is_remote_frame" else bytes(range(8)),
                                    dlc=8, **kw))
        for m in sent:
            a.send(m)
        got = _recv_all(b, n=len(sent))
        assert len(got) == len(sent)
        for m, r in zip(sent, got):
            assert (r.arbitration_id, r.dlc, bytes(r.data)) == (m.arbitration_id, m.dlc,
                                                                bytes(m.data))
            assert {f: getattr(r, f) for f in _FLAGS} == {f: getattr(m, f) for f in _FLAGS}
            assert type(r.data) is bytearray and r.is_rx and r.channel is None
    finally:
        a.shutdown()
        b.shutdown()


def test_unixcan_time_stamp_is_the_send_time(ucan_dir):
    """A received frame's time stamp is when it was put on the bus (its arrival, as SocketCAN's
    kernel stamp), not when it was read, nor the time stamp the sent message carried (a frame
    sent again from a log arrives now)."""
    a, b = UnixCanBus("ts", node="a"), UnixCanBus("ts", node="b")
    try:
        a.peers(), b.peers()
        t0 = time.time()
        a.send(can.Message(timestamp=123.0, arbitration_id=0x10, data=b"\x01",
                           is_extended_id=False))
        t1 = time.time()
        time.sleep(0.05)  # read 50 ms after it came
        got = _recv_all(b, n=1)
        assert len(got) == 1 and t0 <= got[0].timestamp <= t1
    finally:
        a.shutdown()
        b.shutdown()


def test_unixcan_recv_timeout_zero_is_nonblocking(ucan_dir):
    a = UnixCanBus("nb")
    try:
        # a tight loop of empty polls must not wait (no timing assertion: count only)
        for _ in range(1000):
            assert a.recv(0.0) is None
    finally:
        a.shutdown()


def test_unixcan_full_mesh_of_nodes_started_together(ucan_dir):
    import threading
    buses = [None] * 6
    go = threading.Barrier(6)

    def start(i):
        go.wait()
        buses[i] = UnixCanBus("mesh", node=f"n{i}")

    th = [threading.Thread(target=start, args=(i,)) for i in range(6)]
    for t in th:
        t.start()
    for t in th:
        t.join()
    try:
        for i, b in enumerate(buses):
            b.send(can.Message(arbitration_id=0x100 + i, data=[i], is_extended_id=False))
        for i, b in enumerate(buses):
            got = sorted(m.arbitration_id for m in _recv_all(b, timeout=1.0, n=5))
            assert got == [0x100 + j for j in range(6) if j != i], i
        assert len(os.listdir(os.path.join(ucan_dir, "mesh"))) == 6
    finally:
        for b in buses:
            b.shutdown()


def test_unixcan_fileno_is_selectable(ucan_dir):
    import select
    a = UnixCanBus("sel")
    b = UnixCanBus("sel")
    try:
        assert select.select([b], [], [], 0)[0] == []
        for i in range(3):
            a.send(can.Message(arbitration_id=0x10 + i, data=[i], is_extended_id=False))
        got = []
        while select.select([b], [], [], 0.5)[0]:
            got.append(b.recv(0).arbitration_id)
        assert got == [0x10, 0x11, 0x12]
        b.set_state("error-passive")              # a local error frame wakes select too
        assert select.select([b], [], [], 0)[0] == [b]
        assert b.recv(0).is_error_frame
        assert select.select([b], [], [], 0)[0] == []
    finally:
        a.shutdown()
        b.shutdown()


def test_unixcan_full_peer_drops_instead_of_blocking(ucan_dir):
    a = UnixCanBus("full")
    b = UnixCanBus("full")
    try:
        msg = can.Message(arbitration_id=0x100, data=bytes(8), is_extended_id=False)
        for _ in range(5000):
            a.send(msg)                     # b never reads: its buffer fills
        assert a.tx_dropped > 0
        n = 0
        while b.recv(0) is not None:
            n += 1
        assert n + a.tx_dropped == 5000 and n > 50
    finally:
        a.shutdown()
        b.shutdown()


def test_unixcan_simulated_bus_states(ucan_dir):
    a = UnixCanBus("st", node="loop")
    b = UnixCanBus("st", node="plant")
    try:
        assert inject_bus_state("st", "error-passive", node="loop") == 1
        m = _recv_all(a)[0]
        assert m.is_error_frame and state_from_error_frame(m) == CtrlState.PASSIVE
        assert a.controller_state == CtrlState.PASSIVE and a.state == can.BusState.ERROR
        assert b.controller_state == CtrlState.ACTIVE
        a.send(can.Message(arbitration_id=1, data=[1], is_extended_id=False))  # passive still sends
        assert _recv_all(b)[0].arbitration_id == 1
        a.set_state("bus-off")
        assert state_from_error_frame(a.recv(0.1)) == CtrlState.BUS_OFF
        with pytest.raises(can.CanOperationError):
            a.send(can.Message(arbitration_id=1, data=[1], is_extended_id=False))
        b.send(can.Message(arbitration_id=2, data=[2], is_extended_id=False))
        assert a.recv(0.1) is None            # bus-off hears nothing either
        a.set_state(CtrlState.ACTIVE)
        assert state_from_error_frame(a.recv(0.1)) == CtrlState.ACTIVE
        b.send(can.Message(arbitration_id=3, data=[3], is_extended_id=False))
        assert _recv_all(a)[0].arbitration_id == 3
        with pytest.raises(ValueError, match="unknown CAN controller state"):
            a.set_state("melted")
    finally:
        a.shutdown()
        b.shutdown()


def _echo_child(d, ready, n):
    os.environ["DROPBENCH_UNIXCAN_DIR"] = d
    bus = UnixCanBus("mp", node="child")
    ready.set()
    got = 0
    end = time.monotonic() + 10
    while got < n and time.monotonic() < end:
        m = bus.recv(0.1)
        if m is not None and m.arbitration_id == 0x100:
            bus.send(can.Message(arbitration_id=0x101, data=m.data, is_extended_id=False))
            got += 1
    bus.shutdown()


def test_unixcan_between_two_processes(ucan_dir):
    ctx = mp.get_context("spawn")
    ready = ctx.Event()
    p = ctx.Process(target=_echo_child, args=(ucan_dir, ready, 20))
    p.start()
    try:
        assert ready.wait(20)
        bus = UnixCanBus("mp", node="parent")
        try:
            echoed = []
            for i in range(20):
                bus.send(can.Message(arbitration_id=0x100, data=i.to_bytes(2, "little"),
                                     is_extended_id=False))
                m = _recv_all(bus, timeout=5)
                echoed += m
            assert [int.from_bytes(m.data, "little") for m in echoed] == list(range(20))
            assert all(m.arbitration_id == 0x101 for m in echoed)
        finally:
            bus.shutdown()
    finally:
        p.join(10)
        if p.is_alive():
            p.kill()
    assert p.exitcode == 0


def test_unixcan_removes_stale_socket_of_a_dead_node(ucan_dir):
    import socket
    os.makedirs(os.path.join(ucan_dir, "stale"))
    path = os.path.join(ucan_dir, "stale", "dead-1-000000.sock")
    s = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    s.bind(path)
    s.close()                               # file remains, nobody listens
    a = UnixCanBus("stale")
    try:
        assert not os.path.exists(path)
    finally:
        a.shutdown()


@pytest.mark.realtime
def test_latency_script_of_docs_runs(ucan_dir, capsys, monkeypatch):
    from bench.perf import can_latency as latency
    real_cost, real_speed = latency._rig_io_poll_cost, latency.codec_speed
    monkeypatch.setattr(latency, "_rig_io_poll_cost", lambda n=0: real_cost(200))
    monkeypatch.setattr(latency, "codec_speed", lambda n=0: real_speed(2000))
    assert latency.main(["--n", "50", "--rate", "2000"]) == 0
    out = capsys.readouterr().out
    for what in ("unixcan (2 processes)", "virtual (2 threads)", "RigIO poll", "decode SENSOR_ACC"):
        assert what in out
    assert "n=50" in out
