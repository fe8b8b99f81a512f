"""The numba-compiled RK4 substep loop (sim_plant/_rk4jit.py) against the pure-Python one, and
`Plant.advance` (n ticks in one call) against n calls of `Plant.step`."""
import dataclasses
import os
import pathlib
import subprocess
import sys

import numpy as np
import pytest
import test_sim_nonlinear as nl_tests
import test_sim_physics as phys_tests

from sim_plant import _rk4jit
from sim_plant.offline import run_drop
from sim_plant.rig import load_rig
from sim_plant.stepper import Plant
from sim_plant.valve import ActuatorCommand

RIG = load_rig()
HAVE_JIT = _rk4jit.kernel() is not None
needs_jit = pytest.mark.skipif(not HAVE_JIT, reason="numba not importable or DROPBENCH_NO_NUMBA")


@pytest.fixture
def pure_python(monkeypatch):
    """Plants built inside the test take the pure-Python substep loop."""
    monkeypatch.setattr(_rk4jit, "_kernel", False)


def _commands(actuator):
    """A 1.5 s command sequence per tick (k): a valve current ramp/steps, or an active force."""
    def cmd(k):
        if actuator == "semi-active":
            if k < 200:
                return ActuatorCommand()
            frac = (0.0, 0.35, 0.8, 0.2, 1.2)[(k // 60) % 5]
            return ActuatorCommand(current_mA=frac * RIG.valve.i_sat_mA, enable=True)
        if actuator == "active":
            return ActuatorCommand(force_N=400.0 * ((k // 50) % 3 - 1), enable=True)
        return ActuatorCommand()
    return cmd


def _drop(model, actuator, jit, substeps=10):
    p = Plant(RIG, 0.4, model=model, actuator=actuator, substeps=substeps)
    if not jit:
        p._kernel = None
    cmd = _commands(actuator)
    for k in range(1500):
        p.step(1e-3, cmd(k))
    return p


@needs_jit
@pytest.mark.parametrize("model", ["linear", "nonlinear"])
@pytest.mark.parametrize("actuator", ["passive", "semi-active", "active"])
@pytest.mark.parametrize("substeps", [1, 10])
def test_compiled_and_pure_paths_agree_after_a_full_drop(model, actuator, substeps):
    a, b = _drop(model, actuator, True, substeps), _drop(model, actuator, False, substeps)
    assert a._kernel is not None and b._kernel is None
    # the per-tick call really is the Python one on b (it is picked once, when the path is set)
    assert b._tick[0] is _rk4jit._tick and a._tick[0] is not _rk4jit._tick
    assert all(isinstance(v, float) for v in a.x)
    assert a.x == pytest.approx(b.x, rel=1e-9, abs=1e-12)
    assert a.t == pytest.approx(b.t, rel=1e-12)
    assert a.impact_time == pytest.approx(b.impact_time, rel=1e-9)
    assert a.impact_speed == pytest.approx(b.impact_speed, rel=1e-9)
    assert (a.bounced, a.endstop_hit) == (b.bounced, b.endstop_hit)
    ta, tb = a.truth, b.truth
    assert ta.acc == pytest.approx(tb.acc, rel=1e-9, abs=1e-9)
    assert ta.energy_residual_J == pytest.approx(tb.energy_residual_J, rel=1e-6, abs=1e-9)


@needs_jit
@pytest.mark.parametrize("actuator", ["passive", "semi-active"])
def test_endstop_and_bounce_flags_agree(actuator):
    """A soft, lightly damped rig from 0.76 m hits the end stop and bounces: on both paths."""
    soft = dataclasses.replace(RIG, xi_compression=0.1, xi_extension=0.05, ks=4000.0)
    runs = []
    for jit in (True, False):
        p = Plant(soft, 0.76, actuator=actuator, substeps=2)
        if not jit:
            p._kernel = None
        for _ in range(1500):
            p.step(1e-3, ActuatorCommand(current_mA=0.5 * RIG.valve.i_sat_mA, enable=True))
        runs.append((p.endstop_hit, p.bounced, p.impact_time, p.x))
    assert runs[0][:2] == runs[1][:2] == (True, True)
    assert runs[0][2] == pytest.approx(runs[1][2], rel=1e-9)
    assert runs[0][3] == pytest.approx(runs[1][3], rel=1e-9, abs=1e-12)


@needs_jit
def test_run_drop_closed_loop_agrees(monkeypatch):
    from bench.offline import make_control
    out = []
    for jit in (True, False):
        if not jit:
            monkeypatch.setattr(_rk4jit, "_kernel", False)
        ctl = make_control("pid-mq", "semi-active", RIG, drop_height=0.4)
        out.append(run_drop(RIG, 0.4, control=ctl, actuator="semi-active", substeps=2))
    a, b = out
    for key in ("zq", "zmns", "acc_mq", "spool", "current_mA"):
        assert a.traces[key] == pytest.approx(b.traces[key], rel=1e-9, abs=1e-9)
    assert a.metrics["first_peak_mq_mps2"] == pytest.approx(b.metrics["first_peak_mq_mps2"],
                                                            rel=1e-9)


def _trace(p, chunks):
    """Drive p through chunks [(n_ticks, cmd)] with `advance`: (states, flags)."""
    rows = [p.advance(n, 1e-3, cmd) for n, cmd in chunks]
    return np.vstack(rows), (p.x, p.t, p.impact_time, p.impact_speed, p.bounced, p.endstop_hit)


def _stepped(p, chunks):
    rows = []
    for n, cmd in chunks:
        for _ in range(n):
            p.step(1e-3, cmd)
            rows.append(p.x)
    return np.array(rows), (p.x, p.t, p.impact_time, p.impact_speed, p.bounced, p.endstop_hit)


SOFT = dataclasses.replace(RIG, xi_compression=0.1, xi_extension=0.05, ks=4000.0)


@pytest.mark.parametrize("jit", [pytest.param(True, marks=needs_jit), False])
@pytest.mark.parametrize("model", ["linear", "nonlinear"])
@pytest.mark.parametrize("actuator", ["passive", "semi-active", "active"])
def test_advance_is_bit_for_bit_n_steps(jit, model, actuator):
    """Chunks of held commands (one tick, a few, hundreds; impact inside a chunk): advance gives
    exactly the states, time and impact of stepping tick by tick."""
    cmd = _commands(actuator)
    chunks = [(1, cmd(0)), (7, cmd(0)), (250, cmd(300)), (1, cmd(360)), (600, cmd(420)),
              (641, cmd(480))]
    runs = []
    for f in (_trace, _stepped):
        p = Plant(RIG, 0.4, model=model, actuator=actuator, substeps=2)
        if not jit:
            p._kernel = None
        runs.append(f(p, chunks))
    (ya, fa), (yb, fb) = runs
    assert ya.shape == (1500, 9)
    assert np.array_equal(ya, yb)
    assert fa == fb
    assert fa[2] is not None and 0.259 < fa[2] < 0.859  # the impact fell inside a long chunk


@pytest.mark.parametrize("jit", [pytest.param(True, marks=needs_jit), False])
def test_advance_flags_endstop_bounce_and_held(jit):
    """The soft rig from 0.76 m hits the end stop and bounces; a hanging rig only moves its spool:
    advance agrees with step on both, flags included."""
    on = ActuatorCommand(current_mA=0.5 * RIG.valve.i_sat_mA, enable=True)
    runs = []
    for f in (_trace, _stepped):
        p = Plant(SOFT, 0.76, actuator="semi-active", substeps=2, held=True)
        if not jit:
            p._kernel = None
        ya, _ = f(p, [(40, on)])
        p.release()
        yb, flags = f(p, [(1500, on)])
        runs.append((ya, yb, flags))
    assert np.array_equal(runs[0][0], runs[1][0]) and np.array_equal(runs[0][1], runs[1][1])
    assert runs[0][2] == runs[1][2]
    held = runs[0][0]
    assert np.all(held[:, :6] == held[0, :6]) and held[-1, 6] > held[0, 6]  # only the spool
    assert runs[0][2][4:] == (True, True)  # bounced, end stop hit


def test_advance_zero_ticks_and_bad_count():
    p = Plant(RIG, 0.4)
    x0 = p.x
    assert p.advance(0, 1e-3).shape == (0, 9) and p.x == x0 and p.t == 0.0
    with pytest.raises(ValueError, match="n_ticks"):
        p.advance(-1, 1e-3)


@needs_jit
def test_one_code_and_no_compile_inside_a_tick():
    """The compiled loops are the module's own functions (one piece of code); building a Plant
    compiled (or loaded) the per-tick loops for the very types a tick passes, so stepping in every
    phase (held, free fall, contact, valve on) adds no signature, i.e. never compiles."""
    k = _rk4jit.kernel()
    for name in ("tick", "ticks", "substeps", "observe", "deriv", "drop_tick", "sense"):
        assert getattr(k, name).py_func.__code__ is getattr(_rk4jit, "_" + name).__code__
    for model in ("linear", "nonlinear"):
        p = Plant(RIG, 0.4, model=model, actuator="semi-active", held=True)
        before = (len(k.tick.signatures), len(k.substeps.signatures))
        for i in range(400):
            if i == 20:
                p.release()
            p.step(1e-3, ActuatorCommand(current_mA=float(i % 30), enable=i > 100))
        assert p.impact_time is not None
        assert (len(k.tick.signatures), len(k.substeps.signatures)) == before == (1, 1)


@needs_jit
@pytest.mark.parametrize("model", ["linear", "nonlinear"])
@pytest.mark.parametrize("actuator", ["passive", "semi-active", "active"])
def test_compiled_observation_and_derivative_are_python_bit_for_bit(model, actuator):
    """The truth of a tick comes from the compiled `_observe`: over random states (free fall,
    tyre contact beyond the table, end stop, spool outside 0..1) it equals the Python function
    exactly, as does the right-hand side. (A `** 2` compiled to a product differs from CPython's
    pow in ~1 of 1000 squares, which is why the laws square by products; this many states would
    catch one.)"""
    from sim_plant.models import System
    k = _rk4jit.kernel()
    sysm = System(RIG, model, actuator)
    (pk, tk, mode), (pp, tp, _) = (sysm.params(compiled=c) for c in (True, False))
    rng = np.random.default_rng(11)
    scale = np.array([0.1, 0.1, 0.05, 3.0, 3.0, 3.0, 0.8, 50.0, 100.0])
    for row in rng.standard_normal((3000, 9)) * scale + [0.0, 0.0, -0.01, 0, 0, 0, 0.5, 0, 50.0]:
        x = tuple(row.tolist())
        i_eff, u = float(abs(row[7])) * 0.5, float(row[8]) * 10.0
        assert k.observe(x, i_eff, u, pk, tk, mode) == _rk4jit._observe(x, i_eff, u, pp, tp, mode)
        assert k.deriv(x, i_eff, u, pk, tk, mode) == _rk4jit._deriv(x, i_eff, u, pp, tp, mode)


def test_an_edit_to_the_trace_layout_changes_the_kernels_names(tmp_path):
    """numba's cache is keyed by a function's name and own file: the compiled copies' names
    carry a hash of _rk4jit.py and trace.py (whose row indices they freeze as constants), so
    an edited layout cannot be served stale from the cache."""
    import shutil

    from sim_plant import trace
    files = [shutil.copy(m.__file__, tmp_path / pathlib.Path(m.__file__).name)
             for m in (_rk4jit, trace)]
    h0 = _rk4jit._sources_tag(files)
    assert h0 == _rk4jit._sources_tag()
    t = pathlib.Path(files[1])
    t.write_text(t.read_text() + "\n# an edit\n")
    assert _rk4jit._sources_tag(files) != h0
    k = _rk4jit.kernel()
    if k is not None:  # the compiled functions are the tagged copies
        assert k.tick.py_func.__qualname__ == f"_tick_{h0}"


def test_processes_that_do_not_step_do_not_import_numba():
    """Importing the physics, the offline tools and the CLIs' modules costs no numba import (it is
    paid by the first Plant)."""
    code = ("import sys, sim_plant.stepper, sim_plant.offline, sim_plant.node, bench.offline, "
            "bench.cli_sim, bench.cli_run, bench.cli_perf; print('numba' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout
    assert out.strip() == "False"


# The physics invariants (tests/sim_plant/test_sim_physics.py, test_sim_nonlinear.py run them on
# the default path, compiled where numba is installed) once more on the pure-Python path.

def test_physics_free_fall_pure(pure_python):
    phys_tests.test_free_fall_impact_time_and_speed(0.4)
    assert Plant(RIG, 0.4)._kernel is None


@pytest.mark.parametrize("actuator", ["passive", "semi-active", "active"])
def test_physics_at_rest_pure(pure_python, actuator):
    phys_tests.test_rig_at_rest_stays_at_rest(actuator)


@pytest.mark.parametrize("h,actuator,cmd", [
    (0.4, "passive", ActuatorCommand()),
    (0.76, "semi-active", ActuatorCommand(current_mA=25.0, enable=True)),
    (0.4, "active", ActuatorCommand(force_N=-800.0, enable=True)),
])
def test_physics_energy_balance_pure(pure_python, h, actuator, cmd):
    phys_tests.test_energy_balance(h, actuator, cmd)


def test_physics_endstop_convergence_held_pure(pure_python):
    phys_tests.test_endstop_energy_and_report()
    phys_tests.test_substep_convergence()
    phys_tests.test_held_rig_does_not_move_and_release_restarts_time()


def test_nonlinear_pure(pure_python, tmp_path):
    nl_tests.test_default_nonlinear_differs_but_lands()
    for actuator in ("passive", "semi-active"):
        (tmp_path / actuator).mkdir()
        nl_tests.test_linear_limit_reproduces_the_linear_model(tmp_path / actuator, actuator)


def test_disabled_by_environment_and_no_cache_fallback(tmp_path):
    """DROPBENCH_NO_NUMBA=1: pure Python. Without a usable cache location the kernel is compiled
    in the process (cache=True raising is numba's 'no locator' failure) and still agrees."""
    env = dict(os.environ, DROPBENCH_NO_NUMBA="1")
    code = "from sim_plant import _rk4jit; print(_rk4jit.kernel() is None)"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         check=True).stdout
    assert out.strip() == "True"
    if not HAVE_JIT:
        return
    code = """
import numba
real = numba.njit
def njit(*a, **kw):
    if kw.get("cache"):
        raise RuntimeError("cannot cache function: no locator available")
    return real(*a, **kw)
numba.njit = njit
from sim_plant import _rk4jit
from sim_plant.rig import load_rig
from sim_plant.stepper import Plant
k = _rk4jit.kernel()
assert k is not None
p, q = Plant(load_rig(), 0.4, substeps=2), Plant(load_rig(), 0.4, substeps=2)
q._kernel = None
for _ in range(600):
    p.step(1e-3); q.step(1e-3)
assert max(abs(a - b) for a, b in zip(p.x, q.x)) < 1e-12, (p.x, q.x)
print("ok")
"""
    env = {k: v for k, v in os.environ.items() if k != "DROPBENCH_NO_NUMBA"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         timeout=300, check=False)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok"
