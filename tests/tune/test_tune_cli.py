"""bench-tune: bad scenario files, targets and arguments get one line and exit 2; the written
files are accepted by the tools as they are."""
import json
import math

import pytest

from bench import cli_tune
from bench.tune import objective
from bench.tune.scenarios import ScenarioError, default_scenarios, load_scenarios
from controller.registry import load_config
from sim_plant.rig import load_rig

RIG = load_rig()


def _one_line_exit_2(capsys, argv, needle):
    assert cli_tune.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert err.startswith("bench-tune: error:") and needle in err, err


def test_a_bad_scheduler_is_one_line_in_seconds(capsys):
    # Dask waited 30 s, then "Timed out trying to connect" (no --scheduler named, exit 1)
    import socket
    import time
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    closed = s.getsockname()[1]
    s.close()
    t0 = time.monotonic()
    for address, needle in ((f"tcp://127.0.0.1:{closed}", "no scheduler answers there"),
                            ("tcp://127.0.0.1:99999", "not a scheduler address (port 99999 is not 1-65535"),
                            ("nohost", "not a scheduler address")):
        _one_line_exit_2(capsys, ["check", "--scheduler", address],
                         f"--scheduler {address}: {needle}")
    assert time.monotonic() - t0 < 10


@pytest.mark.parametrize("text, needle", [
    ("heights_m: [0.4, 0.9]\n", "heights_m[1]: must be in"),
    ("heights_m: 0.4\n", "heights_m: expected a non-empty list"),
    ("heights_m: [0.4]\nms: [1.0]\n", "ms: unknown key"),
    ("seeds: [0, 1.5]\n", "seeds[1]: expected an integer"),
    ("scenarios: [{height_m: 0.4, mass: 2}]\n", "scenarios[0].mass: unknown key"),
    ("scenarios: [{ms_scale: 1.0}]\n", "scenarios[0].height_m: missing key"),
    ("scenarios: []\n", "scenarios: expected a non-empty list"),
    ("heights_m: [0.4\n", "invalid YAML"),
    ("- 0.4\n", "expected a mapping"),
])
def test_bad_scenario_file(tmp_path, capsys, text, needle):
    f = tmp_path / "scen.yaml"
    f.write_text(text)
    _one_line_exit_2(capsys, ["pid-mq", "--scenarios", str(f), "--workers", "0"], needle)
    _one_line_exit_2(capsys, ["bound", "--scenarios", str(f), "--workers", "0"], needle)


@pytest.mark.parametrize("argv, needle", [
    (["pid-qq"], "invalid choice"),
    (["passive-law", "--actuator", "active"], "passive-law tunes the passive damper"),
    (["semi-active", "--actuator", "active"], "semi-active: the actuator is the valve"),
    (["pid-mq", "--law", "smc"], "--law is for the semi-active target"),
    (["bound", "--drop", "0.9"], "--drop: must be in"),
    (["bound", "--drop", "0.4", "--scenarios", "x.yaml"], "not both"),
    (["pid-mq", "--drop", "0.4"], "--drop and --config are for bound"),
    (["smc", "--budget", "0"], "--budget: must be >= 1"),
    (["smc", "--out", "gains.txt"], "--out gains.txt: expected a .yaml or .yml file name"),
    (["smc", "--workers", "2", "--scheduler", "tcp://127.0.0.1:1"], "not allowed with"),
    (["smc", "--rig", "/nonexistent.yaml"], "cannot read rig file"),
    # one generation of smc on the 24 drops costs up to 42 x 24: refused, not overspent
    (["smc", "--actuator", "active", "--budget", "200", "--workers", "0"],
     "--budget: must be >= 1008 for smc --actuator active on 24 drops (one generation: 42 "
     "candidates x up to 24 drops), got 200"),
    # no --actuator: the rig's semi-active valve, as bench-run and bench-sim (was active)
    (["pid-mq", "--budget", "1", "--workers", "0"],
     "--budget: must be >= 960 for pid-mq --actuator semi-active on 24 drops"),
    (["passive-law", "--budget", "10", "--workers", "0"], "--budget: must be >= 504"),
    # a config holds several laws' gains: check does not guess (it judged passive)
    (["check", "--actuator", "active", "--config", "smc.yaml", "--workers", "0"],
     "check: --config needs --law"),
    (["check", "--config", "smc.yaml", "--workers", "0"], "check: --config needs --law"),
])
def test_bad_target_or_argument(capsys, argv, needle):
    _one_line_exit_2(capsys, argv, needle)


def test_scenarios_default_and_grid(tmp_path):
    assert len(default_scenarios()) == 24
    f = tmp_path / "s.yaml"
    f.write_text("heights_m: [0.3, 0.5]\nms_scale: [1.0]\nseeds: [4]\nafter_impact_s: 0.4\n")
    sc = load_scenarios(f, RIG)
    assert [(s.height_m, s.ms_scale, s.seed, s.after_impact_s) for s in sc] == \
        [(0.5, 1.0, 4, 0.4), (0.3, 1.0, 4, 0.4)]
    with pytest.raises(ScenarioError):
        load_scenarios(tmp_path / "missing.yaml", RIG)


