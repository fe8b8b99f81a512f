"""The fixed-rate loop on the lockstep clock: deadlines, overrun skipping, statistics."""
import pytest

from bench.clock import LockstepClock, WallClock
from bench.loop import FixedRateLoop, RealtimeSession, RealtimeSettings


def test_lockstep_deadlines_are_absolute_and_exact():
    clock = LockstepClock()
    loop = FixedRateLoop(clock, 1000.0)
    seen = []
    loop.run(lambda info: seen.append((info.k, info.deadline, info.dt)), max_cycles=2000)
    assert [k for k, _, _ in seen] == list(range(2000))
    t0 = seen[0][1]
    # integer deadlines: no drift after 2000 cycles
    assert seen[-1][1] == pytest.approx(t0 + 1999e-3, abs=1e-12)
    assert all(dt == pytest.approx(1e-3) for _, _, dt in seen)
    st = loop.stats
    assert st.cycles == 2000 and st.missed == 0 and st.overruns == 0
    assert max(st.lateness_s) == 0.0


def test_overrun_skips_missed_deadlines_and_never_queues_them():
    clock = LockstepClock()
    loop = FixedRateLoop(clock, 1000.0)
    ks = []

    def cycle(info):
        ks.append((info.k, info.skipped, info.dt))
        if info.k == 10:
            clock.advance(3.5e-3)  # a 3.5 ms cycle: deadlines 11, 12, 13 pass
        return info.k < 20

    st = loop.run(cycle)
    k_only = [k for k, _, _ in ks]
    assert k_only[:11] == list(range(11))
    # the next cycle runs the most recent deadline (13), not 11, 12, 13 back to back
    assert k_only[11] == 13 and ks[11][1] == 2
    assert ks[11][2] == pytest.approx(3e-3)
    assert st.missed == 2 and st.overruns == 1
    assert k_only[12:] == list(range(14, 21))
    # lateness of the cycle that woke late is what was left of the overrun
    assert st.lateness_s[11] == pytest.approx(0.5e-3)


def test_stop_ends_the_loop_and_summary_is_in_microseconds():
    clock = LockstepClock()
    loop = FixedRateLoop(clock, 500.0)

    def cycle(info):
        clock.advance(100e-6)
        if info.k == 4:
            loop.stop()

    st = loop.run(cycle)
    s = st.summary()
    assert st.cycles == 5
    assert s["compute_p50_us"] == pytest.approx(100.0)
    assert s["rate_hz"] == 500.0 and s["missed"] == 0


def test_bad_rate_is_refused():
    for bad in (0, -1, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="rate_hz"):
            FixedRateLoop(LockstepClock(), bad)


def test_wall_clock_wakes_at_or_after_the_deadline():
    c = WallClock(spin_s=1e-3)
    for _ in range(5):
        d = c.now() + 2e-3
        assert c.sleep_until(d) >= d


def test_realtime_knobs_warn_instead_of_failing():
    # Without privileges SCHED_FIFO / mlockall fail: that must be a warning, not an exception.
    s = RealtimeSettings(priority=50, cpus=(0,), mlockall=True, gc_freeze=True)
    import gc
    with RealtimeSession(s) as rt:
        assert not gc.isenabled()
        for w in rt.warnings:
            assert "\n" not in w and "not applied" in w
    assert gc.isenabled()
