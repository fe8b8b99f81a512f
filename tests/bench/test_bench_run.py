"""bench-run end to end: lockstep equals bench-sim, real time and lockstep within 0.5 %, a
drifting plant clock followed, replay bit for bit, cut logs, the MCAP file as the mcap library
reads it, faults and signals, CLI errors."""
import json
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from bench import cli_replay, cli_report, cli_run, cli_sim
from bench.config import validate
from bench.mcap_read import read_log
from bench.replay import load_run, replay
from bench.run import DropRun
from sim_plant.rig import load_rig

LSB_ACC = 0.06  # SENSOR_ACC resolution (drivers/dropbench.dbc)
TUNED = Path(__file__).resolve().parents[2] / "controller" / "tuned"


def _json_out(capsys, fn, argv):
    rc = fn(argv)
    out, err = capsys.readouterr()
    return rc, (json.loads(out) if out.strip().startswith("{") else out), err


def _cfg(tmp_path, text, controller=None):
    """A bench config; `controller`: a controller config file as its controller: section."""
    if controller is not None:
        text += "controller:\n" + textwrap.indent(Path(controller).read_text(), "  ")
    p = tmp_path / "cfg.yaml"
    p.write_text(text)
    return str(p)


@pytest.fixture(scope="module")
def lockstep_run(tmp_path_factory):
    d = tmp_path_factory.mktemp("lock")
    rc = cli_run.main(["--drop", "0.4", "--lockstep", "--controller", "pid-mq",
                       "--out", str(d / "run"), "--json"])
    assert rc == 0
    return d / "run", json.loads((d / "run" / "summary.json").read_text())


# The default smc (gains tuned for the envelope's worst case on the active actuator) turns the
# frames' quantisation into ~0.2 m/s^2 of first peak here (4 LSB): the twin is shown with its
# gains tuned for the valve, the other laws with their defaults.
_SEMI_CONFIG = {"smc": TUNED / "smc-semi-active.yaml"}


@pytest.mark.parametrize("controller", ["passive", "pid-ms", "pid-mq", "smc"])
def test_lockstep_equals_bench_sim_within_quantisation(tmp_path, capsys, controller):
    # perfect sensors on both sides, no transport delay (bench-sim has none): what remains is
    # the frames' quantisation
    law_cfg = _SEMI_CONFIG.get(controller)
    cfg = _cfg(tmp_path, "plant:\n  perfect_sensors: true\n  command_delay_s: 0.0\n", law_cfg)
    rc, run, _ = _json_out(capsys, cli_run.main, ["--drop", "0.4", "--lockstep", "--controller",
                                                  controller, "--config", cfg, "--out",
                                                  str(tmp_path / "r"), "--json"])
    assert rc == 0 and run["outcome"] == "ok"
    rc, sim, _ = _json_out(capsys, cli_sim.main, ["--drop", "0.4", "--controller", controller,
                                                  "--actuator", "semi-active", "--integrator",
                                                  "rk4", "--rate", "1000", "--perfect-sensors",
                                                  "--json"]
                           + (["--config", str(law_cfg)] if law_cfg else []))
    assert rc == 0
    assert abs(run["first_peak_mq_mps2"] - sim["first_peak_mq_mps2"]) <= LSB_ACC
    # the plant behind the frames went through the same trajectory (the law saw quantised
    # frames, bench-sim the exact readings: the closed loops differ by that much)
    assert run["truth"]["first_peak_mq_mps2"] == pytest.approx(sim["first_peak_mq_mps2"],
                                                               abs=LSB_ACC)
    assert run["impact_time_s"] == pytest.approx(sim["impact_time_s"], abs=1e-4)
    assert run["max_stroke_m"] == pytest.approx(sim["max_stroke_m"], abs=5e-4)
    # one name, one force: the damper's peak from the transducer's frames and from bench-sim's
    # trace; the suspension force (and its double bump) is not in the frames
    assert run["peak_damper_force_N"] == pytest.approx(sim["peak_damper_force_N"], rel=0.01)
    assert run["peak_suspension_force_N"] is None and run["double_bump_s"] is None
    assert sim["peak_suspension_force_N"] > 1.05 * sim["peak_damper_force_N"]  # + the spring


def test_lockstep_active_actuator_close_to_bench_sim(tmp_path, capsys):
    # The ideal active actuator (simulation only, force in VALVE_CMD mode 2). The laws on it
    # lean on the estimator's biases, which bench-run tares on quantised frames and bench-sim on
    # its own synthetic rest samples: ~1 % apart, not one LSB (see README). smc with its gains
    # tuned at this drop: the default's, tuned for the envelope's worst case, end their window
    # with a force step that sets the first peak here, a tick earlier or later with the tare.
    law_cfg = TUNED / "smc-active-0.4m.yaml"
    cfg = _cfg(tmp_path, "plant:\n  perfect_sensors: true\n  command_delay_s: 0.0\n", law_cfg)
    rc, run, _ = _json_out(capsys, cli_run.main, ["--drop", "0.4", "--lockstep", "--controller",
                                                  "smc", "--actuator", "active", "--config",
                                                  cfg, "--out", str(tmp_path / "a"), "--json"])
    assert rc == 0 and run["outcome"] == "ok"
    rc, sim, _ = _json_out(capsys, cli_sim.main, ["--drop", "0.4", "--controller", "smc",
                                                  "--actuator", "active", "--integrator", "rk4",
                                                  "--perfect-sensors", "--config", str(law_cfg),
                                                  "--json"])
    assert run["first_peak_mq_mps2"] == pytest.approx(sim["first_peak_mq_mps2"], rel=0.015)
    # and the active law did act: far below the passive first peak (~66 m/s^2)
    assert run["first_peak_mq_mps2"] < 40.0


