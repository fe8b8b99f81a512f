"""bench-perf sections: each module measures one part of the stack against a same-run reference.

Every `run(...)` returns a plain dict (JSON-ready) and asserts nothing; `bench/cli_perf.py` prints
and judges them against the targets of docs/performance.md.
"""
