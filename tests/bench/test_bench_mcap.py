"""MCAP log: read back by the mcap library's own reader, summary intact; cut and hostile files."""
import json
import struct

import pytest
from mcap.reader import make_reader

from bench.log_schema import TOPICS
from bench.mcap_log import McapLog
from bench.mcap_read import LogError, read_log


def _write(path, n=2000, **kw):
    log = McapLog(str(path), metadata={"config": {"rate_hz": "1000"}, "version": {"v": "0.1"}},
                  **kw)
    for k in range(n):
        t = k * 1e-3
        log.log("/sensors", t, {"t": t, "cycle": k, "acc_mq": k / 3.0, "acc_ms": 9.81,
                                "acc_mns": 0.0, "force": -1.5, "stroke": 1e-3, "valid": True})
        log.log("/timing", t, {"t": t, "cycle": k, "lateness_us": 1.0, "compute_us": 2.0,
                               "skipped": 0, "log_dropped": 0})
    log.log("/events", n * 1e-3, {"t": n * 1e-3, "kind": "end", "code": "", "channel": "",
                                  "message": "done"})
    return log.close()


def test_mcap_library_reads_it_with_summary(tmp_path):
    p = tmp_path / "log.mcap"
    st = _write(p)
    assert st == {"written": 4001, "dropped": 0, "error": None}
    with open(p, "rb") as f:
        r = make_reader(f)
        s = r.get_summary()
        assert s.statistics.message_count == 4001
        assert {c.topic for c in s.channels.values()} == set(TOPICS)
        assert all(sc.encoding == "jsonschema" for sc in s.schemas.values())
        # chunks closed by time (50 ms of a 2 s log), not one big chunk
        assert s.statistics.chunk_count >= 30
        msgs = list(r.iter_messages(topics=["/sensors"]))
        assert len(msgs) == 2000
        assert json.loads(msgs[7][2].data)["acc_mq"] == 7 / 3.0  # floats round-trip exactly
        meta = {m.name: m.metadata for m in r.iter_metadata()}
        assert meta["config"] == {"rate_hz": "1000"}


def _strict(data: bytes):
    """json.loads that refuses NaN / Infinity (not JSON: Foxglove's parser rejects them)."""
    def refuse(c):
        raise ValueError(f"non-JSON constant {c}")
    return json.loads(data, parse_constant=refuse)


def test_records_are_strict_json_and_read_back_as_written(tmp_path):
    import math
    import random

    import numpy as np
    rnd = random.Random(7)
    # doubles over the whole exponent range, the shortest spellings' edge cases among them
    xs = [rnd.uniform(-1, 1) * 10.0 ** rnd.randint(-300, 300) for _ in range(3000)]
    xs += [0.1, 1e-5, 1e16, 1e22, 5e-324, -0.0, 2.0 ** 53 + 2, 1.7976931348623157e308]
    p = tmp_path / "log.mcap"
    log = McapLog(str(p))
    for k, x in enumerate(xs):
        log.log("/timing", k * 1e-3, {"t": k * 1e-3, "cycle": k, "lateness_us": x,
                                      "compute_us": np.float64(x), "skipped": np.int64(k),
                                      "log_dropped": 0})
    n = len(xs)
    log.log("/timing", n * 1e-3, {"t": n * 1e-3, "cycle": n, "lateness_us": math.nan,
                                  "compute_us": math.inf, "skipped": 0, "log_dropped": 0})
    log.log("/events", 1.0, {"t": 1.0, "kind": "x", "code": "", "channel": "", "message": "",
                             3: "an int key"})  # orjson refuses it: written as json writes it
    assert log.close() == {"written": n + 2, "dropped": 0, "error": None}
    with open(p, "rb") as f:
        msgs = [m for _, _, m in make_reader(f).iter_messages()]
    recs = [_strict(m.data) for m in msgs]
    timing = [r for r in recs if "lateness_us" in r]
    for x, r in zip(xs, timing):   # every double bit for bit, numpy scalars as plain numbers
        assert r["lateness_us"] == x and r["compute_us"] == x
        assert math.copysign(1, r["lateness_us"]) == math.copysign(1, x)
    assert [r["skipped"] for r in timing[:n]] == list(range(n))
    assert timing[n]["lateness_us"] is None and timing[n]["compute_us"] is None
    assert [r for r in recs if "kind" in r][0]["3"] == "an int key"


