"""An offline drop's ticks in one compiled loop: the plant's drop tick (sim_plant), the control
stack's tick (controller) and the actuator's command, without a return to Python per tick.

`sim_plant.offline.run_drop` calls a control's `run_ticks` with its compiled plant functions when
the control has one (else it calls the control every tick); `bench.offline.make_control` gives
its controls one, running the loop built here, when the stack's tick is compiled too. The loop
calls the packages' own compiled functions, so a drop gives the same numbers as the per-tick
path, bit for bit (tests/bench/test_offline_loop.py); it only saves the interpreter's ~5 us a
tick between them, most of an offline drop's time.

Its twin's name carries a hash of the sources it reaches (sim_plant, controller, this file):
numba's cache knows only a function's own file.
"""
from __future__ import annotations

import pathlib
import threading

from sim_plant.offline import ACT_FORCE, ACT_VALVE
from sim_plant.trace import R_CURRENT, R_FORCE_CMD

# What the loop calls, bound to the packages' compiled functions in its twin's namespace
# (`_compile`); the plain function is never run.
drop_tick = stack_tick = valve_cmd = active_cmd = None


def _closed_loop(rows, st, noise, nsub, p, tab, mode, ks, tl, act, imax, half, fmax, i_eff, u,
                 play, s, cp, tc, sp, tf, dt):
    """Every tick of the drop: rows, st, noise, nsub, p, tab, mode, ks as `_drop_tick` takes
    them; act, imax, half, fmax, play: the actuator's command law and its play state; s, cp, tc,
    sp, tf: the stack's vectors; dt its period. -> (i_eff, u, play) after the last tick."""
    n = len(tl)
    last = n - 1
    cur = force = 0.0
    for k in range(n):
        a0, a1, a2, a3, a4 = drop_tick(rows, k, st, noise, nsub, i_eff, u, cur, force, p, tab,
                                       mode, ks)
        fs, i, f, _m, _t, _ok = stack_tick(s, cp, tc, sp, tf, tl[k], a0, a1, a2, a3, a4, True,
                                           True, dt, False)
        on = not fs
        if on:
            cur, force = i, f
        else:
            cur = force = 0.0
        if k < last:  # the plant's _apply: the command held over the coming tick
            if act == ACT_VALVE:
                play, i_eff = valve_cmd(cur, on, play, imax, half)
            elif act == ACT_FORCE:
                u = active_cmd(force, on, fmax)
    rows[last, R_CURRENT] = cur
    rows[last, R_FORCE_CMD] = force
    return i_eff, u, play


_loop = None  # the compiled loop once built, False once known to be unavailable
_lock = threading.Lock()


def compiled_loop(plant):
    """`_closed_loop` compiled on the plant's compiled functions (`plant`: the namespace
    run_drop passes to `run_ticks`) and the stack's, or None when the stack's run in Python."""
    global _loop
    with _lock:
        if _loop is None:
            _loop = _compile(plant) or False
    return _loop or None


def _compile(kp):
    from controller.compiled import kernel, njit_twin, sources_hash
    kc = kernel()
    if kc is None:
        return None
    import numba
    env = dict(globals(), drop_tick=kp.drop_tick, valve_cmd=kp.valve_cmd,
               active_cmd=kp.active_cmd, stack_tick=kc.stack_tick)
    here = pathlib.Path(__file__)
    files = [f for d in ("sim_plant", "controller")
             for f in sorted((here.parent.parent / d).glob("*.py"))]
    return njit_twin(numba, _closed_loop, env, sources_hash([*files, here]))
