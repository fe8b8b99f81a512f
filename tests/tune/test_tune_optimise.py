"""bench.tune.optimise / objective: a known optimum, constraints that bite, determinism."""
import numpy as np
import pytest

from bench.sweep import Engine
from bench.tune.objective import INFEASIBLE, Spec, evaluate_candidate, scenario_order
from bench.tune.optimise import BudgetError, min_budget, optimise, population_size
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


def sphere(x):
    return {"energy": float(np.sum(np.asarray(x) ** 2)), "feasible": True, "drops": 1}


def test_a_budget_below_one_generation_is_refused_before_any_drop():
    bounds = [(-1.0, 1.0)] * 6
    n = population_size(bounds)
    assert n == 42  # about 40 a generation: 7 x 6
    calls = []
    for cost in (1, 24):
        with pytest.raises(BudgetError, match=f"one generation: {n * cost} "):
            optimise(lambda x: calls.append(x) or sphere(x), lambda x: x, bounds,
                     budget=min_budget(bounds, cost) - 1, max_cost=cost)
    assert calls == []


@pytest.mark.parametrize("gens", [1, 2, 3])
def test_the_budget_holds_from_the_initial_population_on(gens):
    # every candidate costs 1: a budget of k generations' drops runs exactly k of them
    bounds = [(-1.0, 1.0)] * 6
    n = population_size(bounds)
    batches, lines = [], []

    def energies(x):
        batches.append(None)
        return sphere(x)

    budget = gens * n + n - 1  # one drop short of the next generation
    res = optimise(energies, lambda x: x, bounds, budget=budget, seed=2, progress=lines.append)
    assert len(batches) == res.drops == gens * n <= budget
    assert res.generations == gens - 1 and len(lines) == gens
    assert all(h["drops"] <= budget for h in res.history)
    assert lines[-1].startswith(f"gen {gens - 1:3d}:") and f"drops {res.drops}/{budget}," in \
        lines[-1]
    assert res.energy == pytest.approx(sphere(res.x)["energy"])


def test_the_initial_population_alone_gives_its_best():
    bounds = [(-1.0, 1.0)] * 6
    seen = []
    res = optimise(lambda x: seen.append(sphere(x)["energy"]) or sphere(x), lambda x: x, bounds,
                   budget=population_size(bounds), seed=5)
    assert res.generations == 0 and res.drops == len(seen) == population_size(bounds)
    assert res.energy == min(seen) and res.outcome["energy"] == min(seen)


def test_a_generation_dearer_than_the_one_before_is_reported_over_budget():
    # the initial population costs 1 a candidate, every later one 2: the stop rule (judged by
    # the generation before) lets generation 1 start, and it goes over
    bounds = [(-1.0, 1.0)] * 2
    n = population_size(bounds)
    count = []

    def dearer(x):
        count.append(None)
        return dict(sphere(x), drops=1 if len(count) <= n else 2)

    lines = []
    res = optimise(dearer, lambda x: x, bounds, budget=2 * n, max_cost=2, progress=lines.append)
    assert res.drops == 3 * n and res.budget == 2 * n
    assert f"drops {3 * n}/{2 * n} ({n} over)" in lines[-1]
