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