def test_own_reader_and_cut_file(tmp_path):
    p = tmp_path / "log.mcap"
    _write(p)
    full = read_log(str(p))
    assert not full.truncated and full.has_summary
    assert len(full.messages["/sensors"]) == 2000
    data = p.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    part = read_log(str(cut))
    assert part.truncated and not part.has_summary
    n = len(part.messages["/sensors"])
    assert 500 < n < 2000
    # what survives is a prefix, in order, and at most one chunk (~50 ms) short of the cut point
    cycles = [o["cycle"] for o in part.topic("/sensors")]
    assert cycles == list(range(n))


def test_full_queue_drops_and_counts_instead_of_blocking(tmp_path):
    import threading
    log = McapLog(str(tmp_path / "q.mcap"), queue_size=100)
    gate = threading.Event()
    real = log.file.writer.add_message

    def stuck(**kw):  # a disk that stalls: the writer thread hangs on its first record
        gate.wait(10)
        real(**kw)

    log.file.writer.add_message = stuck
    ok = [log.log("/timing", k * 1e-3, {"t": k * 1e-3}) for k in range(1000)]
    gate.set()
    st = log.close()
    # at most the queue plus the record in the writer's hands got through; the rest were
    # dropped and counted, and log() returned at once each time
    assert sum(ok) <= 101 and st["dropped"] == 1000 - sum(ok) >= 899
    assert st["written"] == sum(ok)
    assert len(read_log(str(tmp_path / "q.mcap")).messages["/timing"]) == sum(ok)


@pytest.mark.parametrize("blob,what", [
    (b"not an mcap file at all", "bad magic"),
    (b"", "bad magic"),
])
def test_hostile_files_are_refused(tmp_path, blob, what):
    p = tmp_path / "h.mcap"
    p.write_bytes(blob)
    with pytest.raises(LogError, match=what):
        read_log(str(p))


def test_huge_record_length_is_refused_in_bounded_memory(tmp_path):
    good = tmp_path / "g.mcap"
    _write(good, n=10)
    data = bytearray(good.read_bytes())
    # after magic (8) comes the header record: opcode (1) + length (8). Claim 1 TiB.
    data[9:17] = struct.pack("<Q", 1 << 40)
    p = tmp_path / "huge.mcap"
    p.write_bytes(bytes(data))
    with pytest.raises(LogError, match="malformed MCAP"):
        read_log(str(p))


def test_missing_file(tmp_path):
    with pytest.raises(LogError, match="cannot open log"):
        read_log(str(tmp_path / "nope.mcap"))


def _records(n):
    return [[("/sensors", k * 1e-3, {"t": k * 1e-3, "cycle": k, "acc_mq": k / 7.0}),
             ("/timing", k * 1e-3, (dict, {"t": k * 1e-3, "cycle": k}))] for k in range(n)]


def test_a_paced_log_is_written_by_the_loop_in_its_slack_only(tmp_path):
    import time
    p = tmp_path / "paced.mcap"
    # flush_s long: the thread leaves a paced log alone for the whole test
    log = McapLog(str(p), flush_s=10.0, chunk_messages=8)
    log.drain(time.perf_counter() - 1.0)  # paced from here; no slack: nothing to do anyway
    for rec in _records(100):
        assert log.log_many(rec)
    log.drain(time.perf_counter() - 1.0)  # a slack already over: nothing written
    assert log.written == 0
    log.drain(time.perf_counter() + 60.0)  # room for everything: all of it, by the caller
    assert log.written == 200 and log.thread_written == 0
    log.unpace()
    assert log.close() == {"written": 200, "dropped": 0, "error": None}
    d = read_log(str(p))
    assert not d.truncated
    assert [o["cycle"] for o in d.topic("/sensors")] == list(range(100))
    assert d.topic("/timing")[5] == {"t": 5e-3, "cycle": 5}  # converted when written
    with open(p, "rb") as f:
        # chunks closed by count as well (short to close in a slack), not by time alone
        assert make_reader(f).get_summary().statistics.chunk_count >= 200 // 8