def test_lockstep_default_rig_summary_and_loop(lockstep_run, capsys):
    _, s = lockstep_run
    rc, sim, _ = _json_out(capsys, cli_sim.main, ["--drop", "0.4", "--controller", "pid-mq",
                                                  "--actuator", "semi-active",
                                                  "--integrator", "rk4", "--json"])
    # noisy sensors (the default rig): same noise sequence from release on as bench-sim, but
    # bench-sim's metric is on the true acceleration, ours on the noisy frames: one LSB plus the
    # accelerometer noise (sigma 0.067 m/s^2 at 1 kHz) apart at most
    from sim_plant.rig import load_rig
    sp = load_rig().sensors
    sigma = sp.accelerometer.noise_density * (sp.sample_rate_hz / 2) ** 0.5
    assert abs(s["first_peak_mq_mps2"] - sim["first_peak_mq_mps2"]) <= LSB_ACC + 2 * sigma
    assert abs(s["truth"]["first_peak_mq_mps2"] - sim["first_peak_mq_mps2"]) <= LSB_ACC
    # the plant's own truth has the forces bench-sim reports (the suspension's was not traced)
    for k in ("peak_suspension_force_N", "peak_damper_force_N"):
        assert s["truth"][k] == pytest.approx(sim[k], rel=0.005), k
    assert s["truth"]["double_bump_s"] == pytest.approx(sim["double_bump_s"], abs=1e-3)
    assert s["impact_speed_mps"] == pytest.approx(s["free_fall_speed_mps"], rel=0.01)
    assert s["max_stroke_m"] < 0.3 and s["faults"] == []
    lp = s["loop"]
    for k in ("rate_hz", "cycles", "missed", "lateness_p50_us", "lateness_p99_us",
              "lateness_max_us", "compute_p50_us", "compute_p99_us"):
        assert k in lp
    assert lp["rate_hz"] == 1000.0 and lp["missed"] == 0 and lp["cycles"] > 1500


def test_lockstep_text_output_claims_no_wall_clock_timing(tmp_path, capsys):
    rc = cli_run.main(["--drop", "0.4", "--lockstep", "--out", str(tmp_path / "r")])
    out = capsys.readouterr().out
    assert rc == 0
    loop = next(x for x in out.splitlines() if x.startswith("loop "))
    assert "simulated time" in loop and "lateness" not in loop and "compute" not in loop
    assert "log " in out and "0 dropped" in out  # the lines after it still come


@pytest.mark.parametrize("h", [0.4, 0.76])
def test_impact_from_the_frames_matches_the_plants_truth(tmp_path, capsys, h):
    # the contact between two samples, read back along the tyre force's ramp (a threshold
    # crossing read it up to a sample early: 0.4-0.5 ms, and the speed 0.3-0.5 % low)
    cfg = _cfg(tmp_path, "plant:\n  perfect_sensors: true\n")
    rc, s, _ = _json_out(capsys, cli_run.main, ["--drop", str(h), "--lockstep", "--config", cfg,
                                                "--out", str(tmp_path / "r"), "--json"])
    assert rc == 0
    assert s["impact_time_s"] == pytest.approx(s["truth"]["impact_time_s"], abs=1e-4)
    assert s["impact_speed_mps"] == pytest.approx(s["truth"]["impact_speed_mps"], rel=2e-3)


def test_mcap_reads_back_with_summary_and_metadata(lockstep_run):
    d, s = lockstep_run
    with open(d / "log.mcap", "rb") as f:
        r = make_reader(f)
        summ = r.get_summary()
        assert summ is not None and summ.statistics.message_count == s["log_records"]
        topics = {c.topic for c in summ.channels.values()}
        assert {"/can/rx", "/can/tx", "/sensors", "/controller", "/estimator", "/timing",
                "/state", "/events"} <= topics
        est = [json.loads(m[2].data) for m in r.iter_messages(topics=["/estimator"])]
        # the estimated mns speed just before impact is the free-fall speed
        pre = [e for e in est if e["t"] < s["impact_time_s"] - 0.005]
        assert pre[-1]["x6"] == pytest.approx(-s["free_fall_speed_mps"], rel=0.05)
        meta = {m.name: m.metadata for m in r.iter_metadata()}
        assert {"dropbench", "run", "config", "rig", "calibration"} <= set(meta)
        assert json.loads(meta["config"]["json"])["loop"]["rate_hz"] == 1000.0
        assert "mq" in meta["rig"]["yaml"]
        states = [json.loads(m[2].data)["to"] for m in r.iter_messages(topics=["/state"])]
    assert states == ["PREFLIGHT", "ARMED", "RELEASED", "IMPACT/CONTROL", "SETTLED", "DONE"]
    assert (d / "plot.png").stat().st_size > 10_000


def test_replay_is_bit_for_bit_and_counterfactual_differs(lockstep_run, capsys):
    d, _ = lockstep_run
    rc, out, _ = _json_out(capsys, cli_replay.main, [str(d / "log.mcap"), "--json"])
    assert rc == 0 and out["bit_exact"] and out["mismatches"] == 0
    assert out["compared"] > 1400 and out["frames_compared"] > 1000
    rc, cf, _ = _json_out(capsys, cli_replay.main, [str(d / "log.mcap"), "--controller",
                                                    "passive", "--json"])
    assert rc == 0 and cf["bit_exact"] is None and not cf["same_controller"]
    lr = load_run(str(d / "log.mcap"))
    mine = [c.current_mA for _, _, c, _ in replay(lr).steps]
    other = [c.current_mA for _, _, c, _ in replay(lr, "passive").steps]
    assert len(mine) == len(other) and mine != other


def test_replay_detects_a_changed_controller_config(lockstep_run, tmp_path):
    d, _ = lockstep_run
    lr = load_run(str(d / "log.mcap"))
    lr.controller_config["pid-mq"]["kp"] *= 0.5  # not the logged gains
    res = replay(lr)
    assert res.mismatches > 0 and res.first_mismatch["cycle"] >= 0


def test_cut_log_replays_up_to_its_last_complete_record(lockstep_run, tmp_path, capsys):
    d, _ = lockstep_run
    data = (d / "log.mcap").read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.6)])
    rc, out, _ = _json_out(capsys, cli_replay.main, [str(cut), "--json"])
    assert rc == 0 and out["truncated"] and out["bit_exact"]
    assert 0.3 < out["last_t_s"] < 1.4
    assert out["first_peak_mq_mps2"] is not None  # the impact is in the first 60 %


def test_report_table_and_plot(lockstep_run, tmp_path, capsys):
    d, s = lockstep_run
    png = tmp_path / "rep.png"
    rc, out, _ = _json_out(capsys, cli_report.main, [str(d / "log.mcap"), str(d / "log.mcap"),
                                                     "--out", str(png), "--json"])
    assert rc == 0 and png.stat().st_size > 10_000
    assert out["runs"][0]["first_peak_mq_mps2"] == pytest.approx(s["first_peak_mq_mps2"])
    assert out["runs"][1]["reduction_vs_first_pct"] == 0.0
    assert out["runs"][0]["lockstep"] is True  # as bench-run --json has it, not the metadata's str
    assert out["runs"][0]["ended"] is True and out["runs"][0]["truncated"] is False


