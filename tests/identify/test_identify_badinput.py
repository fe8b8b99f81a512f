"""bench-identify on data it cannot fit from: one line naming the file and what is missing,
exit 2, never a traceback."""
import os

import pytest

from bench import cli_identify
from bench.identify import output
from bench.mcap_read import read_log

from identify_logs import make_log


@pytest.fixture(scope="module")
def bad_logs(tmp_path_factory):
    root = tmp_path_factory.mktemp("identify_bad")
    short = make_log(root, "short", "passive", "semi-active", duration=0.2)  # ends before impact
    faulted = make_log(root, "fault", "passive", "semi-active", duration=0.6,
                       inject=["crc:fs@t=0.4"])
    whole = make_log(root, "whole", "passive", "semi-active", duration=0.8)
    # a cut file (the run crashed) that ends shortly after the impact
    cut = root / "cut.mcap"
    data = whole.read_bytes()
    for frac in [i / 40 for i in range(39, 0, -1)]:
        cut.write_bytes(data[: int(len(data) * frac)])
        s = read_log(str(cut), topics={"/sensors"}).topic("/sensors")
        if s and s[-1]["t"] < 0.40:
            break
    assert 0.29 < s[-1]["t"] < 0.40
    return {"short": short, "fault": faulted, "cut": cut, "whole": whole, "root": root}


def _err(capsys, argv):
    rc = cli_identify.main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    return rc, err


@pytest.mark.parametrize("which,what", [
    ("short", "no impact"),
    ("cut", "cut before the ringing"),
    ("fault", "the run faulted (SENSOR_CRC"),
])
def test_unusable_logs_are_refused_in_one_line(bad_logs, capsys, which, what):
    rc, err = _err(capsys, [str(bad_logs[which]), "--rig", str(bad_logs["root"] / "truth.yaml")])
    assert rc == 2
    assert len(err) == 1, err
    assert str(bad_logs[which]) in err[0] and what in err[0], err[0]


def test_one_bad_log_among_good_ones_names_that_one(bad_logs, capsys):
    rc, err = _err(capsys, [str(bad_logs["whole"]), str(bad_logs["fault"]), "--rig",
                            str(bad_logs["root"] / "truth.yaml")])
    assert rc == 2 and len(err) == 1 and str(bad_logs["fault"]) in err[0]


def test_start_rig_without_masses(bad_logs, tmp_path, capsys):
    rig = tmp_path / "nomass.yaml"
    text = (bad_logs["root"] / "truth.yaml").read_text()
    rig.write_text("\n".join(ln for ln in text.splitlines()
                             if not ln.startswith("masses") and not ln.startswith("  m")))
    assert "mq" not in rig.read_text()
    rc, err = _err(capsys, [str(bad_logs["whole"]), "--rig", str(rig)])
    assert rc == 2 and len(err) == 1
    assert str(rig) in err[0] and "masses" in err[0]


def test_not_a_log_and_bad_arguments(bad_logs, tmp_path, capsys):
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file at all")
    rig = str(bad_logs["root"] / "truth.yaml")
    for argv, what in (([str(junk), "--rig", rig], str(junk)),
                       ([str(tmp_path / "missing.mcap"), "--rig", rig], "missing.mcap"),
                       ([str(bad_logs["whole"]), "--rig", rig, "--free", "masses.mq"],
                        "masses are weighed"),
                       ([str(bad_logs["whole"]), "--rig", rig, "--free", "upper.kq,upper.f_q"],
                        "same parameter"),
                       ([str(bad_logs["whole"]), "--rig", rig, "--free",
                         "suspension.xi_compression"], "no active log"),
                       ([str(bad_logs["whole"]), "--rig", rig, "--free", "upper.f_q,,upper.xi"],
                        "--free: an empty name"),
                       ([str(bad_logs["whole"]), "--rig", rig, "--free", "upper.xi",
                         "--free", "upper.f_q,upper.xi"], "--free: upper.xi named twice"),
                       ([str(bad_logs["whole"])], "--rig")):
        rc, err = _err(capsys, argv)
        assert rc == 2 and len(err) == 1 and what in err[0], (argv, err)


def test_an_mcap_that_is_no_run_and_a_run_cut_in_its_metadata(bad_logs, tmp_path, capsys):
    from bench.mcap_log import McapLog
    other = tmp_path / "other.mcap"
    McapLog(str(other)).close()
    head = tmp_path / "head.mcap"  # a run killed as it started: the header and a few bytes
    head.write_bytes(bad_logs["whole"].read_bytes()[:200])
    rig = str(bad_logs["root"] / "truth.yaml")
    for p, what in ((other, "missing 'run' (not a bench-run log?)"),
                    (head, "log cut inside its metadata (200 bytes, no 'run' record)")):
        rc, err = _err(capsys, [str(p), "--rig", rig])
        assert rc == 2 and len(err) == 1 and str(p) in err[0] and what in err[0], err


def test_outputs_that_would_fail_or_overwrite_an_input_are_refused_before_the_fit(
        bad_logs, tmp_path, capsys, monkeypatch):
    from bench.identify import procedure

    def no_fit(*a, **k):
        raise AssertionError("the fit ran")
    monkeypatch.setattr(procedure, "identify", no_fit)
    rig = tmp_path / "start.yaml"
    rig.write_text((bad_logs["root"] / "truth.yaml").read_text())
    log = bad_logs["whole"]
    before = (log.read_bytes(), rig.read_text())
    folder = log.parent  # the run's folder and its log.mcap: one log
    hard = tmp_path / "hard.mcap"  # and a hard link to it
    os.link(log, hard)
    for argv, what in (
            ([str(log), "--rig", str(rig), "--out", str(log)], "expected a .yaml or .yml"),
            ([str(log), "--rig", str(rig), "--out", str(rig)], "is an input of this run"),
            ([str(log), "--rig", str(rig), "--out", str(tmp_path / "no" / "f.yaml")],
             "cannot write"),
            ([str(log), "--rig", str(rig), "--plot", str(tmp_path / "f.txt")],
             "expected a .png, .pdf or .svg"),
            ([str(log), "--rig", str(rig), "--plot", str(tmp_path)], "expected a .png"),
            ([str(folder), str(log), "--rig", str(rig)], "given twice"),
            ([str(log), str(hard), "--rig", str(rig)], "given twice")):
        rc, err = _err(capsys, argv)
        assert rc == 2 and len(err) == 1 and what in err[0], (argv, err)
    assert (log.read_bytes(), rig.read_text()) == before
    assert not (tmp_path / "f.txt").exists()


@pytest.mark.parametrize("v,se,text", [
    (0.0300127, 1.25e-05, "0.030013 +/- 0.000013"),
    (7.4994, 0.0082, "7.4994 +/- 0.0082"),
    (16004.6, 1.11, "16004.6 +/- 1.1"),
    (249993.0, 16.3, "249993 +/- 16"),
    (0.03, None, "0.03 +/- n/a"),
    (249667.0, 123.4, "249670 +/- 120"),  # two significant digits of se, v to the same place
])
def test_values_print_to_their_standard_errors_decimal(v, se, text):
    assert output.pm(v, se) == text
