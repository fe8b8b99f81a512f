"""The compiled control tick (controller/compiled.py) against its Python original: the same
commands and the same internals, bit for bit, for every law on both actuators, over a drop with
faults injected (invalid, NaN, implausible samples, the LVDT lost, clock faults) and the ideal
state."""
import math
import pathlib
import shutil

import numpy as np
import pytest

from bench.offline import rig_stack, tare_samples
from controller import compiled, tick
from controller.compiled import kernel
from controller.types import Measurement
from sim_plant.rig import load_rig

RIG = load_rig()
needs_jit = pytest.mark.skipif(kernel() is None, reason="numba not importable or DROPBENCH_NO_NUMBA")


def _samples(seed: int) -> list:
    """A 0.4 m drop's sensor samples (the closed loop's own, passive), with faults."""
    from sim_plant.offline import run_drop
    tr = run_drop(RIG, 0.4, substeps=2, duration=0.8).traces
    rng = np.random.default_rng(seed)
    out = []
    for k in range(len(tr["t"])):
        vals = [float(tr[key][k]) for key in ("meas_acc_mq", "meas_acc_ms", "meas_acc_mns",
                                               "meas_force", "meas_stroke")]
        valid, ok = True, True
        r = rng.random()
        if r < 0.02:
            valid = False
        elif r < 0.03:
            vals[rng.integers(5)] = math.nan
        elif r < 0.04:
            vals[rng.integers(5)] = 1e9
        elif r < 0.05 and k > 400:
            ok = False  # the LVDT flagged
        out.append((Measurement(float(tr["t"][k]), *vals, valid, ok),
                    0.0 if r > 0.995 else 1e-3))
    return out


def _python_twin(stack):
    """The same stack on plain lists and the module's own `stack_tick`."""
    stack._tick = tick.stack_tick
    stack._s, stack._p = stack._s.tolist(), stack._p.tolist()
    stack._tables = tuple(a.tolist() for a in stack._tables)
    return stack


def _same(a, b):
    return a == b or (a != a and b != b)


# the valve table is the semi-active actuator's
CASES = [(n, a, v) for n in ("passive", "pid-ms", "pid-mq", "smc")
         for a in ("active", "semi-active") for v in ("estimate", "ideal", "table")
         if v != "table" or a == "semi-active"]


@needs_jit
@pytest.mark.parametrize("name,actuator,variant", CASES)
def test_compiled_and_python_ticks_agree_bit_for_bit(name, actuator, variant):
    cfg = {"semi_active": {"valve_model": "table"}} if variant == "table" else None
    a = rig_stack(name, actuator, RIG, cfg)
    b = _python_twin(rig_stack(name, actuator, RIG, cfg))
    for st in (a, b):
        st.tare(tare_samples(RIG, 0.4))
        st.release(0.0, (0.4, 0.4, 0.4))
    ideal = variant == "ideal"
    n_cmd = 0
    for k, (m, dt) in enumerate(_samples(hash((name, actuator, variant)) % 1000)):
        state = ((0.4, 0.4 - 1e-4 * k, 0.4, 0.0, -1e-3 * k, 0.0), 1e-4 * k, 1e-3) if ideal else None
        ca, cb = a.step(m, dt, state), b.step(m, dt, state)
        assert ca == cb, f"tick {k}: {ca} != {cb}"
        ia, ib = a.internals, b.internals
        assert ia.keys() == ib.keys() and all(_same(ia[key], ib[key]) for key in ia), f"tick {k}"
        n_cmd += ca.enable
    assert a.internals["impact"] and a.internals["implausible"] > 0
    assert n_cmd > 100 or name == "passive"


def test_an_edit_to_any_controller_source_changes_the_kernels_names(tmp_path):
    """numba's cache is keyed by a function's own file: the twins' names carry a hash of every
    controller source, so an edited callee cannot be served stale from the cache."""
    src = pathlib.Path(compiled.__file__).parent
    for f in src.glob("*.py"):
        shutil.copy(f, tmp_path / f.name)
    h0 = compiled._sources_hash(tmp_path)
    assert h0 == compiled._sources_hash(src)
    smc = tmp_path / "smc.py"
    smc.write_text(smc.read_text().replace("/ 6.0", "/ 6.000"))
    assert compiled._sources_hash(tmp_path) != h0