def test_report_and_replay_take_a_run_folder_and_report_the_outcome(lockstep_run, tmp_path,
                                                                    capsys):
    d, _ = lockstep_run
    rc, out, _ = _json_out(capsys, cli_report.main, [str(d), "--out", str(tmp_path / "a.png"),
                                                     "--json"])
    assert rc == 0 and out["runs"][0]["log"] == str(d / "log.mcap")
    assert out["runs"][0]["outcome"] == "ok" and out["runs"][0]["faults"] == []
    rc, rep, _ = _json_out(capsys, cli_replay.main, [str(d), "--json"])
    assert rc == 0 and rep["bit_exact"]
    (tmp_path / "empty").mkdir()
    for fn in (cli_report.main, cli_replay.main):
        assert fn([str(tmp_path / "empty")]) == 2
        err = capsys.readouterr().err
        assert "empty: a folder without log.mcap" in err and err.count("\n") == 1
    # a faulted run is not shown as an ok one; one channel silent is one fault (the other
    # channel's frames, going on past half the sample counter's range, are not replays)
    cfg = _cfg(tmp_path, "faults: {sensor_timeout_cycles: 3, inject: [sensor-silent:acc@t=0.3]}\n")
    assert cli_run.main(["--drop", "0.4", "--lockstep", "--config", cfg,
                         "--out", str(tmp_path / "f"), "--json"]) == 1
    capsys.readouterr()
    rc, out, _ = _json_out(capsys, cli_report.main, [str(d), str(tmp_path / "f"), "--out",
                                                     str(tmp_path / "c.png"), "--json"])
    assert rc == 0 and [r["outcome"] for r in out["runs"]] == ["ok", "fault"]  # as bench-run's
    f = out["runs"][1]["faults"]
    assert [(x["code"], x["channel"]) for x in f] == [("SENSOR_SILENT", "SENSOR_ACC")]
    assert f[0]["message"].startswith("FAULT SENSOR_SILENT [SENSOR_ACC]") and out["runs"][1]["ended"]
    assert cli_report.main([str(tmp_path / "f"), "--out", str(tmp_path / "b.png")]) == 0
    row = capsys.readouterr().out.splitlines()[1]
    assert row.split()[2:4] == ["SENSOR_SILENT", "[SENSOR_ACC]"]


def test_report_of_a_cut_log_says_the_run_did_not_end(lockstep_run, tmp_path, capsys):
    # a log cut short: a first peak only when its window (one upper period from the impact) is
    # in the log, else n/a, not the maximum so far (9.85 m/s^2 for a drop stopped at impact)
    d, s = lockstep_run
    data = (d / "log.mcap").read_bytes()
    window = (s["impact_time_s"], s["impact_time_s"] + 1.0 / load_rig(None).f_q)
    cut = tmp_path / "cut.mcap"
    seen = {}
    for share in np.arange(0.15, 0.8, 0.01):
        cut.write_bytes(data[: int(len(data) * share)])
        rc, rep, _ = _json_out(capsys, cli_replay.main, [str(cut), "--json"])
        last_t = rep["last_t_s"]
        assert rep["ended"] is False
        inside = window[0] + 5e-3 < last_t < window[1] - 5e-3
        if not (inside or last_t > window[1] + 5e-3) or (inside in seen):
            continue
        rc, out, _ = _json_out(capsys, cli_report.main, [str(cut), "--json"])
        r = out["runs"][0]
        assert rc == 0 and r["truncated"] and r["ended"] is False
        assert r["impact_time_s"] == pytest.approx(s["impact_time_s"])
        seen[inside] = r["first_peak_mq_mps2"]
    assert seen[True] is None
    assert seen[False] == pytest.approx(s["first_peak_mq_mps2"])
    assert cli_report.main([str(cut)]) == 0
    assert capsys.readouterr().out.splitlines()[1].split()[2:4] == ["not", "ended"]
    cli_replay.main([str(cut)])
    assert "(the run did not end)" in capsys.readouterr().out
    rc, rep, _ = _json_out(capsys, cli_replay.main, [str(d / "log.mcap"), "--json"])
    assert rep["ended"] is True


def test_baseline_reduction(lockstep_run, tmp_path, capsys):
    d, s = lockstep_run
    rc, out, _ = _json_out(capsys, cli_run.main, ["--drop", "0.4", "--lockstep", "--out",
                                                  str(tmp_path / "p"), "--baseline",
                                                  str(d / "log.mcap"), "--json"])
    assert rc == 0
    want = 100 * (1 - out["first_peak_mq_mps2"] / s["first_peak_mq_mps2"])
    assert out["reduction_vs_baseline_pct"] == pytest.approx(want)
    rc = cli_run.main(["--drop", "0.5", "--lockstep", "--baseline", str(d / "log.mcap")])
    err = capsys.readouterr().err
    assert rc == 2 and "a 0.4 m drop, this one is 0.5 m" in err


def _disturbed(loop: dict) -> str:
    """Why a real-time run did not get real time from the host ('' if it did)."""
    why = []
    if loop["missed"] > 5:
        why.append(f"{loop['missed']} missed loop deadlines")
    if loop.get("rx_max_gap_ms", 0) > 5:
        why.append(f"a {loop['rx_max_gap_ms']:.0f} ms gap in the plant's samples")
    if loop.get("plant_overruns"):
        why.append(f"{loop['plant_overruns']} plant overruns")
    return ", ".join(why)


@pytest.mark.realtime
@pytest.mark.parametrize("controller", ["passive", "pid-ms", "pid-mq", "smc"])
def test_real_time_and_lockstep_agree_within_half_a_percent(tmp_path, capsys, controller):
    # The same drop in real time (plant process, sample-locked loop, the command applied at its
    # arrival) and in lockstep (the transport modelled by plant.command_delay_s); perfect
    # sensors, so what remains is the timing. Accuracy, not fault detection, is under test
    # (relaxed fault thresholds). A run outside 0.5 % that the host visibly starved (missed
    # deadlines, plant stalls: other jobs on 2 cores) is tried again, and skipped with the
    # figures after 3 tries; outside 0.5 % on a run that got real time is a failure.
    cfg = _cfg(tmp_path, "plant:\n  perfect_sensors: true\n  command_delay_s: 0.0002\n"
                         "faults:\n  overrun_budget: 1000\n  sensor_timeout_cycles: 50\n")
    rc, lock, _ = _json_out(capsys, cli_run.main, ["--drop", "0.4", "--lockstep", "--controller",
                                                   controller, "--config", cfg, "--out",
                                                   str(tmp_path / "ls"), "--json"])
    assert rc == 0 and lock["outcome"] == "ok"
    want = lock["first_peak_mq_mps2"]
    tries = []
    for attempt in range(3):
        out = tmp_path / f"rt{attempt}"
        rc, run, err = _json_out(capsys, cli_run.main, ["--drop", "0.4", "--controller",
                                                        controller, "--config", cfg,
                                                        "--out", str(out), "--json"])
        assert rc in (0, 1), err
        assert not run["lockstep"] and run["loop"]["trigger"] == "sample"
        why = _disturbed(run["loop"])
        peak = run["first_peak_mq_mps2"]
        ok = rc == 0 and peak is not None and abs(peak / want - 1) <= 0.005
        tries.append(f"{peak} ({why or 'undisturbed'}, {run['outcome']})")
        if ok:
            break
        assert why, f"undisturbed real-time run outside 0.5 % of lockstep {want:.3f}: {tries}"
    else:
        pytest.skip(f"host too busy for a real-time run: lockstep {want:.3f}, runs {tries}")
    assert run["outcome"] == "ok"
    # the plant's own truth agrees too
    assert run["truth"]["first_peak_mq_mps2"] == pytest.approx(
        lock["truth"]["first_peak_mq_mps2"], rel=0.005)
    if controller == "pid-mq":
        # and the real-time log replays bit for bit (the law is driven by the sample counter)
        rc, rp, _ = _json_out(capsys, cli_replay.main, [str(out / "log.mcap"), "--json"])
        assert rc == 0 and rp["bit_exact"]
    print(f"{controller}: real time {peak:.3f} vs lockstep {want:.3f}; loop {run['loop']}")