def test_a_paced_log_the_loop_leaves_alone_is_written_by_the_thread(tmp_path):
    import time
    log = McapLog(str(tmp_path / "left.mcap"), flush_s=0.01)
    log.drain(time.perf_counter() - 1.0)
    for rec in _records(50):
        log.log_many(rec)
    t_end = time.monotonic() + 10.0  # (a bound for a stuck thread, not a speed requirement)
    while log.written < 100 and time.monotonic() < t_end:
        time.sleep(0.01)
    assert log.written == 100 and log.thread_written == 100  # before close(), by the thread
    log.close()


def test_the_fixed_rate_loop_drains_the_log_after_each_cycle(tmp_path):
    from bench.clock import LockstepClock
    from bench.loop import FixedRateLoop
    log = McapLog(str(tmp_path / "loop.mcap"), flush_s=10.0)
    seen, deadlines = [], []
    loop = FixedRateLoop(LockstepClock(), 1000.0)

    def cycle(info):
        seen.append(log.written)  # what the previous cycles' idle calls wrote
        log.log_many(_records(info.k + 1)[info.k])
        return info.k < 9

    def idle(deadline):
        deadlines.append(deadline)
        log.drain(float("inf"))  # (simulated time: any slack is enough)

    loop.run(cycle, idle=idle)
    assert seen == [2 * k for k in range(10)]
    # once per cycle that goes on, with the next deadline; not after the last one
    assert deadlines == pytest.approx([1e-3 * (k + 2) for k in range(9)])
    assert log.close()["written"] == 20


def test_time_the_loop_lends_is_written_by_the_thread(tmp_path):
    import time
    log = McapLog(str(tmp_path / "lent.mcap"), flush_s=10.0)
    log.drain(time.perf_counter() - 1.0)  # paced
    t_end = time.monotonic() + 10.0  # (bounds for a stuck thread, not speed requirements)
    while not log._want and time.monotonic() < t_end:
        time.sleep(0.001)  # the thread waits for lent time
    log.lend(time.perf_counter() + 60.0)  # nothing queued: nothing lent
    log.log_many(_records(1)[0])
    log.lend(time.perf_counter() + 60.0)  # only what the cycle just queued: the loop's drain's
    assert log.lent == 0
    for rec in _records(50):
        log.log_many(rec)
    log.lend(time.perf_counter() + 60.0)  # the loop "sleeps" a minute with a backlog
    assert log.lent == 1
    while log.written < 102 and time.monotonic() < t_end:
        time.sleep(0.01)
    assert log.written == 102 and log.thread_written == 102  # before close(), by the thread
    assert log.close()["dropped"] == 0


def test_a_paced_log_the_loop_gives_no_time_is_not_lost_past_half_its_queue(tmp_path):
    # a loop that paces the log (drains with no slack, lends nothing) while its queue fills: the
    # thread writes it anyway once half full, so nothing is dropped (without it: 200 slots into
    # a queue of 100 that nobody writes drop 100), and it says so
    import time
    p = tmp_path / "behind.mcap"
    log = McapLog(str(p), queue_size=100, flush_s=0.02)
    recs = _records(200)
    t_end = time.monotonic() + 20.0  # (a bound for a stuck thread, not a speed requirement)
    for rec in recs:
        log.drain(time.perf_counter() - 1.0)  # paced, no slack
        while len(log._q) >= log.queue_size and time.monotonic() < t_end:
            time.sleep(0.001)  # (the test's loop waits for room: the log must make it)
        assert log.log_many(rec)
    assert log.behind >= 1 and log.written > 0  # (the loop's drain had no slack: the thread)
    assert 0.0 <= log.behind_t <= 0.2  # the log time of the newest record then (1 ms apart)
    # caught up to a quarter, then paced again: the rest is the loop's (a slack over: no more)
    while len(log._q) > log.queue_size // 4 and time.monotonic() < t_end:
        log.drain(time.perf_counter() - 1.0)
        time.sleep(0.001)
    assert len(log._q) <= log.queue_size // 4
    log.unpace()
    assert log.close() == {"written": 400, "dropped": 0, "error": None}
    assert log.thread_written == 400
    assert [o["cycle"] for o in read_log(str(p)).topic("/sensors")] == list(range(200))


