"""Bad input at the edges of bench-run: the bench config, the rig file, the calibration (missing
sensors), the controller section (gains that break the law), the DBC named by the config, and
the command line. Each: one line on stderr naming the file and the key, exit code 2, no
traceback, and nothing started (no run folder)."""
import re

import pytest

from bench import cli_run
from drivers.codec import DBC_PATH
from sim_plant.rig import load_rig

RIG_TEXT = open(load_rig().source).read()
CAL_TEXT = open(DBC_PATH.with_name("calibration.yaml")).read()


def _bench_run(tmp_path, capsys, *args, config=None):
    argv = ["--drop", "0.4", "--lockstep", "--out", str(tmp_path / "run"), *args]
    if config is not None:
        p = tmp_path / "cfg.yaml"
        p.write_text(config)
        argv += ["--config", str(p)]
    rc = cli_run.main(argv)
    out, err = capsys.readouterr()
    return rc, err


def _refused(rc, err, *what):
    assert rc == 2, err
    assert err.count("\n") == 1 and "Traceback" not in err and err.startswith("bench-run: error")
    for w in what:
        assert w in err, err


@pytest.mark.parametrize("text,what", [
    ("loop:\n  rate_hz: 1000\n  bogus: 1\n", "loop.bogus: unknown key"),
    ("lopp:\n  rate_hz: 1000\n", "lopp: unknown key"),
    # bench-tune's output (a controller config) given as the bench config: where its keys go
    ("pid-mq:\n  kp: 1.0\n", "pid-mq: unknown key: this is a controller config"),
    ("masses:\n  mq: 1.0\nactive:\n  force_max_N: 1.0\n", "masses: unknown key: this is a rig "
     "file"),
    ("active: {}\nloop:\n  rate_hz: 1000\n", "active: unknown key (known: bus"),
    ("loop:\n  rate_hz: fast\n", "loop.rate_hz: expected a number"),
    ("loop:\n  rate_hz: 1000000.0\n", "loop.rate_hz: must be <= 10000, got 1000000.0"),
    ("loop:\n  duration_s: -1.0\n", "loop.duration_s"),
    ("preflight:\n  max_drop_m: 0.9\n", "preflight.max_drop_m: must be <= 0.76, got 0.9"),
    ("realtime:\n  cpus: [0, -1]\n", "realtime.cpus[1]"),
    ("bus:\n  interface: udp_multicast\n", "bus.interface"),
    ("faults:\n  stale_cycles: 0\n", "faults.stale_cycles"),
    ("faults:\n  inject: [nonsense@t=0.3]\n", "faults.inject[0]"),
    ("- a\n- b\n", "top level: expected a mapping"),
    ("loop: [\n", "invalid YAML"),
    # the last one no longer wins silently: it ran at 500 Hz
    ("loop:\n  rate_hz: 1000.0\n  rate_hz: 500.0\n",
     "line 3: invalid YAML: key 'rate_hz' given twice"),
    ("loop:\n  spin_us: 100.0\nloop:\n  spin_us: 150.0\n",
     "line 3: invalid YAML: key 'loop' given twice"),
    ("run:\n  controller: 2026-13-45\n", "run.controller: expected one of"),  # (was a traceback)
    ("log:\n  priority: 100\n", "log.priority: must be <= 99, got 100"),
    ("loop:\n  spin_us: 2e2\n", "loop.spin_us: expected a number (YAML 1.1 reads 2e2 as a string: "
     "write 2.0e+2), got '2e2'"),
])
def test_bad_bench_config(tmp_path, capsys, text, what):
    rc, err = _bench_run(tmp_path, capsys, config=text)
    _refused(rc, err, "cfg.yaml", what)
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("edit,what", [
    (("mq: 20.0", "mq: -20.0"), "masses.mq: must be > 0"),
    (("tire: {kp: 250000.0}", "tire: {kp: 250000.0, kq: 1.0}"), "tire.kq: unknown key"),
    (("ks: 16000.0", "ks: stiff"), "suspension.ks: expected a number"),
    (("drop_max: 0.76", "drop_max: 7.6"), "limits.drop_max: 7.6 m outside the plausible"),
    (("stroke_max: 0.30", "stroke_max: 300"), "suspension.stroke_max: 300 m outside"),
    (("mq: 20.0", "mq: 20000.0"), "masses.mq: 20000 kg outside"),
    (("f_q: 7.5", "f_q: .nan"), "upper.f_q"),
])
def test_bad_rig_file(tmp_path, capsys, edit, what):
    rig = tmp_path / "rig.yaml"
    assert edit[0] in RIG_TEXT
    rig.write_text(RIG_TEXT.replace(edit[0], edit[1], 1))
    rc, err = _bench_run(tmp_path, capsys, config=f"plant:\n  rig: {rig}\n")
    # the rig file named, and the config and its key that named it
    _refused(rc, err, f"cfg.yaml: plant.rig: {rig}", what)