@pytest.mark.realtime
def test_a_silent_sensor_in_real_time_is_not_reported_as_a_late_host(tmp_path, capsys):
    # sample-locked, the accelerometer frames stop at 0.3 s: every cycle after the fault waits
    # for the watchdog (half a period late), which is the fault's, not the host's: counted
    # apart, and the lateness is of the cycles up to the fault
    cfg = _cfg(tmp_path, 'faults:\n  inject: ["sensor-silent:acc@t=0.3"]\n')
    rc, run, err = _json_out(capsys, cli_run.main, ["--drop", "0.4", "--config", cfg, "--out",
                                                    str(tmp_path / "r"), "--json"])
    assert rc == 1 and run["faults"][0]["code"] == "SENSOR_SILENT", err
    lp = run["loop"]
    assert lp["trigger"] == "sample"
    assert lp["late_samples_after_fault"] > 1000  # ~1.2 s of the 1.5 s log after the fault
    assert lp["late_samples"] < 100  # before it: the 10 silent cycles and what the host added
    assert lp["lateness_p50_us"] < 500.0  # (over the whole run: the watchdog's >= 500 us)
    # the overruns (a cycle ended past the next deadline) too: ~1000 over the whole run
    assert lp["overruns"] < 200 and lp["overruns_after_fault"] > 500
    assert lp["missed_after_fault"] >= 0
    assert lp["rx_max_gap_ms"] < 10.0  # (the 10 ms silence up to the timeout is the fault's)


@pytest.mark.realtime
def test_real_time_loop_follows_a_drifting_plant_clock(tmp_path, capsys):
    # the simulated rig samples 200 ppm slow: the loop measures it and misses no sample (three
    # runs, those the host left its deadlines judged: skipped with the figures if fewer than 2)
    # 5 s after release: the estimate (a 2 s window) is of the rig at rest, not of the change
    # in the plant's own send latency at the release (tens of us: tens of ppm in a 1.7 s run)
    cfg = _cfg(tmp_path, "plant:\n  clock_ppm: 200.0\nloop:\n  duration_s: 5.0\n"
                         "faults:\n  overrun_budget: 1000\n  sensor_timeout_cycles: 50\n")
    tries, good = [], []
    for attempt in range(3):
        rc, run, err = _json_out(capsys, cli_run.main, ["--drop", "0.4", "--config", cfg,
                                                        "--out", str(tmp_path / f"d{attempt}"),
                                                        "--json"])
        assert rc in (0, 1), err
        lp = run["loop"]
        assert lp["trigger"] == "sample"
        tries.append({k: lp[k] for k in ("rig_drift_ppm", "late_samples", "lost_samples",
                                         "missed")} | {"host": _disturbed(lp) or "undisturbed"})
        if not (_disturbed(lp) or lp["missed"]):  # a deadline the host took: not judged
            good.append(lp)
    if len(good) < 2:
        pytest.skip(f"host too busy: {tries}")
    # the median of the runs the host left alone: one stall of either process shifts the
    # arrivals the estimate is fitted to (221.8 ppm in a CI run with 2 late samples; 198-205
    # in the others of the day)
    assert np.median([lp["rig_drift_ppm"] for lp in good]) == pytest.approx(200.0, abs=20.0), \
        tries
    # not one sample missed; late ones (the watchdog's, half a period) only as a loaded host
    # makes them: a phase that did not follow would be late on every sample after 2.5 s (200
    # ppm of 1 ms per sample: half a period)
    for lp in good:
        assert lp["lost_samples"] == 0 and lp["late_samples"] <= 0.005 * lp["cycles"], tries


@pytest.mark.parametrize("text,lockstep,want", [
    ("", False, 30),                                      # log.priority, under the plant's 40
    ("log:\n  priority: 12\n", False, 12),
    ("log:\n  priority: 45\n", False, 39),                # never over the plant process
    ("realtime:\n  priority: 20\n", False, 19),           # nor the loop
    ("plant:\n  priority: 0\n", False, 0),                # a normal plant: a normal writer
    ("plant:\n  process: false\n  priority: 0\n", False, 30),  # (no plant process)
    ("realtime:\n  priority: 0\n", False, 0),             # no real-time loop: no FIFO writer
    ("", True, 0),                                        # lockstep: simulated time
])
def test_the_log_writer_runs_at_log_priority_with_a_real_time_loop(tmp_path, text, lockstep,
                                                                   want):
    from drivers.calibration import load_calibration
    cfg = validate(__import__("yaml").safe_load(text) if text else {})
    cfg["_source"] = "test"
    r = DropRun(cfg, 0.4, "passive", "semi-active", tmp_path / "r", lockstep=lockstep)
    r._open_log(load_calibration(cfg["calibration"]))
    try:
        assert r.log.thread_priority == want
    finally:
        r.log.close()


# --- faults ----------------------------------------------------------------------------------

def _drop_run(tmp_path, setup=None, text="", **kw):
    cfg = validate(__import__("yaml").safe_load(text) if text else {})
    cfg["_source"] = "test"
    return DropRun(cfg, 0.4, kw.pop("controller", "pid-mq"), "semi-active", tmp_path / "f",
                   lockstep=True, plant_setup=setup, **kw)


def _valve_frames(path):
    from drivers import codec
    out = []
    for rec in read_log(str(path)).topic("/can/tx"):
        for f in rec["frames"]:
            if f["id"] == codec.ID_VALVE_CMD:
                out.append((rec["cycle"], codec.decode(f["id"], bytes.fromhex(f["data"]))))
    return out


