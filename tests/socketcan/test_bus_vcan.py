"""The project's bus layer on real SocketCAN (vcan0): kernel receive filters, error frames,
RigIO over the kernel, and a full tx queue (ENOBUFS) on send.

One process, several sockets: every python start in the VM costs seconds."""

from __future__ import annotations

import subprocess
import time

import can
import pytest

from drivers import codec
from drivers.bus import open_bus
from drivers.canerr import CtrlState, error_frame_for_state
from drivers.codec import SensorSample, ValveCommandFrame
from drivers.rig_io import RigIO

pytestmark = pytest.mark.socketcan

VCAN = {"interface": "socketcan", "channel": "vcan0"}


def drain(bus: can.BusABC, quiet: float = 0.5, limit: float = 10.0) -> list[can.Message]:
    """Everything the kernel delivers until the socket stays quiet for `quiet` seconds."""
    out, end = [], time.monotonic() + limit
    while time.monotonic() < end:
        msg = bus.recv(timeout=quiet)
        if msg is None:
            break
        out.append(msg)
    return out


@pytest.fixture
def raw_tx():
    """An unfiltered python-can socketcan bus on vcan0, standing in for any other node."""
    with can.Bus(interface="socketcan", channel="vcan0") as bus:
        yield bus


def send_ids(bus: can.BusABC, ids) -> None:
    for fid in ids:
        bus.send(can.Message(arbitration_id=fid, data=bytes(8), is_extended_id=False))


def test_kernel_filters_deliver_only_the_roles_frames(raw_tx):
    foreign = [0x000, 0x0FF, 0x123, 0x7FF, codec.ID_SENSOR_ACC | 0x400]
    everything = list(codec.BENCH_IDS) + foreign
    loop = open_bus(VCAN, role="loop")
    rig = open_bus(VCAN, role="rig")
    try:
        send_ids(raw_tx, everything)
        # extended frame whose low 11 bits equal a bench ID: must not pass a standard-ID filter
        raw_tx.send(can.Message(arbitration_id=codec.ID_SENSOR_ACC, data=bytes(8), is_extended_id=True))
        got_loop = drain(loop)
        got_rig = drain(rig)
    finally:
        loop.shutdown()
        rig.shutdown()
    assert [m.arbitration_id for m in got_loop] == [i for i in everything if i in codec.RIG_TO_LOOP_IDS]
    assert [m.arbitration_id for m in got_rig] == [i for i in everything if i in codec.LOOP_TO_RIG_IDS]
    assert not any(m.is_extended_id for m in got_loop + got_rig)
    assert set(codec.RIG_TO_LOOP_IDS).isdisjoint(codec.LOOP_TO_RIG_IDS)


def test_unfiltered_bus_receives_every_bench_frame(raw_tx):
    bus = open_bus({**VCAN, "filters": False})
    try:
        send_ids(raw_tx, [0x123, *codec.BENCH_IDS])
        got = [m.arbitration_id for m in drain(bus)]
    finally:
        bus.shutdown()
    assert got == [0x123, *codec.BENCH_IDS]


def test_error_frames_reach_filtered_loop_and_set_bus_state(raw_tx):
    io = RigIO(open_bus(VCAN, role="loop"))
    try:
        # A sensor frame, then the controller going error-passive, then bus-off.
        (acc, fs) = codec.Encoder().sensor(SensorSample(7, 0.0, 9.81, 9.81, 0.0, 0.0))
        for fid, data in (acc, fs):
            raw_tx.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))
        raw_tx.send(error_frame_for_state(CtrlState.PASSIVE))
        raw_tx.send(error_frame_for_state(CtrlState.BUS_OFF))
        res = poll_until(io, lambda r: len(r.error_frames) >= 2)
    finally:
        io.close()
    assert len(res.error_frames) == 2 and all(m.is_error_frame for m in res.error_frames)
    assert res.bus_state == CtrlState.BUS_OFF
    assert [s.sample for s in res.samples] == [7]


def poll_until(io: RigIO, done, limit: float = 10.0):
    """Accumulate RigIO.poll() results until done(acc) or the limit; poll itself never blocks."""
    from drivers.rig_io import PollResult
    acc = PollResult()
    end = time.monotonic() + limit
    while time.monotonic() < end:
        r = io.poll()
        acc.samples += r.samples
        acc.errors += r.errors
        acc.error_frames += r.error_frames
        acc.bus_state = r.bus_state
        acc.valve_status = r.valve_status or acc.valve_status
        acc.frames += r.frames
        if done(acc):
            break
        time.sleep(0.01)
    return acc


