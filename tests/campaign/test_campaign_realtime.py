"""The wall-clock campaign modes against the simulated plant process (sim-plant on unixcan):
realtime (2 configurations x 1 height x 1 repeat: rows, run folders, logs, report) and rig, the
plant standing in for the rig and bench-campaign asking on a (fake) terminal before each release:
a "no" stops the campaign with the drops done kept, --resume another day finishes it."""
import io
import json
import sqlite3

import pytest

from bench.campaign.file import drop_seed
from bench.cli_campaign import main
from bench.reliability.soak import children
from bench.replay import load_run
from bench.sweep import run_case

pytestmark = [pytest.mark.realtime, pytest.mark.usefixtures("ucan_dir")]

# a short drop (impact at 0.29 s, the first-peak window 1/f_q = 0.13 s after it); accuracy and
# the campaign's bookkeeping are under test, not fault detection on a loaded 2-core host
BENCH = """loop:
  duration_s: 0.6
faults:
  overrun_budget: 1000
  sensor_timeout_cycles: 50
"""
REALTIME = """name: rt
mode: realtime
repeats: 1
heights: [0.4]
bench_config: bench.yaml
configurations:
  - {name: passive, controller: passive, actuator: semi-active}
  - {name: pid, controller: pid-mq, actuator: semi-active}
"""
RIG = """name: rigday
mode: rig
repeats: 3
heights: [0.4]
bench_config: bench.yaml
configurations:
  - {name: passive, controller: passive, actuator: semi-active}
"""


def _files(tmp_path, campaign):
    (tmp_path / "bench.yaml").write_text(BENCH)
    f = tmp_path / "c.yaml"
    f.write_text(campaign)
    return f


def _rows(out):
    with sqlite3.connect(out / "campaign.sqlite") as c:
        c.row_factory = sqlite3.Row
        return [dict(r) for r in c.execute("SELECT * FROM drops ORDER BY configuration, repeat")]


