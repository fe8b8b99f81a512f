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
    # the rig's name and its file (a copied, edited rig keeps the name it was copied with)
    assert titles == ["### active: default rig (default.yaml), drops 0.2, 0.4 m, 1 kHz, active "
                      "force <= 3000 N",
                      "### semi-active: default rig (default.yaml), drops 0.2, 0.4 m, 1 kHz, "
                      "servo valve"]
    assert "| soft base 30/90 %, valve: nominal + smc |" in out


SEMI_CASES = ["passive (nominal 60/90 %)",
              "stiff 60/90 % + valve adding dissipation, pid-mq",
              "stiff 60/90 % + valve adding dissipation, smc",
              "soft base 30/90 %, valve off (fail-safe)",
              "soft base 30/90 %, valve emulating nominal",
              "soft base 30/90 %, valve: nominal + pid-ms",
              "soft base 30/90 %, valve: nominal + pid-mq",
              "soft base 30/90 %, valve: nominal + smc"]


def test_case_labels_are_the_default_rigs_damper():
    rows = semi_active_table(load_rig(), 0.4, duration=0.6, with_bound=False)
    assert [r["case"] for r in rows] == SEMI_CASES


def test_case_labels_are_the_rigs_own_damper():
    # a `bench-tune passive-law` rig: nominal 25.5/62.6 % with a stroke term, softer than the
    # base 30/90 %; the labels said "nominal 60/90 %" and called the softer damper "stiff"
    from dataclasses import replace
    rig = replace(load_rig(), xi_compression=0.255, xi_extension=0.626, position_gain=12.5)
    semi = [r["case"] for r in semi_active_table(rig, 0.4, duration=0.6, with_bound=False)]
    active = [r["case"] for r in active_table(rig, 0.4, duration=0.6, with_bound=False)]
    assert semi[0] == active[0] == "passive (nominal 25.5/62.6 %, stroke term 12.5/m)"
    assert semi[1:4] == ["nominal 25.5/62.6 % as base + valve adding dissipation, pid-mq",
                         "nominal 25.5/62.6 % as base + valve adding dissipation, smc",
                         "base 30/90 %, valve off (fail-safe)"]
    assert not any("stiff" in c or "soft" in c for c in semi)
    # a rig stiffer than the default, its base still softer: stiff / soft base, its numbers
    rig = replace(load_rig(), xi_compression=0.7, xi_extension=1.0)
    semi = [r["case"] for r in semi_active_table(rig, 0.4, duration=0.6, with_bound=False)]
    assert semi[1].startswith("stiff 70/100 % + ") and semi[3].startswith("soft base 30/90 %,")


def test_sweep_plain_text_is_a_text_table(capsys):
    # it printed the markdown table without --markdown
    assert main(["--actuator", "active", "--sweep", "0.2,0.4", "--duration", "0.6"]) == 0
    out = capsys.readouterr().out
    assert "|" not in out and "###" not in out
    lines = out.splitlines()
    head = next(i for i, ln in enumerate(lines) if ln.startswith("case "))
    assert lines[head].split() == ["case", "0.2", "m", "0.4", "m"]
    rows = active_table(load_rig(), 0.4, duration=0.6, with_bound=False)
    for ln, r in zip(lines[head + 1:head + 5], rows):
        assert ln.startswith(r["case"] + " ")
        assert ln.rstrip().endswith(f"{r['first_peak_mq_mps2']:.1f}"
                                    + ("" if r is rows[0] else f" ({r['reduction_pct']:+.0f} %)")
                                    + f" / {r['max_stroke_m']:.3f}")


def test_sweep_plain_bounce_mark_keeps_the_columns():
    # " B" right-aligned with the figures shifted a bounced cell two places left of the others
    from bench.compare import sweep_plain

    def row(case, fp, red, stroke, bounce):
        return {"case": case, "first_peak_mq_mps2": fp, "reduction_pct": red,
                "max_stroke_m": stroke, "bounce": bounce}
    by_h = {0.2: [row("passive", 45.7, 0.0, 0.124, False), row("law", 40.0, -12.5, 0.2, True)],
            0.4: [row("passive", 65.8, 0.0, 0.16, False), row("law", 50.0, -24.0, 0.25, False)]}
    lines = sweep_plain(by_h).splitlines()
    for col in (0, 1):  # each column's stroke at the same place in every row
        at = [[i for i in range(len(ln)) if ln.startswith("/ 0.", i)][col] for ln in lines[1:]]
        assert len(set(at)) == 1, lines
    assert "0.200 B" in lines[2]