@pytest.mark.parametrize("key", ["rig", "calibration"])
def test_a_missing_file_the_config_names_is_named_with_its_key(tmp_path, capsys, key):
    rc, err = _bench_run(tmp_path, capsys, config=f"{key}: nowhere.yaml\n")
    _refused(rc, err, f"cfg.yaml: {key}: {tmp_path / 'nowhere.yaml'}: cannot read")
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("channel", ["stroke", "acc_mq"])
def test_calibration_missing_a_sensor(tmp_path, capsys, channel):
    cal = tmp_path / "cal.yaml"
    cal.write_text("\n".join(ln for ln in CAL_TEXT.splitlines()
                             if not ln.strip().startswith(f"{channel}:")) + "\n")
    rc, err = _bench_run(tmp_path, capsys, config=f"calibration: {cal}\n")
    _refused(rc, err, f"cfg.yaml: calibration: {cal}", f"channels.{channel}: missing")
    assert not (tmp_path / "run").exists()  # (read once the folder was made: not left empty)


@pytest.mark.parametrize("text,what", [
    ("controller:\n  pid-mq:\n    kq: 1\n", "controller.pid-mq.kq: unknown key"),
    ("controller:\n  pid-mq:\n    kp: .nan\n", "controller.pid-mq.kp: must be finite, got nan"),
    ("controller:\n  pid-mq:\n    ti: 0\n", "controller.pid-mq.ti: must be > 0, got 0"),
    ("controller:\n  smc:\n    lambda: -5\n", "controller.smc.lambda: must be > 0, got -5"),
    ("controller:\n  smc:\n    phi: 0\n", "controller.smc.phi: must be > 0"),
    ("controller:\n  pid-ms:\n    td: -0.01\n", "controller.pid-ms.td: must be >= 0"),
    ("controller:\n  impact:\n    hysteresis_m: 0.01\n", "controller.impact.hysteresis_m: must be <="),
    ("controller:\n  smc:\n    k: 3e1\n", "controller.smc.k: expected a number (YAML 1.1 reads 3e1"),
    ("controller:\n  pid-mq: 5\n", "controller.pid-mq: expected a mapping, got 5"),
])
def test_controller_gains_refused_at_load(tmp_path, capsys, text, what):
    """Gains the law cannot run with (a negative sliding-surface slope is an unstable surface, a
    zero integral time or boundary layer divides by zero) are refused before the plant starts,
    naming the config file."""
    rc, err = _bench_run(tmp_path, capsys, config=text)
    _refused(rc, err, "cfg.yaml", what)
    assert not (tmp_path / "run").exists()


def _dbc_with(tmp_path, old, new):
    text = DBC_PATH.read_text()
    assert old in text
    p = tmp_path / "rig.dbc"
    p.write_text(text.replace(old, new, 1))
    return p


