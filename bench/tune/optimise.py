"""The optimiser: scipy's differential evolution over a drop budget, mapped over the sweep engine.

Why differential evolution (not optuna's TPE or a local method): the objective is a worst case
over drops (non-smooth: the argmax scenario changes), the feasible set has holes (bounce, end stop)
and a population fits a parallel map: a generation is one `workers(func, tasks)` call. scipy's own
`constraints=` handling calls the constraint function one candidate at a time outside the map (and
apart from the objective, i.e. every drop twice), so the same feasibility-first rule is encoded in
the energy instead (bench.tune.objective).

Deterministic for any number of workers: `vectorized=True` makes scipy hand over the whole
generation at once (deferred updating, the classic DE), the map returns results in order, every
drop is seeded, and the stop rule counts drops, not time: the same seed gives the same candidates,
the same energies and the same result on 1 worker, 2 workers or a cluster.

The budget: the initial population always runs whole (DE needs every member's energy), so a budget
below what it can cost (`min_budget`: members x the most one candidate can cost) is refused
(`BudgetError`) rather than overspent. After that a generation runs only if the drops so far plus
the cost of the generation before fit; a generation can still cost more than the one before (more
candidates get further down the scenarios), and `drops` then says by how much it went over.
"""
from __future__ import annotations

import math
import time
from typing import Any, Callable, Iterable, Sequence

import numpy as np
from scipy.optimize import differential_evolution

MapLike = Callable[[Callable, Sequence], Iterable]


class TuneResult(dict):
    """x, energy, outcome (of x), generations (after the initial population), drops, budget,
    history (one dict per generation, the initial population as generation 0)."""

    __getattr__ = dict.__getitem__


class BudgetError(ValueError):
    """A budget the initial population does not fit in: one line naming the minimum."""


class _Stop(Exception):
    """Raised in the objective when the next generation would not fit the budget."""


def _default_popsize(ndim: int) -> int:
    # about 40 candidates a generation (scipy's popsize multiplies the dimension)
    return max(5, math.ceil(40 / ndim))


def population_size(bounds: Sequence[tuple[float, float]], popsize: int | None = None) -> int:
    """Candidates per generation, as scipy counts them (fixed parameters do not count, at
    least 5: best1bin needs them)."""
    ndim = len(bounds)
    varying = sum(1 for lo, hi in bounds if lo != hi)
    return max(5, (popsize or _default_popsize(ndim)) * max(1, varying))


def min_budget(bounds: Sequence[tuple[float, float]], max_cost: int = 1,
               popsize: int | None = None) -> int:
    """The smallest budget that is never overspent by the initial population: its members x
    the most one candidate can cost."""
    return population_size(bounds, popsize) * max(1, int(max_cost))


def optimise(func: Callable[[Any], dict], make_task: Callable[[np.ndarray], Any],
             bounds: Sequence[tuple[float, float]], *, budget: int, seed: int = 0,
             workers: MapLike | None = None, progress: Callable[[str], None] | None = None,
             popsize: int | None = None, unit: str = "", tol: float = 0.005,
             infeasible: float = 1.0e6, max_cost: int = 1) -> TuneResult:
    """Minimise func's "energy" over the box `bounds` within `budget` cost units.

    func(task) -> {"energy": float, "feasible": bool, "drops": cost, ...}, module-level (it is
    pickled to the workers); make_task(x) -> its task. workers(func, tasks) -> results in order
    (builtin map when None). max_cost: the most func can report for one candidate; a budget
    below `min_budget` raises BudgetError before anything runs. A generation is not started
    when it would exceed the budget, judged by the cost of the generation before.
    """
    need = min_budget(bounds, max_cost, popsize)
    if budget < need:
        raise BudgetError(f"budget {budget} below one generation: {need} "
                          f"({population_size(bounds, popsize)} candidates x up to "
                          f"{max(1, int(max_cost))})")
    mapper = workers or (lambda f, it: list(map(f, it)))
    cache: dict[tuple, dict] = {}
    state = {"drops": 0, "last": 0, "t0": time.perf_counter(), "gen": 0, "batches": 0}
    history: list[dict] = []

    def over() -> bool:
        return state["drops"] + state["last"] > budget

    def report(gen: int, e: np.ndarray, best: float) -> None:
        ok = int(np.sum(e < infeasible))
        rec = {"generation": gen, "best": best if best < infeasible else None,
               "feasible": ok, "population": int(e.size), "drops": state["drops"],
               "elapsed_s": time.perf_counter() - state["t0"]}
        history.append(rec)
        if progress is not None:
            b = f"{best:.2f} {unit}".rstrip() if best < infeasible else "none feasible"
            d = state["drops"]
            progress(f"gen {gen:3d}: best {b}, feasible {ok}/{e.size} "
                     f"({100.0 * ok / e.size:.0f} %), drops {d}/{budget}"
                     + (f" ({d - budget} over)" if d > budget else "")
                     + f", {rec['elapsed_s']:.0f} s")

    def energies(X: np.ndarray) -> np.ndarray:
        # scipy's first callback comes after the first generation past the initial population:
        # the callback's stop rule, applied here before that generation too
        if state["batches"] and over():
            raise _Stop
        xs = [np.array(X[:, j]) for j in range(X.shape[1])]
        outs = list(mapper(func, [make_task(x) for x in xs]))
        cost = 0
        for x, o in zip(xs, outs):
            cache.setdefault(tuple(x.tolist()), o)
            cost += int(o.get("drops", 1))
        state["drops"] += cost
        state["last"] = cost
        e = np.array([float(o["energy"]) for o in outs])
        if not state["batches"]:
            # the initial population: its best is the result if no generation follows
            # (scipy promotes the first lowest, as argmin does)
            i = int(np.argmin(e))
            state["init"] = (xs[i], float(e[i]))
            report(0, e, float(e[i]))
        state["batches"] += 1
        return e

    def callback(intermediate_result):
        state["gen"] += 1
        report(state["gen"], np.asarray(intermediate_result.population_energies),
               float(intermediate_result.fun))
        return over()

    ndim = len(bounds)
    try:
        res = differential_evolution(
            energies, bounds, rng=seed, popsize=popsize or _default_popsize(ndim),
            maxiter=100000, tol=tol, init="latinhypercube", polish=False, vectorized=True,
            updating="deferred", callback=callback)
        x, energy = np.array(res.x), float(res.fun)
    except _Stop:
        x, energy = state["init"]
    out = cache.get(tuple(x.tolist()))
    return TuneResult(x=x, energy=energy, outcome=out, generations=state["gen"],
                      drops=state["drops"], budget=budget, history=history,
                      elapsed_s=time.perf_counter() - state["t0"])
