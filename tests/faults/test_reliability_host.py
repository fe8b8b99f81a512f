"""bench.reliability.host: the real-time rows' tolerances are measured on the host, so what
measures them must find what bench-run starts."""
import subprocess
import sys
import time

import pytest

from bench.reliability.host import ChildExitWatch
from bench.run.plant_host import PLANT_MODULE

pytestmark = pytest.mark.realtime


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


def test_an_unrelated_child_is_not_taken_for_the_plant():
    with ChildExitWatch(poll_s=0.002) as watch:
        other = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(0.3)"])
        other.wait()
    assert watch.pid is None and watch.exit_wall is None