def test_realtime_campaign_rows_run_folders_logs_and_report(tmp_path, capsys):
    f = _files(tmp_path, REALTIME)
    out = tmp_path / "out"
    assert main(["run", str(f), "--out", str(out), "--quiet", "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert (s["planned"], s["ran"], s["recorded"], s["remaining"]) == (2, 2, 2, 0)
    rows = _rows(out)
    assert [r["configuration"] for r in rows] == ["passive", "pid"]
    for r in rows:
        assert r["outcome"] == "ok", r["reason"]
        assert r["height_m"] == 0.4 and r["repeat"] == 0
        assert r["seed"] == drop_seed(0, r["configuration"], 0.4, 0)
        # relative to the campaign folder: the folder can be moved, reported from anywhere
        run_dir = f"runs/{r['configuration']}/0.4m-001"
        assert r["run_dir"] == run_dir and r["log"] == f"{run_dir}/log.mcap"
        # the log is the drop's: its metadata, the drop's seed given to the plant, and the
        # first peak the replay computes from the logged samples is the row's
        logged = load_run(str(out / r["log"]))
        controller = {"passive": "passive", "pid": "pid-mq"}[r["configuration"]]
        assert logged.run["controller"] == controller and logged.run["lockstep"] == "false"
        assert float(logged.run["drop_height_m"]) == 0.4
        assert logged.config["plant"]["seed"] == r["seed"]
        assert logged.metrics["first_peak_mq_mps2"] == pytest.approx(r["first_peak_mq_mps2"],
                                                                     rel=1e-9)
        # and agrees with the offline drop of the same case, the physics behind the frames
        # (0.3 % apart on a host at load 5; 2 % leaves room for worse and still tells the
        # configurations apart: pid-mq's first peak is ~30 % below passive's)
        off = run_case({"height_m": 0.4, "controller": controller, "actuator": "semi-active",
                        "seed": r["seed"], "duration_s": 0.6})
        assert r["first_peak_mq_mps2"] == pytest.approx(off["first_peak_mq_mps2"], rel=0.02)
    # the passive first peak at 0.4 m (bench-sim: ~65.5 m/s^2)
    assert 60.0 < rows[0]["first_peak_mq_mps2"] < 70.0

    assert main(["report", str(out), "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["campaign"]["mode"] == "realtime" and rep["campaign"]["recorded"] == 2
    cells = {c["configuration"]: c for c in rep["cells"]}
    for r in rows:
        c = cells[r["configuration"]]
        assert (c["n"], c["failed"]) == (1, 0)
        assert c["mean_first_peak_mq_mps2"] == r["first_peak_mq_mps2"]
    [cmp] = rep["comparisons"]
    assert cmp["configuration"] == "pid" and cmp["baseline"] == "passive"
    assert cmp["difference_mps2"] == pytest.approx(
        rows[1]["first_peak_mq_mps2"] - rows[0]["first_peak_mq_mps2"])
    # the mean-trace figure was read back from the two logs
    assert sorted(rep["figures"]) == ["figures/first_peak.png", "figures/mean_mq_0.4m.png"]
    assert all((out / p).stat().st_size > 0 for p in rep["figures"])
    assert rep["warnings"] == []
    assert "| pid | 0.4 | 1 | 0 |" in (out / "report.md").read_text()


class _Terminal(io.StringIO):
    """The operator's answers, typed on what bench-campaign takes for a terminal."""

    def isatty(self):
        return True


def test_rig_declined_release_stops_the_campaign_and_resume_finishes_it(tmp_path, capsys,
                                                                        monkeypatch):
    f = _files(tmp_path, RIG)
    out = tmp_path / "out"
    before = set(children())
    # day 1: yes to the first release, no to the second
    monkeypatch.setattr("sys.stdin", _Terminal("y\nn\n"))
    assert main(["run", str(f), "--out", str(out)]) == 3
    said, err = capsys.readouterr()
    assert "drop 1/3: passive at 0.4 m, repeat 1/3: Release the rig from 0.4 m" in said
    assert "drop 2/3: passive at 0.4 m, repeat 2/3: Release the rig from 0.4 m" in said
    assert "drop 3/3" not in said + err  # stopped at the "no"
    assert "drop 1/3: passive at 0.4 m, repeat 1/3" in err  # the progress lines
    assert "stopped: the operator declined the release" in err and "--resume" in err
    assert "1/3 drops recorded (1 now, 0 failed), 2 remaining" in said, \
        [(r["repeat"], r["outcome"], r["reason"]) for r in _rows(out)]
    rows = _rows(out)
    assert [(r["repeat"], r["outcome"]) for r in rows] == [(0, "ok")]
    assert (out / "runs" / "passive" / "0.4m-001" / "log.mcap").is_file()
    assert set(children()) <= before  # the plant process of the declined drop is gone

    # without --resume the folder is refused; another day, --resume asks for the two left
    monkeypatch.setattr("sys.stdin", _Terminal("y\ny\n"))
    assert main(["run", str(f), "--out", str(out)]) == 2
    capsys.readouterr()
    assert main(["run", str(f), "--out", str(out), "--resume"]) == 0
    said, err = capsys.readouterr()
    assert "drop 1/3" not in said + err  # the recorded drop is not repeated
    assert "drop 2/3: passive at 0.4 m, repeat 2/3: Release the rig" in said
    assert "drop 3/3: passive at 0.4 m, repeat 3/3: Release the rig" in said
    # a drop that faulted says which fault (it failed here once in three -m realtime runs)
    assert "3/3 drops recorded (2 now, 0 failed), 0 remaining" in said, \
        [(r["repeat"], r["outcome"], r["reason"]) for r in _rows(out)]
    rows = _rows(out)
    assert [(r["repeat"], r["outcome"]) for r in rows] == [(0, "ok"), (1, "ok"), (2, "ok")]
    assert len({r["seed"] for r in rows}) == 3
    for r in rows:
        assert r["seed"] == drop_seed(0, "passive", 0.4, r["repeat"])
        assert load_run(str(out / r["log"])).config["plant"]["seed"] == r["seed"]
