"""bench-sim: JSON metrics, plot and CSV outputs, argument errors (one line, exit 2)."""
import csv
import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from bench.cli_sim import main
from sim_plant.metrics import METRIC_KEYS
from sim_plant.offline import TRACE_KEYS
from sim_plant.rig import default_rig_path, load_rig

TUNED = Path(__file__).resolve().parents[2] / "controller" / "tuned"


def _run(capsys, *argv):
    rc = main(list(argv))
    out, err = capsys.readouterr()
    return rc, out, err


def test_json_has_the_metrics(capsys):
    rc, out, err = _run(capsys, "--drop", "0.4", "--json", "--duration", "0.8")
    assert rc == 0 and err == ""
    m = json.loads(out)
    assert set(METRIC_KEYS) <= set(m)
    assert m["drop_height_m"] == 0.4
    assert abs(m["impact_time_s"] - math.sqrt(0.8 / 9.81)) < 1e-4
    assert m["impact_speed_mps"] == pytest.approx(math.sqrt(2 * 9.81 * 0.4), rel=1e-3)
    assert m["bounce"] is False and m["max_stroke_m"] < 0.3
    assert m["integrator"] == "rk23" and m["controller"] == "passive"


def test_integrators_agree_through_the_cli(capsys):
    a = json.loads(_run(capsys, "--drop", "0.4", "--json", "--integrator", "rk4",
                        "--duration", "0.8")[1])
    b = json.loads(_run(capsys, "--drop", "0.4", "--json", "--integrator", "rk23",
                        "--duration", "0.8")[1])
    assert a["first_peak_mq_mps2"] == pytest.approx(b["first_peak_mq_mps2"], rel=5e-3)


def test_plot_and_csv(capsys, tmp_path):
    png, data = tmp_path / "drop.png", tmp_path / "drop.csv"
    rc, out, _ = _run(capsys, "--drop", "0.3", "--model", "nonlinear", "--duration", "0.6",
                      "--plot", str(png), "--csv", str(data))
    assert rc == 0 and "first_peak_mq_mps2" in out
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    rows = list(csv.reader(data.read_text().splitlines()))
    assert tuple(rows[0]) == TRACE_KEYS and len(rows) == 1 + 601
    t = [float(r[0]) for r in rows[1:]]
    assert t[-1] == pytest.approx(0.6)


def test_controller_runs_on_the_semi_active_rig(capsys):
    pytest.importorskip("bench.offline")
    rc, out, err = _run(capsys, "--drop", "0.4", "--controller", "pid-mq", "--json",
                        "--integrator", "rk4", "--duration", "0.6")
    assert rc == 0, err
    m = json.loads(out)
    assert m["actuator"] == "semi-active" and m["first_peak_mq_mps2"] > 0


def test_config_runs_a_tuned_file_as_it_is(capsys):
    # the shipped pid-mq tuned at 0.4 m: bench-sim gives the drop bench-tune judged it on (its
    # seed-0 row; the header's result is the worst of two seeds, 32.76), not the defaults' drop
    from bench.tune.objective import drop_row
    from bench.tune.scenarios import Scenario
    from controller.registry import load_config
    f = TUNED / "pid-mq-active-0.4m.yaml"
    base = ["--drop", "0.4", "--controller", "pid-mq", "--actuator", "active", "--integrator",
            "rk4", "--duration", "0.8", "--json"]
    rc, out, err = _run(capsys, *base, "--config", str(f))
    assert rc == 0, err
    tuned = json.loads(out)
    assert tuned["config"] == str(f)
    row = drop_row(load_rig(), Scenario(0.4), "pid-mq", "active", load_config(f))
    assert tuned["first_peak_mq_mps2"] == row["first_peak_mq_mps2"]
    assert tuned["first_peak_mq_mps2"] == pytest.approx(32.76, abs=0.05)
    default = json.loads(_run(capsys, *base)[1])
    assert default["config"] is None
    assert tuned["first_peak_mq_mps2"] < default["first_peak_mq_mps2"] - 1.0


@pytest.mark.parametrize("text,msg", [
    ("pid-mq:\n  kq: 1.0\n", "pid-mq.kq: unknown key"),
    ("smc:\n  lambda: 0\n", "smc.lambda: must be > 0"),
    ("pid-mq: [1\n", "invalid YAML"),
    (None, "cannot read controller config"),
])
def test_bad_config_file(capsys, tmp_path, text, msg):
    p = tmp_path / "cfg.yaml"
    if text is not None:
        p.write_text(text)
    rc, out, err = _run(capsys, "--drop", "0.4", "--controller", "pid-mq", "--config", str(p))
    assert rc == 2 and out == ""
    assert err.count("\n") == 1 and msg in err and str(p) in err, err


def test_config_without_a_controller_is_refused(capsys):
    rc, out, err = _run(capsys, "--drop", "0.4", "--config", str(TUNED / "smc-active.yaml"))
    assert rc == 2 and err.count("\n") == 1 and "has no controller" in err, err


@pytest.mark.parametrize("argv,msg", [
    (["--drop", "0"], "--drop: must be > 0"),
    (["--drop", "-0.2"], "--drop: must be > 0"),
    (["--drop", "abc"], "--drop: expected a number, got 'abc'"),
    (["--drop", "0.8"], "above the rig's limit of 0.76 m"),
    (["--drop", "0.4", "--model", "quadratic"], "--model"),
    (["--drop", "0.4", "--integrator", "euler"], "--integrator"),
    (["--drop", "0.4", "--rate", "0"], "--rate: must be > 0"),
    (["--drop", "0.4", "--bogus"], "unrecognized arguments: --bogus"),
    (["--drop", "0.4", "--substeps", "0"], "--substeps: must be >= 1, got '0'"),
    (["--drop", "0.4", "--substeps", "2000"], "--substeps: must be <= 1000"),
    ([], "--drop"),
])
def test_argument_errors(capsys, argv, msg):
    rc, out, err = _run(capsys, *argv)
    assert rc == 2 and out == ""
    assert err.count("\n") == 1 and msg in err and err.startswith("bench-sim: error:")


