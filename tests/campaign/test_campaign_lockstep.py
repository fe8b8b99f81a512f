"""A configuration that faults in lockstep (an injected NaN on the LVDT) is recorded as failed
with its one-line reason, and the campaign goes on with the next drop; a drop that cannot run
for a reason not its own (the bus, the plant process) stops it unrecorded; the index's log paths
are the campaign folder's, found from anywhere and after a move."""
import json
import sqlite3

from bench.campaign.report import build
from bench.cli_campaign import main

CAMPAIGN = """name: fault
mode: lockstep
repeats: 1
heights: [0.4]
configurations:
  - {name: broken, controller: pid-mq, actuator: semi-active, faults: ["nan:stroke@t=0.3"]}
  - {name: passive, controller: passive, actuator: semi-active}
baseline: passive
"""


def test_faulted_drop_is_recorded_and_the_campaign_goes_on(tmp_path, capsys):
    f = tmp_path / "c.yaml"
    f.write_text(CAMPAIGN)
    out = tmp_path / "out"
    assert main(["run", str(f), "--out", str(out), "--quiet", "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["recorded"] == 2 and s["failed"] == 1 and s["remaining"] == 0
    with sqlite3.connect(out / "campaign.sqlite") as c:
        rows = {r[0]: r[1:] for r in c.execute(
            "SELECT configuration, outcome, reason, log, first_peak_mq_mps2, seed FROM drops")}
    outcome, reason, log, _, _ = rows["broken"]
    assert outcome == "fault" and "SENSOR_RANGE" in reason and "stroke" in reason
    assert "\n" not in reason and (out / "runs" / "broken" / "0.4m-001" / "log.mcap").is_file()
    outcome, reason, log, peak, seed = rows["passive"]  # ran after the fault
    assert outcome == "ok" and reason is None and log.endswith("log.mcap")
    assert 60.0 < peak < 70.0  # the passive first peak at 0.4 m (bench-sim: ~65.5 m/s^2)
    rep = build(out, figures=False)
    cells = {c["configuration"]: c for c in rep["cells"]}
    assert cells["broken"]["failed"] == 1 and cells["broken"]["n"] == 0
    assert list(cells["broken"]["failure_reasons"].values()) == [1]
    assert cells["passive"]["n"] == 1 and cells["passive"]["failed"] == 0


def test_declined_release_stops_unrecorded_and_resume_continues(tmp_path):
    from bench.campaign.file import load_campaign
    from bench.campaign.runner import Runner
    f = tmp_path / "c.yaml"
    f.write_text(CAMPAIGN.replace("repeats: 1", "repeats: 2").replace(
        '  - {name: broken, controller: pid-mq, actuator: semi-active, '
        'faults: ["nan:stroke@t=0.3"]}\n', ""))
    c = load_campaign(f)
    asked = []

    def operator(prompt):  # yes to the first release, no to the second
        asked.append(prompt)
        return len(asked) == 1
    s = Runner(c, tmp_path / "out", confirm=operator, progress=False).run()
    assert asked[0].startswith("drop 1/2: passive at 0.4 m, repeat 1/2: Release the rig")
    assert s["recorded"] == 1 and s["remaining"] == 1
    assert s["stopped"] == "the operator declined the release"
    s = Runner(c, tmp_path / "out", resume=True, confirm=lambda p: True, progress=False).run()
    assert s["recorded_before"] == 1 and s["ran"] == 1 and s["remaining"] == 0


def test_an_index_that_cannot_be_written_stops_the_campaign_keeping_what_it_has(
        tmp_path, capsys, monkeypatch):
    # disk full at the second drop's commit: one line, the stop's exit 3, the first drop kept,
    # the second drop's log on disk; --resume (the disk freed) runs that one again
    import sqlite3 as sq

    from bench.campaign import index
    f = tmp_path / "c.yaml"
    f.write_text(CAMPAIGN.replace("repeats: 1", "repeats: 2").replace(
        '  - {name: broken, controller: pid-mq, actuator: semi-active, '
        'faults: ["nan:stroke@t=0.3"]}\n', ""))
    out = tmp_path / "out"
    add, calls = index.Index.add, []

    def full(self, rows):
        calls.append(rows)
        if len(calls) == 2:
            raise index.IndexWriteError(f"{self.path}: 1 finished drop(s) not recorded: "
                                        f"{sq.OperationalError('database or disk is full')}")
        return add(self, rows)
    monkeypatch.setattr(index.Index, "add", full)
    assert main(["run", str(f), "--out", str(out), "--quiet"]) == 3
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "database or disk is full" in err and "--resume" in err
    with sqlite3.connect(out / "campaign.sqlite") as c:
        assert c.execute("SELECT repeat FROM drops").fetchall() == [(0,)]
    assert (out / "runs" / "passive" / "0.4m-002" / "log.mcap").is_file()
    monkeypatch.setattr(index.Index, "add", add)
    assert main(["run", str(f), "--out", str(out), "--quiet", "--resume"]) == 0
    with sqlite3.connect(out / "campaign.sqlite") as c:
        assert sorted(c.execute("SELECT repeat FROM drops").fetchall()) == [(0,), (1,)]


def test_a_failing_commit_is_an_index_write_error_not_a_traceback(tmp_path):
    from bench.campaign.index import Index, IndexWriteError
    ix = Index(tmp_path / "campaign.sqlite")
    row = {"configuration": "a", "height_m": 0.4, "repeat": 0, "seed": 1, "outcome": "ok"}
    ix.add([row])
    try:
        ix.add([row])  # the key taken
    except IndexWriteError as e:
        assert "not recorded" in str(e) and "UNIQUE" in str(e)
    else:
        raise AssertionError("no IndexWriteError")
    assert [r["repeat"] for r in ix.rows()] == [0]
    ix.close()


def test_a_closed_progress_stream_does_not_stop_the_campaign(tmp_path, closing_stderr, capsys):
    # `bench-campaign run ... 2>&1 | head -1`: the drop lines' stream closes after the first;
    # the campaign stopped there (exit 141, the rest unrun). Its drops go on, unannounced.
    f = tmp_path / "c.yaml"
    f.write_text(CAMPAIGN.replace("repeats: 1", "repeats: 3").replace(
        '  - {name: broken, controller: pid-mq, actuator: semi-active, '
        'faults: ["nan:stroke@t=0.3"]}\n', ""))
    closing_stderr(1)
    assert main(["run", str(f), "--out", str(tmp_path / "out"), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["recorded"] == 3 and s["remaining"] == 0 and s["stopped"] is None


PASSIVE = CAMPAIGN.replace('  - {name: broken, controller: pid-mq, actuator: semi-active, '
                           'faults: ["nan:stroke@t=0.3"]}\n', "")


def _logs(out):
    with sqlite3.connect(out / "campaign.sqlite") as c:
        return c.execute("SELECT run_dir, log, row_json FROM drops").fetchall()


def _restore(out, run_dir, log):
    """The index as an older bench-campaign wrote it: run_dir / log as --out was typed."""
    with sqlite3.connect(out / "campaign.sqlite") as c:
        [(row,)] = c.execute("SELECT row_json FROM drops").fetchall()
        row = json.dumps({**json.loads(row), "run_dir": run_dir, "log": log})
        c.execute("UPDATE drops SET run_dir = ?, log = ?, row_json = ?", (run_dir, log, row))


def test_the_logs_are_found_from_anywhere_and_after_a_move(tmp_path, monkeypatch, capsys):
    # the index kept the paths as --out was typed (relative to the run's cwd): a report from
    # another directory, or of the folder moved (rig PC -> analysis machine), had no trace figure
    rig_pc, analysis = tmp_path / "rig-pc", tmp_path / "analysis"
    rig_pc.mkdir()
    analysis.mkdir()
    (rig_pc / "c.yaml").write_text(PASSIVE)
    monkeypatch.chdir(rig_pc)
    assert main(["run", "c.yaml", "--out", "camp", "--quiet"]) == 0
    [(run_dir, log, _)] = _logs(rig_pc / "camp")
    assert (run_dir, log) == ("runs/passive/0.4m-001", "runs/passive/0.4m-001/log.mcap")
    (rig_pc / "camp").rename(analysis / "camp")
    monkeypatch.chdir(tmp_path)
    old = {"new": None, "cwd-relative": "camp/runs/passive/0.4m-001",
           "absolute": str(rig_pc / "camp" / "runs" / "passive" / "0.4m-001")}
    for kind, stored in old.items():
        if stored is not None:  # older indexes: the same report
            _restore(analysis / "camp", stored, stored + "/log.mcap")
        capsys.readouterr()
        assert main(["report", str(analysis / "camp"), "--json"]) == 0
        rep = json.loads(capsys.readouterr().out)
        assert rep["warnings"] == [], kind
        assert "figures/mean_mq_0.4m.png" in rep["figures"], kind


def _failing_drop(monkeypatch, at: int, exc: Exception):
    """DropRun.execute raising `exc` at its `at`-th call (1-based), running otherwise."""
    from bench.run import DropRun
    execute, calls = DropRun.execute, []

    def run(self):
        calls.append(1)
        if len(calls) == at:
            raise exc
        return execute(self)
    monkeypatch.setattr(DropRun, "execute", run)


def test_a_drop_that_cannot_run_stops_the_campaign_unrecorded(tmp_path, capsys, monkeypatch):
    # the plant process cannot start at the second drop: not that drop's outcome; recording it
    # (and every later one) as failed left --resume nothing to run
    from bench.run import RunError
    f = tmp_path / "c.yaml"
    f.write_text(PASSIVE.replace("repeats: 1", "repeats: 3"))
    out = tmp_path / "out"
    with monkeypatch.context() as m:
        _failing_drop(m, 2, RunError("cannot start the plant process: [Errno 24] Too many open "
                                     "files"))
        assert main(["run", str(f), "--out", str(out), "--quiet"]) == 3
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "drop 2/3: passive at 0.4 m, repeat 2/3: could not run " \
        "(RunError: cannot start the plant process" in err and "--resume" in err, err
    with sqlite3.connect(out / "campaign.sqlite") as c:
        assert c.execute("SELECT repeat, outcome FROM drops").fetchall() == [(0, "ok")]
    assert main(["run", str(f), "--out", str(out), "--quiet", "--resume"]) == 0
    with sqlite3.connect(out / "campaign.sqlite") as c:
        assert c.execute("SELECT count(*) FROM drops WHERE outcome = 'ok'").fetchone() == (3,)


def test_the_drops_own_error_is_recorded_and_the_campaign_goes_on(tmp_path, capsys,
                                                                   monkeypatch):
    f = tmp_path / "c.yaml"
    f.write_text(PASSIVE.replace("repeats: 1", "repeats: 2"))
    out = tmp_path / "out"
    _failing_drop(monkeypatch, 1, ValueError("rig override ks: file gives 1, the sweep 2"))
    assert main(["run", str(f), "--out", str(out), "--quiet", "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert (s["recorded"], s["failed"], s["stopped"]) == (2, 1, None)


def test_a_bus_that_is_not_there_stops_the_rig_campaign_at_its_first_drop(tmp_path, capsys):
    # mode rig, no such CAN interface: every drop was an error row in a second, exit 0
    (tmp_path / "lab.yaml").write_text("bus: {interface: socketcan, channel: nosuchcan9}\n"
                                       "plant: null\n")
    f = tmp_path / "c.yaml"
    f.write_text(PASSIVE.replace("mode: lockstep", "mode: rig\nbench_config: lab.yaml")
                 .replace("repeats: 1", "repeats: 5"))
    out = tmp_path / "out"
    for _ in range(2):  # the index of no drop does not refuse the rerun (no --resume)
        assert main(["run", str(f), "--out", str(out), "--quiet", "--yes", "--json"]) == 3
        s = json.loads(capsys.readouterr().out)
        assert (s["recorded"], s["remaining"]) == (0, 5)
    assert "RunError: bus socketcan:nosuchcan9 not available" in s["stopped"]
    # the operator mends the bench config (another channel): nothing was recorded, so the
    # changed plan is taken, not refused as another campaign's
    (tmp_path / "lab.yaml").write_text("bus: {interface: socketcan, channel: nosuchcan8}\n"
                                       "plant: null\n")
    assert main(["run", str(f), "--out", str(out), "--quiet", "--yes", "--json"]) == 3
    assert "socketcan:nosuchcan8 not available" in json.loads(capsys.readouterr().out)["stopped"]


def test_a_campaign_whose_every_drop_failed_does_not_exit_0(tmp_path, capsys):
    f = tmp_path / "c.yaml"
    f.write_text(CAMPAIGN.replace("  - {name: passive, controller: passive, actuator: "
                                  "semi-active}\n", "").replace("baseline: passive\n", ""))
    assert main(["run", str(f), "--out", str(tmp_path / "out"), "--quiet"]) == 1
    out, err = capsys.readouterr()
    assert "1/1 drops recorded (1 now, 1 failed)" in out
    assert err == ("bench-campaign: every drop failed (1 of 1): see the reasons in the index "
                   "or the report before drawing conclusions\n")
