"""The sample-locked cycle (bench/trigger.py) on simulated time: the cycle starts when both frames
of a sample are in, a missing sample is late and the monitor faults after its timeout, the phase
lock follows a drifting rig clock."""
import random

import can
import pytest

from bench.config import validate
from bench.loop import FixedRateLoop
from bench.monitor import Monitor
from bench.pipeline import TapBus
from bench.state import FaultCode
from bench.trigger import PhaseLock, SampleTrigger
from drivers.codec import Encoder, SensorSample
from drivers.rig_io import RigIO

T = 1e-3


class SimClock:
    """Simulated time for the trigger: every read costs 1 us (a poll that does not block still
    moves time on); `spin_s` as the wall clock has it."""
    lockstep = False

    def __init__(self, spin_s=200e-6):
        self.t, self.spin_s = 0.0, spin_s

    def now(self):
        self.t += 1e-6
        return self.t

    def sleep(self, dt):
        self.t += dt

    def sleep_until(self, d):
        self.t = max(self.t, d)
        return self.t


class ScriptBus:
    """Frames that arrive at given simulated times; recv(timeout) waits (moves the clock) up to
    the next arrival. No file descriptor: the trigger waits in recv."""

    def __init__(self, clock, frames):
        self.clock = clock
        self.frames = sorted(frames, key=lambda f: f[0])  # (arrival, can.Message)
        self.sent = []

    def fileno(self):
        raise NotImplementedError

    def recv(self, timeout=None):
        c = self.clock
        if self.frames and self.frames[0][0] <= c.t:
            return self.frames.pop(0)[1]
        if timeout and self.frames and self.frames[0][0] <= c.t + timeout:
            c.t = self.frames[0][0]
            return self.frames.pop(0)[1]
        if timeout:
            c.t += timeout
        return None

    def send(self, msg, timeout=None):
        self.sent.append((self.clock.t, msg))


def sample_frames(enc, index, t_acc, t_fs=None, stamp=0.0):
    """The two frames of a sample, each with its arrival and a bus time stamp `stamp` seconds
    off it (another clock's)."""
    (fa, da), (ff, dfs) = enc.sensor(SensorSample(index % 128, 9.8, 9.8, 9.8, 0.0, 0.0))
    t_fs = t_acc if t_fs is None else t_fs
    msg = lambda fid, d, t: can.Message(timestamp=t + stamp, arbitration_id=fid,  # noqa
                                        data=d, is_extended_id=False)
    return [(t_acc, msg(fa, da, t_acc)), (t_fs, msg(ff, dfs, t_fs))]


def rig(clock, times, skip=(), late_fs=None, stamp=0.0):
    frames = []
    enc = Encoder()  # (one sender: its E2E counters run on)
    for i, t in enumerate(times):
        f = sample_frames(enc, i, t, (late_fs or {}).get(i), stamp)
        if i not in skip:
            frames += f
    bus = TapBus(ScriptBus(clock, frames))  # as DropRun wraps its bus: the cycle's raw frames
    io = RigIO(bus)
    return io, SampleTrigger(io, clock, T, wait_share=0.5)


def run(trig, clock, n, cycle=None):
    loop = FixedRateLoop(clock, 1000.0, trigger=trig)
    seen = []

    def cyc(info):
        res = trig.take()
        seen.append((info.k, info.wake, [s.index for s in res.samples], info.skipped))
        if cycle is not None:
            cycle(info, res)
        return len(seen) < n
    loop.run(cyc)
    return loop, seen


def test_cycle_starts_when_both_frames_of_a_sample_are_in():
    clock = SimClock()
    times = [0.5e-3 + i * T for i in range(6)]
    # sample 3: SENSOR_FS 0.3 ms after SENSOR_ACC
    io, trig = rig(clock, times, late_fs={3: times[3] + 0.3e-3})
    _, seen = run(trig, clock, 6)
    assert [s for _, _, s, _ in seen] == [[0], [1], [2], [3], [4], [5]]
    wake3 = seen[3][1]
    assert times[3] + 0.3e-3 <= wake3 < times[3] + 0.3e-3 + 5e-6  # on the second frame
    for i in (1, 2, 4, 5):  # and within a few us of each complete sample
        assert times[i] <= seen[i][1] < times[i] + 5e-6
    assert trig.late == 0 and trig.lost == 0


def test_a_missing_sample_is_late_and_the_monitor_faults_after_its_timeout():
    clock = SimClock()
    times = [0.5e-3 + i * T for i in range(60)]
    fcfg = validate({})["faults"]  # sensor_timeout_cycles 10
    mon = Monitor(fcfg, 1000.0, 1000.0)
    # sample 20 never comes; from 30 on the rig is silent
    io, trig = rig(clock, times[:30], skip={20})
    faults = []

    def cycle(info, res):
        rx, _ = io.bus.take()
        for f in mon.supervise(clock.now(), info.k * T, res, rx, info.k, True, info, True):
            faults.append((info.k, f.code))
    loop, seen = run(trig, clock, 50, cycle)
    # slot 20: the watchdog's cycle half a period after the expected sample, without it
    k20 = next(x for x in seen if x[0] == 20)
    assert k20[2] == [] and k20[1] == pytest.approx(times[20] + 0.5 * T, abs=20e-6)
    assert [x[2] for x in seen if x[0] == 21] == [[21]]  # the next one on time
    assert trig.lost == 1  # index 20 never completed
    # silence from 30 on: a late cycle each period, SENSOR_SILENT once 10 ms have passed
    assert trig.late == 1 + sum(1 for x in seen if x[0] >= 30)
    first = min(k for k, code in faults if code is FaultCode.SENSOR_SILENT)
    assert 38 <= first <= 41
    assert loop.stats.missed == 0  # late, not skipped: the cycles ran


