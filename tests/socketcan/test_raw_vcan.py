"""Plain SocketCAN on vcan0 with python-can's `socketcan` interface: the kernel delivers what we send."""

import can
import pytest

pytestmark = pytest.mark.socketcan


def test_python_can_socketcan_roundtrip():
    with can.Bus(interface="socketcan", channel="vcan0", receive_own_messages=False) as tx, \
            can.Bus(interface="socketcan", channel="vcan0") as rx:
        msg = can.Message(arbitration_id=0x123, data=bytes(range(8)), is_extended_id=False)
        tx.send(msg)
        got = rx.recv(timeout=5.0)
    assert got is not None, "no frame received on vcan0"
    assert got.arbitration_id == 0x123 and bytes(got.data) == bytes(range(8))
    assert got.channel == "vcan0"
