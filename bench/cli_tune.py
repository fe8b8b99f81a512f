"""bench-tune: tune a damper law or a control law over the operating envelope; the bound.

    bench-tune TARGET [--actuator semi-active|active] [--law pid-ms|pid-mq|smc] [--rig FILE]
               [--scenarios FILE] [--objective worst|mean] [--budget N] [--seed S]
               [--workers N | --scheduler ADDRESS] [--out FILE.yaml] [--json]
    bench-tune bound [--actuator semi-active|active] [--drop H | --scenarios FILE] [--rig FILE]
               [--config FILE] [--workers N | --scheduler ADDRESS] [--json]
    bench-tune check [--law passive|pid-ms|pid-mq|smc [--actuator A]] [--config FILE] [--rig FILE]
               [--scenarios FILE] [--json]

TARGET: passive-law (a rig file), pid-ms / pid-mq / smc on --actuator (a controller config),
semi-active (--law's gains and the valve's base damper: a controller config and a rig file).
--actuator: semi-active by default (the rig's valve, as for bench-run and bench-sim; active is
simulation only); check with no --actuator and no law (or --law passive) judges the passive rig.
check: nothing tuned, a law with its config (or the passive rig) judged on the scenarios, the same
rows and constraints (exit 1 if it misses one); --config needs --law.
--budget: at least one generation (its candidates x the scenario drops each can cost: refused
below, naming the minimum); --out (and FILE.rig.yaml beside it) checked before the run: a
writable .yaml file, not the rig or scenario file read.
Progress (a line per generation, the initial population as gen 0) goes to stderr; the result to
stdout, the files to --out. --json: one JSON object; a value that is not a number (a drop
without a first peak) is null.
Bad arguments or input files (--config loaded before any drop): one line on stderr, exit 2, and
so is a check whose every drop errors; no feasible candidate: exit 1.
"""
from __future__ import annotations

import datetime as _dt
import json
import math
import sys
import time
from pathlib import Path

import yaml

from controller.registry import load_config
from sim_plant.rig import default_rig_path, load_rig

from .cli_common import YAML_SUFFIXES, Parser, UsageError, add_actuator, output_file, run_cli
from .tune.bound import bound_scenarios
from .tune.objective import (OBJECTIVES, STROKE_MARGIN_M, Spec, aggregate, evaluate_candidate,
                             evaluate_scenario, max_drops, scenario_order)
from .tune.optimise import min_budget, optimise, population_size
from .tune.scenarios import Scenario, describe, load_scenarios
from .tune.targets import (ACTUATORS, DEFAULT_ACTUATOR, TARGETS, config_mapping, make_target,
                           rig_document)

DEFAULT_BUDGET = 10000


def build_parser() -> Parser:
    p = Parser(prog="bench-tune", description="Tune over the envelope; the open-loop bound.")
    p.add_argument("target", choices=TARGETS, metavar="TARGET",
                   help=f"one of {', '.join(TARGETS)}")
    # default None, resolved by the target: check with neither --actuator nor a law is the
    # passive rig, not the passive law on the valve
    add_actuator(p, ACTUATORS, help=f"default {DEFAULT_ACTUATOR} (the rig's valve; active: "
                                    "simulation only); check with neither it nor --law: the "
                                    "passive rig")
    p.add_argument("--law", choices=("passive", "pid-ms", "pid-mq", "smc"), default=None,
                   help="semi-active: the law tuned with the base damper (default smc); "
                        "check: the law judged")
    p.add_argument("--rig", metavar="FILE", help="rig YAML (default: the packaged rig)")
    p.add_argument("--scenarios", metavar="FILE", help="scenario YAML (default: the envelope)")
    p.add_argument("--objective", choices=OBJECTIVES, default="worst")
    p.add_argument("--budget", type=int, default=DEFAULT_BUDGET, metavar="N",
                   help=f"drops to spend (default {DEFAULT_BUDGET})")
    p.add_argument("--seed", type=int, default=0, metavar="S", help="optimiser seed")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--workers", type=int, default=None, metavar="N",
                   help="local worker processes (default: one per core; 0: in this process)")
    g.add_argument("--scheduler", metavar="ADDRESS", help="an existing Dask scheduler")
    p.add_argument("--out", metavar="FILE.yaml", help="write the tuned file(s) here")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--drop", type=float, default=None, metavar="H", help="bound: one height (m)")
    p.add_argument("--config", metavar="FILE",
                   help="bound, check: controller config (default: controller/defaults.yaml)")
    return p


def _engine(args):
    from .sweep import Engine
    return Engine(workers=args.workers, scheduler=args.scheduler)


