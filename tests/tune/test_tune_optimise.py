"""bench.tune.optimise / objective: a known optimum, constraints that bite, determinism."""
import numpy as np
import pytest

from bench.sweep import Engine
from bench.tune.objective import INFEASIBLE, Spec, evaluate_candidate, scenario_order
from bench.tune.optimise import optimise
from bench.tune.scenarios import Scenario
from bench.tune.targets import make_target

SEEN = []


def constrained_quadratic(x):
    """min (x0 - 1)^2 + (x1 - 1)^2 s.t. x0 + x1 <= 1: the optimum is (0.5, 0.5), 0.5.
    Infeasible points rank by their violation above every feasible one (the tuner's rule)."""
    x = np.asarray(x, float)
    viol = max(0.0, x[0] + x[1] - 1.0)
    f = float((x[0] - 1.0) ** 2 + (x[1] - 1.0) ** 2)
    return {"energy": f if viol == 0.0 else INFEASIBLE + viol, "feasible": viol == 0.0,
            "drops": 1}


def test_finds_the_known_constrained_optimum():
    res = optimise(constrained_quadratic, lambda x: x, [(-2.0, 2.0), (-2.0, 2.0)],
                   budget=4000, seed=3, tol=1e-10)
    assert res.outcome["feasible"]
    np.testing.assert_allclose(res.x, [0.5, 0.5], atol=2e-2)
    assert res.energy == pytest.approx(0.5, abs=2e-3)
    assert res.drops <= 4000 + 100  # the budget, up to the generation that crossed it


def recording(task):
    out = evaluate_candidate(task)
    SEEN.append((tuple(task[1]), out))
    return out


def _passive_spec():
    # the passive law on the reserve drop, heavy: soft dampers hit the stroke limit or bounce
    scen = (Scenario(0.682, 1.1, 0, 0.5), Scenario(0.171, 0.9, 0, 0.5))
    return Spec(make_target("passive-law"), None, tuple(scenario_order(list(scen))))


def test_an_infeasible_candidate_never_wins():
    spec = _passive_spec()
    SEEN.clear()
    res = optimise(recording, lambda x: (spec, x), spec.target.bounds, budget=150, seed=1)
    assert res.outcome["feasible"]
    assert all(r["feasible"] and not r["bounce"] for r in res.outcome["rows"])
    assert res.energy < INFEASIBLE
    # the constraints bite: some rejected candidate had a lower first peak on the scenario
    # where it failed than the winner's worst case
    lower = [o for _, o in SEEN if not o["feasible"]
             and o["rows"][-1].get("first_peak_mq_mps2", np.inf) < res.energy]
    assert lower, "no infeasible candidate below the winner: the test would not show anything"
    for _, o in SEEN:
        if not o["feasible"]:
            assert o["energy"] >= INFEASIBLE


def test_same_result_for_one_and_two_workers():
    spec = _passive_spec()
    kw = dict(budget=120, seed=7)
    serial = optimise(evaluate_candidate, lambda x: (spec, x), spec.target.bounds, **kw)
    with Engine(workers=2, backend="pool") as eng:
        two = optimise(evaluate_candidate, lambda x: (spec, x), spec.target.bounds,
                       workers=eng.map, **kw)
    assert serial.x.tolist() == two.x.tolist()
    assert serial.energy == two.energy
    assert [h["best"] for h in serial.history] == [h["best"] for h in two.history]
    assert serial.drops == two.drops