def test_sensor_silent_mid_drop_fails_safe_within_3_cycles(tmp_path):
    from drivers import codec

    def setup(node):
        def silence(msg, n):
            if msg.arbitration_id == codec.ID_SENSOR_ACC and n.plant.t > 0.30:
                return None
            return msg
        node.tx_hooks.append(silence)

    run = _drop_run(tmp_path, setup)
    res = run.execute()
    f = res.faults[0]
    assert f["code"] == "SENSOR_SILENT" and f["channel"] == "SENSOR_ACC"
    assert 0.30 < f["t"] < 0.32 and "\n" not in f["message"]
    frames = _valve_frames(res.log_path)
    after = [v for c, v in frames if c >= f["cycle"]]
    # fail-safe from the detecting cycle on (budget: 3 cycles)
    assert after and all(not v.enable and v.mode == 0 for v in after[:3])
    assert all(not v.enable for v in after)
    assert any(v.enable for c, v in frames if c < f["cycle"])  # it was controlling before
    events = read_log(str(res.log_path)).topic("/events")
    assert any(e["kind"] == "fault" and e["code"] == "SENSOR_SILENT" for e in events)
    assert res.outcome == "fault"
    # the wait for a sample counts up to the fault, without the silence that raised it (its
    # 10-cycle timeout) or the one after it to the end of the 1.5 s log: both the fault's
    timeout_ms = 1e3 * run.cfg["faults"]["sensor_timeout_cycles"] / run.cfg["loop"]["rate_hz"]
    assert res.loop["rx_max_gap_ms"] < timeout_ms
    # the samples stop 10 ms after the impact: no first peak, and the metrics say what they are of
    assert res.metrics["first_peak_mq_mps2"] is None
    assert any(w.startswith("no first peak") and "stopped at its fault" in w
               and "max stroke and peak force are of the samples before" in w
               for w in res.warnings), res.warnings
    # as a baseline, the run is refused for what it is, not for a missing impact
    with pytest.raises(cli_run.UsageError, match="the run faulted \\(SENSOR_SILENT at t=\\+0.3"):
        cli_run._baseline_peak(str(res.log_path), 0.4)
    assert replay(load_run(str(res.log_path))).bit_exact  # a faulted log replays too


def test_a_baseline_that_faulted_before_its_first_peak_is_refused(tmp_path, capsys):
    # the valve fail-safe from 0.2 s: the passive run's first peak is the soft base damper's
    # (~46 m/s^2, not ~66): a law compared with it would read 27 % worse than it is
    run = _drop_run(tmp_path, text='faults: {inject: ["valve-fault@t=0.2"]}\n',
                    controller="passive")
    res = run.execute()
    # its own first peak is the fail-safe valve's (mq's accelerometer is sound)
    assert res.outcome == "fault" and res.metrics["first_peak_mq_mps2"] is not None
    with pytest.raises(cli_run.UsageError, match="the run faulted \\(VALVE_FAULT at t=\\+0.2"):
        cli_run._baseline_peak(str(res.log_path), 0.4)
    # bench-report compares with its first log as it is, and says what that one is
    capsys.readouterr()
    rc, rep, err = _json_out(capsys, cli_report.main, [str(res.log_path), str(res.log_path),
                                                       "--out", str(tmp_path / "r.png"),
                                                       "--json"])
    assert rc == 0 and len(rep["warnings"]) == 1 and "faulted (VALVE_FAULT" in rep["warnings"][0]
    assert "bench-report: warning:" in err


@pytest.mark.parametrize("channel, at, inside", [("acc_mq", 0.3, True), ("acc_mq", 0.6, False),
                                                 ("acc_ms", 0.3, False)])
def test_a_fault_inside_the_first_peaks_window_leaves_no_first_peak(tmp_path, channel, at,
                                                                    inside):
    # a NaN on mq's accelerometer at 0.3 s (14 ms after the impact): sent as 0 and flagged, the
    # loop faults and the window's maximum was 9.85 m/s^2 (free fall's g), reported as the first
    # peak with no warning; after the window (ends at 0.419 s) the peak is the law's, and so it
    # is when another channel faulted (mq's readings are readings: the fail-safe valve's peak)
    run = _drop_run(tmp_path, text=f'faults: {{inject: ["nan:{channel}@t={at}"]}}\n',
                    controller="smc")
    res = run.execute()
    assert res.faults[0]["code"] == "SENSOR_RANGE" and res.faults[0]["t"] == pytest.approx(at)
    peak = res.metrics["first_peak_mq_mps2"]
    truth = res.truth["truth_metrics"]["first_peak_mq_mps2"]
    logged = load_run(str(res.log_path)).metrics["first_peak_mq_mps2"]
    if inside:
        assert peak is None and logged is None  # bench-run's and the log's readers' alike
        assert any(w.startswith("no first peak: mq's accelerometer faulted (SENSOR_RANGE at "
                                "t=+0.300 s)") for w in res.warnings), res.warnings
    else:  # the plant's own truth: the frames' peak is the law's, to the sensor noise
        assert peak == logged == pytest.approx(truth, rel=0.01)
        assert not any(w.startswith("no first peak") for w in res.warnings), res.warnings


def test_preflight_refuses_a_valve_that_does_not_echo(tmp_path):
    def setup(node):
        orig = node.valve_status

        def dead():
            st = orig()
            st.current_mA = 0.0
            return st
        node.valve_status = dead

    res = _drop_run(tmp_path, setup).execute()
    assert [f["code"] for f in res.faults][:1] == ["VALVE_ECHO"]
    assert res.faults[0]["before_release"]
    states = [s["to"] for s in read_log(str(res.log_path)).topic("/state")]
    assert "RELEASED" not in states and states[-1] == "DONE"


def test_interrupt_mid_drop_fails_safe_and_closes_the_log(tmp_path):
    box = {}

    def setup(node):
        def tick(n):
            if n.plant.t > 0.29 and "run" in box:
                box["run"].interrupt("SIGINT")
        node.tick_hooks.append(tick)

    run = _drop_run(tmp_path, setup)
    box["run"] = run
    res = run.execute()
    assert res.interrupted == "SIGINT" and res.faults[0]["code"] == "ABORT"
    frames = _valve_frames(res.log_path)
    assert not frames[-1][1].enable
    log = read_log(str(res.log_path))
    assert log.has_summary and not log.truncated