def _check(args) -> None:
    if args.budget < 1:
        raise UsageError(f"--budget: must be >= 1, got {args.budget}")
    if args.workers is not None and args.workers < 0:
        raise UsageError(f"--workers: must be >= 0, got {args.workers}")
    if args.scheduler is not None:  # in seconds, before anything runs (Dask waits 30 s)
        from .sweep import SchedulerError, check_scheduler
        try:
            check_scheduler(args.scheduler)
        except SchedulerError as e:
            raise UsageError(str(e)) from None
    if args.target == "bound":
        if args.drop is not None and args.scenarios:
            raise UsageError("bound: give --drop or --scenarios, not both")
        for opt in ("law", "out"):
            if getattr(args, opt) is not None:
                raise UsageError(f"bound: --{opt} is for the tuning targets")
    elif args.target == "check":
        if args.drop is not None or args.out is not None:
            raise UsageError("check: --drop and --out are for bound and the tuning targets")
        # a controller config may hold several laws' gains (defaults.yaml holds all): which one
        # is judged is not the file's to say, and without --law it would be passive
        if args.config is not None and args.law is None:
            raise UsageError("check: --config needs --law passive|pid-ms|pid-mq|smc (the law "
                             "judged with the file)")
    else:
        if args.drop is not None or args.config is not None:
            raise UsageError(f"{args.target}: --drop and --config are for bound and check")
        if args.law == "passive":
            raise UsageError("--law passive: only for check")


def _run(argv) -> int:
    args = build_parser().parse_args(argv)
    _check(args)
    rig = load_rig(args.rig)
    # the config refused here, in one line, not by every drop as an error row
    cfg = load_config(args.config) if args.config is not None else None
    if args.target == "bound":
        return _bound(args, rig, cfg)
    target = make_target(args.target, args.actuator, args.law)
    scenarios = load_scenarios(args.scenarios, rig)
    spec = Spec(target, args.rig, tuple(scenario_order(scenarios)), args.objective,
                config_path=args.config)
    if args.target == "check":
        return _judge(args, spec, scenarios, rig)
    per = max_drops(spec)
    need = min_budget(target.bounds, per)
    if args.budget < need:  # the initial population always runs whole: refused, not overspent
        raise UsageError(f"--budget: must be >= {need} for {target.label} on {len(scenarios)} "
                         f"drops (one generation: {population_size(target.bounds)} candidates x "
                         f"up to {per} drops), got {args.budget}")
    reads = [args.rig or default_rig_path()] + ([args.scenarios] if args.scenarios else [])
    for p in _out_paths(args, target).values():  # before the run, not after it
        output_file("--out", p, YAML_SUFFIXES, inputs=reads)
    say = (lambda line: print(line, file=sys.stderr, flush=True))
    say(f"bench-tune {target.label}: {describe(scenarios)}; objective {args.objective}; "
        f"budget {args.budget} drops, seed {args.seed}")
    with _engine(args) as eng:
        res = optimise(evaluate_candidate, lambda x: (spec, x), target.bounds,
                       budget=args.budget, seed=args.seed, workers=eng.map, progress=say,
                       unit="m/s^2", max_cost=per)
        best = res.outcome
        if best is None or not best["feasible"]:
            why = "" if best is None else f" (best: {best.get('why')})"
            print(f"bench-tune: no feasible candidate within {res.drops} drops (budget "
                  f"{args.budget}){why}; nothing written", file=sys.stderr)
            return 1
        # every scenario with the values as written (6 digits), in the file's order
        rows = eng.map(evaluate_scenario, [(spec, res.x, spec.scenarios.index(sc))
                                           for sc in scenarios])
    summary = _summary(args, target, scenarios, res, rows, rig)
    if args.out:
        summary["out"] = _write(args, target, res.x, summary, rig)
    if args.json:
        print(_json(summary))
    else:
        _print(summary)
        if not args.out:
            for name, doc in _documents(args, target, res.x, summary, rig).items():
                print(f"\n# --- {name} ---\n{doc}")
    return 0


def _judge(args, spec, scenarios, rig) -> int:
    with _engine(args) as eng:
        rows = eng.map(evaluate_scenario, [(spec, (), spec.scenarios.index(sc))
                                           for sc in scenarios])
    errors = [r["why"] for r in rows if r["why"].startswith("error:")]
    if len(errors) == len(rows):  # nothing judged: not a law missing a constraint
        raise UsageError(f"check: every drop failed: {errors[0].removeprefix('error: ')}")
    s = _table(spec.target, scenarios, rows, rig, args.objective)
    s.update(target="check", config=args.config)
    if args.json:
        print(_json(s))
    else:
        _print(s)
        bad = [f"{_label(r)}: {r['why']}" for r in rows if not r["feasible"]]
        print("feasible on every scenario" if not bad else
              f"INFEASIBLE on {len(bad)}/{len(rows)} scenarios: " + "; ".join(bad[:3])
              + ("; ..." if len(bad) > 3 else ""))
    return 0 if s["feasible"] else 1


