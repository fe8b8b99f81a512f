"""SocketCAN tier: the `socketcan` marker's logic.

Tests marked `socketcan` need a real SocketCAN `vcan0` (the kernel's CAN stack, not a simulation):
they run where one exists (inside deploy/vcan-vm/run-in-vm.sh, or a lab machine after
`modprobe vcan`) and are skipped with the reason elsewhere. With DROPBENCH_REQUIRE_VCAN=1 (set by
the VM tier) a missing vcan0 is an error instead of a skip, so the tier cannot pass by skipping.
"""

from __future__ import annotations

import os
import shutil
import socket
from pathlib import Path

import pytest

IFACE = "vcan0"
NO_VCAN = "socketcan: no SocketCAN vcan0 here"


def vcan_problem(iface: str = IFACE) -> str | None:
    """Why SocketCAN on `iface` is unusable here, or None when it is usable."""
    if not Path("/sys/class/net", iface).exists():
        return f"{NO_VCAN} (/sys/class/net/{iface} missing; run deploy/vcan-vm/run-in-vm.sh or `modprobe vcan`)"
    if not hasattr(socket, "AF_CAN"):
        return f"{NO_VCAN} (this Python has no socket.AF_CAN)"
    try:
        with socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW) as s:
            s.bind((iface,))
    except OSError as e:
        return f"{NO_VCAN} (AF_CAN socket on {iface}: {e})"
    return None


def pytest_collection_modifyitems(config, items):
    marked = [item for item in items if item.get_closest_marker("socketcan")]
    if not marked:
        return
    problem = vcan_problem()
    if problem is None:
        return
    if os.environ.get("DROPBENCH_REQUIRE_VCAN") == "1":
        raise pytest.UsageError(f"DROPBENCH_REQUIRE_VCAN=1 but {problem}")
    skip = pytest.mark.skip(reason=problem)
    for item in marked:
        item.add_marker(skip)


@pytest.fixture(scope="session")
def tool():
    """tool(name) -> path of a can-utils command; fails naming the missing one (in the VM tier a
    missing tool is a setup bug, not a reason to skip)."""

    def find(name: str) -> str:
        path = shutil.which(name)
        if path is None:
            pytest.fail(f"{name} not found on PATH (deploy/vcan-vm/run-in-vm.sh --setup installs can-utils)")
        return path

    return find
