"""The full two-process drop on real SocketCAN: `sim-plant` (its own process) on vcan0 stands in
for the rig, `bench-run --drop 0.4` drives it through the kernel exactly as it would drive can0
(config: socketcan/vcan0, `plant: null`), and writes its run folder.

bench-run's lockstep runs an in-process plant on a virtual bus, so across two processes this is
slow real time: both sides at 50 Hz (a rig file with its sensors at 50 Hz), in a VM on virtual
time (socketcan-tier.sh: run-in-vm.sh --virtual-time), where host load cannot stall the guest's
clock; preflight and silence limits widened for the guest's slowness. Timing is measured on the
host buses, not here."""

from __future__ import annotations

import importlib.util
import json
import os
import shutil
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest

pytestmark = pytest.mark.socketcan

DROP_M = 0.4
RATE_HZ = 50
G = 9.81


def bench_run_missing() -> str | None:
    if importlib.util.find_spec("bench.cli_run") is None:
        return "bench-run not available yet: bench/cli_run.py (issue 5) is missing"
    if not Path(sys.executable).with_name("bench-run").exists():
        return "bench-run console script not installed (pip install -e .)"
    return None


def write_slow_rig(path: Path) -> Path:
    """The default rig with its sensors at RATE_HZ: bench-run's preflight holds the plant to the
    rig's sensor rate, and the guest cannot keep 1 kHz in real time."""
    import yaml
    from sim_plant.rig import load_rig
    data = yaml.safe_load(Path(load_rig().source).read_text())
    data["name"] = "default-slow"
    data["sensors"]["sample_rate_hz"] = float(RATE_HZ)
    path.write_text(yaml.safe_dump(data))
    return path


def write_config(path: Path, out_dir: Path, rig: Path) -> Path:
    path.write_text(f"""\
# bench-run on vcan0 against an external sim-plant, as on a lab machine without the rig
bus: {{interface: socketcan, channel: vcan0}}
plant: null
rig: {rig}
loop: {{rate_hz: {RATE_HZ}, lockstep: false, duration_s: 1.0, settle_s: 0.3}}
run: {{controller: passive, actuator: semi-active, out_dir: {out_dir}, confirm_arm: false, real_rig: false}}
preflight: {{window_s: 0.5, min_rate_fraction: 0.5, valve_echo_timeout_s: 2.0}}
faults: {{sensor_timeout_cycles: 50, stale_cycles: 50, overrun_budget: 100000}}
""")
    return path


def wait_for_frame(channel: str, timeout: float) -> bool:
    with can.Bus(interface="socketcan", channel=channel) as bus:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            select.select([bus], [], [], 0.5)
            if bus.recv(timeout=0) is not None:
                return True
    return False


def test_bench_run_drives_sim_plant_over_vcan0(tmp_path):
    missing = bench_run_missing()
    if missing:
        pytest.skip(missing)
    bindir = Path(sys.executable).parent
    rig = write_slow_rig(tmp_path / "slow-rig.yaml")
    # SCHED_FIFO for the plant (root in the VM): the rig's side keeps its rate while the loop,
    # the heavier process, takes what is left of the single vCPU.
    chrt = ["chrt", "-f", "50"] if os.geteuid() == 0 and shutil.which("chrt") else []
    plant = subprocess.Popen([*chrt, str(bindir / "sim-plant"), "--bus", "socketcan:vcan0", "--rig", str(rig),
                              "--drop", str(DROP_M), "--seed", "5", "--watchdog-ms", "2000"],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    run_dir = tmp_path / "run"
    try:
        assert wait_for_frame("vcan0", 120.0), "sim-plant sent nothing on vcan0"
        r = subprocess.run([str(bindir / "bench-run"), "--drop", str(DROP_M), "--config",
                            str(write_config(tmp_path / "vcan.yaml", tmp_path / "runs", rig)),
                            "--rate", str(RATE_HZ), "--out", str(run_dir), "--json", "--yes"],
                           capture_output=True, text=True, timeout=600)
    finally:
        plant.send_signal(signal.SIGTERM)
        try:
            p_out, p_err = plant.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            plant.kill()
            p_out, p_err = plant.communicate()
    assert r.returncode == 0, f"bench-run exit {r.returncode}: {r.stdout[-3000:]} {r.stderr[-1000:]}"
    s = json.loads(r.stdout)
    truth = json.loads(p_out.strip().splitlines()[-1])
    keep = os.environ.get("DROPBENCH_VM_RESULTS")
    if keep:            # the VM tier keeps both summaries for a look later
        Path(keep, "bench-run-summary.json").write_text(json.dumps({"bench_run": s, "plant": truth},
                                                                   indent=1))
    assert truth["released"], "the loop never released the plant"
    # impact found by the loop from the frames: within a few periods of the plant's own
    t_truth = truth["impact_time_s"]
    assert t_truth == pytest.approx((2 * DROP_M / G) ** 0.5, abs=0.005)
    assert s["impact_time_s"] == pytest.approx(t_truth, abs=3.0 / RATE_HZ)
    assert s["impact_speed_mps"] == pytest.approx(truth["truth_metrics"]["impact_speed_mps"], rel=0.1)
    # first peak plausible: sampled at 100 Hz it can only undershoot the plant's, not by much
    peak, peak_truth = s["first_peak_mq_mps2"], truth["truth_metrics"]["first_peak_mq_mps2"]
    assert 0.6 * peak_truth < peak < 1.1 * peak_truth
    assert 0.0 < s["max_stroke_m"] < 0.3
    # frames carry no tyre force, so the loop cannot tell a bounce (None); the plant can
    assert s["bounce"] is None and truth["truth_metrics"]["bounce"] is False
    log = Path(s["log"])
    assert log.is_file() and log.parent == run_dir and log.stat().st_size > 10_000
    from mcap.reader import make_reader
    with log.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics.message_count > 100
