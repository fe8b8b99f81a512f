"""kill -9 in the middle of an offline campaign on 2 Dask workers: the index holds every drop
that finished computing (a side channel the workers write, tests/campaign/finished_drops.py) but
at most one task's (DROPS_PER_TASK) per worker; then --resume: every cell exactly `repeats` rows,
none twice, no recorded drop run again, and the same rows and report as an uninterrupted
campaign with the same seeds. And what resume and run refuse before anything is made: another
plan (named), a folder without an index, a scheduler that is not there."""
import json
import os
import signal
import socket
import sqlite3
import subprocess
import sys
import time

import pytest
from finished_drops import ENV, noted

from bench.campaign.report import build
from bench.campaign.runner import DROPS_PER_TASK
from bench.cli_campaign import main

HERE = os.path.dirname(os.path.abspath(__file__))
WORKERS = 2

CAMPAIGN = """name: kill
mode: offline
repeats: 20
heights: [0.3, 0.45]
offline: {duration_s: 1.0}
configurations:
  - {name: passive, controller: passive, actuator: semi-active}
  - {name: pid, controller: pid-mq, actuator: semi-active}
  - {name: smc, controller: smc, actuator: active}
"""
REPEATS = 20
TOTAL = REPEATS * 2 * 3


def _count(db):
    if not os.path.exists(db):
        return 0
    try:
        with sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=0.1) as c:
            return c.execute("SELECT COUNT(*) FROM drops").fetchone()[0]
    except sqlite3.OperationalError:  # the table not created yet
        return 0


def _rows(out):
    with sqlite3.connect(os.path.join(out, "campaign.sqlite")) as c:
        return c.execute("SELECT configuration, height_m, repeat, seed, outcome, "
                         "first_peak_mq_mps2, max_stroke_m FROM drops "
                         "ORDER BY configuration, height_m, repeat").fetchall()


def _report(out):
    rep = build(out, figures=False)
    return json.dumps(rep, sort_keys=True)


def _keys(db):
    with sqlite3.connect(db) as c:
        return [tuple(r) for r in c.execute("SELECT configuration, height_m, repeat FROM drops")]


def _gone(pgid, timeout_s=10.0):
    """SIGKILL to what is left of the process group (the dead campaign's Dask nanny and
    workers), and wait until none is left."""
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        try:
            os.killpg(pgid, signal.SIGKILL)
        except ProcessLookupError:
            return
        time.sleep(0.05)


