"""Offline sweeps: a table of cases (one simulated drop each) in, a table of results out, on Dask.

    from bench.sweep import Engine, write_table
    cases = [{"height_m": 0.4, "controller": "pid-mq", "actuator": "semi-active", "seed": s,
              "config_overrides": {"pid-mq.kp": kp}, "label": f"kp={kp:g}"}
             for kp in (120.0, 240.0, 360.0) for s in range(5)]
    with Engine() as eng:                 # LocalCluster(os.cpu_count() workers) on 127.0.0.1
        rows = eng.run_cases(cases)       # one dict per case, in order; no traces
    write_table(rows, "sweep.csv")        # pandas.read_csv("sweep.csv") / polars.read_csv
    # rows[i]: the case's scalar keys, "config:pid-mq.kp", "rig:suspension.ks" (overrides
    # flattened), the bench-sim metrics (first_peak_mq_mps2, max_stroke_m, bounce, endstop_hit,
    # peak_suspension_force_N, ...), after_window_ratio, outcome ("ok" | "error"), error.

- `Engine(workers=None, scheduler=None, *, backend=None, chunk_s=2.0, dashboard_address=None)`:
  a context manager. By default a Dask `LocalCluster` (one single-threaded worker process per
  core, bound to 127.0.0.1, no dashboard); `scheduler="tcp://HOST:8786"` uses an existing
  cluster instead (same code; its workers need dropbench installed); `workers=0` runs serially in
  this process; `backend="pool"` a plain process pool (the same interface and results; also the
  fallback when dask is not installed). Each worker warms the compiled plant once at start.
- `engine.map(func, items, chunk=None, progress=None) -> list`: results in input order; func is
  a module-level (picklable) function; items go out in chunks of ~chunk_s of work (sized from a
  first probe chunk) unless `chunk` fixes the count. `engine.imap(...)` yields (index, result)
  as chunks complete; `engine.imap_chunks(..., in_flight=N)` yields (start, results) per chunk
  and submits the next only once a chunk is taken (the campaign runner: a drop per chunk, one
  in flight per worker, each committed before the next goes out).
- `engine.run_cases(cases, chunk=None, progress=None) -> list[dict]`: `map(run_case, cases)`,
  each case checked first (`CaseError`, one line, before anything runs).
- `run_case(case) -> dict`, `check_case(case)`: bench/sweep/cases.py lists the case keys.
  A drop that fails is a row with outcome "error" and its one-line reason; the sweep goes on.
- `check_scheduler(address)`: the address parsed and answering within 5 s, else
  `SchedulerError` (one line): bench-campaign and bench-tune check `--scheduler` before anything.
- `write_table(rows, path)` (.csv, or .parquet with pyarrow), `read_csv(path)`, `to_csv(rows)`.

Results depend only on the cases: the sensor-noise seed is the case's, never the worker's, so
1, 2 or N workers give byte-identical tables (tests/campaign/test_sweep_engine.py).
"""
from .cases import CASE_DEFAULTS, CaseError, check_case, run_case
from .engine import Engine
from .scheduler import SchedulerError, check_scheduler
from .table import METRIC_COLUMNS, columns, read_csv, to_csv, write_table

__all__ = ["CASE_DEFAULTS", "CaseError", "Engine", "METRIC_COLUMNS", "SchedulerError", "check_case",
           "check_scheduler", "columns", "read_csv", "run_case", "to_csv", "write_table"]
