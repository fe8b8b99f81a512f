"""A drop through real SocketCAN: the plant node (`sim-plant`, its own process) on vcan0 in
lockstep, this process as the loop (RigIO), `candump -L vcan0` capturing all of it; then
`cantools decode` reads the capture with the project's DBC and `canplayer` replays the captured
drop onto vcan1 into a fresh loop side.

The drop runs once per module (every process start in the VM costs seconds); the tests read it."""

from __future__ import annotations

import json
import os
import re
import select
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from drivers import codec
from drivers.bus import open_bus
from drivers.codec import RigStatus, SensorSample
from drivers.rig_io import RigIO

pytestmark = pytest.mark.socketcan

ROOT = Path(__file__).resolve().parents[2]
DBC = ROOT / "drivers" / "dropbench.dbc"
DROP_M = 0.4
G = 9.81
TICKS = 500          # 0.5 s at 1 kHz: impact ~0.286 s, then one period of mq (0.13 s) and more
WAIT_S = 60.0        # generous: python in the guest is ~18x slower, with 100 ms outliers


def run(cmd: list[str], timeout: float, **kw) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, **kw)


def script(name: str) -> str:
    path = Path(sys.executable).with_name(name)
    if not path.exists():
        pytest.fail(f"{path} missing: pip install -e . declares the {name} console script")
    return str(path)


@dataclass
class Drop:
    samples: list[SensorSample]
    statuses: list[RigStatus]
    node_summary: dict
    capture: Path
    plant_stderr: str
    sent_valve: int
    dt: float = 1e-3
    extra: dict = field(default_factory=dict)


def wait_readable(bus, timeout: float) -> None:
    select.select([bus], [], [], timeout)


def collect(io: RigIO, until, limit: float, samples: list, statuses: list) -> bool:
    end = time.monotonic() + limit
    while True:
        r = io.poll()
        samples += r.samples
        if r.rig_status is not None:
            statuses.append(r.rig_status)
        if until():
            return True
        left = end - time.monotonic()
        if left <= 0:
            return False
        wait_readable(io.bus, min(left, 0.5))


