"""Values exchanged with the control stack (docs/architecture.md, "controller").

Plain frozen dataclasses with slots: cheap to build every tick, hashable, comparable bit for bit
(replay compares commands with ==).
"""
from __future__ import annotations

from dataclasses import MISSING, dataclass, fields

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
    lvdt_ok: bool = True  # False: the sender flagged the stroke invalid (the other channels hold)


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


def _fast_init(cls):
    """Replace a frozen slotted dataclass's __init__ by one that stores each field through its
    slot descriptor. The generated one goes through object.__setattr__ per field (to get past
    the frozen __setattr__), which makes a Measurement or a Command cost 1.5-2 us to build; this
    is about 3x cheaper and behaves the same (same signature and defaults, still frozen)."""
    params, body, ns = [], [], {}
    for f in fields(cls):
        if f.default is not MISSING:
            ns[f"_d_{f.name}"] = f.default
            params.append(f"{f.name}=_d_{f.name}")
        else:
            params.append(f.name)
        ns[f"_set_{f.name}"] = getattr(cls, f.name).__set__
        body.append(f"    _set_{f.name}(self, {f.name})")
    src = f"def __init__(self, {', '.join(params)}):\n" + "\n".join(body)
    exec(src, ns)
    init = ns["__init__"]
    init.__qualname__ = f"{cls.__qualname__}.__init__"
    init.__doc__ = cls.__init__.__doc__
    cls.__init__ = init
    return cls


_fast_init(Measurement)
_fast_init(Command)

FAILSAFE = Command()
