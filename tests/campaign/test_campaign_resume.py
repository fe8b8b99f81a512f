"""kill -9 in the middle of a campaign, then --resume: every cell exactly `repeats` rows, none
twice, and the same report as an uninterrupted campaign with the same seeds."""
import json
import os
import signal
import sqlite3
import subprocess
import sys
import time

import pytest

from bench.campaign.report import build
from bench.cli_campaign import main

CAMPAIGN = """name: kill
mode: offline
repeats: 6
heights: [0.3, 0.45]
offline: {duration_s: 2.0}
configurations:
  - {name: passive, controller: passive, actuator: semi-active}
  - {name: pid, controller: pid-mq, actuator: semi-active}
  - {name: smc, controller: smc, actuator: active}
"""
TOTAL = 6 * 2 * 3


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


def test_kill_9_then_resume_equals_an_uninterrupted_campaign(tmp_path):
    f = tmp_path / "kill.yaml"
    f.write_text(CAMPAIGN)
    out = str(tmp_path / "killed")
    db = os.path.join(out, "campaign.sqlite")
    # serial engine: every drop is committed as it completes
    p = subprocess.Popen([sys.executable, "-m", "bench.cli_campaign", "run", str(f), "--out",
                          out, "--workers", "0", "--quiet"],
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    t_end = time.monotonic() + 120
    while _count(db) < 4 and p.poll() is None and time.monotonic() < t_end:
        time.sleep(0.005)
    os.kill(p.pid, signal.SIGKILL)
    p.wait()
    killed_at = _count(db)
    assert 0 < killed_at < TOTAL, f"not killed mid-campaign ({killed_at} of {TOTAL} recorded)"

    # without --resume the folder is refused; with it, only the missing drops run
    assert main(["run", str(f), "--out", out, "--workers", "0", "--quiet"]) == 2
    assert main(["run", str(f), "--out", out, "--workers", "0", "--quiet", "--resume"]) == 0
    rows = _rows(out)
    assert len(rows) == TOTAL and len({r[:3] for r in rows}) == TOTAL
    cells = {}
    for r in rows:
        cells[r[:2]] = cells.get(r[:2], 0) + 1
    assert set(cells.values()) == {6} and len(cells) == 6

    ref = str(tmp_path / "ref")
    assert main(["run", str(f), "--out", ref, "--workers", "0", "--quiet"]) == 0
    assert _rows(ref) == rows
    assert _report(ref) == _report(out)
    assert all(r[4] == "ok" for r in rows)


def test_resume_refuses_another_plan(tmp_path, capsys):
    f = tmp_path / "c.yaml"
    f.write_text(CAMPAIGN.replace("repeats: 6", "repeats: 1").replace("[0.3, 0.45]", "[0.3]"))
    out = str(tmp_path / "out")
    assert main(["run", str(f), "--out", out, "--workers", "0", "--quiet"]) == 0
    f.write_text(CAMPAIGN.replace("repeats: 6", "repeats: 2").replace("[0.3, 0.45]", "[0.3]"))
    capsys.readouterr()
    assert main(["run", str(f), "--out", out, "--workers", "0", "--quiet", "--resume"]) == 2
    assert "another campaign plan" in capsys.readouterr().err