def test_kill_9_leaves_a_log_that_replays(tmp_path, capsys):
    cfg = _cfg(tmp_path, "loop:\n  duration_s: 20\n")
    out = tmp_path / "k9"
    p = subprocess.Popen([sys.executable, "-m", "bench.cli_run", "--drop", "0.4", "--lockstep",
                          "--config", cfg, "--out", str(out), "--json"],
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        # chunks reach the disk while the run goes on: wait until well after the impact
        for _ in range(600):
            if (out / "log.mcap").exists() and (out / "log.mcap").stat().st_size > 1_500_000:
                break
            time.sleep(0.05)
        p.kill()
        p.wait(timeout=10)
    finally:
        if p.poll() is None:
            p.kill()
    rc, rp, err = _json_out(capsys, cli_replay.main, [str(out / "log.mcap"), "--json"])
    assert rc == 0, err
    assert rp["truncated"] and rp["bit_exact"] and rp["last_t_s"] > 0.4
    assert rp["first_peak_mq_mps2"] is not None


def test_sigterm_to_the_process_closes_the_log(tmp_path):
    cfg = _cfg(tmp_path, "loop:\n  duration_s: 20\n")
    out = tmp_path / "sig"
    p = subprocess.Popen([sys.executable, "-m", "bench.cli_run", "--drop", "0.4", "--lockstep",
                          "--config", cfg, "--out", str(out), "--json"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        for _ in range(300):
            if (out / "log.mcap").exists() and (out / "log.mcap").stat().st_size > 50_000:
                break
            time.sleep(0.05)
        p.send_signal(signal.SIGTERM)
        o, e = p.communicate(timeout=30)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 128 + signal.SIGTERM, e
    assert "interrupted by SIGTERM" in e and "fail-safe" in e and "Traceback" not in e
    assert json.loads(o)["faults"][0]["code"] == "ABORT"
    log = read_log(str(out / "log.mcap"))
    assert log.has_summary and not log.truncated


# --- bad input ---------------------------------------------------------------------------------

@pytest.mark.parametrize("argv,what", [
    (["--drop", "-1"], "--drop"),
    (["--drop", "0.9"], "limit of 0.76"),
    (["--drop", "abc"], "--drop"),
    ([], "--drop"),
    (["--drop", "0.4", "--rate", "0"], "--rate"),
    (["--drop", "0.4", "--rate", "100000"], "--rate"),
    (["--drop", "0.4", "--controller", "lqr"], "--controller"),
    (["--drop", "0.4", "--config", "/nonexistent/x.yaml"], "cannot read config"),
    (["--drop", "0.4", "--baseline", "/nonexistent/log.mcap"], "--baseline"),
    (["--dorp", "0.4"], "unrecognized arguments: --dorp"),  # named, not only --drop missing
    (["--drop", "0.4", "--contoller=smc"], "unrecognized arguments: --contoller=smc"),
])
def test_cli_errors_are_one_line_exit_2(capsys, argv, what):
    rc = cli_run.main(argv)
    out, err = capsys.readouterr()
    assert rc == 2 and what in err and err.count("\n") == 1 and "Traceback" not in err


def test_bad_config_key_names_file_and_key(tmp_path, capsys):
    cfg = _cfg(tmp_path, "loop:\n  rate: 1000\n")
    rc = cli_run.main(["--drop", "0.4", "--config", cfg])
    err = capsys.readouterr().err
    assert rc == 2 and cfg in err and "loop.rate: unknown key" in err


def test_lab_config_refuses_without_a_terminal_or_yes(capsys, monkeypatch):
    monkeypatch.setattr(sys.stdin, "isatty", lambda: False, raising=False)
    rc = cli_run.main(["--drop", "0.4", "--config", "bench/lab.yaml"])
    assert rc == 2 and "--yes" in capsys.readouterr().err


@pytest.mark.parametrize("blob", [b"", b"garbage", b"\x89MCAP0\r\n" + b"\x01" * 40])
def test_replay_and_report_refuse_bad_logs(tmp_path, capsys, blob):
    p = tmp_path / "bad.mcap"
    p.write_bytes(blob)
    for fn in (cli_replay.main, cli_report.main):
        rc = fn([str(p)])
        err = capsys.readouterr().err
        assert rc == 2 and str(p) in err and err.count("\n") == 1


def test_replay_refuses_an_mcap_that_is_not_a_run(tmp_path, capsys):
    from bench.mcap_log import McapLog
    p = tmp_path / "other.mcap"
    McapLog(str(p)).close()
    rc = cli_replay.main([str(p)])
    assert rc == 2 and "not a bench-run log" in capsys.readouterr().err


@pytest.mark.parametrize("channel,offset,code", [
    ("stroke", 0.01, "NOT_TOP_OUT"),
    ("acc_mq", 5.0, "TARE"),
    ("force", 2000.0, "TARE"),
])
def test_preflight_checks_the_rig_at_rest(tmp_path, channel, offset, code):
    import dataclasses

    def setup(node):
        node.sensor_hooks.append(
            lambda r, n: dataclasses.replace(r, **{channel: getattr(r, channel) + offset}))

    res = _drop_run(tmp_path, setup).execute()
    assert res.faults[0]["code"] == code and res.faults[0]["before_release"]
    assert channel in res.faults[0]["message"]
    assert all(not v.enable for _, v in _valve_frames(res.log_path)[-3:])


def test_operator_confirmation(tmp_path):
    asked = []
    no = _drop_run(tmp_path / "no", confirm=lambda p: asked.append(p) or False)
    res = no.execute()
    assert asked and "0.4 m" in asked[0]
    assert res.faults[0]["code"] == "ABORT" and "not confirmed" in res.faults[0]["message"]
    assert "RELEASED" not in [s["to"] for s in read_log(str(res.log_path)).topic("/state")]
    yes = _drop_run(tmp_path / "yes", confirm=lambda p: True)
    res = yes.execute()
    assert res.outcome == "ok" and res.metrics["first_peak_mq_mps2"] > 0
    lr = load_run(str(res.log_path))
    assert any(e["kind"] == "resync" for e in lr.events)
    assert replay(lr).bit_exact  # the pause for the answer is reproduced by the replay


def test_refusals_are_one_line(tmp_path, capsys):
    (tmp_path / "file").write_text("")
    rc = cli_run.main(["--drop", "0.4", "--lockstep", "--out", str(tmp_path / "file" / "x")])
    err = capsys.readouterr().err
    assert rc == 2 and "not writable" in err and err.count("\n") == 1  # bad input
    rc = cli_run.main(["--drop", "0.4", "--config", "bench/lab.yaml", "--yes",
                       "--out", str(tmp_path / "lab")])
    err = capsys.readouterr().err
    assert rc == 1 and "socketcan:can0 not available" in err and err.count("\n") == 1
    events = read_log(str(tmp_path / "lab" / "log.mcap")).topic("/events")
    assert events[-1]["kind"] == "refused"
    # a folder that holds a run's log is not run into again: that log is kept as it was
    before = (tmp_path / "lab" / "log.mcap").read_bytes()
    rc = cli_run.main(["--drop", "0.4", "--lockstep", "--out", str(tmp_path / "lab")])
    err = capsys.readouterr().err
    assert rc == 2 and "holds a run already" in err and err.count("\n") == 1
    assert (tmp_path / "lab" / "log.mcap").read_bytes() == before


def test_disk_full_mid_run_keeps_control_and_reports(tmp_path):
    import errno
    box = {}

    def setup(node):
        def tick(n):
            log = box["run"].log
            if not n.released:
                return
            t_rel = box.setdefault("t_rel", n.plant.t)
            if n.plant.t - t_rel > 0.2 and not box.get("broken"):  # 0.2 s after release
                box["broken"] = True

                def full(**kw):
                    raise OSError(errno.ENOSPC, "No space left on device")
                log.file.writer.add_message = full
        node.tick_hooks.append(tick)

    run = _drop_run(tmp_path, setup)
    box["run"] = run
    res = run.execute()
    # the drop went on under control: impact seen, law ran to the end, no fault
    assert res.outcome == "ok" and res.faults == []
    assert res.metrics["first_peak_mq_mps2"] is not None
    assert any("log writer failed" in w and "No space left" in w for w in res.warnings)
    # the file reads as cut (no footer after lost records), whatever reached the disk (in
    # lockstep the writer thread lags the loop, so how much did is not the loop's business)
    part = read_log(str(res.log_path))
    assert part.truncated and "run" in part.metadata


def test_a_lockstep_run_with_a_slow_disk_loses_no_record(tmp_path, monkeypatch):
    # lockstep has no deadline: a full log queue waits for the writer instead of dropping
    from bench.mcap_file import McapFile
    add = McapFile.add

    def slow(self, *a):
        time.sleep(2e-4)  # ~5000 records/s: far behind a lockstep loop
        return add(self, *a)
    monkeypatch.setattr(McapFile, "add", slow)
    res = _drop_run(tmp_path, text="log:\n  queue_size: 100\n").execute()
    assert res.outcome == "ok" and res.log_dropped == 0 and res.log_records > 1000
    assert not any("the log" in w for w in res.warnings)
    d = read_log(str(res.log_path))
    assert not d.truncated and len(d.topic("/timing")) == res.loop["cycles"]


def test_a_run_that_dropped_log_records_says_so(tmp_path, monkeypatch):
    from bench.mcap_log import McapLog
    log_many = McapLog.log_many

    def full_once(self, records):  # the queue full for one cycle
        if not getattr(self, "_was_full", False) and records:
            self._was_full = True
            self.dropped += len(records)
            return False
        return log_many(self, records)
    monkeypatch.setattr(McapLog, "log_many", full_once)
    res = _drop_run(tmp_path).execute()
    assert res.log_dropped > 0
    assert f"the log dropped {res.log_dropped} records" in " ".join(res.warnings)


@pytest.mark.realtime
def test_a_real_time_log_the_loop_gives_no_time_is_still_complete(tmp_path, capsys,
                                                                  monkeypatch):
    # the loop paces the log but leaves it no slack and lends it no sleep (5 kHz on a slow
    # host): past half its queue the writer takes the loop's time; the run says so, loses nothing
    from bench.mcap_log import McapLog

    def no_slack(self, until):
        self._paced_at = time.perf_counter()
    monkeypatch.setattr(McapLog, "drain", no_slack)
    monkeypatch.setattr(McapLog, "lend", lambda self, wake_at: None)
    cfg = _cfg(tmp_path, "log:\n  queue_size: 200\nfaults:\n  overrun_budget: 1000\n")
    rc, run, err = _json_out(capsys, cli_run.main, ["--drop", "0.4", "--config", cfg, "--out",
                                                    str(tmp_path / "r"), "--json"])
    assert rc in (0, 1), err
    assert run["log_dropped"] == 0
    assert any("the log fell behind the loop" in w and "queue_size 200" in w
               for w in run["warnings"]), run["warnings"]
    d = read_log(run["log"])
    assert not d.truncated and len(d.topic("/timing")) == run["loop"]["cycles"]


@pytest.mark.parametrize("text,rate,lockstep,want,budget", [
    ("", 5000.0, False, 50, 125),  # the default's 10 ms at 5 kHz (not 2 ms: a 1 ms plant hiccup)
    ("faults:\n  sensor_timeout_cycles: 3\n  overrun_budget: 5\n", 2000.0, False, 6, 10),  # lab
    ("", 200.0, False, 2, 5),
    ("faults:\n  overrun_budget: 1\n", 200.0, False, 2, 1),   # never rounded down to none
    ("faults:\n  overrun_budget: 0\n", 5000.0, False, 50, 0),  # none stays none
    ("", 1000.0, False, 10, 25),     # the config's own rate: as written
])
def test_another_rate_keeps_the_silence_timeout_and_the_budget_in_time(tmp_path, text, rate,
                                                                        lockstep, want, budget):
    cfg = validate(__import__("yaml").safe_load(text) if text else {})
    run = DropRun(cfg, 0.4, "passive", "semi-active", tmp_path / "r", lockstep=lockstep,
                  rate_hz=rate)
    assert run.cfg["faults"]["sensor_timeout_cycles"] == want
    assert run.cfg["faults"]["overrun_budget"] == budget
    assert run.cfg["loop"]["rate_hz"] == rate and run.warnings == []
    assert cfg["faults"]["sensor_timeout_cycles"] == (3 if "timeout" in text else 10)  # unchanged


def test_another_rate_stays_within_the_sample_counters_span(tmp_path):
    # lockstep samples at the loop's rate: 10 ms at 10 kHz would be 100 samples, past the 7-bit
    # counter's 63 (bench/sample_counter.py is the judge): capped, and said
    from bench import sample_counter
    run = DropRun(validate({}), 0.4, "passive", "semi-active", tmp_path / "r", lockstep=True,
                  rate_hz=10_000.0)
    n = run.cfg["faults"]["sensor_timeout_cycles"]
    assert n == sample_counter.max_timeout_cycles(10_000.0, 10_000.0) < 100
    assert sample_counter.check(run.cfg, "x", 10_000.0) is None
    assert any("more than the 7-bit sample counter spans" in w for w in run.warnings)


def test_lockstep_runs_are_identical(tmp_path):
    import numpy as np
    a = _drop_run(tmp_path / "a", controller="smc").execute()
    b = _drop_run(tmp_path / "b", controller="smc").execute()
    for k in ("t", "acc_mq", "stroke", "force", "current"):
        assert np.array_equal(a.traces[k], b.traces[k]), k
    assert a.metrics == b.metrics and a.loop["cycles"] == b.loop["cycles"]


def test_replay_of_a_run_refused_before_release_has_nothing_to_compare(tmp_path, capsys):
    # CRC errors from the start: preflight refuses, no controller command is ever logged
    cfg = _cfg(tmp_path, "faults:\n  inject: ['crc:fs']\n")
    out = tmp_path / "r"
    rc = cli_run.main(["--drop", "0.4", "--lockstep", "--controller", "pid-mq", "--config", cfg,
                       "--out", str(out), "--json"])
    capsys.readouterr()
    assert rc == 1
    rc = cli_replay.main([str(out / "log.mcap")])
    text = capsys.readouterr().out
    assert rc == 0, text
    assert "0 commands compared" in text and "nothing to compare" in text
    assert "MISMATCH" not in text
    # said in words, not as nan
    assert "the log ends before the release" in text and "no impact in the log" in text
    assert "nan" not in text


def test_each_logged_step_carries_the_internals_of_that_step(lockstep_run):
    """/controller and /estimator records hold the stack's internals after their own step, not
    an earlier one: the internals' time is the record's, and the first step that detects the
    impact is the first whose internals say so."""
    d, s = lockstep_run
    with open(d / "log.mcap", "rb") as f:
        r = make_reader(f)
        recs = {t: [json.loads(m[2].data) for m in r.iter_messages(topics=[t])]
                for t in ("/controller", "/estimator")}
    ctl = recs["/controller"]
    assert len(ctl) > 1000 and all(c["internals"]["t"] == c["t"] for c in ctl)
    est = {(e["cycle"], e["t"]): e for e in recs["/estimator"]}
    for c in ctl:
        e = est[(c["cycle"], c["t"])]
        assert all(e[k] == c["internals"][k] for k in ("x1", "x5", "stroke_hat")
                   if e[k] is not None)
    k = next(i for i, c in enumerate(ctl) if c["internals"]["impact"])
    # detected on this step (debounce 2: the run began one sample before), not before it
    assert ctl[k]["internals"]["impact_time"] == pytest.approx(ctl[k - 1]["t"], abs=1e-9)
    assert not ctl[k - 1]["internals"]["impact"] and s["impact_time_s"] < ctl[k]["t"]


def test_controller_internals_are_logged_as_plain_json_values():
    import json
    import numpy as np
    from bench.run.records import jsonable
    d = {"f": 1.5, "nan": float("nan"), "inf": float("inf"), "ninf": -float("inf"),
         "flag": True, "n": 3, "none": None, "s": "x", "np": np.float64(2.5),
         "np_nan": np.float64("nan"), "np_bool": np.bool_(True), "np_int": np.int64(4)}
    assert json.loads(json.dumps(jsonable(d))) == {
        "f": 1.5, "nan": None, "inf": "inf", "ninf": "-inf", "flag": True, "n": 3,
        "none": None, "s": "x", "np": 2.5, "np_nan": None, "np_bool": 1.0, "np_int": 4.0}


def test_log_tee_reaches_the_log_only_when_given(tmp_path, monkeypatch):
    import bench.run.drop as drop_mod
    from bench.mcap_log import McapLog
    seen = []

    class Log(McapLog):
        def __init__(self, *a, **kw):
            seen.append(kw.pop("tee", "absent"))
            super().__init__(*a, **kw)
    monkeypatch.setattr(drop_mod, "McapLog", Log)
    tee = object()
    cfg = validate({"loop": {"duration_s": 0.2}})
    DropRun(cfg, 0.4, "passive", "semi-active", tmp_path / "a", lockstep=True,
            log_tee=tee).execute()
    DropRun(cfg, 0.4, "passive", "semi-active", tmp_path / "b", lockstep=True).execute()
    assert seen == [tee, "absent"]  # today's McapLog never gets an unknown keyword


def test_a_closed_status_pipe_does_not_stop_the_drop(tmp_path, monkeypatch, capsys,
                                                     closing_stderr):
    # `bench-run ... 2>&1 | head -3`: the status line's stream closes after three lines. The
    # drop went on being written from the loop's cycle, the BrokenPipeError left the loop, and
    # the drop stopped at impact with a log that bench-report read as a 9.85 m/s^2 first peak.
    closing_stderr(3)
    rc = cli_run.main(["--drop", "0.4", "--lockstep", "--out", str(tmp_path / "r")])
    assert rc == 0  # (the summary goes to stdout, still open)
    log = read_log(str(tmp_path / "r" / "log.mcap"))
    assert [s["to"] for s in log.topic("/state")][-2:] == ["SETTLED", "DONE"]
    assert [e["kind"] for e in log.topic("/events")][-1] == "end"
    monkeypatch.undo()
    capsys.readouterr()
    rc, rep, _ = _json_out(capsys, cli_report.main, [str(tmp_path / "r" / "log.mcap"), "--json"])
    assert rep["runs"][0]["first_peak_mq_mps2"] > 60.0


def test_loop_side_faults_are_timed_on_the_sensors_rate_at_any_loop_rate(tmp_path, capsys):
    # FaultBus times a fault's @t on the sensor frames it sees: at --rate 200 against the 1 kHz
    # plant it was given the loop's rate, and a 15 ms hog "@t=0.3" struck at +0.075 s
    cfg = _cfg(tmp_path, 'faults:\n  inject: ["cpu-hog:15@t=0.3"]\n')
    rc, run, err = _json_out(capsys, cli_run.main, ["--drop", "0.4", "--rate", "200", "--config",
                                                    cfg, "--out", str(tmp_path / "r"), "--json"])
    assert rc == 1, err
    first = run["faults"][0]  # the loop's overrun, or the valve's 20 ms command watchdog
    assert first["t"] >= 0.3 and first["code"] in ("OVERRUN_BUDGET", "VALVE_FAULT"), \
        run["faults"]


@pytest.mark.parametrize("bus,same", [("unixcan", False), ("socketcan", True)])
def test_the_plant_process_bus_channel(bus, same):
    # unixcan: a channel of the run's own (parallel runs stay apart); socketcan: the interface
    # the config names (vcan0), which "vcan0-PID-N" is not
    from bench.run.plant_host import PlantHost
    cfg = validate({"bus": {"interface": bus, "channel": "vcan0"}})
    host = PlantHost(cfg, None, 0.4, "semi-active", 1000.0, lockstep=False)
    assert (host.bus_cfg["channel"] == "vcan0") is same
    assert host.bus_cfg["channel"].startswith("vcan0")
