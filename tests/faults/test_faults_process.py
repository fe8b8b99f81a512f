"""Process faults of bench-run itself: a signal mid-drop (fail-safe frame, log closed, replays),
kill -9 mid-drop (the log reads and replays up to ~the kill), the disk filling up mid-run (control
goes on, reported), an unwritable run folder (refused before anything starts)."""
import signal

import pytest

from bench import reliability as R
from bench.mcap_read import read_log

pytestmark = [pytest.mark.faults, pytest.mark.usefixtures("ucan_dir")]


@pytest.mark.realtime
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_signal_mid_drop_fails_safe_and_closes_the_log(tmp_path, sig):
    r = R.signal_case(tmp_path, sig)
    assert r["returncode"] == 128 + sig, r.get("error") or r["stderr"]
    assert 0.25 < r["t_run_at_signal"] < 0.45          # mid-drop: around the impact
    assert f"interrupted by {sig.name}" in r["stderr"] and "Traceback" not in r["stderr"]
    assert r["fault"]["code"] == "ABORT" and sig.name in r["fault"]["message"]
    assert r["was_enabled"]                          # the law drove the valve ...
    assert r["failsafe_after_detection"] <= R.SAFE_CYCLES and r["all_failsafe_after"]
    assert r["last_valve_cmd"] == "mode 0, enable 0, 0 mA"   # ... and the last frame is passive
    assert r["has_summary"] and not r["truncated"]
    assert r["replay_rc"] == 0 and r["replay_bit_exact"]


@pytest.mark.realtime
def test_kill_9_mid_drop_leaves_a_log_that_replays_up_to_the_kill(tmp_path):
    r = R.signal_case(tmp_path, signal.SIGKILL, at_t=0.35)
    assert r["returncode"] == -signal.SIGKILL
    assert r["truncated"] and not r["has_summary"]
    # chunks are closed every 50 ms of log time: ~100 ms lost at most (measured 1-12 ms on an
    # idle host, 112 ms once with the whole suite running on its 2 cores), plus how late the
    # loop itself ran at the end (a starved host, measured in the log)
    assert r["lost_s"] is not None and 0.0 <= r["lost_s"] <= R.process.LOST_S + r["starved_s"]
    assert r["last_logged_t"] > 0.35 - R.process.LOST_S - r["starved_s"]  # well into the drop
    assert r["replay_rc"] == 0 and r["replay_bit_exact"]


def test_disk_full_mid_run_keeps_control_and_says_so(tmp_path):
    r = R.disk_full_case(tmp_path, room=300_000)
    ref, res = r["ref"], r["res"]
    assert "No space left" in r["log_error"]
    assert res.outcome == "ok" and not res.faults
    # the same drop as without the fault: the loop never noticed beyond the warning
    assert res.metrics["first_peak_mq_mps2"] == ref.metrics["first_peak_mq_mps2"]
    assert res.loop["cycles"] == ref.loop["cycles"]
    assert [w for w in res.warnings if "log writer failed mid-run" in w]
    d = read_log(str(res.log_path))                   # what made it to disk still reads
    assert d.truncated and d.topic("/state")


def test_unwritable_run_folder_is_refused_before_the_plant_starts(tmp_path):
    r = R.unwritable_case(tmp_path)
    err = r["stderr"]
    assert r["returncode"] == 2 and err.count("\n") == 1 and "Traceback" not in err
    assert "--out" in err and "not writable" in err
    assert not r["plant_started"]