def test_rigio_sensor_samples_and_valve_commands_over_the_kernel():
    loop = RigIO(open_bus(VCAN, role="loop"))
    rig = open_bus(VCAN, role="rig")
    enc = codec.Encoder()
    # sample counters 1020..1029 cross the 10-bit wrap; the values stay inside the DBC ranges
    sent = [SensorSample((1020 + j) % codec.SAMPLE_MODULO, 0.6 * j, 9.81, 9.81 - 0.6 * j,
                         -1250.0 * j, 0.01 * j) for j in range(10)]
    try:
        for s in sent:
            for fid, data in enc.sensor(s):
                rig.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))
        res = poll_until(loop, lambda r: len(r.samples) >= len(sent))
        assert loop.send_valve(850.0, True, 1)
        assert loop.send_valve(float("nan"), True, 1)      # NaN goes out as fail-safe
        cmds = [codec.decode(m.arbitration_id, bytes(m.data)) for m in drain(rig)]
    finally:
        loop.close()
        rig.shutdown()
    assert [s.sample for s in res.samples] == [s.sample for s in sent]
    assert [s.index for s in res.samples] == list(range(res.samples[0].index, res.samples[0].index + 10))
    for got, want in zip(res.samples, sent):
        assert got.acc_mq == pytest.approx(want.acc_mq, abs=0.031)
        assert got.force == pytest.approx(want.force, abs=0.32)
        assert got.stroke == pytest.approx(want.stroke, abs=3e-6)
    assert not res.errors
    assert [type(c) for c in cmds] == [ValveCommandFrame, ValveCommandFrame]
    assert cmds[0].enable and cmds[0].mode == 1 and cmds[0].current_mA == pytest.approx(850.0)
    assert not cmds[1].enable and cmds[1].mode == 0 and cmds[1].current_mA == 0.0


def tc(*args: str) -> None:
    subprocess.run(["tc", "qdisc", *args], check=True, capture_output=True, text=True, timeout=60)


def test_full_tx_queue_is_reported_not_raised():
    # A plugged qdisc holds every frame; past its byte limit the kernel drops them and send()
    # fails with ENOBUFS, as on a real controller whose queue is full (e.g. no ACK, bus-off).
    loop = RigIO(open_bus(VCAN, role="loop"))
    rig = open_bus(VCAN, role="rig")
    tc("add", "dev", "vcan0", "root", "plug", "limit", str(4 * 16))   # 4 classic CAN skbs
    try:
        tc("change", "dev", "vcan0", "root", "plug", "block")
        results = [loop.send_valve(100.0 + k, True, 1) for k in range(12)]
        with pytest.raises(can.CanOperationError) as err:   # python-can itself does raise
            loop.bus.send(can.Message(arbitration_id=codec.ID_VALVE_CMD, data=bytes(8),
                                      is_extended_id=False))
        tc("change", "dev", "vcan0", "root", "plug", "release_indefinite")
        delivered = [codec.decode(m.arbitration_id, bytes(m.data)) for m in drain(rig)]
        assert loop.send_valve(500.0, True, 1), "sending did not recover after the queue drained"
        after = drain(rig)
    finally:
        subprocess.run(["tc", "qdisc", "del", "dev", "vcan0", "root"], capture_output=True, timeout=60)
        loop.close()
        rig.shutdown()
    assert "No buffer space" in str(err.value) or getattr(err.value, "error_code", None) == 105
    assert results[:4] == [True] * 4 and not any(results[4:])
    assert loop.tx_errors == 8 and loop.tx_frames == 5
    # the frames that were queued come out once the queue drains, in order, the others never
    assert [round(c.current_mA) for c in delivered] == [100, 101, 102, 103]
    assert len(after) == 1


def test_plant_node_keeps_running_on_a_full_tx_queue():
    # The rig's side of the same failure: the plant node counts the refused frames and goes on.
    from sim_plant.node import PlantNode
    node = PlantNode(open_bus(VCAN, role="rig"), drop_height=0.4, perfect_sensors=True)
    loop = open_bus(VCAN, role="loop")
    tc("add", "dev", "vcan0", "root", "plug", "limit", str(4 * 16))
    try:
        tc("change", "dev", "vcan0", "root", "plug", "block")
        for _ in range(5):
            node.tick()                  # 2 sensor frames (+ status) per tick
        blocked_errors = node.tx_errors
        tc("change", "dev", "vcan0", "root", "plug", "release_indefinite")
        queued = drain(loop)
        node.tick()
        after = drain(loop)
    finally:
        subprocess.run(["tc", "qdisc", "del", "dev", "vcan0", "root"], capture_output=True, timeout=60)
        node.bus.shutdown()
        loop.shutdown()
    assert node.ticks == 6 and node.sample == 6
    assert blocked_errors >= 6 and node.tx_errors == blocked_errors
    assert len(queued) == 4
    assert sorted(m.arbitration_id for m in after if m.arbitration_id in
                  (codec.ID_SENSOR_ACC, codec.ID_SENSOR_FS)) == [codec.ID_SENSOR_ACC, codec.ID_SENSOR_FS]