@pytest.mark.parametrize("old,new,what", [
    ("SG_ Stroke : 35|16@1+ (5e-06,-0.01)", "SG_ Stroke : 35|16@1+ (1e-05,-0.01)",
     "SENSOR_FS.Stroke scale is 1e-05"),
    ("257", "258", "SENSOR_FS.frame_id is 258"),
    ("BA_ \"E2E_DataID\" BO_ 257 3330", "BA_ \"E2E_DataID\" BO_ 257 3331",
     "SENSOR_FS.data_id is 3331"),
])
def test_dbc_mismatch_between_config_and_file(tmp_path, capsys, old, new, what):
    if old == "257":  # the frame renumbered everywhere it is named
        p = tmp_path / "rig.dbc"
        p.write_text(re.sub(r"\b257\b", "258", DBC_PATH.read_text()))
        dbc = p
    else:
        dbc = _dbc_with(tmp_path, old, new)
    rc, err = _bench_run(tmp_path, capsys, config=f"bus:\n  dbc: {dbc}\n")
    _refused(rc, err, "cfg.yaml", "bus.dbc", what, "drivers/dropbench.dbc")


def test_dbc_not_a_dbc_and_missing(tmp_path, capsys):
    bad = tmp_path / "x.dbc"
    bad.write_text("garbage\n")
    rc, err = _bench_run(tmp_path, capsys, config=f"bus:\n  dbc: {bad}\n")
    _refused(rc, err, "bus.dbc", "not a usable DBC")
    rc, err = _bench_run(tmp_path, capsys, config=f"bus:\n  dbc: {tmp_path / 'no.dbc'}\n")
    _refused(rc, err, "bus.dbc", "no such DBC file")


def test_the_matching_dbc_is_accepted():
    from bench.config import validate
    cfg = validate({"bus": {"dbc": str(DBC_PATH)}})
    assert cfg["bus"]["dbc"] == str(DBC_PATH)


@pytest.mark.parametrize("args,what", [
    (["--drop", "-0.1"], "--drop: must be > 0"),
    (["--drop", "0"], "--drop: must be > 0"),
    (["--drop", "0.77"], "above the rig's limit of 0.76 m"),
    (["--drop", "nan"], "--drop"),
    (["--drop", "inf"], "--drop"),
    (["--drop", "0.4", "--rate", "-5"], "--rate"),
    (["--drop", "0.4", "--actuator", "hydraulic"], "--actuator"),
    (["--drop", "0.4", "--bogus"], "unrecognized arguments"),
])
def test_bad_command_line(tmp_path, capsys, args, what):
    rc = cli_run.main([*args, "--out", str(tmp_path / "run")])
    err = capsys.readouterr().err
    _refused(rc, err, what)
    assert not (tmp_path / "run").exists()


def test_an_out_that_is_a_file_is_named_so(tmp_path, capsys):
    f = tmp_path / "notes.txt"
    f.write_text("the lab's notes\n")
    rc = cli_run.main(["--drop", "0.4", "--lockstep", "--out", str(f)])
    _refused(rc, capsys.readouterr().err, f"--out {f}: a file, not a folder")
    assert f.read_text() == "the lab's notes\n"


def test_drop_above_a_lower_rig_limit(tmp_path, capsys):
    rig = tmp_path / "rig.yaml"
    rig.write_text(RIG_TEXT.replace("drop_max: 0.76", "drop_max: 0.5", 1))
    rc, err = _bench_run(tmp_path, capsys, config=f"plant:\n  rig: {rig}\n")
    assert rc != 2 or "limit" in err  # 0.4 m is fine on it ...
    rc = cli_run.main(["--drop", "0.6", "--lockstep", "--out", str(tmp_path / "r2"), "--config",
                       str(tmp_path / "cfg.yaml")])
    err = capsys.readouterr().err
    _refused(rc, err, "--drop 0.6", "0.5 m", "limits.drop_max")  # ... 0.6 m is not
    assert re.search(r"rig\.yaml", err)


def test_full_disk_is_refused_at_preflight(tmp_path, capsys, monkeypatch):
    import collections
    import shutil
    usage = collections.namedtuple("usage", "total used free")
    monkeypatch.setattr(shutil, "disk_usage", lambda p: usage(10**9, 10**9 - 10**6, 10**6))
    rc = cli_run.main(["--drop", "0.4", "--lockstep", "--out", str(tmp_path / "run")])
    err = capsys.readouterr().err
    _refused(rc, err, "--out", "1.0 MB free", "a run logs up to")
    assert not (tmp_path / "run" / "log.mcap").exists()