def test_phase_follows_a_drifting_rig_clock():
    clock = SimClock()
    rnd = random.Random(1)
    ppm = 200.0
    # the rig's period 200 ppm long, arrivals with 10 us of jitter (one in 50: 150 us late)
    times = [0.3e-3 + i * T * (1 + ppm * 1e-6) + abs(rnd.gauss(0, 10e-6))
             + (150e-6 if rnd.random() < 0.02 else 0.0) for i in range(4000)]
    io, trig = rig(clock, times)
    loop, seen = run(trig, clock, 4000)
    assert trig.lock.drift_ppm == pytest.approx(ppm, abs=5.0)
    assert trig.summary()["rig_period_us"] == pytest.approx(1e3 * (1 + ppm * 1e-6), abs=5e-3)
    # no sample missed or late, every slot its own sample, a cycle within us of each arrival
    assert trig.late == 0 and trig.lost == 0 and loop.stats.missed == 0
    assert [s for _, _, s, _ in seen] == [[i] for i in range(4000)]
    waits = [w - times[i] for i, (_, w, _, _) in enumerate(seen)]
    assert max(waits) < 10e-6
    # after 4000 samples the 200 ppm sum to 0.8 ms: a clock-paced loop would have slid by most
    # of a period; the lock's expected arrival is still on the early edge of the arrivals
    lat = sorted(loop.stats.lateness_s[2000:])
    assert lat[len(lat) // 2] < 20e-6 and trig.lock.rejected < 0.05 * 4000


def test_phase_lock_restarts_after_the_rig_clock_jumps():
    lock = PhaseLock(T, 2000)
    for i in range(100):
        lock.update(i, i * T)
    for i in range(100, 200):  # the rig lost 0.4 ms at once
        lock.update(i, i * T + 0.4e-3)
    # (within the edge quantile's step, 1 % of a period: the jump was 40 %)
    assert lock.expected(200) == pytest.approx(200 * T + 0.4e-3, abs=12e-6)
    assert lock.period == pytest.approx(T, rel=1e-6)


def test_a_rig_that_loses_time_is_locked_again():
    # the rig stalls and drops 5.3 ms at sample 1000 (its counter goes on, its clock jumped):
    # its samples come later than the lock expects; the loop still waits for them, restarts
    # the lock on the new phase and is on time again
    clock = SimClock()
    times = [0.4e-3 + i * T + (5.3e-3 if i >= 1000 else 0.0) for i in range(3000)]
    io, trig = rig(clock, times)
    loop, seen = run(trig, clock, 3000)
    assert trig.lost == 0
    served = [i for x in seen for i in x[2]]
    assert served == list(range(len(served))) and len(served) >= 2990  # each once, in order
    assert trig.late <= 10  # the stall's own slots, not every sample after it
    lat = loop.stats.lateness_s[-1000:]
    assert max(lat) < 20e-6
    assert trig.lock.expected(3000) == pytest.approx(times[-1] + T, abs=15e-6)  # (an index)


class StampClock(SimClock):
    """A clock that reads the bus's time stamps (bench.clock.WallClock.from_bus): here the
    same time line."""

    def from_bus(self, ts):
        return ts


@pytest.mark.parametrize("stamp, reads", [(0.0, True), (-5.0, False), (5.0, False)])
def test_lateness_is_the_wake_after_the_samples_arrival(stamp, reads):
    # one sample in ten 300 us late (the rig's own jitter): with the frames' time stamps on the
    # loop's clock the cycle's lateness is its wake after the arrival (a few us: it was
    # waiting), and the 300 us go to the rig's account. Stamps from another clock (5 s off)
    # (either way) are not believed: lateness against the expected arrival, as without stamps
    clock = StampClock()
    times = [0.4e-3 + i * T + (300e-6 if i % 10 == 5 else 0.0) for i in range(400)]
    io, trig = rig(clock, times, stamp=stamp)
    loop, seen = run(trig, clock, 400)
    assert [s for _, _, s, _ in seen] == [[i] for i in range(400)] and trig.late == 0
    lat = loop.stats.lateness_s[100:]
    jittered = lat[5::10]
    if reads:
        assert max(lat) < 5e-6
        behind = trig.behind[100:]
        assert len(trig.behind) == 400 and min(behind[5::10]) > 250e-6
        j = trig.jitter()
        assert j["arrival_vs_expected_p50_us"] < 10 and j["arrival_vs_expected_p99_us"] > 250
    else:
        assert trig.behind == [] and trig.jitter()["arrival_vs_expected_p50_us"] is None
        assert min(jittered) > 250e-6  # the rig's 300 us counted against the loop
