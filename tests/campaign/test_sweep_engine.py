"""The sweep engine: results that depend on the cases only (1 vs 2 Dask workers byte-identical),
rows that match a direct offline drop, rig overrides that match a rig file, bad cases refused."""
import math
import time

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


def test_existing_cluster_by_address_gives_the_same_rows():
    from distributed import LocalCluster
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=None,
                      scheduler_kwargs={"dashboard_address": "127.0.0.1:0"}) as cluster:
        assert cluster.scheduler_address.startswith("tcp://127.0.0.1:")
        with Engine(scheduler=cluster.scheduler_address) as eng:
            assert eng.workers == 1
            rows = eng.run_cases(CASES[:3])
    with Engine(workers=0) as eng:
        assert to_csv(rows) == to_csv(eng.run_cases(CASES[:3]))


def test_tables_read_by_pandas(tmp_path):
    pd = pytest.importorskip("pandas")
    rows = [run_case(CASES[0]), run_case({"height_m": 0.9})]  # an ok and a failed drop
    df = pd.read_csv(write_table(rows, tmp_path / "t.csv"))
    assert list(df["outcome"]) == ["ok", "error"]
    assert df["first_peak_mq_mps2"][0] == rows[0]["first_peak_mq_mps2"]  # repr: exact
    assert pd.isna(df["first_peak_mq_mps2"][1])
    pytest.importorskip("pyarrow")
    pq = pd.read_parquet(write_table(rows, tmp_path / "t.parquet"))
    assert pq["first_peak_mq_mps2"][0] == rows[0]["first_peak_mq_mps2"]
    assert list(pq.columns) == list(df.columns)


def _dies_on_2(x):
    import os
    if x == 2:
        os._exit(3)  # the worker process dies mid-chunk (a crash in compiled code, OOM kill...)
    return x * 10


def test_a_dead_worker_costs_its_chunk_not_the_sweep():
    import dask
    # one retry: a neighbour whose result died with the worker (finished, not yet reported) is
    # recomputed; the item that kills its worker fails twice and becomes an error row
    with dask.config.set({"distributed.scheduler.allowed-failures": 1}):
        with Engine(workers=1) as eng:
            out = {}
            for start, rows in eng.imap_chunks(_dies_on_2, range(5), chunk=1,
                                               on_error=lambda x, e: f"{x}: {type(e).__name__}"):
                out[start] = rows[0]
    assert sorted(out) == [0, 1, 2, 3, 4] and out[2] == "2: KilledWorker"
    # the others came back (a neighbour whose unreported result died with the worker twice may
    # be lost with it: at most one); the sweep went on past the crash
    ok = [i for i in (0, 1, 3, 4) if out[i] == 10 * i]
    assert len(ok) >= 3 and all(out[i] in (10 * i, f"{i}: KilledWorker") for i in (0, 1, 3, 4))


def _note_start(item):
    path, x = item
    with open(path, "a") as f:  # one O_APPEND write per item, from any worker process
        f.write(f"{x}\n")
    time.sleep(0.02)
    return x


@pytest.mark.parametrize("backend", ["pool", "dask"])
def test_in_flight_caps_the_items_started_before_the_consumer_asks_for_more(tmp_path, backend):
    # what the campaign runner's kill -9 bound rests on: while the consumer holds a result (it
    # commits it), at most in_flight - 1 other items have been submitted, so started and not
    # handed over are never more than in_flight (a slow consumer: queued items would start)
    path = str(tmp_path / "started.txt")
    items = [(path, x) for x in range(12)]
    handed, worst = set(), 0
    with Engine(workers=2, backend=backend) as eng:
        for start, out in eng.imap_chunks(_note_start, items, chunk=1, in_flight=2):
            handed.add(out[0])
            time.sleep(0.05)
            with open(path) as f:
                started = {int(x) for x in f.read().split()}
            worst = max(worst, len(started - handed))
    assert handed == set(range(12)) and worst <= 1


def test_in_flight_must_be_a_positive_integer():
    with Engine(workers=0) as eng:
        for bad in (0, 1.5, True):
            with pytest.raises(ValueError, match="in_flight: expected an integer >= 1"):
                list(eng.imap_chunks(_note_start, [], in_flight=bad))