def _loaders():
    from bench.config import load_config
    from controller.registry import load_config as load_controller_config
    from drivers.calibration import load_calibration
    return {"bench config": load_config, "rig file": load_rig,
            "calibration file": load_calibration, "controller config": load_controller_config}


@pytest.mark.parametrize("what", ["bench config", "rig file", "calibration file",
                                  "controller config"])
@pytest.mark.parametrize("raw,byte,at", [(b"\x89PNG\r\n\x1a\n", "0x89", 0),
                                         ("run:\n  out_dir: r\xe9s\n".encode("latin-1"), "0xe9", 17)])
def test_every_loader_names_a_file_that_is_not_utf8_text(tmp_path, what, raw, byte, at):
    """One engine reads them all: the same one line for a binary or Latin-1 file."""
    from bench.schema import SchemaError
    p = tmp_path / "f.yaml"
    p.write_bytes(raw)
    with pytest.raises(SchemaError) as e:
        _loaders()[what](p)
    msg = str(e.value)
    assert msg.startswith(f"{p}: not UTF-8 text (byte {byte} at offset {at})") and "\n" not in msg


@pytest.mark.parametrize("what", ["bench config", "rig file", "calibration file",
                                  "controller config"])
def test_every_loader_says_the_same_for_missing_and_broken_files(tmp_path, what):
    from bench.schema import SchemaError
    with pytest.raises(SchemaError, match=r"none.yaml: cannot read [a-z ]+: No such file"):
        _loaders()[what](tmp_path / "none.yaml")
    p = tmp_path / "broken.yaml"
    p.write_text("a: [1,\n")
    with pytest.raises(SchemaError, match=r"broken.yaml: line 2: invalid YAML: "):
        _loaders()[what](p)


@pytest.mark.parametrize("what", ["bench config", "rig file", "calibration file",
                                  "controller config"])
def test_every_loader_refuses_a_key_given_twice(tmp_path, what):
    from bench.schema import SchemaError
    p = tmp_path / "twice.yaml"
    p.write_text("a:\n  b: 1\n  c: 2\n  b: 3\n")
    with pytest.raises(SchemaError, match=r"twice.yaml: line 4: invalid YAML: key 'b' given twice"):
        _loaders()[what](p)


def test_a_date_is_the_text_written_even_an_impossible_one(tmp_path):
    # (yaml's safe loader made a date of it, and 2026-13-45 raised a ValueError: a traceback)
    from drivers.calibration import load_calibration
    p = tmp_path / "cal.yaml"
    p.write_text(CAL_TEXT.replace("date: 2026-12-13", "date: 2026-13-45", 1))
    cal = load_calibration(p)
    dates = sorted(c.date for c in cal.channels.values())
    assert dates[-1] == "2026-13-45" and dates[0] == "2026-12-13"


def test_bench_run_names_a_config_that_is_not_utf8(tmp_path, capsys):
    p = tmp_path / "cfg.yaml"
    p.write_bytes(b"\xff\xfe")
    rc = cli_run.main(["--drop", "0.4", "--lockstep", "--out", str(tmp_path / "run"), "--config",
                       str(p)])
    _refused(rc, capsys.readouterr().err, f"{p}: not UTF-8 text")


def test_the_operator_question_takes_yes_only_and_eof_or_ctrl_c_as_no(monkeypatch, capsys):
    from bench.cli_common import ask_operator
    for answer, want in (("y", True), (" YES ", True), ("", False), ("n", False)):
        monkeypatch.setattr("builtins.input", lambda prompt, a=answer: a)
        assert ask_operator("release? ") is want
    for exc in (EOFError, KeyboardInterrupt):
        def raising(prompt, e=exc):
            raise e
        monkeypatch.setattr("builtins.input", raising)
        assert ask_operator("release? ") is False
