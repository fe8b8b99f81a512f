"""bench.tune.bound: no law beats it; the LP against brute force and against the full LP."""
import math

import numpy as np
import pytest
from scipy.optimize import linprog

from bench.tune import bound as B
from bench.tune.objective import drop_row
from bench.tune.scenarios import Scenario
from sim_plant.offline import run_drop
from sim_plant.rig import load_rig
from sim_plant.sensors import SensorSuite
from sim_plant.valve import ActuatorCommand

RIG = load_rig()
LAWS = ("passive", "pid-ms", "pid-mq", "smc")


@pytest.mark.parametrize("actuator", ["active", "semi-active"])
@pytest.mark.parametrize("scenario", [Scenario(0.4, 1.0, 0), Scenario(0.682, 0.9, 1)],
                         ids=lambda s: s.label)
def test_no_law_beats_the_bound(actuator, scenario):
    full = B.bound(RIG, scenario, actuator)
    relaxed = B.bound(RIG, scenario, actuator, after_ratio=None)
    assert full.feasible and relaxed.feasible
    # one constraint fewer: no higher (up to the re-simulation's 0.1 % of an SLP iterate)
    assert relaxed.bound_first_peak_mq_mps2 <= full.bound_first_peak_mq_mps2 * (1 + 1e-3)
    assert full.bound_first_peak_mq_mps2 < full.passive_first_peak_mq_mps2
    for law in LAWS:
        r = drop_row(RIG, scenario, law, actuator)
        fp = r["first_peak_mq_mps2"]
        if r["feasible"]:  # under the bound's constraints
            assert fp >= full.bound_first_peak_mq_mps2, (law, fp)
        if not (r["bounce"] or r["endstop_hit"]) and r["max_stroke_m"] <= 0.28:
            # whatever its after-window peak: the bound without that constraint
            assert fp >= relaxed.bound_first_peak_mq_mps2, (law, fp)


def _open_loop(forces: dict, h=0.4):
    """First peak and constraint margins of an open-loop active force per tick (the plant and
    the metric only: none of bound.py)."""
    def control(t, reading, truth):
        return ActuatorCommand(0.0, forces.get(int(round(t * 1000.0)), 0.0), True)

    dur = math.sqrt(2 * h / RIG.g) + 0.5
    res = run_drop(RIG, h, control=control, actuator="active", duration=dur,
                   sensors=SensorSuite(RIG, perfect=True))
    m, tr = res.metrics, res.traces
    after = tr["t"] > m["impact_time_s"] + 1.0 / RIG.f_q
    ok = (not m["bounce"] and m["max_stroke_m"] <= 0.28
          and np.max(np.abs(tr["acc_mq"][after])) <= 1.005 * m["first_peak_mq_mps2"])
    return m["first_peak_mq_mps2"], ok, m


def test_lp_bound_matches_brute_force_on_a_two_tick_window():
    b = B.bound(RIG, 0.4, "active", window_s=0.002)
    assert len(b.force_N) == 2
    _, _, m0 = _open_loop({})
    k0 = math.ceil(m0["impact_time_s"] * 1000.0 - 1e-9)
    relief = 0.75 * RIG.cs_compression * m0["impact_speed_mps"]
    lo, hi = -min(3000.0, relief), 3000.0
    grid = np.linspace(lo, hi, 9)
    best, arg = math.inf, None
    for f0 in grid:
        for f1 in grid:
            fp, ok, _ = _open_loop({k0: float(f0), k0 + 1: float(f1)})
            if ok and fp < best:
                best, arg = fp, (f0, f1)
    # the bound is no worse than any point of the grid, and finds its best (a corner: the
    # optimum of an LP) to within the LP's tolerances
    assert b.bound_first_peak_mq_mps2 <= best * (1 + 1e-6)
    assert b.bound_first_peak_mq_mps2 == pytest.approx(best, rel=1e-5)
    np.testing.assert_allclose(b.force_N, arg, atol=0.01 * (hi - lo))


def test_row_generation_gives_the_full_lp_optimum():
    ref = run_drop(RIG, 0.4, actuator="passive", duration=0.8,
                   sensors=SensorSuite(RIG, perfect=True))
    ti = ref.metrics["impact_time_s"]
    k0 = math.ceil(ti / 1e-3)
    pb = B._Problem(RIG, k0, k0, k0 + 153, len(ref.traces["t"]) - 1, 1e-3, ti, RIG.f_q, 0.28,
                    -2850.0, 3000.0, 0.0, None, 1.005)
    A, b, bounds, first, mu = B._rows(pb, B._states(ref), {})
    c = np.zeros(A.shape[1])
    c[-1] = 1.0
    full = linprog(c, A_ub=A, b_ub=b, bounds=bounds, method="highs")
    assert full.status == 0
    w, z = B._solve(A, b, bounds, first, mu)
    assert z == pytest.approx(full.fun, rel=1e-7)
    assert np.all(A @ np.append(w, z) <= b + 1e-6 * np.maximum(1.0, np.abs(b)))
