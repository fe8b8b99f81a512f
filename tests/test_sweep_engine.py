"""The sweep engine: results that depend on the cases only (1 vs 2 Dask workers byte-identical),
rows that match a direct offline drop, rig overrides that match a rig file, bad cases refused."""
import math

import pytest
import yaml

from bench.sweep import CaseError, Engine, check_case, read_csv, run_case, to_csv, write_table
from bench.sweep.cases import apply_rig_overrides
from sim_plant.rig import default_rig_path, load_rig

CASES = [{"height_m": h, "controller": c, "actuator": "semi-active", "seed": s, "substeps": 2,
          "duration_s": 0.8, "cell": f"{c}@{h}"}
         for h in (0.3, 0.45) for c in ("passive", "pid-mq") for s in (0, 1)]
CASES.append({"height_m": 0.4, "controller": "smc", "actuator": "active", "seed": 2,
              "substeps": 2, "duration_s": 0.8, "config_overrides": {"smc.k": 20.0},
              "rig_overrides": {"suspension.ks": 17000.0}})


def test_one_and_two_workers_give_byte_identical_tables(tmp_path):
    tables = []
    for w in (1, 2):
        with Engine(workers=w) as eng:
            assert eng.backend == "dask"
            tables.append(to_csv(eng.run_cases(CASES, chunk=2)))
    with Engine(workers=0) as eng:  # serial, other chunking: same bytes
        tables.append(to_csv(eng.run_cases(CASES, chunk=3)))
    assert tables[0] == tables[1] == tables[2]
    lines = tables[0].splitlines()
    assert len(lines) == len(CASES) + 1
    assert all(line.endswith(",ok,") for line in lines[1:])
    # the seed is the case's: two seeds of one cell differ (noise reaches the metric)
    (tmp_path / "t.csv").write_text(tables[0])
    rows = read_csv(tmp_path / "t.csv")
    assert rows[0]["first_peak_mq_mps2"] != rows[1]["first_peak_mq_mps2"]


def test_row_equals_a_direct_drop():
    from bench.offline import make_control
    from sim_plant.offline import run_drop
    from sim_plant.sensors import SensorSuite
    from controller.registry import validate_config
    rig = load_rig()
    cfg = validate_config({"pid-mq": {"kp": 300.0}})
    ctl = make_control("pid-mq", "semi-active", rig, cfg, drop_height=0.4)
    ref = run_drop(rig, 0.4, control=ctl, actuator="semi-active", substeps=2, duration=0.8,
                   sensors=SensorSuite(rig, seed=7))
    row = run_case({"height_m": 0.4, "controller": "pid-mq", "actuator": "semi-active",
                    "seed": 7, "substeps": 2, "duration_s": 0.8,
                    "config_overrides": {"pid-mq.kp": 300.0}})
    assert row["outcome"] == "ok"
    for k in ("first_peak_mq_mps2", "max_stroke_m", "bounce", "peak_suspension_force_N"):
        assert row[k] == ref.metrics[k]
    assert row["config:pid-mq.kp"] == 300.0
    # after-window figure by hand from the traces
    t, a = ref.traces["t"], ref.traces["acc_mq"]
    end = ref.metrics["impact_time_s"] + 1.0 / rig.f_q
    later = max(abs(x) for x, tt in zip(a, t) if tt > end)
    assert row["after_window_ratio"] == pytest.approx(later / ref.metrics["first_peak_mq_mps2"])


def test_rig_overrides_match_a_rig_file(tmp_path):
    doc = yaml.safe_load(default_rig_path().read_text())
    doc["suspension"]["ks"] = 18500.0
    doc["masses"]["ms"] = 75.0
    doc["valve"]["cd"] = 0.65
    doc["upper"]["f_q"] = 8.0
    p = tmp_path / "rig.yaml"
    p.write_text(yaml.safe_dump(doc))
    ref = load_rig(p)
    got = apply_rig_overrides(load_rig(), {"suspension.ks": 18500.0, "masses.ms": 75.0,
                                           "valve.cd": 0.65, "upper.f_q": 8.0})
    for f in ("ks", "ms", "mq", "kq", "xi_compression", "valve", "sensors"):
        assert getattr(got, f) == getattr(ref, f) or math.isclose(getattr(got, f),
                                                                  getattr(ref, f)), f


@pytest.mark.parametrize("case, msg", [
    ({"height_m": -0.1}, "height_m: must be > 0"),
    ({"height_m": 0.4, "controller": "lqr"}, "controller: 'lqr' is not one of"),
    ({"height_m": 0.4, "actuator": "passive", "controller": "smc"}, "needs controller passive"),
    ({"height_m": 0.4, "rig_overrides": {"suspension.kz": 1.0}}, "suspension.kz: unknown rig key"),
    ({"height_m": 0.4, "rig_overrides": {"masses.ms": "80"}}, "expected a finite number"),
    ({"height_m": 0.4, "config_overrides": {"kp": 1.0}}, "expected section.key"),
    ({"height_m": 0.4, "seed": 1.5}, "seed: expected an integer"),
])
def test_bad_case_is_one_line(case, msg):
    with pytest.raises(CaseError, match=msg.replace("(", r"\(")) as e:
        check_case(case, "case 3")
    assert str(e.value).startswith("case 3: ") and "\n" not in str(e.value)


def test_failed_drop_is_a_row_and_the_sweep_goes_on(tmp_path):
    rows = [run_case({"height_m": 0.4, "controller": "pid-mq",
                      "config_overrides": {"pid-mq.nope": 1.0}}),
            run_case({"height_m": 0.3, "substeps": 2, "duration_s": 0.5})]
    assert rows[0]["outcome"] == "error" and "pid-mq.nope" in rows[0]["error"]
    assert "first_peak_mq_mps2" not in rows[0]
    assert rows[1]["outcome"] == "ok"
    path = write_table(rows, tmp_path / "t.csv")
    back = read_csv(path)
    assert back[1]["first_peak_mq_mps2"] == rows[1]["first_peak_mq_mps2"]
    assert back[0]["first_peak_mq_mps2"] is None and back[0]["outcome"] == "error"
