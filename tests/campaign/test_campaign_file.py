"""Bad campaign files: one line on stderr naming the file and the key, exit 2, nothing run."""
import pytest

from bench.campaign.file import DEFAULT_HEIGHTS, drop_seed, load_campaign
from bench.cli_campaign import main

GOOD = """name: t
mode: offline
repeats: 2
heights: [0.3, 0.4]
configurations:
  - {name: passive, controller: passive, actuator: semi-active}
  - {name: pid, controller: pid-mq, actuator: semi-active}
"""


def _err(tmp_path, capsys, text, files=()):
    for name in files:
        (tmp_path / name).write_text("pid-mq: {kp: 100.0}\n")
    f = tmp_path / "camp.yaml"
    f.write_text(text)
    rc = main(["run", str(f), "--out", str(tmp_path / "out"), "--workers", "0", "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert err.count("\n") == 1 and err.startswith(f"bench-campaign: error: {f}:"), err
    assert not (tmp_path / "out" / "campaign.sqlite").exists()
    return err


@pytest.mark.parametrize("edit, expect", [
    (("repeats: 2", "repeats: 2\nrepeat: 3"), "repeat: unknown key (known: name, mode"),
    (("actuator: semi-active}\n  - {name: pid",
      "actuator: semi-active, gains: 3}\n  - {name: pid"),
     "configurations[0].gains: unknown key"),
    (("repeats: 2", "repeats: '20'"), "repeats: expected an integer, got str '20'"),
    (("repeats: 2", "repeats: 0"), "repeats: must be >= 1, got int 0"),
    (("mode: offline", "mode: fast"), "mode: expected one of offline, lockstep, realtime, rig, "
                                      "got str 'fast'"),
    (("name: t\n", ""), "name: missing key"),
    (("heights: [0.3, 0.4]", "heights: [0.3, -0.4]"), "heights[1]: must be > 0, got float -0.4"),
    (("heights: [0.3, 0.4]", "heights: 0.4"), "heights: expected a non-empty list of numbers"),
    (("heights: [0.3, 0.4]", "heights: [0.3, 0.3]"), "heights: duplicate height"),
    (("heights: [0.3, 0.4]", "heights: [0.3, 0.8]"),
     "heights[1]: above the limit of passive's rig, 0.76 m (limits.drop_max), got float 0.8"),
    (("name: pid,", "name: passive,"), "configurations[1].name: duplicate configuration name"),
    (("repeats: 2", "repeats: 2\nbaseline: nominal"), "baseline: not a configuration name"),
    (("controller: pid-mq,", "controller: lqr,"), "configurations[1].controller: expected one of"),
    (("actuator: semi-active}\n", "actuator: semi-active, faults: [crc]}\n"),
     "configurations[0].faults: fault injection needs the loop (mode lockstep or realtime), "
     "got list ['crc']"),
    # YAML 1.1's readings, named as bench-run's config checker names them
    (("name: t\n", "name: off\n"), "name: expected a non-empty string (YAML 1.1 reads "
                                    "yes/no/on/off as true/false: quote it), got bool False"),
    (("repeats: 2", "repeats: 2\noffline: {rate_hz: 1e3}"),
     "offline.rate_hz: expected a finite number (YAML 1.1 reads 1e3 as a string: write "
     "1.0e+3), got str '1e3'"),
])
def test_bad_campaign_file(tmp_path, capsys, edit, expect):
    text = GOOD.replace(*edit, 1)
    assert text != GOOD
    assert expect in _err(tmp_path, capsys, text)


@pytest.mark.parametrize("conf, expect", [
    ("{name: x, controller: passive, actuator: passive}",
     "configurations[1].actuator: passive (the nominal damper, no valve) exists only offline"),
    ("{name: x, controller: smc, actuator: active, faults: [bogus]}",
     "configurations[1].faults[0]: bogus: unknown fault 'bogus'"),
    ("{name: x, controller: smc, faults: 'crc'}",
     "configurations[1].faults: expected a list of strings"),
])
def test_lockstep_only_checks(tmp_path, capsys, conf, expect):
    text = GOOD.replace("mode: offline", "mode: lockstep").replace(
        "{name: pid, controller: pid-mq, actuator: semi-active}", conf)
    assert expect in _err(tmp_path, capsys, text)


@pytest.mark.parametrize("conf, expect", [
    ("{name: x, controller: pid-mq, rig_overrides: {suspension.kz: 1.0}}",
     "configurations[1].rig_overrides.suspension.kz: unknown rig key"),
    ("{name: x, controller: pid-mq, rig_overrides: {masses.ms: fast}}",
     "configurations[1].rig_overrides.masses.ms: expected a finite number, got str 'fast'"),
    ("{name: x, controller: pid-mq, config_overrides: {pid-mq.kq: 1.0}}",
     "configurations[1].config_overrides.pid-mq.kq: unknown controller config key (known in "
     "pid-mq: kp, ti,"),
    ("{name: x, controller: pid-mq, config_overrides: {pid-mq.ti: -1.0}}",
     "configurations[1].config: config_overrides: pid-mq.ti: must be > 0"),
    ("{name: x, controller: pid-mq, config: nope.yaml}",
     "configurations[1].config: no such file, got str 'nope.yaml'"),
    ("{name: x, controller: pid-mq, rig: 3}",
     "configurations[1].rig: expected a file name or null, got int 3"),
])
def test_bad_overrides_and_files(tmp_path, capsys, conf, expect):
    text = GOOD.replace("{name: pid, controller: pid-mq, actuator: semi-active}", conf)
    assert expect in _err(tmp_path, capsys, text)


@pytest.mark.parametrize("name", ["../../escaped", "a/b", "a\\\\b", "..", ".", ".hidden",
                                  "a\\0b", "a\\nb"])
def test_a_configuration_name_is_one_plain_folder_name(tmp_path, capsys, name):
    # it names the drops' run folder (DIR/runs/<name>/): '../../x' wrote a drop outside --out
    text = GOOD.replace("mode: offline", "mode: lockstep").replace("{name: passive,",
                                                                   f'{{name: "{name}",')
    err = _err(tmp_path, capsys, text)
    assert "configurations[0].name: not a plain folder name" in err
    assert not (tmp_path / "out").exists() and not (tmp_path.parent / "escaped").exists()


def test_a_configuration_name_too_long_for_a_folder(tmp_path, capsys):
    text = GOOD.replace("mode: offline", "mode: lockstep").replace("{name: passive,",
                                                                   f'{{name: "{"x" * 300}",')
    assert "configurations[0].name: longer than 100 bytes" in _err(tmp_path, capsys, text)
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("argv, flag", [(["--no-such-flag"], "--no-such-flag"),
                                        (["run", "--no-such-flag", "x"], "--no-such-flag"),
                                        (["report", "x", "--jsn"], "--jsn")])
def test_an_unknown_flag_is_named_before_what_is_missing(argv, flag, capsys):
    # (the subcommand's required arguments were said missing, the flag itself not named)
    from bench.cli_campaign import main
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"unrecognized arguments: {flag}" in err


def test_yaml_syntax_error_names_the_line(tmp_path, capsys):
    err = _err(tmp_path, capsys, GOOD.replace("heights: [0.3, 0.4]", "heights: [0.3, 0.4"))
    assert "line" in err and "invalid YAML" in err


def test_rig_mode_needs_the_lab_config(tmp_path, capsys):
    err = _err(tmp_path, capsys, GOOD.replace("mode: offline", "mode: rig"))
    assert "bench_config: mode rig needs the lab's bench config" in err


def test_good_file_defaults_paths_and_seeds(tmp_path):
    (tmp_path / "pid.yaml").write_text("pid-mq: {kp: 100.0}\n")
    f = tmp_path / "camp.yaml"
    f.write_text(GOOD.replace("actuator: semi-active}\n", "actuator: semi-active, "
                              "config: pid.yaml}\n", 2).replace("heights: [0.3, 0.4]\n", ""))
    c = load_campaign(f)
    assert c.heights == tuple(DEFAULT_HEIGHTS) and c.baseline == "passive"
    assert c.report_height == 0.4 and c.configurations[1]["config"] == str(tmp_path / "pid.yaml")
    # seeds: from the cell and the repeat only, distinct across cells and repeats
    seeds = {drop_seed(0, n, h, k) for n in ("a", "b") for h in c.heights for k in range(5)}
    assert len(seeds) == 40 and drop_seed(0, "a", 0.4, 1) == drop_seed(0, "a", 0.4, 1)


@pytest.mark.parametrize("bench, expect", [
    ("plant: null\n", "mode: lockstep needs the simulated plant; bench_config {b} has plant: null"),
    ("preflight: {max_drop_m: 0.35}\n",
     "heights[1]: above bench_config {b}'s preflight.max_drop_m, 0.35 m, got float 0.4"),
])
def test_the_loop_modes_bench_config_is_checked_before_any_drop(tmp_path, capsys, bench, expect):
    # DropRun refused these at every drop: each recorded as an error, exit 0
    b = tmp_path / "bench.yaml"
    b.write_text(bench)
    f = tmp_path / "camp.yaml"
    f.write_text(GOOD.replace("mode: offline", "mode: lockstep\nbench_config: bench.yaml"))
    assert main(["run", str(f), "--out", str(tmp_path / "out"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err == f"bench-campaign: error: {f}: {expect.format(b=b)}\n"
    assert not (tmp_path / "out").exists()
