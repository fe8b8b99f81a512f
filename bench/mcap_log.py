"""MCAP run log: JSON-schema channels (Foxglove plots them), written on a thread.

The loop calls `log(topic, t_s, obj)` / `log_many(records)`, which only append to a bounded deque
(no lock, no thread wake-up): a full queue drops the record and counts it, it never blocks the loop.
Records are serialised to JSON and written in chunks closed every `flush_s` of log time (and every
`chunk_messages` messages, so that closing one is short), each flushed to the OS, so a crash or a
kill -9 loses at most the last chunk (~flush_s).

Who writes: a real-time loop calls `drain(until)` in its slack after each cycle (bench.run passes it
to `FixedRateLoop.run` as `idle`): the records are written there, one at a time, only while each
fits before `until`, so the writing never competes with the loop for the GIL or a CPU (a writer
thread holding the GIL when the loop wakes cost it up to a switch interval, 200 us, and waking the
thread for every cycle cost a cross-CPU wake-up). The writer thread writes whatever nobody drains:
everything when no loop paces the log (tests, lockstep, replay tools) or when the loop left it
alone for more than two `flush_s` (paused, or stopped); while paced, only what the loop's slack
left, and only while the loop sleeps: the loop, about to sleep with records left, `lend`s the
time to its wake-up (one futex wake, only then), and the thread writes until just before it, so
it never holds the GIL when the loop wakes. The thread then runs on the other CPU (the loop's is
busy with the loop when it is woken), which keeps the loop's CPU below the RT throttle. A loop
that leaves the log too little of both for long (5 kHz on a slow host) does not lose it: past half
the queue the thread writes unpaced, on the loop's time, down to a quarter (`behind` counts it; the
loop's lateness shows the cost, and the run warns). Unpaced,
a real-time writer rests 20 ms after every 80 ms written without a break (a long backlog at
close, or a loop that paused, must not run it into the RT throttle either).

What a log holds is declared in bench/log_schema.py (topics, schemas, the attachments written
beside the metadata); the file itself (schemas, channels, messages, chunks) is bench/mcap_file.py.
A `tee` (the live view, bench.live) is handed every record written, by the writer thread only: the
loop's drain just appends it to a queue (bench/log_tee.py), and a paced loop lends its sleep for
the tee no more often than every TEE_BATCH_S. Reading a log back: bench/mcap_read.py.
"""
from __future__ import annotations

import collections
import os
import threading
import time

from .log_tee import TeeQueue
from .mcap_file import McapFile

# closing a chunk costs about its messages times this (mcap's index and the write; measured here:
# 16 messages ~33 us, 17-31 ~67 us, 64 ~226 us): the first estimate, then measured
_FIN_MSG0_S = 2.5e-6
# an overdue chunk's close the loop's drain refused decays its estimate by this: one that grew
# wrong (a few slow closes) is tried, so re-measured, again; else nothing ever shows it wrong.
# (Not on the thread's refusals, in lent windows shorter than any slack; not the records':
# every slack ends refusing one, and a record cost decayed so made the lent thread overrun.)
_REFUSED_DECAY = 0.995
# the writer thread's lent time ends this long before the loop wakes (from its sleep share: an
# overrun costs the loop's slack, not its deadline)
LEND_MARGIN_S = 10e-6
_SLICE_S = 5e-3  # unpaced writer: slices (a loop that paces again gets the log back at once)
# an unpaced real-time writer sleeps _REST_S after _BUSY_S written without a break (80 % of a CPU:
# the RT throttle stops at 95 %); rarely (a rest timer ending in a loop's spin costs it the GIL)
_BUSY_S, _REST_S = 80e-3, 20e-3
_ROOM_WAIT_S = 30.0  # wait_for_room: a thread that makes none in this long is stuck