def _table(target, scenarios, rows, rig, objective) -> dict:
    # a drop without a first peak (no impact, an error) leaves the aggregates undefined (None),
    # and is the worst scenario
    peaks = [r.get("first_peak_mq_mps2") for r in rows]
    lost = [i for i, p in enumerate(peaks) if p is None]
    worst = lost[0] if lost else max(range(len(rows)), key=lambda i: peaks[i])
    return {"label": target.label, "actuator": target.actuator,
            "controller": target.controller, "scenarios": describe(scenarios),
            "objective": objective,
            "value": None if lost else aggregate(peaks, objective),
            "worst_first_peak_mq_mps2": peaks[worst], "worst_scenario": _label(rows[worst]),
            "mean_first_peak_mq_mps2": None if lost else aggregate(peaks, "mean"),
            "max_stroke_m": max(r.get("max_stroke_m") or 0.0 for r in rows),
            "stroke_limit_m": rig.stroke_max - STROKE_MARGIN_M,
            "feasible": all(r["feasible"] for r in rows), "rows": rows}


def _summary(args, target, scenarios, res, rows, rig) -> dict:
    s = _table(target, scenarios, rows, rig, args.objective)
    s.update({"target": args.target, "rig": str(args.rig or default_rig_path()),
              "params": {k.split(":", 1)[1]: v for k, v in target.values(res.x).items()},
              "seed": args.seed, "budget": args.budget, "drops": res.drops,
              "generations": res.generations, "elapsed_s": round(res.elapsed_s, 1),
              "date": _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
              "history": res.history})
    return s


def _label(r: dict) -> str:
    return Scenario(r["height_m"], r["ms_scale"], r["seed"]).label


def _header(args, s: dict, what: str) -> str:
    cmd = "bench-tune " + " ".join(sys.argv[1:]) if sys.argv[0].endswith("bench-tune") else \
        f"bench-tune {args.target}"
    return "\n".join([
        f"# {what}, written by bench-tune (dropbench): {cmd}",
        f"# target: {s['label']} on rig {s['rig']}",
        f"# scenarios: {s['scenarios']}",
        f"# objective: {s['objective']} first peak of mq; hard constraints on every scenario: no "
        f"bounce, stroke <= {s['stroke_limit_m']:.2f} m,",
        "#   max |a_mq| after the window <= 1.005 x the first peak, actuator bounds",
        f"# result: worst {_num(s['worst_first_peak_mq_mps2'])} m/s^2 ({s['worst_scenario']}), "
        f"mean {_num(s['mean_first_peak_mq_mps2'])}, max stroke {s['max_stroke_m']:.3f} m, "
        f"feasible on all",
        f"# date: {s['date']}; optimiser seed {s['seed']}, {s['drops']} drops (budget "
        f"{s['budget']}) in {s['generations']} generations, {s['elapsed_s']:.0f} s", ""])


def _documents(args, target, x, s: dict, rig) -> dict[str, str]:
    """name -> file text: the controller config and/or the rig file of the result."""
    rig_over, cfg_over = target.overrides(x)
    out = {}
    if cfg_over:
        body = yaml.safe_dump(config_mapping(cfg_over), sort_keys=False)
        use = (f"# use: bench-sim / bench-compare --config FILE{' --rig RIG' if rig_over else ''}"
               f"; bench-campaign: a configuration's config: FILE; bench-run: as its config's "
               f"controller: section; --controller {target.controller} --actuator "
               f"{target.actuator}\n")
        out["config"] = _header(args, s, "Controller config (over controller/defaults.yaml)") \
            + use + body
    if rig_over:
        ddoc = yaml.safe_load(default_rig_path().read_text())
        doc = yaml.safe_load(Path(args.rig).read_text()) if args.rig else ddoc
        rdoc = rig_document(doc, ddoc, rig_over)
        rdoc["name"] = f"{rdoc.get('name', ddoc['name'])}, bench-tune {target.label}"
        body = yaml.safe_dump(rdoc, sort_keys=False)
        out["rig"] = _header(args, s, "Rig file") + "# use: --rig FILE (bench-sim, bench-run, " \
                                                    "bench-compare, bench-campaign)\n" + body
    return out


def _out_paths(args, target) -> dict[str, Path]:
    """document name -> the file it goes to: --out, and FILE.rig.yaml beside it when the target
    writes a config and a rig file (none without --out)."""
    if not args.out:
        return {}
    out = Path(args.out)
    names = [n for n, yes in (("config", target.writes_config()), ("rig", target.writes_rig()))
             if yes]
    return {n: out if (n == "config" or len(names) == 1) else out.with_suffix(".rig.yaml")
            for n in names}


