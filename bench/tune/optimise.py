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
"""
from __future__ import annotations

import math
import time
from typing import Any, Callable, Iterable, Sequence

import numpy as np
from scipy.optimize import differential_evolution

MapLike = Callable[[Callable, Sequence], Iterable]


class TuneResult(dict):
    """x, energy, outcome (of x), generations, drops, history (one dict per generation)."""

    __getattr__ = dict.__getitem__


def _default_popsize(ndim: int) -> int:
    # about 40 candidates a generation (scipy's popsize multiplies the dimension)
    return max(5, math.ceil(40 / ndim))


def optimise(func: Callable[[Any], dict], make_task: Callable[[np.ndarray], Any],
             bounds: Sequence[tuple[float, float]], *, budget: int, seed: int = 0,
             workers: MapLike | None = None, progress: Callable[[str], None] | None = None,
             popsize: int | None = None, unit: str = "", tol: float = 0.005,
             infeasible: float = 1.0e6) -> TuneResult:
    """Minimise func's "energy" over the box `bounds` with at most about `budget` cost units.

    func(task) -> {"energy": float, "feasible": bool, "drops": cost, ...}, module-level (it is
    pickled to the workers); make_task(x) -> its task. workers(func, tasks) -> results in order
    (builtin map when None). A generation is stopped before it would exceed the budget, judged by
    the cost of the generation before (the first one, the initial population, always runs).
    """
    mapper = workers or (lambda f, it: list(map(f, it)))
    cache: dict[tuple, dict] = {}
    state = {"drops": 0, "last": 0, "t0": time.perf_counter(), "gen": 0}
    history: list[dict] = []

    def energies(X: np.ndarray) -> np.ndarray:
        xs = [np.array(X[:, j]) for j in range(X.shape[1])]
        outs = list(mapper(func, [make_task(x) for x in xs]))
        cost = 0
        for x, o in zip(xs, outs):
            cache.setdefault(tuple(x.tolist()), o)
            cost += int(o.get("drops", 1))
        state["drops"] += cost
        state["last"] = cost
        return np.array([float(o["energy"]) for o in outs])

    def callback(intermediate_result):
        state["gen"] += 1
        e = np.asarray(intermediate_result.population_energies)
        ok = int(np.sum(e < infeasible))
        best = float(intermediate_result.fun)
        rec = {"generation": state["gen"], "best": best if best < infeasible else None,
               "feasible": ok, "population": int(e.size), "drops": state["drops"],
               "elapsed_s": time.perf_counter() - state["t0"]}
        history.append(rec)
        if progress is not None:
            b = f"{best:.2f} {unit}".rstrip() if best < infeasible else "none feasible"
            progress(f"gen {rec['generation']:3d}: best {b}, feasible {ok}/{e.size} "
                     f"({100.0 * ok / e.size:.0f} %), drops {state['drops']}/{budget}, "
                     f"{rec['elapsed_s']:.0f} s")
        return state["drops"] + state["last"] > budget

    ndim = len(bounds)
    res = differential_evolution(
        energies, bounds, rng=seed, popsize=popsize or _default_popsize(ndim),
        maxiter=100000, tol=tol, init="latinhypercube", polish=False, vectorized=True,
        updating="deferred", callback=callback)
    x = np.array(res.x)
    out = cache.get(tuple(x.tolist()))
    return TuneResult(x=x, energy=float(res.fun), outcome=out, generations=state["gen"],
                      drops=state["drops"], history=history,
                      elapsed_s=time.perf_counter() - state["t0"])
