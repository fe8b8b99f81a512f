"""McapLog's tee (what feeds the live view): every record written reaches it, in order, with the
bytes and log time the file has; only the writer thread calls it, never the loop (whose drain
writes the log in its slack), a paced loop lends it time no more often than TEE_BATCH_S; a tee that
raises, lags or overflows costs the live view only, never the log."""
import threading
import time

import pytest
from mcap.reader import make_reader

from bench import log_tee
from bench.log_tee import TEE_BATCH_S
from bench.mcap_log import McapLog
from bench.mcap_read import read_log


def _records(n):
    return [[("/sensors", k * 1e-3, {"t": k * 1e-3, "cycle": k}),
             ("/timing", k * 1e-3, (dict, {"t": k * 1e-3, "cycle": k}))] for k in range(n)]


class Tee:
    def __init__(self, delay=0.0, fail_at=None):
        self.got, self.threads = [], set()
        self.delay, self.fail_at = delay, fail_at

    def __call__(self, topic, log_ns, data):
        if self.fail_at is not None and len(self.got) == self.fail_at:
            raise RuntimeError("viewer gone")
        self.threads.add(threading.get_ident())
        self.got.append((topic, log_ns, data))
        if self.delay:
            time.sleep(self.delay)


def _file_records(path):
    with open(path, "rb") as f:
        return [(ch.topic, m.log_time, m.data)
                for _, ch, m in make_reader(f).iter_messages(log_time_order=False)]


def _wait(cond, s=10.0):  # (a bound for a stuck thread, not a speed requirement)
    t_end = time.monotonic() + s
    while not cond() and time.monotonic() < t_end:
        time.sleep(0.005)


def test_unpaced_the_thread_tees_every_record_as_written(tmp_path):
    tee = Tee()
    p = tmp_path / "u.mcap"
    log = McapLog(str(p), tee=tee, t0_ns=10**18)
    for rec in _records(300):
        log.log_many(rec)
    st = log.close()
    assert st["written"] == 600 and st["tee_dropped"] == 0 and st["tee_error"] is None
    assert tee.got == _file_records(p)  # same order, log times and bytes as the file
    assert tee.got[2] == ("/sensors", 10**18 + 1_000_000, b'{"t":0.001,"cycle":1}')
    assert threading.get_ident() not in tee.threads and len(tee.threads) == 1


def test_paced_the_loop_writes_but_never_calls_the_tee(tmp_path):
    tee = Tee()
    p = tmp_path / "p.mcap"
    log = McapLog(str(p), flush_s=10.0, tee=tee)
    log.drain(time.perf_counter() - 1.0)  # paced from here
    _wait(lambda: log._want)  # the thread waits for lent time
    for rec in _records(100):
        log.log_many(rec)
    log.drain(time.perf_counter() + 60.0)  # the loop's slack writes it all
    assert log.written == 200 and log.thread_written == 0 and tee.got == []
    # a sleep lent right after: too soon (the live view takes batches, not a wake-up a cycle)
    since = log._tee_q.since
    log.lend(since + TEE_BATCH_S / 2)
    assert log.lent == 0
    log.lend(since + TEE_BATCH_S + 60.0)  # later: lent, and the thread hands them over
    assert log.lent == 1
    _wait(lambda: len(tee.got) == 200)
    assert len(tee.got) == 200 and threading.get_ident() not in tee.threads
    log.unpace()
    log.close()
    assert tee.got == _file_records(p)


def test_a_tee_that_raises_is_dropped_and_the_log_is_whole(tmp_path):
    tee = Tee(fail_at=50)
    p = tmp_path / "r.mcap"
    log = McapLog(str(p), tee=tee)
    for rec in _records(200):
        log.log_many(rec)
    st = log.close()
    assert st["written"] == 400 and st["error"] is None
    assert st["tee_error"] == "RuntimeError: viewer gone" and len(tee.got) == 50
    d = read_log(str(p))
    assert not d.truncated and len(d.topic("/sensors")) == 200


def test_a_slow_tee_overflows_its_queue_not_the_log(tmp_path, monkeypatch):
    monkeypatch.setattr(log_tee, "TEE_QUEUE", 50)
    monkeypatch.setattr(log_tee, "TEE_CLOSE_S", 0.2)
    tee = Tee(delay=0.01)
    p = tmp_path / "s.mcap"
    log = McapLog(str(p), tee=tee)
    t0 = time.perf_counter()
    for rec in _records(500):
        assert log.log_many(rec)  # the loop never waits for it
    assert time.perf_counter() - t0 < 1.0
    st = log.close()
    assert st["written"] == 1000 and st["dropped"] == 0
    assert st["tee_dropped"] > 0 and len(tee.got) + st["tee_dropped"] == 1000
    assert len(read_log(str(p)).topic("/timing")) == 500


def test_no_tee_costs_nothing_and_says_nothing(tmp_path):
    log = McapLog(str(tmp_path / "n.mcap"))
    log.log_many(_records(1)[0])
    assert log.close() == {"written": 2, "dropped": 0, "error": None}
    with pytest.raises(AttributeError):
        log._tee_q.append  # no queue at all


def test_the_decimator_keeps_a_grid_and_starts_again_for_a_new_run():
    from bench.live import Decimator
    keep = Decimator(10_000_000)  # 100 Hz
    ms = 1_000_000
    # one run, a record a millisecond for 1.7 s: one in ten, on the grid
    first = [t for t in range(0, 1700 * ms, ms) if keep("/timing", t)]
    assert len(first) == 170 and first[:3] == [0, 10 * ms, 20 * ms]
    # the next drop's log starts 0.5 s before the last one's ended (lockstep, faster than its
    # log time): all of it decimated the same, not cut until its time passes the old grid
    second = [t for t in range(1200 * ms, 2900 * ms, ms) if keep("/timing", t)]
    assert len(second) == 170 and second[0] == 1200 * ms
    # within a period behind the grid (jitter of one run): still decimated, not restarted
    assert not keep("/timing", second[-1] + 5 * ms) and keep("/timing", second[-1] + 10 * ms)
    assert keep("/state", 0)  # each topic has its own grid