def _write(args, target, x, s: dict, rig) -> list[str]:
    docs = _documents(args, target, x, s, rig)
    paths = []
    for name, p in _out_paths(args, target).items():
        try:
            p.write_text(docs[name])
        except OSError as e:
            raise UsageError(f"--out {p}: cannot write: {e.strerror or e}") from None
        paths.append(str(p))
    return paths


def _num(v, fmt: str = ".2f") -> str:
    """A value for the text report: "n/a" where there is none (a drop without a first peak)."""
    return "n/a" if v is None else format(v, fmt)


def _finite(v):
    """v with every float that is not finite as None: JSON has no inf or nan."""
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, dict):
        return {k: _finite(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_finite(x) for x in v]
    return v


def _json(obj) -> str:
    return json.dumps(_finite(obj), indent=1, allow_nan=False)


def _print(s: dict) -> None:
    print(f"{s['label']}: {s['objective']} first peak {_num(s['value'])} m/s^2 over "
          f"{s['scenarios']} (worst {_num(s['worst_first_peak_mq_mps2'])} at "
          f"{s['worst_scenario']})")
    if s.get("params"):
        print("params: " + ", ".join(f"{k} {v:g}" for k, v in s["params"].items()))
    if "budget" in s:
        d, b = s["drops"], s["budget"]
        print(f"drops {d} of the budget {b}, {s['generations']} generations after the initial "
              "population" + (f"; {d - b} over: the last generation cost more than the one "
                              "before" if d > b else ""))
    print(f"{'scenario':<28} {'peak':>7} {'stroke':>7} {'after/peak':>10}  constraints")
    for r in s["rows"]:
        if r.get("first_peak_mq_mps2") is None:
            print(f"{_label(r):<28} {r['why']}")
            continue
        print(f"{_label(r):<28} {r['first_peak_mq_mps2']:7.2f} {r['max_stroke_m']:7.3f} "
              f"{r['after_window_peak_mq_mps2'] / r['first_peak_mq_mps2']:10.3f}  "
              f"{'ok' if r['feasible'] else r['why']}")
    for p in s.get("out", []):
        print(f"wrote {p}")


def _bound(args, rig, cfg) -> int:
    if args.drop is not None:
        if not (math.isfinite(args.drop) and 0 < args.drop <= rig.drop_max):
            raise UsageError(f"--drop: must be in (0, {rig.drop_max:g}] m, got {args.drop!r}")
        scenarios = [Scenario(args.drop)]
    else:
        scenarios = load_scenarios(args.scenarios, rig)
    t0 = time.perf_counter()
    with _engine(args) as eng:  # cfg None: the defaults
        results = bound_scenarios(rig, scenarios, args.actuator or DEFAULT_ACTUATOR, cfg,
                                  eng.map)
    # a scenario without a bound is the worst; named without a seed: the bound has none (it runs
    # on the true state)
    worst = max(results, key=lambda r: (r.bound_first_peak_mq_mps2 is None,
                                        r.bound_first_peak_mq_mps2 or 0.0))
    out = worst.as_dict()
    out["elapsed_s"] = round(time.perf_counter() - t0, 2)
    if len(results) > 1:
        out["worst_scenario"] = Scenario(worst.drop_height_m, worst.ms_scale).drop_label
        out["passive_worst_first_peak_mq_mps2"] = max(r.passive_first_peak_mq_mps2
                                                      for r in results)
        out["scenarios"] = [r.as_dict() for r in results]
    if args.json:
        print(_json(out))
    else:
        for r in results:
            b = r.bound_first_peak_mq_mps2
            print(f"{Scenario(r.drop_height_m, r.ms_scale).drop_label:<22} passive "
                  f"{r.passive_first_peak_mq_mps2:6.2f}  bound "
                  + (f"{b:6.2f} ({100 * r.reduction:+.1f} %)  stroke {r.max_stroke_m:.3f}"
                     if b is not None else "none found"))
        if len(results) > 1:
            print(f"worst case: bound {_num(worst.bound_first_peak_mq_mps2)} at "
                  f"{out['worst_scenario']}, passive worst "
                  f"{out['passive_worst_first_peak_mq_mps2']:.2f}")
    return 0 if all(r.feasible for r in results) else 1


def main(argv=None) -> int:
    # RigError, ScenarioError, TargetError, the controller's ConfigError: ValueErrors
    return run_cli("bench-tune", _run, argv, (ValueError, OSError))


if __name__ == "__main__":
    sys.exit(main())