def test_kill_9_then_resume_equals_an_uninterrupted_campaign(tmp_path, capsys):
    f = tmp_path / "kill.yaml"
    f.write_text(CAMPAIGN)
    out = str(tmp_path / "killed")
    db = os.path.join(out, "campaign.sqlite")
    finished = str(tmp_path / "finished.txt")
    # the Dask workers import finished_drops (to unpickle its case function) from PYTHONPATH
    path = [HERE] + ([os.environ["PYTHONPATH"]] if os.environ.get("PYTHONPATH") else [])
    env = {**os.environ, ENV: finished, "PYTHONPATH": os.pathsep.join(path)}
    p = subprocess.Popen([sys.executable, "-c", "import sys, finished_drops; "
                          "sys.exit(finished_drops.main(sys.argv[1:]))", str(f), out,
                          str(WORKERS)], env=env, start_new_session=True,
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        # killed when 30 % of the drops have finished computing, a moment not tied to the
        # campaign's commits (the sweep engine's chunks, 28 drops here, are half done then)
        t_end = time.monotonic() + 180
        while len(noted(finished)) < TOTAL * 3 // 10 and p.poll() is None \
                and time.monotonic() < t_end:
            time.sleep(0.005)
        os.kill(p.pid, signal.SIGKILL)  # the campaign's process: kill -9
        p.wait()
    finally:
        _gone(p.pid)  # its session's leftovers: no drop finishes after we look
    killed_at = _count(db)
    assert 0 < killed_at < TOTAL, (f"not killed mid-campaign ({killed_at} of {TOTAL} recorded): "
                                   f"{p.stderr.read().decode()[-2000:]}")
    done = noted(finished)
    recorded = set(_keys(db))
    assert len(done) == len(set(done)), "a drop computed twice before the kill"
    assert recorded <= set(done), "a recorded drop the side channel did not see finish"
    lost = set(done) - recorded
    assert len(lost) <= WORKERS * DROPS_PER_TASK, (
        f"{len(lost)} drops finished but not recorded (at most {DROPS_PER_TASK} per worker may "
        f"be): {sorted(lost)}")

    # without --resume the folder is refused; with it, only the missing drops run
    assert main(["run", str(f), "--out", out, "--workers", "0", "--quiet"]) == 2
    capsys.readouterr()
    assert main(["run", str(f), "--out", out, "--workers", "0", "--quiet", "--resume",
                 "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["recorded_before"] == killed_at and s["ran"] == TOTAL - killed_at
    rows = _rows(out)
    assert len(rows) == TOTAL and len({r[:3] for r in rows}) == TOTAL
    cells = {}
    for r in rows:
        cells[r[:2]] = cells.get(r[:2], 0) + 1
    assert set(cells.values()) == {REPEATS} and len(cells) == 6

    # serial and uninterrupted: the same rows (seeds are the drops', not the workers') and report
    ref = str(tmp_path / "ref")
    assert main(["run", str(f), "--out", ref, "--workers", "0", "--quiet"]) == 0
    assert _rows(ref) == rows
    assert _report(ref) == _report(out)
    assert all(r[4] == "ok" for r in rows)


def test_resume_refuses_another_plan(tmp_path, capsys):
    f = tmp_path / "c.yaml"
    f.write_text(CAMPAIGN.replace("repeats: 20", "repeats: 1").replace("[0.3, 0.45]", "[0.3]"))
    out = str(tmp_path / "out")
    assert main(["run", str(f), "--out", out, "--workers", "0", "--quiet"]) == 0
    f.write_text(CAMPAIGN.replace("repeats: 20", "repeats: 2").replace("[0.3, 0.45]", "[0.3]"))
    capsys.readouterr()
    assert main(["run", str(f), "--out", out, "--workers", "0", "--quiet", "--resume"]) == 2
    assert "another campaign plan (repeats changed)" in capsys.readouterr().err


def test_an_index_from_before_a_metric_was_added_takes_it(tmp_path):
    # a campaign resumed across an upgrade that added a metric column: its old drops keep NULL
    # there, a new drop records it (the INSERT names every column of today)
    from bench.campaign.index import COLUMNS, Index
    db = tmp_path / "campaign.sqlite"
    old = [c for c in COLUMNS if c != "peak_damper_force_N"]
    with sqlite3.connect(db) as c:
        c.execute(f"CREATE TABLE drops ({', '.join(repr(x) for x in old)}, row_json TEXT, "
                  "PRIMARY KEY (configuration, height_m, repeat))")
        c.execute("INSERT INTO drops (configuration, height_m, repeat, row_json) VALUES "
                  "('a', 0.4, 0, '{}')")
    ix = Index(db)
    ix.add([{"configuration": "a", "height_m": 0.4, "repeat": 1, "peak_damper_force_N": 2713.75}])
    ix.close()
    with sqlite3.connect(db) as c:
        got = c.execute('SELECT repeat, "peak_damper_force_N" FROM drops ORDER BY repeat')
        assert got.fetchall() == [(0, None), (1, 2713.75)]


SMALL = CAMPAIGN.replace("repeats: 20", "repeats: 1").replace("[0.3, 0.45]", "[0.3]")


def test_resume_names_what_changed_in_the_plan(tmp_path, capsys):
    (tmp_path / "pid.yaml").write_text("pid-mq: {kp: 100.0}\n")
    f = tmp_path / "c.yaml"
    text = SMALL.replace("actuator: semi-active}\n  - {name: smc",
                         "actuator: semi-active, config: pid.yaml}\n  - {name: smc")
    f.write_text(text)
    out = str(tmp_path / "out")
    assert main(["run", str(f), "--out", out, "--workers", "0", "--quiet"]) == 0
    (tmp_path / "pid.yaml").write_text("pid-mq: {kp: 120.0}\n")
    capsys.readouterr()
    assert main(["run", str(f), "--out", out, "--workers", "0", "--quiet", "--resume"]) == 2
    assert (f"(the content of {tmp_path / 'pid.yaml'} changed)"
            in capsys.readouterr().err)


@pytest.mark.parametrize("kind", ["other files", "empty", "missing"])
def test_resume_without_a_campaign_index_is_refused(tmp_path, capsys, kind):
    # a mistyped folder after a crash started the whole campaign again, exit 0
    f = tmp_path / "c.yaml"
    f.write_text(SMALL)
    out = tmp_path / "camp" / "out"
    if kind != "missing":
        out.mkdir(parents=True)
    if kind == "other files":
        (out / "notes.txt").write_text("rig PC, day 2\n")
    rc = main(["run", str(f), "--out", str(out), "--workers", "0", "--quiet", "--resume"])
    assert rc == 2
    assert capsys.readouterr().err == (f"bench-campaign: error: --resume: {out}: no campaign "
                                       "index to resume\n")
    assert not (out / "campaign.sqlite").exists()
    assert kind != "missing" or not (tmp_path / "camp").exists()


def _closed_port() -> int:
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()  # nothing listens there now
    return port


@pytest.mark.parametrize("address, expect", [
    ("tcp://127.0.0.1:{port}", "no scheduler answers there within 5 s (Connection refused)"),
    ("notanaddress", "not a scheduler address (missing port number"),
    ("tcp://127.0.0.1:99999", "not a scheduler address (port 99999 is not 1-65535"),
])
def test_a_bad_scheduler_is_one_line_before_the_folder_is_made(tmp_path, capsys, address,
                                                                expect):
    # Dask waited 30 s, printed two tracebacks and left a 0-drop index refusing the rerun
    f = tmp_path / "c.yaml"
    f.write_text(SMALL)
    out = tmp_path / "out"
    address = address.format(port=_closed_port())
    t0 = time.monotonic()
    assert main(["run", str(f), "--out", str(out), "--scheduler", address, "--quiet"]) == 2
    assert time.monotonic() - t0 < 10
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"--scheduler {address}: {expect}" in err, err
    assert not out.exists()


def test_an_engine_that_does_not_start_leaves_no_index(tmp_path, monkeypatch):
    # the index is made once the engine is up: no 0-drop index that refuses the rerun
    from bench.campaign.file import load_campaign
    from bench.campaign.runner import CampaignStateError, Runner
    from bench.sweep import Engine

    def refused(self):
        raise OSError("Timed out trying to connect to tcp://10.0.0.5:8786 after 30 s")
    f = tmp_path / "c.yaml"
    f.write_text(SMALL)
    out = tmp_path / "out"
    c = load_campaign(f)
    with monkeypatch.context() as m:
        m.setattr(Engine, "start", refused)
        with pytest.raises(CampaignStateError, match="the Dask engine: did not start"):
            Runner(c, out, workers=1, progress=False).run()
    assert not (out / "campaign.sqlite").exists()
    s = Runner(c, out, workers=0, progress=False).run()  # the rerun, no --resume
    assert s["recorded"] == s["planned"] == 3


def test_without_a_terminal_the_progress_is_lines(tmp_path, capsys):
    # tqdm draws nothing when stderr is not a terminal (`2> file`): a line per tenth instead
    f = tmp_path / "c.yaml"
    f.write_text(SMALL)
    assert main(["run", str(f), "--out", str(tmp_path / "out"), "--workers", "0"]) == 0
    err = capsys.readouterr().err
    assert err.splitlines() == ["kill: 1/3 drops", "kill: 2/3 drops", "kill: 3/3 drops"]
