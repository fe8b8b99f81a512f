"""bench-reliability's command line: a bad argument is one line on stderr and exit 2 (the shared
bench CLI contract), not argparse's usage block."""
import subprocess
import sys

import pytest

from bench import cli_reliability


# --only: a typo ran nothing and said ok (exit 0); no name at all ran the whole catalogue
@pytest.mark.parametrize("argv", [["--bogus"], ["--doc"], ["stray"], ["--only", "nope"],
                                  ["--only", "sensor-silent:acc@t=x"], ["--only"]])
def test_bad_arguments_are_one_line_exit_2(argv, capsys):
    assert cli_reliability.main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("bench-reliability: error: ")
    assert "usage:" not in err


def test_python_dash_m_runs_the_same_cli():
    p = subprocess.run([sys.executable, "-m", "bench.reliability", "--bogus"],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and p.stderr.count("\n") == 1 and "--bogus" in p.stderr


def test_progress_lines_say_why_a_case_has_no_fail_safe_frame(tmp_path, capsys, monkeypatch):
    # bus-off: nothing can be sent, so no fail-safe VALVE_CMD: said as the document says it,
    # not "+None"; a case with one gives its cycles after detection (the rows as run_case
    # gives them: the runs themselves are the catalogue tests')
    from bench.reliability.harness import Row
    rows = {"bus-off@t=0.3": Row("bus-off", "bus-off@t=0.3", "bus", "lockstep", "BUS_OFF",
                                 code="BUS_OFF", channel="bus", detected_after=0,
                                 released=True, ok=True),
            "crc:fs@t=0.3": Row("CRC errors", "crc:fs@t=0.3", "frames", "lockstep",
                                "SENSOR_CRC", code="SENSOR_CRC", channel="SENSOR_FS",
                                detected_after=2, failsafe_after_detection=0,
                                valve_cmd="fail-safe", released=True, ok=True)}
    monkeypatch.setattr(cli_reliability, "run_case", lambda c, out: rows[c.spec])
    rc = cli_reliability.main(["--only", "bus-off@t=0.3", "crc:fs@t=0.3", "--no-process",
                               "--out", str(tmp_path)])
    err = capsys.readouterr().err.splitlines()
    assert rc == 0, err
    bus_off = next(ln for ln in err if "BUS_OFF" in ln)
    crc = next(ln for ln in err if "SENSOR_CRC" in ln)
    assert "fail-safe none (bus-off: nothing can be sent)" in bus_off and "None" not in bus_off
    assert crc.rstrip().endswith("fail-safe +0")
