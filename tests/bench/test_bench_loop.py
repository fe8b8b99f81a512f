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


@pytest.mark.realtime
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


class _RecordingClock:
    """Wall-clock-like (not lockstep): records the sleep share's sleeps and the waits."""
    lockstep = False
    spin_s = 0.0

    def __init__(self):
        self.t = 0.0
        self.sleeps = []  # (k of the cycle before, slept)
        self.k = -1

    def now(self):
        return self.t

    def sleep(self, dt):
        self.sleeps.append((self.k, dt))
        self.t += dt

    def sleep_until(self, deadline):
        self.t = max(self.t, deadline)
        return self.t


class _Overshooting(_RecordingClock):
    """Its sleeps wake `lag_s` late (a VM's)."""
    def __init__(self, lag_s=30e-6):
        super().__init__()
        self.lag_s = lag_s

    def sleep(self, dt):
        super().sleep(dt)
        self.t += self.lag_s


def test_the_busy_budget_sleeps_a_share_of_every_period_even_when_late():
    clock = _RecordingClock()
    loop = FixedRateLoop(clock, 1000.0, sleep_share=0.25)
    assert loop.min_sleep == pytest.approx(0.25e-3)

    def cycle(info):
        clock.k = info.k
        clock.t += 0.9e-3  # leaves 0.1 ms of the period: less than the share
        return info.k < 50

    order = []
    st = loop.run(cycle, idle=lambda d: order.append(("idle", clock.t)),
                  lend=lambda t: order.append(("lend", t)))
    # (the first wait, a whole period, gives a little credit: spent within a few cycles)
    assert all(dt == pytest.approx(0.25e-3) for _, dt in clock.sleeps)
    # after nearly every cycle (a few on the credit the waits that skipped ahead gave)
    assert 0.75 * (st.cycles - 1) <= len(clock.sleeps) <= st.cycles - 1
    assert st.missed > 0  # the budget costs deadlines, not the kernel's throttle
    # lent the share's time, then the idle work (the log) after it
    i = next(i for i, (what, _) in enumerate(order) if what == "lend")
    assert order[i + 1][0] == "idle" and order[i + 1][1] == pytest.approx(order[i][1])


def test_the_busy_budget_lets_a_late_cycle_use_the_sleep_earlier_cycles_had_spare():
    clock = _RecordingClock()
    loop = FixedRateLoop(clock, 1000.0, sleep_share=0.25)

    def cycle(info):
        clock.k = info.k
        clock.t += 0.9e-3 if info.k == 20 else 0.1e-3  # one late cycle among idle ones
        return info.k < 30

    st = loop.run(cycle)
    ks = [k for k, _ in clock.sleeps]
    assert 20 not in ks and ks == [k for k in range(30) if k != 20]  # on credit
    assert st.missed == 0


def test_a_cycle_that_leaves_less_than_the_share_and_its_overshoot_skips_it_on_credit():
    """Sleeps that wake 30 us late (a VM's): a cycle leaving 0.27 ms before the next deadline
    (more than the 0.25 ms share, less than share + overshoot) skips the share on credit rather
    than sleep past the deadline; one leaving 0.4 ms still sleeps it."""
    clock = _Overshooting()
    loop = FixedRateLoop(clock, 1000.0, sleep_share=0.25)

    def cycle(info):
        clock.k = info.k
        clock.t += 0.73e-3 if info.k in (20, 25) else (0.6e-3 if info.k == 22 else 0.1e-3)
        return info.k < 30

    st = loop.run(cycle)
    ks = [k for k, _ in clock.sleeps]
    assert 20 not in ks and 25 not in ks and 22 in ks and 19 in ks
    assert st.missed == 0 and max(st.lateness_s) < 1e-9


@pytest.mark.parametrize("lag_s,asked_s", [(30e-6, 0.22e-3), (0.2e-3, 0.125e-3)])
def test_the_share_is_asked_shorter_by_the_sleeps_usual_lag(lag_s, asked_s):
    """A 50 us share at 5 kHz slept 78 us on this VM, the 28 us out of the next cycle's margin.
    Asked shorter by the sleeps' usual lag, the share lasts the share; never asked below half of
    it, however late the sleeps wake (a sleep that is not asked for is no sleep at all)."""
    clock = _Overshooting(lag_s)
    loop = FixedRateLoop(clock, 1000.0, sleep_share=0.25)

    def cycle(info):
        clock.k = info.k
        clock.t += 0.1e-3
        return info.k < 300

    loop.run(cycle)
    asked = [dt for _, dt in clock.sleeps]
    assert asked[0] == pytest.approx(0.25e-3)             # nothing learnt yet
    assert asked[-1] == pytest.approx(asked_s, abs=0.5e-6)
    assert min(asked) >= 0.125e-3 - 1e-12
    if lag_s < 0.125e-3:                                  # slept: the share, to within 0.5 us
        assert asked[-1] + lag_s == pytest.approx(0.25e-3, abs=0.5e-6)


def test_no_busy_budget_by_default_and_a_bad_share_is_refused():
    clock = _RecordingClock()
    FixedRateLoop(clock, 1000.0).run(lambda info: info.k < 3)
    assert clock.sleeps == []
    for bad in (-0.1, 1.0):
        with pytest.raises(ValueError, match="sleep_share"):
            FixedRateLoop(clock, 1000.0, sleep_share=bad)

@pytest.mark.realtime
def test_wall_clock_sleep_is_a_real_sleep():
    c = WallClock(spin_s=1e-3)
    t0 = c.now()
    c.sleep(2e-3)
    assert c.now() - t0 >= 2e-3


def test_loop_summary_up_to_a_cycle():
    from bench.loop import LoopStats
    st = LoopStats(rate_hz=1000.0, cycles=4, lateness_s=[0.0, 1e-6, 6e-4, 7e-4],
                   compute_s=[1e-4, 1e-4, 9e-4, 9e-4])
    whole, first = st.summary(), st.summary(2)
    assert whole["late_cycles"] == 2 and first["late_cycles"] == 0
    assert first["lateness_max_us"] == pytest.approx(1.0)
    assert first["compute_max_us"] == pytest.approx(100.0)
    assert whole["compute_max_us"] == pytest.approx(900.0)
    assert first["cycles"] == whole["cycles"] == 4  # the counts stay the run's
