"""Fixtures shared by the test folders: a pair of buses on one virtual channel, a short
unixcan directory of the test's own, and a stderr that closes like a pipe."""
import shutil
import sys
import tempfile

import can
import pytest


@pytest.fixture
def buses(request):
    """(rig side, loop side): two python-can virtual buses on a channel of this test's own."""
    ch = f"pair-{request.node.nodeid}"
    rig_bus = can.Bus(interface="virtual", channel=ch)
    loop_bus = can.Bus(interface="virtual", channel=ch)
    yield rig_bus, loop_bus
    rig_bus.shutdown()
    loop_bus.shutdown()


@pytest.fixture
def ucan_dir(monkeypatch):
    """A unixcan directory of this test's own, in DROPBENCH_UNIXCAN_DIR (and child processes').
    Under /tmp and short: a Unix socket path is limited to 107 bytes (tmp_path can be longer)."""
    d = tempfile.mkdtemp(prefix="ucan-", dir="/tmp")
    monkeypatch.setenv("DROPBENCH_UNIXCAN_DIR", d)
    yield d
    shutil.rmtree(d, ignore_errors=True)


@pytest.fixture
def closing_stderr(monkeypatch):
    """`closing_stderr(n)`: sys.stderr raises BrokenPipeError once it has had more than n lines,
    as `tool ... 2>&1 | head -n` does (the reader has left)."""
    class Closing:
        def __init__(self, n):
            self.n, self.lines = n, 0

        def write(self, s):
            self.lines += s.count("\n")
            if self.lines > self.n:
                raise BrokenPipeError(32, "Broken pipe")
            return len(s)

        def flush(self):
            pass

        def isatty(self):
            return False

    def install(n):
        monkeypatch.setattr(sys, "stderr", Closing(n))
    return install
