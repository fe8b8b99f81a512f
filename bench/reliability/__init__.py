"""The fault-catalogue harness: the cases (`cases`), one case run and judged (`harness`), what a
run's log shows (`analyse`), bench-run's own process faults (`process`), docs/reliability.md
(`report`). The CLI is `bench.cli_reliability` (`bench-reliability`)."""
from .analyse import analyse, replay_check
from .cases import BASE_CFG, CASES, CONTROLLER, DROP_M, RATE_HZ, SAFE_CYCLES, T_FAULT, Case, t_of
from .harness import Row, judge, run_case
from .process import disk_full_case, run_process_faults, signal_case, unwritable_case
from .report import table, write_doc

__all__ = ["analyse", "replay_check", "BASE_CFG", "CASES", "CONTROLLER", "DROP_M", "RATE_HZ",
           "SAFE_CYCLES", "T_FAULT", "Case", "t_of", "Row", "judge", "run_case",
           "disk_full_case", "run_process_faults", "signal_case", "unwritable_case", "table",
           "write_doc"]
