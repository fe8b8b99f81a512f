"""The control tick compiled by numba from its one source (controller/tick.py and the component
functions it calls), so a stack's `step` costs one call of machine code instead of ~7 us of
interpreted Python, and an offline drop's control a fraction of what it did.

The compiled copies are twins of the modules' own functions sharing one namespace in which each
name is bound to its compiled twin (numba resolves a callee through its caller's globals), so
the modules' functions stay plain Python: the standalone classes (PID, SlidingMode, ...) run them
as they are, and DROPBENCH_NO_NUMBA=1 (or numba not importable) makes the stacks run them too.
tests/controller/test_controller_compiled.py checks both paths give the same commands bit for bit.

numba is imported at the first stack built, never by importing the package; the kernel is
compiled (or loaded from numba's cache) then, not at a first tick.

numba's cache knows a function's own file, not its callees' (compiled into it) nor the constants
it froze: each twin's name carries a hash of the package's sources, so an edit to any of them
compiles anew instead of loading stale machine code.
"""
from __future__ import annotations

import hashlib
import os
import pathlib
import threading
import types

from . import estimator, impact, pid, semi_active, smc, tick, valve_inverse

# Every function the tick reaches, by module (each name unique across them: one namespace).
_FUNCTIONS = {
    estimator: ("est_step", "est_x"),
    impact: ("_contact_step", "impact_step"),
    pid: ("_pid_coeffs", "pid_start", "pid_step"),
    smc: ("_ramp", "_profile", "_stop_time", "_travel", "design_trajectory", "smc_start",
          "smc_desired", "smc_step"),
    semi_active: ("clip_active", "clip_semi", "semi_bounds"),
    valve_inverse: ("_orifice_force", "_orifice_current_for", "_bracket", "_table_f_at",
                    "_table_column", "_table_force", "_table_current_for", "valve_force",
                    "valve_f_closed", "valve_current_for", "shaper_reset", "shaper_step"),
    tick: ("_failsafe", "stack_tick", "_estimate", "_anchor_step", "_pid_error", "_law_start",
           "_smc_start", "_law",
           "_law_force", "_active_lo", "_semi_command"),
}

_kernel = None  # the compiled functions once built, False once known to be unavailable
_lock = threading.Lock()


def _namespace() -> dict:
    env: dict = {}
    for mod in _FUNCTIONS:
        for name, value in vars(mod).items():
            if name in env and env[name] is not value and not name.startswith("__"):
                raise AssertionError(f"controller.compiled: {name} in two modules")
            env[name] = value
    return env


def sources_hash(files) -> str:
    """A twin's tag: a hash of the files (names and contents) its machine code is made of."""
    h = hashlib.sha256()
    for f in files:
        h.update(f.name.encode() + b"\0" + f.read_bytes())
    return h.hexdigest()[:16]


def _sources_hash(root: pathlib.Path = pathlib.Path(__file__).parent) -> str:
    return sources_hash(sorted(root.glob("*.py")))


def njit_twin(numba, fn, env: dict, tag: str):
    """`numba.njit` (cached) of a twin of `fn`: its code with `env` for globals and `tag` in its
    name (the hash of the sources it reaches: numba's cache is keyed by a function's name and
    own file). Without a writable cache location it is compiled in every process instead."""
    twin = types.FunctionType(fn.__code__, env, fn.__name__, fn.__defaults__)
    twin.__qualname__, twin.__module__ = f"{fn.__qualname__}_{tag}", fn.__module__
    try:
        return numba.njit(cache=True)(twin)
    except RuntimeError:
        return numba.njit()(twin)


def _compile():
    try:
        import numba
        import numpy as np
    except ImportError:
        return None
    env = _namespace()
    tag = _sources_hash()
    for mod, names in _FUNCTIONS.items():
        for name in names:
            env[name] = njit_twin(numba, getattr(mod, name), env, tag)
    k = types.SimpleNamespace(stack_tick=env["stack_tick"])
    # Compile (or load from the cache) now, never at a first tick: the types the stacks pass.
    s, p = np.zeros(tick.S_SIZE), np.zeros(tick.P_SIZE)
    tab = tuple(np.array(a, dtype=float) for a in valve_inverse.NO_TABLE)
    k.stack_tick(s, p, *tab, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, True, True, 1e-3, False)
    return k


def kernel():
    """The compiled tick (`.stack_tick`), compiled / loaded on the first call; or None: pure
    Python."""
    global _kernel
    with _lock:
        if _kernel is None:
            disabled = os.environ.get("DROPBENCH_NO_NUMBA", "") not in ("", "0")
            _kernel = (None if disabled else _compile()) or False
    return _kernel or None
