"""The log's tee (`McapLog(tee=...)`, the live view of bench.live): the records written wait here
for the log's writer thread, which hands them on (in the sleep a paced loop lends it, never on the
loop's thread). A slow tee overflows this queue, not the log; a tee that raises is dropped.
"""
from __future__ import annotations

import collections
import time

# records handed over at most this late when the loop paces the log (it lends its sleep for them
# no more often), and at most this many waiting (more: dropped from the tee only)
TEE_BATCH_S = 10e-3
TEE_QUEUE = 20_000
TEE_CLOSE_S = 1.0  # the log's close() gives the tee this long for what is left


class TeeQueue:
    """Records `(topic, log_time_ns, json_bytes)` for `tee(topic, log_time_ns, json_bytes)`. False
    while empty."""

    def __init__(self, tee):
        self._tee = tee
        self._q: collections.deque = collections.deque()
        self.since = 0.0  # perf_counter when the queue last became non-empty
        self._cost = 5e-6  # one record handed to the tee (running estimate, s)
        self.dropped = 0
        self.error: str | None = None

    def __len__(self) -> int:
        return len(self._q)

    def put(self, topic: str, log_ns: int, data: bytes, now: float) -> None:
        """A record just written (`now`: perf_counter s); by whoever writes (an append)."""
        q = self._q
        if not q:
            self.since = now
        if len(q) < TEE_QUEUE:
            q.append((topic, log_ns, data))
        else:
            self.dropped += 1

    def due(self, wake_at: float) -> bool:
        """Records have waited a batch's time by `wake_at` (perf_counter s)."""
        return bool(self._q) and wake_at - self.since >= TEE_BATCH_S

    def out(self, until: float | None) -> None:
        """The writer thread hands the records to the tee, while before `until` (perf_counter s,
        None: no limit). A tee that raises is dropped (reported in `error`): the log goes on."""
        q, tee, pc = self._q, self._tee, time.perf_counter
        try:
            now = pc()
            while q and (until is None or now + 1.5 * self._cost < until):
                tee(*q.popleft())
                t = pc()
                self._cost += 0.05 * (min(t - now, 2 * self._cost) - self._cost)
                now = t
        except Exception as e:
            self.error = f"{type(e).__name__}: {e}"
            self._tee = lambda *a: None

    def close(self) -> None:
        """The log closes: TEE_CLOSE_S for what is left, the rest counted as dropped (a tee too
        slow to finish)."""
        self.out(time.perf_counter() + TEE_CLOSE_S)
        self.dropped += len(self._q)
