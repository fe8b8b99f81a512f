"""Soak (issue 17): consecutive real-time drops against the simulated plant (a sim-plant process
per drop), mixed controllers, in one process: no fault that was not injected, every log replays
bit for bit, and nothing grows or is left behind (RSS after the warm-up, file descriptors,
threads, child processes). `bench-reliability --soak 300` is the long one (docs/reliability.md);
this is its 20-drop version, in the default run (marker `soak` to select it)."""
import stat
import sys

import pytest

from bench.mcap_log import read_log
from bench.reliability.soak import RSS_DRIFT_MAX_MB, run_soak, soak_config
from bench.run import DropRun

pytestmark = pytest.mark.soak


def test_twenty_drops_in_a_row_leave_nothing_behind(tmp_path):
    seen = []
    r = run_soak(20, tmp_path, warmup=8, progress=seen.append)
    f = r.figures()
    assert len(seen) == 20 and f["controllers"] == {"passive": 5, "pid-ms": 5, "pid-mq": 5,
                                                     "smc": 5}
    assert f["faults"] == 0, [(x.i, x.faults) for x in r.drops if x.faults]
    assert f["not_ok"] == 0 and f["replay_not_exact"] == 0
    assert all(x.compared and x.compared > 500 for x in r.drops)   # a real replay each time
    assert f["children_max"] == 0                                   # each plant process gone
    assert f["fds"] == [r.start["fds"]] and f["threads"] == [r.start["threads"]]
    assert abs(f["rss_drift_mb"]) < RSS_DRIFT_MAX_MB, [round(x.rss_mb, 1) for x in r.drops]
    assert r.ok()
    assert not list(tmp_path.rglob("log.mcap"))                     # logs replayed, then gone


def test_a_plant_process_that_dies_before_it_is_heard_is_a_fault_outcome(tmp_path,
                                                                         monkeypatch):
    """A campaign must be able to record such a drop and go on: an outcome, not an exception."""
    crash = tmp_path / "crashing-python"
    crash.write_text("#!/bin/sh\necho 'sim-plant: simulated crash at start-up' >&2\nexit 3\n")
    crash.chmod(crash.stat().st_mode | stat.S_IXUSR)
    cfg = soak_config()
    monkeypatch.setattr(sys, "executable", str(crash))
    res = DropRun(cfg, 0.4, "pid-mq", "semi-active", tmp_path / "dead").execute()
    monkeypatch.undo()
    assert res.outcome == "fault"
    assert [(f["code"], f["channel"]) for f in res.faults][:1] == [("PLANT_LOST", "plant")]
    assert "simulated crash at start-up" in res.faults[0]["message"]
    d = read_log(str(res.log_path))
    assert d.has_summary and not d.truncated
    assert [e for e in d.topic("/events") if e.get("kind") == "end"]
    ok = DropRun(cfg, 0.4, "passive", "semi-active", tmp_path / "next").execute()
    assert ok.outcome == "ok"                                        # and the next drop runs
