"""bench-compare: the table's numbers are the metrics of the runs; bad arguments exit 2, one line."""
import json

import pytest

from bench.cli_compare import main
from bench.compare import active_table, semi_active_table
from sim_plant.rig import load_rig


def test_json_table_is_consistent(capsys):
    assert main(["--actuator", "active", "--duration", "0.6", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    rows = out["tables"]["active"]
    assert [r["case"].split(" ")[0] for r in rows] == ["passive", "pid-ms", "pid-mq", "smc"]
    ref = rows[0]["first_peak_mq_mps2"]
    for r in rows:
        assert r["reduction_pct"] == pytest.approx(100 * (r["first_peak_mq_mps2"] - ref) / ref)
        assert not r["bounce"] and r["max_stroke_m"] < 0.3
        assert r["peak_cmd_force_N"] <= out["active_force_max_N"] + 1e-9
    assert "semi-active" not in out["tables"]


@pytest.mark.parametrize("argv,msg", [
    (["--drop", "-1"], "--drop"),
    (["--drop", "5"], "--drop"),
    (["--duration", "0.1"], "--duration"),
    (["--sweep", "0.2,abc"], "--sweep: item 2: expected a number, got 'abc'"),
    (["--sweep", "0.2,,0.4"], "--sweep: item 2 is empty in '0.2,,0.4'"),
    (["--sweep", "0.2,"], "--sweep: item 2 is empty"),
    (["--sweep", "0.2,-0.4"], "--sweep: item 2: must be > 0, got '-0.4'"),
    (["--sweep", "0.2,0.77"], "--sweep: must be in (0, 0.76] m, got 0.77"),  # as --drop
    (["--sweep", "0.4,0.4"], "--sweep: item 2: 0.4 m given twice"),
    (["--sweep", "0.2,0.4", "--drop", "0.5"], "--drop: not with --sweep"),  # it would ignore it
    (["--sweep", "0.2", "--timing"], "--timing: not with --sweep"),
    (["--config", "/nonexistent/c.yaml"], "c.yaml"),
    (["--rig", "/nonexistent/r.yaml"], "r.yaml"),
    (["--actuator", "hydraulic"], "--actuator"),
])
def test_bad_arguments_exit_2_with_one_line(capsys, argv, msg):
    with pytest.raises(SystemExit) as e:
        raise SystemExit(main(argv))
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert msg in err and err.count("\n") == 1 and "Traceback" not in err


def test_bad_config_key_is_named(tmp_path, capsys):
    p = tmp_path / "c.yaml"
    p.write_text("smc: {lamda: 3}\n")
    assert main(["--config", str(p), "--actuator", "active"]) == 2
    assert "smc.lamda: unknown key" in capsys.readouterr().err


@pytest.mark.parametrize("actuator, table", [("semi-active", semi_active_table),
                                             ("active", active_table)])
def test_sweep_shows_the_actuator_asked_for(capsys, actuator, table):
    assert main(["--actuator", actuator, "--sweep", "0.4", "--duration", "0.6", "--json"]) == 0
    sweep = json.loads(capsys.readouterr().out)["sweep"]
    assert list(sweep) == [actuator]
    want = table(load_rig(), 0.4, duration=0.6, with_bound=False)
    assert [(r["case"], r["first_peak_mq_mps2"]) for r in sweep[actuator]["0.4"]] == \
        [(r["case"], r["first_peak_mq_mps2"]) for r in want]


def test_sweep_tables_are_titled_with_their_actuator(capsys):
    assert main(["--sweep", "0.2,0.4", "--duration", "0.6", "--markdown"]) == 0
    out = capsys.readouterr().out
    titles = [ln for ln in out.splitlines() if ln.startswith("### ")]
    assert titles == ["### active: default rig, drops 0.2, 0.4 m, 1 kHz, active force <= 3000 N",
                      "### semi-active: default rig, drops 0.2, 0.4 m, 1 kHz, servo valve"]
    assert "| soft base 30/90 %, valve: nominal + smc |" in out
