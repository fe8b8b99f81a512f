"""bench.reliability.host: the real-time rows' tolerances are measured on the host, so what
measures them must find what bench-run starts."""
import subprocess
import sys
import time

import can
import pytest

from bench.reliability.host import WATCHDOG_S, ChildExitWatch, PlantTrace
from bench.run.plant_host import PLANT_MODULE
from drivers import codec
from sim_plant.node import PlantNode
from sim_plant.rig import load_rig

RIG = load_rig()


@pytest.mark.realtime
def test_the_exit_watch_finds_the_plant_process_bench_run_starts_and_its_exit(ucan_dir):
    # the command line PlantHost starts (`python -m bench.cli_plant ...`): a short real plant
    cmd = [sys.executable, "-m", PLANT_MODULE, "--bus", "unixcan:exitwatch", "--drop", "0.4",
           "--duration", "0.3"]
    with ChildExitWatch() as watch:
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        _, err = proc.communicate(timeout=60)
        ended = time.time()
        deadline = time.monotonic() + 2.0
        while watch.exit_wall is None and time.monotonic() < deadline:
            time.sleep(0.01)
    assert proc.returncode == 0, err
    assert watch.pid == proc.pid and watch.error == ""
    assert watch.exit_wall is not None and watch.exit_wall <= ended + 0.05


@pytest.mark.realtime
def test_an_unrelated_child_is_not_taken_for_the_plant():
    with ChildExitWatch(poll_s=0.002) as watch:
        other = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(0.3)"])
        other.wait()
    assert watch.pid is None and watch.exit_wall is None


def _trace(offsets_ms, enabled):
    """A plant trace: one VALVE_CMD at wall 100.0 s, then ticks at those offsets (released, after
    the injection at plant t 0.3 s) with the valve enabled or not."""
    tr = PlantTrace(0x100)
    tr.cmd_wall = [99.99, 100.0]
    tr.ticks = [(0.3 + 1e-3 * k, en, True, 100.0 + 1e-3 * ms, not en)
                for k, (ms, en) in enumerate(zip(offsets_ms, enabled))]
    return tr


def test_the_watchdog_row_holds_when_the_valve_is_passive_from_the_tick_after_the_watchdog():
    held, what = _trace([18.5, 19.5, 20.5, 21.5, 22.5], [1, 1, 1, 0, 0]).watchdog(0.3)
    assert held and "passive 21.5 ms" in what
    # the valve still on a tick after the first one past 20 ms: the protection failed
    held, what = _trace([18.5, 19.5, 20.5, 21.5, 22.5], [1, 1, 1, 1, 0]).watchdog(0.3)
    assert not held and "passive 22.5 ms" in what
    assert not _trace([19.5, 20.5, 21.5, 22.5], [1, 1, 0, 1]).watchdog(0.3)[0]  # back on: failed


def test_the_real_time_watchdog_counts_from_the_arrival_stamp_the_trace_records(buses):
    """In real time the node stamps a frame once, on arrival, before its rx hooks: the trace
    records that stamp and the watchdog counts from it, so a tick just past 20 ms on the trace's
    record trips (no margin for decoding between two stamps)."""
    rig_bus, loop_bus = buses
    node = PlantNode(rig_bus, RIG, perfect_sensors=True, watchdog_ms=1e3 * WATCHDOG_S)
    node.lockstep = False
    tr = PlantTrace(codec.ID_VALVE_CMD)
    tr.install(node)
    enc = codec.Encoder()
    node.handle(_msg(*enc.encode(codec.RigCommand(codec.CMD_ARM, 0.0))))
    node.handle(_msg(*enc.encode(codec.RigCommand(codec.CMD_RELEASE, 0.0))))
    node.handle(_msg(*enc.encode(codec.ValveCommandFrame(30.0, True, 1))), t=500.0)
    assert tr.cmd_wall == [500.0] and node.rx_time == 500.0
    now = [500.0 + WATCHDOG_S - 1e-6]
    node.clock = lambda: now[0]
    node.tick()
    assert not node.watchdog_tripped and node.effective_command().enable
    now[0] = 500.0 + WATCHDOG_S + 1e-6
    node.tick()
    assert node.watchdog_tripped and not node.effective_command().enable


def _msg(fid, data):
    return can.Message(arbitration_id=fid, data=data, is_extended_id=False)
