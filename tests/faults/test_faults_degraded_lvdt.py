"""The degraded LVDT (`faults.degraded_lvdt`): the LVDT alone flagged invalid after release. The
PID laws on the semi-active valve go on without the stroke (impact from the accelerometer, the
stroke from the accelerometers alone), the run warns once and has no fault; SMC and the active
actuator need the stroke: fault and fail-safe as without the mode; without the mode it is a
fault for every law. Each run is a lockstep drop, asserted from its MCAP log (the same runs as
the degraded-LVDT table of docs/reliability.md)."""
import pytest

from bench.mcap_read import read_log
from bench.reliability import SAFE_CYCLES
from bench.reliability.lvdt import DURATION_S, lvdt_table, run_lvdt
from controller.registry import runs_without_lvdt


def test_the_decision_per_law():
    assert runs_without_lvdt("pid-mq", "semi-active") and runs_without_lvdt("pid-ms",
                                                                             "semi-active")
    assert runs_without_lvdt("passive", "active")
    assert not runs_without_lvdt("smc", "semi-active")
    assert not runs_without_lvdt("pid-mq", "active")


@pytest.mark.faults
def test_pid_goes_on_without_the_lvdt_and_detects_the_impact_on_the_accelerometer(tmp_path):
    ref = run_lvdt("pid-mq", True, tmp_path / "ref", spec=None)
    r = run_lvdt("pid-mq", True, tmp_path)
    res, a = r["result"], r["analysis"]
    assert res.outcome == "ok" and not res.faults and a["fault"] is None
    assert len(r["warnings"]) == 1 and "LVDT flagged invalid" in r["warnings"][0]
    assert r["lvdt_lost"] and all(r["lvdt_lost"])        # latched for the rest of the drop
    assert r["impact_fallback"] and not ref["impact_fallback"]
    # the accelerometer (3 g on the unsprung mass) and the stroke see the contact a few ms apart
    assert abs(r["impact_time"] - ref["impact_time"]) <= 0.006
    assert r["law_on"]                                    # the law keeps driving the valve
    assert a["log_complete"] and r["replay_rc"] == 0 and r["replay_exact"]
    # its row in docs/reliability.md gives the first peak (the log holds its whole window)
    fp = res.metrics["first_peak_mq_mps2"]
    assert fp is not None and f"| {fp:.2f} |" in lvdt_table([r]).splitlines()[-1]


@pytest.mark.faults
@pytest.mark.parametrize("controller,degraded", [("smc", True), ("pid-mq", False)])
def test_otherwise_it_is_a_fault_and_fail_safe(tmp_path, controller, degraded):
    r = run_lvdt(controller, degraded, tmp_path)
    a = r["analysis"]
    f = a["fault"]
    assert f is not None and f["code"] == "SENSOR_RANGE" and f["channel"] == "stroke"
    assert f["message"].startswith("FAULT SENSOR_RANGE [stroke]") and "\n" not in f["message"]
    assert a["detect_cycle"] - a["inject_cycle"] <= SAFE_CYCLES
    assert a["failsafe_cycle"] - a["detect_cycle"] <= SAFE_CYCLES and a["all_failsafe_after"]
    assert a["was_enabled"] and a["abort_sent"] and a["log_complete"]
    assert not r["warnings"] and not r["law_on"]
    # the log goes on to the end of the drop (fail-safe)
    assert max(x["t"] for x in read_log(str(r["result"].log_path)).topic("/sensors")) >= \
        DURATION_S - 0.002
    # its row in docs/reliability.md: the fault, and the first peak the fail-safe valve gave
    fp = r["result"].metrics["first_peak_mq_mps2"]
    row = lvdt_table([r]).splitlines()[-1]
    assert f["message"] in row and fp is not None and f"| {fp:.2f} |" in row