def test_a_log_below_half_its_queue_stays_the_loops(tmp_path):
    import time
    log = McapLog(str(tmp_path / "below.mcap"), queue_size=100, flush_s=0.02)
    for rec in _records(49):
        log.drain(time.perf_counter() - 1.0)
        log.log_many(rec)
    for _ in range(20):  # the thread had time (paced all along): below the mark, not its
        log.drain(time.perf_counter() - 1.0)
        time.sleep(0.005)
    assert log.written == 0 and log.behind == 0
    log.unpace()
    assert log.close()["written"] == 98


def test_a_lent_window_that_is_over_writes_nothing(tmp_path):
    import time
    log = McapLog(str(tmp_path / "over.mcap"), flush_s=10.0)
    log.drain(time.perf_counter() - 1.0)
    t_end = time.monotonic() + 10.0
    while not log._want and time.monotonic() < t_end:
        time.sleep(0.001)
    for rec in _records(20):
        log.log_many(rec)
    log.lend(time.perf_counter() - 1.0)  # the loop is already awake again
    time.sleep(0.05)
    assert log.written == 0
    log.unpace()
    assert log.close() == {"written": 40, "dropped": 0, "error": None}


@pytest.mark.realtime
def test_the_log_is_complete_after_a_high_rate_run_with_a_slow_writer(tmp_path):
    """5 kHz on the wall clock as DropRun drives it (sleep share lent, drain in the slack), records
    too slow to convert to all fit in the slack: nothing dropped, every record in the file."""
    import time
    from bench.clock import WallClock
    from bench.loop import FixedRateLoop
    from bench.run import LOG_GUARD_S, SLEEP_SHARE

    def slow(k):
        t = time.perf_counter() + 40e-6  # a record dearer than the loop's slack allows
        while time.perf_counter() < t:
            pass
        return {"t": k * 2e-4, "cycle": k}

    p = tmp_path / "fast.mcap"
    log = McapLog(str(p), flush_s=0.05)
    clock = WallClock(50e-6)
    loop = FixedRateLoop(clock, 5000.0, SLEEP_SHARE)
    n = 1000

    def cycle(info):
        k = info.k
        log.log_many([("/timing", k * 2e-4, (slow, k)) for _ in range(3)]
                     + [("/sensors", k * 2e-4, {"t": k * 2e-4, "cycle": k})] * 3)
        return st.cycles + 1 < n

    st = loop.stats
    loop.run(cycle, idle=lambda deadline: log.drain(deadline - LOG_GUARD_S), lend=log.lend)
    log.unpace()
    assert log.close() == {"written": 6 * n, "dropped": 0, "error": None}
    d = read_log(str(p))
    assert not d.truncated and d.has_summary
    assert len(d.topic("/timing")) == 3 * n and len(d.topic("/sensors")) == 3 * n


@pytest.mark.realtime
def test_a_run_of_slow_chunk_closes_does_not_stop_the_paced_log(tmp_path):
    """A few slow closes (a disk that stalled) made the estimate of closing a chunk larger than
    any slack: at 5 kHz the chunk grew to four times its size, no slack fitted its close again
    and nothing was written for 5 s, until the queue passed half its size. The chunk now stops
    at twice its size, and a refused close's estimate decays until one is tried again: the log
    catches up once closes are cheap again."""
    import time
    log = McapLog(str(tmp_path / "slow.mcap"), flush_s=0.05)
    close, slow = log.file.close_chunk, [40]

    def stalled_close():
        if slow[0] > 0:  # the first 40 closes take 0.3 ms (the slack below is 0.1 ms)
            slow[0] -= 1
            t = time.perf_counter() + 300e-6
            while time.perf_counter() < t:
                pass
        close()

    log.file.close_chunk = stalled_close
    biggest = backlog = 0
    for k in range(4000):
        log.log_many([("/timing", k * 2e-4, {"t": k * 2e-4, "cycle": k})] * 3)
        log.drain(time.perf_counter() + 100e-6)
        biggest = max(biggest, log.file.chunk_n)
        if k >= 3000:
            backlog = max(backlog, len(log._q))
    assert biggest <= 2 * log.chunk_messages
    assert backlog < 50                      # the last 1,000 cycles: written as they come
    assert slow[0] == 0                      # (the slow closes happened, in the paced drain)
    log.unpace()
    assert log.close() == {"written": 12000, "dropped": 0, "error": None}
