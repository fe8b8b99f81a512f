"""The compiled closed loop of an offline drop (bench/offline_loop.py) against the per-tick path
(the plant's compiled tick, the control called from Python each tick): the same traces, metrics,
plant and stack state, bit for bit, for every law on both actuators."""
import numpy as np
import pytest

from bench.offline import make_control
from controller.compiled import kernel
from sim_plant.offline import TRACE_KEYS, run_drop
from sim_plant.rig import load_rig
from sim_plant.sensors import SensorSuite

RIG = load_rig()
needs_jit = pytest.mark.skipif(kernel() is None, reason="numba not importable or DROPBENCH_NO_NUMBA")


def _drop(name, actuator, cfg, height, loop: bool, seed: int):
    stacks = []
    ctl = make_control(name, actuator, RIG, config=cfg, drop_height=height, stack_out=stacks)
    calls = [0]
    per_tick = ctl.step_values

    def counted(*a):
        calls[0] += 1
        return per_tick(*a)

    ctl.step_values = counted
    if not loop:
        del ctl.run_ticks
    res = run_drop(RIG, height, control=ctl, actuator=actuator, substeps=2,
                   sensors=SensorSuite(RIG, seed=seed))
    return res, stacks[0], calls[0]


# the passive plant takes the passive stack only
CASES = [(n, a) for n in ("passive", "pid-ms", "pid-mq", "smc")
         for a in ("active", "semi-active", "passive") if a != "passive" or n == "passive"]


@needs_jit
@pytest.mark.parametrize("name,actuator", CASES)
def test_the_compiled_loop_is_the_per_tick_path_bit_for_bit(name, actuator):
    cfg = {"semi_active": {"valve_model": "table"}} if name == "pid-ms" else None
    for height, seed in ((0.4, 3), (0.682, 4)):
        a, sa, na = _drop(name, actuator, cfg, height, True, seed)
        b, sb, nb = _drop(name, actuator, cfg, height, False, seed)
        assert na == 0 and nb == len(b.traces["t"])  # the loop really ran, and the other not
        for key in TRACE_KEYS:
            assert np.array_equal(a.traces[key], b.traces[key]), key
        assert repr(a.metrics) == repr(b.metrics)
        ia, ib = sa.internals, sb.internals
        assert repr(ia) == repr(ib)
        assert ia["impact"] and (ia["current"] > 0.0) == (actuator == "semi-active")
