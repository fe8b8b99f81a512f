"""Soak (issue 17): consecutive real-time drops against the simulated plant (a sim-plant process
per drop), mixed controllers, in one process: no fault that was not injected, every log replays
bit for bit, and nothing grows or is left behind (RSS after the warm-up, file descriptors,
threads, child processes). `bench-reliability --soak 300` is the long one (docs/reliability.md);
this is its 20-drop version, in the default run (marker `soak` to select it)."""
import stat
import sys

import pytest

from bench.mcap_read import read_log
from bench.reliability.soak import RSS_DRIFT_MAX_MB, DropFigure, run_soak, soak_config
from bench.run import DropRun

pytestmark = pytest.mark.soak


def test_twenty_drops_in_a_row_leave_nothing_behind(tmp_path):
    seen = []
    r = run_soak(20, tmp_path, warmup=8, progress=seen.append)
    f = r.figures()
    assert len(seen) == 20 and f["controllers"] == {"passive": 5, "pid-ms": 5, "pid-mq": 5,
                                                     "smc": 5}
    # no fault but one that starts with a silence the drop's own starvation figures explain (the
    # plant's late ticks or the loop's missed deadlines: a shared 2-core host), at most 2 in 20
    bad = [(x.i, x.faults, x.plant_overruns, x.missed) for x in r.drops
           if x.faults and not x.starved_fault]
    assert bad == [], bad
    assert f["not_ok"] == f["faults"] and f["replay_not_exact"] == 0
    # a real replay of each drop that ran (a starved one may have faulted before release)
    assert all(x.compared and x.compared > 500 for x in r.drops if not x.faults)
    assert f["children_max"] == 0                                   # each plant process gone
    assert f["fds"] == [r.start["fds"]] and f["threads"] == [r.start["threads"]]
    assert abs(f["rss_drift_mb"]) < RSS_DRIFT_MAX_MB, [round(x.rss_mb, 1) for x in r.drops]
    assert r.ok() == (f["faults"] == 0)
    assert not list(tmp_path.rglob("log.mcap"))                     # logs replayed, then gone
    if f["faults_starved"] > 2:  # (after every other check: those hold on a busy host too)
        pytest.skip(f"host too busy: {f['faults_starved']} of 20 drops starved "
                    f"{[(x.i, x.plant_overruns, x.missed) for x in r.drops if x.starved_fault]}")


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
    # and the next drop runs: ok, or a silence its own measured starvation explains (the soak's
    # rule: a real-time drop on a shared 2-core host)
    fig = DropFigure(1, "passive", ok.outcome, list(ok.faults), True, None, 0.0, 0, 0, 0, 0.0,
                     int(ok.loop.get("plant_overruns") or 0), int(ok.loop.get("missed") or 0))
    assert ok.outcome == "ok" or fig.starved_fault, (ok.outcome, ok.faults, ok.loop)


def test_a_silence_counts_as_the_hosts_only_with_starvation_measured_in_the_drop():
    from bench.reliability.soak import DropFigure
    silent = [{"code": "SENSOR_SILENT", "message": "no frame for 10.6 ms"}]
    fig = lambda faults, overruns, missed: DropFigure(0, "passive", "fault", faults, True, 900,  # noqa: E731
                                                      50.0, 6, 1, 0, 2.0, overruns, missed)
    assert fig(silent, 3, 0).starved_fault and fig(silent, 0, 2).starved_fault
    assert not fig(silent, 0, 0).starved_fault          # no starvation measured: the bench's
    wrong = [{"code": "SENSOR_CRC", "message": "crc"}]
    assert not fig(wrong, 5, 5).starved_fault           # a wrong frame is never the host's
    # missed cycles over the budget; the valve's command watchdog alone (the loop's commands
    # silent, seen from the valve), not with another of its fault bits
    assert fig([{"code": "OVERRUN_BUDGET"}], 0, 30).starved_fault
    assert fig([{"code": "VALVE_FAULT", "bits": 1}], 0, 40).starved_fault
    assert not fig([{"code": "VALVE_FAULT", "bits": 1 | 4}], 0, 40).starved_fault
    assert not fig([{"code": "VALVE_FAULT", "bits": 1}], 0, 0).starved_fault
    assert not fig([], 5, 5).starved_fault
    # what follows the first faulting cycle is the safe state's (CI, drop 16 of a starved run):
    # the failsafe forced on the valve, the rig's watchdog, counters skipped by the plant
    after = [{"code": "SENSOR_SILENT", "cycle": 550}, {"code": "SENSOR_SILENT", "cycle": 550},
             {"code": "RIG_FAULT", "cycle": 631}, {"code": "VALVE_FAULT", "bits": 33, "cycle": 701},
             {"code": "SENSOR_COUNTER", "cycle": 864}]
    assert fig(after, 4, 275).starved_fault and not fig(after, 0, 0).starved_fault
    # a wrong frame in the first faulting cycle is never the host's, silence or not beside it
    assert not fig([{"code": "SENSOR_SILENT", "cycle": 9}, {"code": "SENSOR_CRC", "cycle": 9}],
                   4, 275).starved_fault
    assert not fig([{"code": "SENSOR_CRC", "cycle": 9}, {"code": "SENSOR_SILENT", "cycle": 20}],
                   4, 275).starved_fault


def test_a_child_the_process_had_before_the_soak_is_not_counted_as_left_behind(tmp_path):
    import subprocess
    import time as _time
    older = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)"])
    try:
        _time.sleep(0.2)
        r = run_soak(1, tmp_path, warmup=0)
        assert r.drops[0].children == 0 and r.figures()["children_max"] == 0
    finally:
        older.kill()
        older.wait()


def test_the_soak_section_is_a_three_column_table_with_the_figures():
    from bench.reliability.soak import DropFigure, SoakResult, soak_section
    silent = [{"code": "SENSOR_SILENT", "message": "no frame for 10.6 ms"}]
    drops = [DropFigure(i, "passive", "ok" if i else "fault", [] if i else silent, True, 900,
                        50.0 + 0.01 * i, 6, 1, 0, 2.0, 3 if i == 0 else 0, 0) for i in range(4)]
    r = SoakResult(4, 1, drops)
    r.start = {"fds": 6, "threads": 1}
    text = soak_section(r, "bench-reliability --soak 4")
    rows = [ln for ln in text.splitlines() if ln.startswith("|")]
    assert rows and all(ln.count("|") == 4 for ln in rows), [ln for ln in rows if ln.count("|") != 4]
    cells = {ln.split("|")[1].strip(): ln.split("|")[2].strip() for ln in rows[2:]}
    assert cells["drops with a fault (none injected)"] == "1 (SENSOR_SILENT)"
    assert [v for k, v in cells.items() if k.startswith("of those")] == ["1"]
    assert "Verdict: FAIL." in text and "- 1 passive: `no frame for 10.6 ms`" in text
