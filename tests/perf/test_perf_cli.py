"""bench-perf: the benchmark code itself (tiny configurations, no timing assertions)."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from bench import cli_perf
from bench.perf import busbudget, compute, logbench, looptiming, offline
from drivers import codec


# ---------------------------------------------------------------- CLI arguments

@pytest.mark.parametrize("args, what", [
    (["--seconds", "0"], "--seconds"),
    (["--seconds", "abc"], "--seconds"),
    (["--seconds", "nan"], "--seconds"),
    (["--seconds", "121"], "--seconds"),  # (at most 120: the 60 s e2e run of issue 18)
    (["--only", "everything"], "--only"),
    (["--drops", "0"], "--drops"),
    (["--priority", "100"], "--priority"),
])
def test_bad_arguments_exit_2_with_one_line(args, what, capsys):
    assert cli_perf.main(args) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and what in err and "Traceback" not in err


def test_bus_section_json(capsys):
    assert cli_perf.main(["--only", "bus", "--json", "--seconds", "0.5", "--priority", "0"]) == 0
    res = json.loads(capsys.readouterr().out)
    b = res["bus"]
    tick = [fl.name for fl in codec.LAYOUT.values() if fl.timing == "tick"]
    assert b["frames_per_cycle"] == len(tick) and sorted(b["tick_frames"]) == sorted(tick)
    assert b["max_rate_hz"] > 1000.0 and 0.0 < b["load"] < 1.0
    a = b["achieved"]
    assert a["requested_hz"] == pytest.approx(np.floor(b["max_rate_hz"]))
    assert 0.0 < a["share_of_bus_limit"] <= 1.0
    assert res["targets"]["bus_rate"]["met"] in (True, False)
    assert res["targets"]["batch"]["met"] is None          # not measured in this section
    assert {"nproc", "cpu", "kernel", "date_utc"} <= set(res["machine"])


# ---------------------------------------------------------------- floors and loop statistics

def test_miss_summary_follows_the_loops_skip_convention():
    p = 1e-3
    lat = [10e-6, 20e-6, 2.5e-3, 30e-6]      # one wake 2.5 periods late: 2 deadlines skipped
    s = looptiming._miss_summary(lat, p)
    assert s["cycles"] == 4 and s["missed"] == 2
    assert s["miss_rate"] == pytest.approx(2 / 6)
    assert s["max"] == pytest.approx(500.0)  # measured from the latest deadline, as the loop does
    assert s["max_raw"] == pytest.approx(2500.0)
    # late: half a period or more after its deadline (the 2.5-period wake: 0.5 left), plus the
    # skipped ones; per hour at 1 kHz: (1 + 2) of 6 deadlines
    assert s["late_cycles"] == 1
    assert s["late_per_hour"] == pytest.approx(3 / 6 * 1000.0 * 3600.0)
    lat = [1e-6 * i for i in range(10_000)]  # the tail percentiles: of 0..9999 us
    t = looptiming._miss_summary(lat, 1.0)
    assert t["p999"] == pytest.approx(9989.001) and t["p9999"] == pytest.approx(9998.0001)


@pytest.mark.realtime
def test_python_floor_runs_the_requested_cycles():
    s = looptiming.floor_python_sleep(2000.0, 0.1)
    assert s["cycles"] == 200 and s["p50"] is not None and s["p50"] >= 0.0


def test_cyclictest_floor_is_none_when_missing(monkeypatch):
    monkeypatch.setattr(looptiming.shutil, "which", lambda name: None)
    assert looptiming.floor_cyclictest(1000.0, 0.1) is None
    assert not looptiming.cyclictest_available()


@pytest.mark.parametrize("kind,rate,spin,prio,trigger", looptiming.PLAN)
def test_the_timed_runs_keep_the_silence_within_the_sample_counters_span(tmp_path, kind, rate,
                                                                         spin, prio, trigger):
    # bench-perf's runs tolerate long silences (timing, not fault handling), never beyond what
    # the 7-bit counter spans: the lost samples it reports would be miscounted (the config
    # check bench-run applies, bench/sample_counter.py, is the independent judge)
    from bench import sample_counter
    cfg = looptiming._cfg({"interface": "unixcan", "channel": "x"}, rate, 5.0, 0, str(tmp_path),
                          spin, trigger, None)
    fs = rate if trigger == "sample" else 1000.0
    assert sample_counter.check(cfg, "bench-perf", fs) is None
    # as long as it may be: 100 ms, or the counter's span
    n = cfg["faults"]["sensor_timeout_cycles"]
    assert n == int(0.1 * rate) or sample_counter.check(
        {**cfg, "faults": {**cfg["faults"], "sensor_timeout_cycles": n + 1}}, "x", fs)


def _fs(sample):
    return codec.Encoder().sensor(codec.SensorSample(sample, 9.8, 9.8, 9.8, 0.0, 0.0))[1][1]


def _cmd(tick):
    return codec.Encoder().encode(codec.ValveCommandFrame(1.0, True, 1, 0.0, tick))[1]


def test_e2e_matches_samples_to_the_commands_computed_from_them():
    # plant sends sample n at 1000 n us; the loop gets it 50 us later, but polls only at
    # 1000 n + 300 us: the command of cycle n (tick n) leaves 20 us after that poll and is taken
    # in by the plant 700 us later. Sample 3 reaches the loop after its poll: cycle 4 answers.
    us = 1000
    plant_tx = [(n * 1000 * us, _fs(n)) for n in range(6)]
    loop_rx = [(n * 1000 * us + 50 * us + (400 * us if n == 3 else 0), _fs(n)) for n in range(6)]
    loop_tx = [(n * 1000 * us + 320 * us, _cmd(n % 256)) for n in range(-1, 7)]
    plant_rx = [(t + 700 * us, d) for t, d in loop_tx]
    e = looptiming.e2e(plant_tx, loop_rx, loop_tx, plant_rx)
    assert e["samples"] == 6 and e["unmatched"] == 0 and e["before_first_command"] == 0
    pp = e["plant_to_plant"]
    assert pp["p50"] == pytest.approx(1020.0)           # 320 + 700 us
    assert pp["max"] == pytest.approx(2020.0)           # sample 3: one cycle more
    assert e["sensor_to_loop"]["p50"] == pytest.approx(50.0)
    assert e["sample_to_sent"]["p50"] == pytest.approx(320.0)  # sample 3: 1320
    assert e["sample_to_sent"]["max"] == pytest.approx(1320.0)
    # the issue-18 targets from such a run (1 kHz, plant process, sample trigger)
    run = {"bus": "unixcan", "rate_hz": 1000.0, "trigger": "sample", "seconds": 60.0, "e2e": e,
           "missed": 0, "late_samples": 0, "lost_samples": 1}
    t = cli_perf.judge({"e2e": {"runs": [run]}})
    assert t["e2e_sent_p99"]["met"] is False and t["e2e_applied_p50"]["met"] is False
    assert t["samples_missed"]["met"] is False and "1 lost" in t["samples_missed"]["value"]
    fast = {k: ({**v, "p50": 300.0, "p99": 240.0} if isinstance(v, dict) else v)
            for k, v in e.items()}
    t = cli_perf.judge({"e2e": {"runs": [dict(run, e2e=fast, lost_samples=0),
                                         dict(run, trigger="clock")]}})
    assert t["e2e_sent_p99"]["met"] and t["e2e_applied_p50"]["met"]
    assert t["samples_missed"]["met"]


def test_e2e_does_not_match_a_sample_counter_past_half_its_wrap():
    # the plant samples for 2 s before the loop reads (its start); the loop's first frames then
    # carry counters that earlier samples also had: those are not their samples
    us, mod = 1000, codec.SAMPLE_MODULO
    plant_tx = [(n * 1000 * us, _fs(n % mod)) for n in range(2000 + 10)]
    loop_rx = [(n * 1000 * us + 50 * us, _fs(n % mod)) for n in range(2000, 2010)]
    loop_tx = [(n * 1000 * us + 320 * us, _cmd(n % 256)) for n in range(1999, 2010)]
    plant_rx = [(t + 70 * us, d) for t, d in loop_tx]
    e = looptiming.e2e(plant_tx, loop_rx, loop_tx, plant_rx)
    assert e["samples"] == 10 and e["unmatched"] == 2000
    assert e["plant_to_plant"]["max"] == pytest.approx(390.0)


def test_e2e_leaves_out_samples_read_before_the_loop_sent_anything():
    # the loop reads three samples as it starts, builds its run for 440 ms, then cycles: the
    # first command 440 ms on answers none of those three (it did: e2e max 0.44 s)
    us = 1000
    plant_tx = [(n * 1000 * us, _fs(n % 128)) for n in range(500)]
    loop_rx = [(t + 50 * us, d) for t, d in plant_tx[:3]] + \
        [(t + 50 * us, d) for t, d in plant_tx[440:]]
    loop_tx = [(n * 1000 * us + 320 * us, _cmd(n % 256)) for n in range(440, 500)]
    plant_rx = [(t + 70 * us, d) for t, d in loop_tx]
    e = looptiming.e2e(plant_tx, loop_rx, loop_tx, plant_rx)
    # ... nor sample 440's, read 270 us before the first command
    assert e["before_first_command"] == 4
    assert e["samples"] == 59 and e["unmatched"] == 500 - 59 - 4
    assert e["plant_to_plant"]["max"] == pytest.approx(390.0)
    assert e["sample_to_sent"]["max"] == pytest.approx(320.0)


def test_compare_ratios_and_judge():
    ours = {"lateness": {"p50": 30.0, "p99": 300.0, "max": 900.0}, "miss_rate": 0.02}
    floor = {"p50": 60.0, "p99": 150.0, "max": 950.0, "miss_rate": 0.01}
    v = looptiming.compare(ours, {"cyclictest": floor, "python_sleep": None})
    assert set(v) == {"cyclictest"}
    assert v["cyclictest"]["p50_ratio"] == pytest.approx(0.5)
    assert v["cyclictest"]["p99_ratio"] == pytest.approx(2.0)
    assert v["cyclictest"]["miss_rate_minus_floor_pp"] == pytest.approx(1.0)
    run = {"bus": "unixcan", "rate_hz": 1000.0, "vs_floor": v}
    bad = looptiming.compare({"lateness": {"p50": 300.0, "p99": 300.0, "max": 900.0},
                              "miss_rate": 0.3}, {"cyclictest": floor})
    other = {"bus": "virtual", "rate_hz": 5000.0, "vs_floor": bad}
    # an unmarked (older) result: judged on its first run, the others listed with their verdict
    t = cli_perf.judge({"loop": {"runs": [run, other]}})
    assert t["loop_p50"]["met"] is True and "virtual 5000 Hz" in t["loop_p50"]["value"]
    assert "miss" in t["loop_p50"]["value"]
    assert t["loop_p99"]["met"] is False and t["loop_miss"]["met"] is False
    # marked runs: every judged rate must hold; an unjudged bad run does not fail the target,
    # a judged one does, and a starved judged run never counts as met
    good5k = dict(run, rate_hz=5000.0, judged=True)
    t = cli_perf.judge({"loop": {"runs": [dict(run, judged=True), good5k,
                                          dict(other, judged=False)]}})
    assert t["loop_p50"]["met"] is True and "others: " in t["loop_p50"]["value"]
    t = cli_perf.judge({"loop": {"runs": [dict(run, judged=True), dict(other, judged=True)]}})
    assert t["loop_p50"]["met"] is False and "virtual 5000 Hz spin 0, miss" in t["loop_p50"]["value"]
    t = cli_perf.judge({"loop": {"runs": [dict(run, judged=True, plant_starved=True)]}})
    assert t["loop_p50"]["met"] is False and "starved" in t["loop_p50"]["value"]
    assert t["compute_p99"]["met"] is None


# ---------------------------------------------------------------- compute, log, offline, bus

def test_compute_stages_of_one_law():
    r = compute.run(duration=0.5, laws=("pid-mq",), paced=False)
    st = r["stacks"]["pid-mq/semi-active"]
    n = r["ticks_per_drop"]
    for k in ("decode", "stack", "step", "encode_send", "log_enqueue", "cycle"):
        assert st[k]["n"] == n and st[k]["p50"] > 0.0
    # the stack's tick is a part of the pipeline's step
    assert st["stack"]["p50"] < st["step"]["p50"]
    assert r["cycle_p99_worst_us"] == st["cycle"]["p99"]


@pytest.mark.realtime
def test_compute_paced_on_the_loops_own_pacing_replays_every_tick():
    # paced: each replay runs on bench.run.realtime_loop (sleep share, drain, spin); every tick of
    # the drop is replayed once, and the back-to-back reference is there for each one
    r = compute.run(duration=0.3, laws=("passive",), paced=True)
    st = r["stacks"]["passive/semi-active"]
    n = r["ticks_per_drop"]
    assert st["cycle"]["n"] == n and st["cycle_hot"]["n"] == n and st["decode"]["n"] == n


def test_log_throughput_writes_every_record():
    t = logbench.throughput(cycles=300)
    assert t["records"] == 4 * 300 and t["dropped"] == 0 and t["error"] is None
    assert t["bytes_per_cycle"] > 100


def test_bus_budget_from_the_dbc():
    b = busbudget.run(1000.0, 500_000.0)
    assert b["bits_per_cycle"] == 135 * b["frames_per_cycle"]
    assert b["warning"]   # 85 % at 500 kbit/s
    assert busbudget.achieved(b, None) is None
    a = busbudget.achieved(b, {"rate_hz": 1000.0, "achieved_hz": 500.0})
    assert a["share_of_bus_limit"] == pytest.approx(500.0 / b["max_rate_hz"])


def test_interpolated_rk23_time():
    ladder = [(1e-4, 0.1), (1e-6, 0.4)]
    assert offline._interp_time(ladder, 1e-5) == pytest.approx(0.2)
    assert offline._interp_time(ladder, 1e-8) is None


def test_integrator_speed_tiny():
    r = offline.integrator_speed(duration=0.4, substeps=(2,), rtols=(1e-4, 1e-7), repeat=1)
    (rk4,) = r["rk4"]
    assert rk4["rel_error"] < r["rk23"][0]["rel_error"]   # RK4 x2 beats RK23 at rtol 1e-4
    assert [x["rtol"] for x in r["rk23"]] == [1e-4, 1e-7]


def test_sweep_drop_gain_changes_the_peak():
    from controller.registry import default_config
    kp = default_config()["pid-mq"]["kp"]
    a, b = offline.sweep_drop(kp), offline.sweep_drop(0.25 * kp)
    assert np.isfinite(a) and np.isfinite(b) and a != b


def test_batch_on_a_pool_of_two():
    b = offline.batch(n_drops=2, workers=2, serial_drops=1, substeps=2)
    assert b["drops"] == 2 and b["all_finite"] and b["drops_per_s"] > 0
    # 2 substeps per tick against the node's 10: the metric moves by far less than 1 %
    assert b["first_peak_rel_dev_vs_10_substeps"] < 0.01


def test_load_merges_saved_sections(tmp_path, capsys):
    a = tmp_path / "a.json"
    b = tmp_path / "b.json"
    assert cli_perf.main(["--only", "bus", "--json", "--seconds", "0.5", "--priority", "0"]) == 0
    a.write_text(capsys.readouterr().out)
    doc = {"machine": json.loads(a.read_text())["machine"], "command": "x",
           "log": {"throughput": logbench.throughput(cycles=50),
                   "stall": {"rate_hz": 1000.0, "p99_ratio": 3.0, "dropped": 0,
                             "enqueue_us": {"p50": 1.0, "p99": 2.0, "max": 5.0},
                             "lateness_without_writer_us": {"p50": 1, "p99": 2, "max": 3},
                             "lateness_with_writer_us": {"p50": 1, "p99": 6, "max": 9},
                             "missed_without": 0, "missed_with": 0}}}
    b.write_text(json.dumps(doc))
    assert cli_perf.main(["--load", str(a), str(b), "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert "bus" in res and "log" in res
    assert res["targets"]["log_stall"]["met"] is True       # 4 us more at p99: no stall
    doc["log"]["stall"]["missed_with"] = 2                   # a deadline lost with the writer
    b.write_text(json.dumps(doc))
    assert cli_perf.main(["--load", str(b), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["targets"]["log_stall"]["met"] is False


def test_load_bad_file_is_one_line(tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    paths = [str(bad), str(tmp_path / "missing.json")]
    # JSON that looks like an output but is not a complete one (hand-edited, cut)
    for i, doc in enumerate(({"machine": {}}, {"machine": "x"},
                             {"machine": {"date_utc": "d", "nproc": 2, "cpu": "c",
                                          "kernel": "k", "python": "p", "loadavg": [0, 0, 0]},
                              "loop": 5})):
        paths.append(str(tmp_path / f"part{i}.json"))
        Path(paths[-1]).write_text(json.dumps(doc))
    for path in paths:
        assert cli_perf.main(["--load", path]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and path in err


def test_a_run_that_cannot_start_is_one_line(monkeypatch, capsys):
    from bench.run import RunError

    def broken(*a, **k):
        raise RunError("bus unixcan:x not available: no such channel")
    monkeypatch.setattr(looptiming, "loop_run", broken)
    assert cli_perf.main(["--only", "e2e", "--priority", "0"]) == 1
    err = capsys.readouterr().err.strip()
    assert err.splitlines() == ["bench-perf: error: RunError: bus unixcan:x not available: "
                                "no such channel"]
