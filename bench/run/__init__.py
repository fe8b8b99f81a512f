"""One drop test (bench-run): `DropRun(cfg, drop, controller, actuator, out_dir).execute()`.

drop.py orchestrates a drop; cycle.py is one control cycle (read -> supervise -> update ->
write -> record); procedure.py the per-state handlers (preflight, arm, release, settle);
progress.py the run's mutable state; plant_host.py the simulated plant; realtime.py the
real-time loop's pacing; records.py the log's JSON records; metrics.py the drop metrics from
decoded samples; result.py RunResult and RunError.
"""
from .drop import VERSION, DropRun
from .metrics import frame_metrics
from .realtime import LOG_GUARD_S, SLEEP_SHARE, SPIN_RESERVE_S, log_pacing, realtime_loop, set_fifo
from .result import RunError, RunResult

__all__ = ["DropRun", "RunResult", "RunError", "realtime_loop", "log_pacing", "set_fifo",
           "frame_metrics", "SLEEP_SHARE", "LOG_GUARD_S", "SPIN_RESERVE_S", "VERSION"]