class McapLog:
    """Writer-thread MCAP logger. Use as a context manager or call `close()`."""

    def __init__(self, path: str, metadata: dict[str, dict[str, str]] | None = None,
                 queue_size: int = 50_000, flush_s: float = 0.05,
                 chunk_size: int = 256 * 1024, t0_ns: int | None = None,
                 thread_priority: int = 0, chunk_messages: int = 16,
                 attachments=(), tee=None, wait_for_room: bool = False):
        """`attachments`: `(name, path or bytes, media_type)` written beside the metadata (the
        files a reader needs years later: bench.log_schema.run_attachments). `tee`: a callable
        `tee(topic, log_time_ns, json_bytes)` given every record written, called by the writer
        thread only (bench.live: the live view), None = none. `wait_for_room`: a full queue
        makes `log`/`log_many` wait for the thread (simulated time has no deadline to keep:
        lockstep loses no record to a slow disk) instead of dropping."""
        self.path = os.fspath(path)
        self.t0_ns = time.time_ns() if t0_ns is None else int(t0_ns)
        self.flush_s = float(flush_s)
        # the file: header, schemas, channels, metadata, attachments written; chunks closed here
        self.file = McapFile(self.path, metadata, attachments, self.t0_ns, chunk_size, self.flush_s)
        self.chunk_messages = int(chunk_messages)
        self.queue_size = int(queue_size)
        self.wait_for_room = bool(wait_for_room)
        # items: one cycle's record list each (or a 1-tuple from log()); appended by the loop,
        # popped by whoever holds _lock (deque append/popleft are atomic under the GIL)
        self._q: collections.deque = collections.deque()
        self._lock = threading.Lock()  # one writer at a time: the loop's drain or the thread
        self._cur: list | tuple = ()  # the item being written and the position in it
        self._pos = 0
        self.dropped = self.written = 0
        self.thread_written = 0  # of which by the writer thread (the rest: the loop's drain)
        self.error: str | None = None  # set if writing failed (disk full...)
        self._closed = self._closing = False
        # running costs (s) of one record and of closing a chunk: drain() starts one only if it
        # fits before its `until`
        self._rec_cost = 20e-6
        self._fin_msg = _FIN_MSG0_S  # per message of the chunk
        self._thr_cost = 20e-6  # one record written by the thread in lent time
        self._paced_at: float | None = None  # perf_counter of the loop's last drain()
        self._empty_at = time.perf_counter()  # when the queue was last written to the end
        # back-pressure: a paced log whose queue passes half its size (the loop leaves it too
        # little slack: 5 kHz on a slow host) is written by the thread unpaced, on the loop's
        # time, down to a quarter: a late loop shows in its lateness, a lost log in nothing
        self._high, self._low = max(1, self.queue_size // 2), self.queue_size // 4
        self._catching_up = False
        self.behind = 0  # times the backlog passed the mark
        self.behind_t: float | None = None  # the log time (s) of the first
        # With a SCHED_FIFO loop the writer must be real-time too (just below it): a normal thread
        # preempted while it holds the GIL would stall the loop behind every other process.
        self.thread_priority = int(thread_priority)
        self.priority_error: str | None = None
        self._wake = threading.Event()  # close() only: the loop never signals the thread
        # the loop lends its sleep: released (by the loop) for a window, acquired by the thread
        self._go = threading.Lock()
        self._go.acquire()
        self._lend_until = 0.0
        self._want = False  # the thread waits for lent time
        self.lent = 0  # windows lent by the loop
        # records written, for the tee (the thread hands them on; in lent time when paced)
        self._tee_q = TeeQueue(tee) if tee else None
        self._thread = threading.Thread(target=self._run, name="mcap-writer", daemon=True)
        self._thread.start()

    # --- loop side (never blocks) ---------------------------------------------------------
    def log(self, topic: str, t_s: float, obj) -> bool:
        """Queue one record at time `t_s` (s since the log's t0). False if dropped.

        `obj` is a dict, or a `(fn, arg)` pair turned into one (`fn(arg)`) only when written, so
        the loop does not pay for the conversion."""
        if len(self._q) >= self.queue_size and not self._room():
            self.dropped += 1
            return False
        self._q.append(((topic, t_s, obj),))
        return True

    def log_many(self, records: list) -> bool:
        """Queue a cycle's records `[(topic, t_s, obj), ...]` in one go (one slot). The list is
        the log's from here on: the caller must not change it."""
        if not records:
            return True
        if len(self._q) >= self.queue_size and not self._room():
            self.dropped += len(records)
            return False
        self._q.append(records)
        return True

    def _room(self) -> bool:
        """A full queue: with `wait_for_room`, wait for the thread to make room (True); it
        always does unless it died, hence the bound."""
        if not self.wait_for_room:
            return False
        t_end = time.monotonic() + _ROOM_WAIT_S
        while len(self._q) >= self.queue_size:
            if not self._thread.is_alive() or time.monotonic() > t_end:
                return False
            time.sleep(1e-3)
        return True

    def drain(self, until: float) -> None:
        """Write queued records while each fits before `until` (time.perf_counter seconds); the
        loop calls it in its slack. Never raises, never waits (skips if the thread is writing)."""
        self._paced_at = now = time.perf_counter()
        f = self.file
        if not self._q and self._pos >= len(self._cur) and not (
                f.chunk_n and now - f.chunk_wall >= self.flush_s):
            return
        if not self._lock.acquire(False):
            return
        try:
            self._write(until, True)
        except Exception as e:  # a bug here must not reach the loop
            self.error = self.error or f"{type(e).__name__}: {e}"
        finally:
            self._lock.release()

    def lend(self, wake_at: float) -> None:
        """The loop sleeps now until `wake_at` (perf_counter s): with a backlog, the thread may
        write until then (one futex wake). Else no cost but this test."""
        # only for a backlog: more than the cycle just queued (the usual case up to 2 kHz: the
        # loop's drain writes it; another thread touching the same objects slows the loop's cycle)
        tq = self._tee_q
        if (len(self._q) > 1 or self._pos < len(self._cur) or (
                tq is not None and tq.due(wake_at))) and self._want:
            self._lend_until = wake_at - LEND_MARGIN_S
            if self._go.locked():  # (else a window is pending: it now ends at this wake-up)
                self.lent += 1
                self._go.release()

    def unpace(self) -> None:
        """The loop stops calling drain(): the thread writes everything again."""
        self._paced_at = None

    # --- writing (under _lock) ---------------------------------------------------------------
    def _write(self, until: float | None, measure: bool = False, lent: bool = False) -> bool:
        """Write queued records, in order, until none is left (True) or the next step would not
        fit before `until` (perf_counter s; None = no limit). `measure`: update the cost
        estimates (the loop's drain only: the thread's timings include waits for the GIL);
        `lent`: the thread in lent time (the GIL is its own): its own record cost estimate."""
        pc = time.perf_counter
        now = pc()
        q, f, tq = self._q, self.file, self._tee_q
        while True:
            n = f.chunk_n
            if n and (n >= self.chunk_messages or f.chunk_due
                      or now - f.chunk_wall >= self.flush_s):
                # Closed when it fits before `until`; else a few more records first, up to twice
                # its size (at 5 kHz one grew to four times, 64 messages, ~0.2 ms, and never
                # fitted in a slack again: nothing was written for 5 s, until the queue passed
                # half its size)
                if until is None or now + n * self._fin_msg <= until:
                    self._flush_chunk()
                    t = pc()
                    if measure:  # clipped: one preempted call must not shut the slack for good
                        c = (t - now) / n
                        self._fin_msg += 0.1 * (min(c, 2 * self._fin_msg) - self._fin_msg)
                    now = t
                elif n >= 2 * self.chunk_messages or now - f.chunk_wall >= 2 * self.flush_s:
                    if measure:
                        self._fin_msg *= _REFUSED_DECAY
                    return False  # overdue: nothing more until a slack has room to close it
            cur = self._cur
            if self._pos >= len(cur):
                if not q:
                    self._empty_at = now
                    return True
                self._cur = cur = q.popleft()
                self._pos = 0
                continue
            if until is not None and now + 1.5 * (
                    self._thr_cost if lent else self._rec_cost) > until:
                return False
            topic, t_s, obj = cur[self._pos]
            self._pos += 1
            if self.error is not None:
                continue  # keep draining so the loop never sees a full queue because of us
            try:
                if type(obj) is tuple:
                    obj = obj[0](obj[1])
                log_ns = self.t0_ns + max(0, int(round(t_s * 1e9)))
                data = f.add(topic, log_ns, obj, now)
                self.written += 1
                if tq is not None:
                    tq.put(topic, log_ns, data, now)
            except Exception as e:  # disk full, closed fd...: report, keep the loop alive
                self.error = f"{type(e).__name__}: {e}"
            t = pc()
            if measure:
                self._rec_cost += 0.05 * (min(t - now, 2 * self._rec_cost) - self._rec_cost)
            elif lent:  # (its CPU's caches are warm with the log: a few times cheaper)
                self._thr_cost += 0.05 * (min(t - now, 2 * self._thr_cost) - self._thr_cost)
            now = t

    # --- writer thread ----------------------------------------------------------------------
    def _run(self) -> None:
        if self.thread_priority > 0:
            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.thread_priority))
            except (OSError, AttributeError) as e:
                self.priority_error = str(e)
        pc = time.perf_counter
        rt = self.thread_priority > 0 and self.priority_error is None
        go = self._go
        busy_from = None  # since when the unpaced thread writes without a break
        while True:
            closing = self._closing
            paced = self._paced_at
            now = pc()
            if paced is not None:
                self._pressure()
            if closing or paced is None or now - paced > 2 * self.flush_s or self._catching_up:
                # nobody paces the log (or the loop left it alone, or closed it): write it all, in
                # slices (the idle flush closes a chunk open for flush_s)
                self._want = False
                with self._lock:
                    n = self.written
                    done = self._write(now + _SLICE_S)
                    self.thread_written += self.written - n
                if self._tee_q:
                    self._tee_q.out(pc() + _SLICE_S)
                if closing and done:
                    if self._tee_q is not None:
                        self._tee_q.close()
                    return
                if not done:
                    if busy_from is None:
                        busy_from = now
                    elif rt and pc() - busy_from >= _BUSY_S:
                        self._wake.wait(_REST_S)
                        busy_from = None
                    continue
                busy_from = None
                self._wake.wait(0.001)  # polling, not a wake-up per record: 1 ms costs nothing
                continue
            # paced: only in the time the loop lends while it sleeps (the GIL is free then)
            self._want = True
            if go.acquire(timeout=self.flush_s / 2):
                until = self._lend_until
                if pc() < until and self._lock.acquire(False):
                    try:
                        n = self.written
                        self._write(until, lent=True)
                        self.thread_written += self.written - n
                    except Exception as e:  # (as drain: never kills the thread)
                        self.error = self.error or f"{type(e).__name__}: {e}"
                    finally:
                        self._lock.release()
                    if self._tee_q:
                        self._tee_q.out(until)

    def _pressure(self) -> None:
        q = self._q
        if self._catching_up:
            self._catching_up = len(q) > self._low
        elif len(q) >= self._high:
            self._catching_up = True
            self.behind += 1
            if self.behind_t is None:
                try:
                    self.behind_t = q[-1][-1][1]  # the newest record's log time
                except IndexError:  # (written meanwhile)
                    self.behind_t = 0.0

    def _flush_chunk(self) -> None:
        try:
            self.file.close_chunk()
        except Exception as e:
            self.error = self.error or f"{type(e).__name__}: {e}"

    def close(self) -> dict:
        """Drain the queue, write the summary, fsync, close. Returns counts."""
        if self._closed:
            return self.stats()
        self._closed = True
        self._closing = True  # the thread writes what is left, then ends
        self._wake.set()
        if self._go.locked():
            self._go.release()  # (a thread waiting for lent time)
        self._thread.join()
        try:
            self.file.finish(summary=self.error is None)
        except Exception as e:
            self.error = self.error or f"{type(e).__name__}: {e}"
        finally:
            self.file.close()
        return self.stats()

    def stats(self) -> dict:
        out = {"written": self.written, "dropped": self.dropped, "error": self.error}
        tq = self._tee_q
        if tq is not None:
            out.update(tee_dropped=tq.dropped, tee_error=tq.error)
        return out

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False
