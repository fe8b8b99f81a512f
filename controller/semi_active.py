"""What the actuator can do with a target force (on ms, > 0 pushes ms up).

- active (simulation only): any sign, |F| <= force_max.
- semi-active: the servo valve only adds dissipation: its force has the sign of v_rel and a
  magnitude between 0 (valve open) and F_closed(|v_rel|) (valve closed). At v_rel = 0 it can do
  nothing at all.

`clip_*` return (force, reachable): reachable is False when the target had to be clipped.
"""
from __future__ import annotations


def clip_active(target: float, force_max: float) -> tuple[float, bool]:
    if target > force_max:
        return force_max, False
    if target < -force_max:
        return -force_max, False
    if target != target:
        return 0.0, False
    return target, True


def clip_semi(target: float, v_rel: float, f_closed: float) -> tuple[float, bool]:
    """Clip a valve force target to [0, F_closed] in the dissipative direction of v_rel."""
    if target != target:
        return 0.0, False
    if v_rel > 0.0:
        if target < 0.0:
            return 0.0, target > -1e-9
        if target > f_closed:
            return f_closed, False
        return target, True
    if v_rel < 0.0:
        if target > 0.0:
            return 0.0, target < 1e-9
        if target < -f_closed:
            return -f_closed, False
        return target, True
    return 0.0, target == 0.0


def semi_bounds(v_rel: float, f_closed: float) -> tuple[float, float]:
    """[lo, hi] of the valve force at v_rel (for anti-windup of a law driving the valve)."""
    if v_rel > 0.0:
        return 0.0, f_closed
    if v_rel < 0.0:
        return -f_closed, 0.0
    return 0.0, 0.0