def test_written_files_are_accepted_by_the_tools(tmp_path, capsys):
    scen = tmp_path / "s.yaml"
    scen.write_text("scenarios: [{height_m: 0.4, ms_scale: 1.1, seed: 0}]\n")
    out = tmp_path / "semi.yaml"
    rc = cli_tune.main(["semi-active", "--law", "pid-mq", "--scenarios", str(scen),
                        "--budget", "60", "--workers", "0", "--out", str(out)])
    assert rc == 0, capsys.readouterr().err
    text = out.read_text()
    assert text.startswith("# Controller config") and "# scenarios:" in text \
        and "# objective:" in text and "# result:" in text and "# date:" in text
    cfg = load_config(out)                     # as bench-compare --config reads it
    rig = load_rig(tmp_path / "semi.rig.yaml")  # as --rig reads it
    tuned = yaml_doc(out)
    assert cfg["pid-mq"]["kp"] == tuned["pid-mq"]["kp"]
    assert 0.0 <= rig.valve.base_xi_compression <= 0.6
    from bench import cli_compare as compare
    rc = compare.main(["--actuator", "semi-active", "--rig", str(tmp_path / "semi.rig.yaml"),
                       "--config", str(out), "--json"])
    assert rc == 0


def yaml_doc(path):
    import yaml
    return yaml.safe_load(path.read_text())


def _one_drop(tmp_path):
    scen = tmp_path / "one.yaml"
    scen.write_text("scenarios: [{height_m: 0.4}]\n")
    return str(scen)


def _no_run(*a, **k):
    raise AssertionError("the optimisation ran before --out was checked")


@pytest.mark.parametrize("out, needle", [
    ("missing/x.yaml", "missing/x.yaml: cannot write: No such file or directory"),
    ("file/x.yaml", "file/x.yaml: cannot write: Not a directory"),
    ("dir.yaml", "dir.yaml: cannot write: Is a directory"),
])
def test_an_unwritable_out_is_refused_before_the_run(tmp_path, capsys, monkeypatch, out, needle):
    (tmp_path / "file").write_text("")
    (tmp_path / "dir.yaml").mkdir()
    monkeypatch.setattr(cli_tune, "optimise", _no_run)
    _one_line_exit_2(capsys, ["smc", "--scenarios", _one_drop(tmp_path), "--budget", "50",
                              "--workers", "0", "--out", str(tmp_path / out)],
                     f"--out {tmp_path}/{needle}")


def test_the_rig_file_beside_out_is_checked_too_and_no_probe_file_stays(tmp_path, capsys,
                                                                       monkeypatch):
    # semi-active writes x.yaml and x.rig.yaml: the second unwritable, the first left absent
    (tmp_path / "x.rig.yaml").mkdir()
    monkeypatch.setattr(cli_tune, "optimise", _no_run)
    _one_line_exit_2(capsys, ["semi-active", "--scenarios", _one_drop(tmp_path), "--budget",
                              "50", "--workers", "0", "--out", str(tmp_path / "x.yaml")],
                     "x.rig.yaml: cannot write: Is a directory")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["one.yaml", "x.rig.yaml"]


def test_drops_spent_never_exceed_the_budget_and_are_reported(tmp_path, capsys):
    # smc on one drop: 42 candidates a generation; 50 drops fit the initial population only
    out = tmp_path / "smc.yaml"
    assert cli_tune.main(["smc", "--scenarios", _one_drop(tmp_path), "--budget", "50",
                          "--workers", "0", "--out", str(out)]) == 0
    cap = capsys.readouterr()
    gens = [ln for ln in cap.err.splitlines() if ln.startswith("gen ")]
    assert gens and all(ln.split("drops ")[1].split(",")[0] == "42/50" for ln in gens), gens
    assert "drops 42 of the budget 50, 0 generations after the initial population" in cap.out
    assert "42 drops (budget 50) in 0 generations" in out.read_text()


def _no_drop(*a, **k):
    raise AssertionError("a drop ran before the config was checked")


@pytest.mark.parametrize("name, text, law, needle", [
    ("folder", None, "pid-mq", "cannot read controller config: Is a directory"),
    ("missing.yaml", "", "pid-mq", "cannot read controller config: No such file"),
    ("bad.yaml", "smc: {lambda: 1\n", "pid-mq", "line 2: invalid YAML"),
    ("rig.yaml", "name: a rig\nms: 20.0\n", "pid-mq", "name: unknown key"),
    ("neg.yaml", "smc: {lambda: -1}\n", "smc", "smc.lambda: must be > 0"),
])
def test_a_bad_config_is_refused_before_any_drop(tmp_path, capsys, monkeypatch, name, text, law,
                                                 needle):
    # it was run as 24 error rows, "worst first peak inf", exit 1
    f = tmp_path / name
    if name == "folder":
        f.mkdir()
    elif name != "missing.yaml":
        f.write_text(text)
    monkeypatch.setattr(cli_tune, "_engine", _no_drop)
    for target in (["check", "--law", law], ["bound"]):
        _one_line_exit_2(capsys, target + ["--config", str(f), "--workers", "0"],
                         f"{f}: {needle}")


