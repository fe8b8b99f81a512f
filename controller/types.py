"""Values exchanged with the control stack (docs/architecture.md, "controller").

Plain frozen dataclasses with slots: cheap to build every tick, hashable, comparable bit for bit
(replay compares commands with ==).
"""
from __future__ import annotations

from dataclasses import dataclass

MODE_PASSIVE = 0   # fail-safe / passive: valve current 0, active force 0
MODE_SEMI = 1      # semi-active: valve current in mA
MODE_ACTIVE = 2    # ideal active force (simulation only)


@dataclass(frozen=True, slots=True)
class Measurement:
    """One calibrated sensor sample, SI. Accelerometers as specific force (+g at rest, 0 in free
    fall); force = damper force on ms (> 0 pushes ms up); stroke > 0 in compression."""
    t: float
    acc_mq: float
    acc_ms: float
    acc_mns: float
    force: float
    stroke: float
    valid: bool = True


@dataclass(frozen=True, slots=True)
class Command:
    """What the stack asks of the actuator for the coming tick (held: zero-order hold).

    target_force_N: the law's force on ms (before the actuator constraint); force_N: the force the
    actuator is asked for (active) or the valve force the current aims at (semi-active);
    reachable: False when the constraint or the valve inverse had to clip the target.
    """
    current_mA: float = 0.0
    force_N: float = 0.0
    enable: bool = False
    mode: int = MODE_PASSIVE
    target_force_N: float = 0.0
    reachable: bool = True


FAILSAFE = Command()
