"""bench-compare: the table's numbers are the metrics of the runs; bad arguments exit 2, one line."""
import json

import pytest

from bench.cli_compare import main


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
    (["--sweep", "0.2,abc"], "--sweep"),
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