def _failing(heights):
    def drop_row(rig, sc, *a, **k):
        if sc.height_m in heights:
            raise ValueError("the law cannot use this model")
        return real_drop_row(rig, sc, *a, **k)
    return drop_row


real_drop_row = objective.drop_row


def test_a_check_whose_every_drop_errors_is_an_error_not_a_miss(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(objective, "drop_row", _failing({0.4}))
    _one_line_exit_2(capsys, ["check", "--law", "pid-mq", "--scenarios", _one_drop(tmp_path),
                              "--workers", "0", "--json"],
                     "check: every drop failed: the law cannot use this model")
    assert capsys.readouterr().out == ""


def _strict_json(text):
    def no_constant(name):
        raise AssertionError(f"not JSON: {name}")
    return json.loads(text, parse_constant=no_constant)


def test_a_drop_without_a_peak_is_null_in_json_and_n_a_in_text(tmp_path, capsys, monkeypatch):
    # was "value": Infinity (not JSON) and "worst first peak inf"
    scen = tmp_path / "two.yaml"
    scen.write_text("scenarios: [{height_m: 0.4}, {height_m: 0.3}]\n")
    monkeypatch.setattr(objective, "drop_row", _failing({0.3}))
    argv = ["check", "--law", "pid-mq", "--scenarios", str(scen), "--workers", "0"]
    assert cli_tune.main(argv + ["--json"]) == 1
    s = _strict_json(capsys.readouterr().out)
    assert s["value"] is None and s["worst_first_peak_mq_mps2"] is None
    assert s["mean_first_peak_mq_mps2"] is None
    assert s["worst_scenario"] == "0.3 m, ms nominal, seed 0"
    assert s["rows"][0]["first_peak_mq_mps2"] > 0 and s["actuator"] == "semi-active"
    assert cli_tune.main(argv) == 1
    out = capsys.readouterr().out
    assert "worst first peak n/a m/s^2" in out and "(worst n/a at 0.3 m" in out, out
    assert cli_tune._json({"a": math.inf, "b": [math.nan, 1.5]}) == \
        '{\n "a": null,\n "b": [\n  null,\n  1.5\n ]\n}'


def test_the_bound_names_its_worst_scenario_without_a_seed(tmp_path, capsys):
    # the bound runs on the true state: a "seed 0" in its names would be a seed it never used
    scen = tmp_path / "s.yaml"
    scen.write_text("heights_m: [0.4, 0.682]\nms_scale: [1.0]\nseeds: [0, 1]\n")
    argv = ["bound", "--scenarios", str(scen), "--workers", "0"]
    assert cli_tune.main(argv + ["--json"]) == 0
    out = _strict_json(capsys.readouterr().out)
    assert out["worst_scenario"] == "0.682 m, ms nominal"
    assert out["actuator"] == "semi-active" and len(out["scenarios"]) == 2  # one per (h, ms)
    assert cli_tune.main(argv) == 0
    text = capsys.readouterr().out
    assert "seed" not in text and "worst case: bound" in text and "at 0.682 m, ms nominal," \
        in text, text


@pytest.mark.parametrize("target, reads, out", [
    (["passive-law"], "--rig", "r.yaml"),
    (["smc"], "--scenarios", "one.yaml"),
    # semi-active writes the rig beside --out: x.rig.yaml is the rig read
    (["semi-active"], "--rig", "x.rig.yaml"),
])
def test_an_out_that_is_an_input_is_refused_before_the_run(tmp_path, capsys, monkeypatch,
                                                           target, reads, out):
    from sim_plant.rig import default_rig_path
    rig_text = default_rig_path().read_text()
    for n in ("r.yaml", "x.rig.yaml"):
        (tmp_path / n).write_text(rig_text)
    argv = target + ["--scenarios", _one_drop(tmp_path), "--budget", "50", "--workers", "0"]
    if reads == "--rig":
        argv += ["--rig", str(tmp_path / out)]
    monkeypatch.setattr(cli_tune, "optimise", _no_run)
    _one_line_exit_2(capsys, argv + ["--out", str(tmp_path / out.replace(".rig", ""))],
                     f"--out {tmp_path / out}: is an input of this run")
    assert (tmp_path / out).read_text() == (rig_text if out != "one.yaml" else
                                            "scenarios: [{height_m: 0.4}]\n")
