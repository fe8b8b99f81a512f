"""Drop logs for the bench-identify tests: the benchmark's "real" rig and drop maker (lockstep,
in-process, deterministic), so tests and benchmark measure the same case."""
from bench.perf.identify_fit import DROPS, TRUTH, make_log, truth_rig_doc  # noqa: F401