def test_bad_rig_file(capsys, tmp_path):
    p = tmp_path / "bad.yaml"
    p.write_text(default_rig_path().read_text().replace("mq: 20.0", "mq: -1"))
    rc, _, err = _run(capsys, "--drop", "0.4", "--rig", str(p))
    assert rc == 2 and err.count("\n") == 1 and str(p) in err and "masses.mq" in err
    rc, _, err = _run(capsys, "--drop", "0.4", "--rig", str(tmp_path / "none.yaml"))
    assert rc == 2 and "none.yaml" in err and "cannot read" in err


def test_unwritable_output(capsys, tmp_path):
    rc, _, err = _run(capsys, "--drop", "0.4", "--duration", "0.3",
                      "--csv", str(tmp_path / "no" / "dir.csv"))
    assert rc == 2 and err.count("\n") == 1 and "dir.csv" in err


def test_console_script_no_traceback():
    r = subprocess.run([sys.executable, "-m", "bench.cli_sim", "--drop", "2"],
                       capture_output=True, text=True)
    assert r.returncode == 2 and "Traceback" not in r.stderr and "0.76" in r.stderr


def test_plot_to_an_unwritable_place_names_the_option(capsys, tmp_path):
    rc, _, err = _run(capsys, "--drop", "0.4", "--duration", "0.3",
                      "--plot", str(tmp_path / "no" / "dir.png"))
    assert rc == 2 and err.count("\n") == 1 and err.startswith("bench-sim: error: --plot ")


def test_a_drop_too_short_for_its_impact_reports_no_first_peak(capsys, tmp_path):
    # 0.2 s of a 0.4 m drop (impact at 0.286 s): no impact, no first peak; the plot's title
    # said so with a traceback
    png = tmp_path / "short.png"
    rc, out, err = _run(capsys, "--drop", "0.4", "--duration", "0.2", "--json", "--plot", str(png))
    assert rc == 0 and "Traceback" not in err, err
    assert json.loads(out)["first_peak_mq_mps2"] is None and png.stat().st_size > 0
    assert err.count("\n") == 1 and err.startswith("bench-sim: warning: no impact: "), err


def test_a_run_that_ends_inside_the_first_peak_window_has_no_first_peak(capsys):
    # 0.3 s of a 0.4 m drop ends 14 ms after the impact (the window: 133 ms): its maximum so far
    # is free fall's 9.81 m/s^2, not the first peak (65.8), as bench-run decides
    rc, out, err = _run(capsys, "--drop", "0.4", "--duration", "0.3", "--json")
    assert rc == 0 and json.loads(out)["first_peak_mq_mps2"] is None
    assert err.count("\n") == 1 and err.startswith(
        "bench-sim: warning: no first peak: the samples end 14 ms after the impact, inside the "
        "first peak's window (one upper period, 133 ms)"), err
    assert "--duration of at least 0.42 s" in err and "max_stroke_m" in err
    rc, out, err = _run(capsys, "--drop", "0.4", "--duration", "0.3")
    assert rc == 0 and "first_peak_mq_mps2         None" in out and "no first peak" in err
    # the duration it names is enough
    rc, out, err = _run(capsys, "--drop", "0.4", "--duration", "0.42", "--json")
    assert rc == 0 and err == "" and json.loads(out)["first_peak_mq_mps2"] == pytest.approx(
        65.8, abs=0.05)


@pytest.mark.parametrize("opt,name,msg", [
    ("--plot", "drop.txt", "--plot {}: expected a .png, .pdf or .svg file name"),
    ("--csv", "drop.txt", "--csv {}: expected a .csv file name"),
    ("--plot", "no/dir.png", "--plot {}: cannot write: "),
    ("--csv", "no/dir.csv", "--csv {}: cannot write: "),
])
def test_a_bad_output_file_is_refused_before_the_drop(capsys, tmp_path, monkeypatch, opt, name,
                                                      msg):
    # matplotlib's "Format 'txt' is not supported" named neither --plot nor the file, after
    # the drop had run
    def no_drop(*a, **k):
        raise AssertionError("the drop ran")
    monkeypatch.setattr("bench.cli_sim.run_drop", no_drop)
    path = tmp_path / name
    rc, out, err = _run(capsys, "--drop", "0.4", opt, str(path))
    assert rc == 2 and out == "" and err.count("\n") == 1
    assert err.startswith(f"bench-sim: error: {msg.format(path)}"), err
    assert not path.exists()


def test_a_reader_that_left_is_no_error(tmp_path):
    # `bench-sim ... | head -1`: the pipe closed before the tool writes: exit 141 (as a tool
    # SIGPIPE ends; not 1, a fault for bench-run), nothing on stderr
    import os
    import subprocess
    import sys
    r, w = os.pipe()
    os.close(r)
    try:
        p = subprocess.run([sys.executable, "-m", "bench.cli_sim", "--drop", "0.4", "--duration",
                            "0.3"], stdout=w, stderr=subprocess.PIPE, text=True, timeout=120)
    finally:
        os.close(w)
    assert p.returncode == 141 and p.stderr == ""
