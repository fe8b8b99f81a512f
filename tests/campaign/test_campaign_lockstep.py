"""A configuration that faults in lockstep (an injected NaN on the LVDT) is recorded as failed
with its one-line reason, and the campaign goes on with the next drop."""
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