@pytest.fixture(scope="module")
def drop(tmp_path_factory, tool):
    out = tmp_path_factory.mktemp("drop")
    capture = out / "drop.log"
    candump = subprocess.Popen([tool("candump"), "-L", "vcan0"], stdout=capture.open("w"),
                               stderr=subprocess.PIPE, text=True)
    io = RigIO(open_bus({"interface": "socketcan", "channel": "vcan0"}, role="loop"))
    plant = subprocess.Popen([script("sim-plant"), "--bus", "socketcan:vcan0", "--lockstep",
                              "--drop", str(DROP_M), "--seed", "3"],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    samples: list[SensorSample] = []
    statuses: list[RigStatus] = []
    sent = 0
    try:
        state = lambda s: any(st.state == s for st in statuses)      # noqa: E731
        assert collect(io, lambda: statuses, WAIT_S, samples, statuses), \
            "no RIG_STATUS heartbeat from sim-plant on vcan0"
        io.arm(DROP_M)
        assert collect(io, lambda: state(codec.RIG_ARMED), WAIT_S, samples, statuses), "rig not armed"
        io.release(DROP_M)
        assert collect(io, lambda: state(codec.RIG_RELEASED), WAIT_S, samples, statuses), \
            "rig not released"
        assert samples == [], "lockstep plant published samples without a valve command"
        for k in range(TICKS):
            io.send_valve(0.0, False, 0)             # passive: the valve stays fail-safe
            sent += 1
            assert collect(io, lambda: len(samples) > k, WAIT_S, samples, statuses), \
                f"no sensor sample for lockstep tick {k}"
    finally:
        plant.send_signal(signal.SIGTERM)
        try:
            p_out, p_err = plant.communicate(timeout=WAIT_S)
        except subprocess.TimeoutExpired:
            plant.kill()
            p_out, p_err = plant.communicate()
        time.sleep(0.2)                               # candump writes what the kernel still holds
        candump.send_signal(signal.SIGINT)
        candump.communicate(timeout=WAIT_S)
        io.close()
    assert plant.returncode == 0, f"sim-plant exited {plant.returncode}: {p_err}"
    summary = json.loads(p_out.strip().splitlines()[-1])
    keep = os.environ.get("DROPBENCH_VM_RESULTS")
    if keep:            # the VM tier keeps the capture and the plant's summary for a look later
        Path(keep, "drop-candump.log").write_text(capture.read_text())
        Path(keep, "drop-plant-summary.json").write_text(json.dumps(summary, indent=1))
    return Drop(samples, statuses, summary, capture, p_err, sent)


def metrics_of(samples: list[SensorSample], dt: float, h: float) -> dict:
    from sim_plant.metrics import drop_metrics
    from sim_plant.rig import load_rig
    t = (np.array([s.index for s in samples]) - samples[0].index + 1) * dt
    a = np.array([s.acc_mq for s in samples]) - G
    st = np.array([s.stroke for s in samples])
    # contact from the stroke past its noise (LVDT noise crosses 0 in free fall)
    return drop_metrics(t, a, st, st > 1e-3, f_q=load_rig().f_q, h=h)


def test_lockstep_drop_between_two_processes(drop):
    s = drop.samples
    assert len(s) == TICKS == drop.sent_valve
    assert [x.index for x in s] == list(range(s[0].index, s[0].index + TICKS)), "samples lost"
    n = drop.node_summary
    assert n["ticks"] == TICKS and n["released"] and n["cmd_errors"] == 0 and n["tx_errors"] == 0
    assert not n["watchdog_tripped"]
    # Physics seen through the bus: free fall reads ~0 (specific force), then the tyre hits.
    t_impact_truth = n["impact_time_s"]
    assert t_impact_truth == pytest.approx((2 * DROP_M / G) ** 0.5, abs=0.003)
    free = [x.acc_mq for x in s[:200]]
    assert max(abs(v) for v in free) < 1.0
    m = metrics_of(s, drop.dt, DROP_M)
    assert m["impact_time_s"] == pytest.approx(t_impact_truth, abs=0.01)
    truth = n["truth_metrics"]
    # the measured first peak (sensor noise, 0.06 m/s^2 quantisation) matches the plant's own
    assert m["first_peak_mq_mps2"] == pytest.approx(truth["first_peak_mq_mps2"], rel=0.1)
    assert 5.0 < m["first_peak_mq_mps2"] < 200.0
    assert 0.0 < m["max_stroke_m"] < 0.3


def decode_capture(capture: Path) -> list[str]:
    r = run([script("cantools"), "decode", "--single-line", str(DBC)], stdin=capture.open(), timeout=300)
    assert r.returncode == 0, r.stderr
    return r.stdout.splitlines()


def test_candump_capture_decodes_with_the_dbc(drop):
    raw = drop.capture.read_text().splitlines()
    assert raw and all(re.fullmatch(r"\(\d+\.\d+\) vcan0 [0-9A-F]{3}#[0-9A-F]{16}", ln) for ln in raw), \
        raw[:3]
    lines = decode_capture(drop.capture)
    assert len(lines) == len(raw)
    names = [m.group(1) if (m := re.search(r" :: ([A-Z_]+)\(", ln)) else None for ln in lines]
    assert None not in names, "a captured frame cantools could not decode with drivers/dropbench.dbc"
    count = {n: names.count(n) for n in set(names)}
    assert count["SENSOR_ACC"] == count["SENSOR_FS"] == TICKS
    assert count["VALVE_CMD"] == TICKS
    assert count["RIG_CMD"] == 2 and count.get("RIG_STATUS", 0) >= 3
    # cantools' reading of the stroke, frame by frame, equals what RigIO decoded from the socket
    strokes = [float(m.group(1)) for ln in lines if (m := re.search(r"Stroke: ([-0-9.e]+) m", ln))]
    assert strokes == pytest.approx([x.stroke for x in drop.samples], abs=1e-6)


def test_canplayer_replays_the_drop_into_a_loop(drop, tool):
    # Replay the capture onto vcan1 (vcan1=vcan0), with its original timing, into a fresh loop
    # side: the same samples come out of the kernel, and the impact is found in them again.
    io = RigIO(open_bus({"interface": "socketcan", "channel": "vcan1"}, role="loop"))
    samples: list[SensorSample] = []
    statuses: list[RigStatus] = []
    try:
        player = subprocess.Popen([tool("canplayer"), "-I", str(drop.capture), "vcan1=vcan0"],
                                  stderr=subprocess.PIPE, text=True)
        collect(io, lambda: player.poll() is not None and len(samples) >= TICKS, 300.0, samples, statuses)
        collect(io, lambda: False, 0.5, samples, statuses)
        _, err = player.communicate(timeout=60)
    finally:
        io.close()
    assert player.returncode == 0, err
    assert [(x.sample, x.stroke, x.acc_mq, x.force) for x in samples] == \
        [(x.sample, x.stroke, x.acc_mq, x.force) for x in drop.samples]
    assert any(st.state == codec.RIG_RELEASED for st in statuses)
    from controller.impact import ImpactDetector
    det = ImpactDetector()
    det.release(0.0)
    t_hit = next(((k + 1) * drop.dt for k, x in enumerate(samples)
                  if det.step((k + 1) * drop.dt, x.stroke, x.acc_mns)), None)
    assert t_hit == pytest.approx(drop.node_summary["impact_time_s"], abs=0.01)
