"""`Engine`: run a function over many items on Dask workers (or a process pool), in chunks.

Items go out in chunks sized from the measured cost of a first probe chunk (`chunk_s` of work
each, ~2 s by default; smaller towards the end so no worker idles behind a long last chunk).
Results are keyed by the item's index: the output is in input order and does not depend on the
number of workers, the chunking or the completion order.
"""
from __future__ import annotations

import math
import os
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait as _cf_wait
from typing import Callable, Iterable, Iterator

BACKENDS = ("dask", "pool", "serial")


def _run_chunk(func, items) -> tuple[list, float]:
    t0 = time.perf_counter()
    out = [func(x) for x in items]
    return out, time.perf_counter() - t0


def _guarded(func, items, on_error) -> tuple[list, float]:
    if on_error is None:
        return _run_chunk(func, items)
    try:
        return _run_chunk(func, items)
    except Exception as e:  # noqa: BLE001 - handed to on_error
        return [on_error(x, e) for x in items], 0.0


def _warm() -> None:
    from .cases import warm
    warm()


try:
    from distributed.diagnostics.plugin import WorkerPlugin as _WorkerPlugin
except ImportError:  # no dask: the pool backend still works
    _WorkerPlugin = object


class WarmPlant(_WorkerPlugin):
    """Dask worker plugin: one tiny drop at worker start (numba kernel compiled or loaded from its
    cache, closed-loop path imported), so no chunk pays it."""
    name = "dropbench-warm-plant"

    def setup(self, worker):
        _warm()


class _Serial:
    """workers=0: every item in this process, in order (debugging, a notebook without a
    cluster); imap_chunks runs the items itself."""

    def close(self):
        pass


class Engine:
    """A sweep engine: `with Engine() as eng: rows = eng.run_cases(cases)`.

    workers: LocalCluster size (None: os.cpu_count()); 0 = serial in this process.
    scheduler: address of an existing Dask scheduler ("tcp://HOST:8786"): no cluster is started
    and its workers are used (they need dropbench installed). backend: "dask" (default), "pool"
    (a concurrent.futures process pool, same interface and results) or "serial".
    chunk_s: target wall time of one chunk. dashboard_address: the LocalCluster's dashboard
    (None: none; "127.0.0.1:8787" to watch it).
    """

    def __init__(self, workers: int | None = None, scheduler: str | None = None, *,
                 backend: str | None = None, chunk_s: float = 2.0,
                 dashboard_address: str | None = None):
        if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int)
                                    or workers < 0):
            raise ValueError(f"workers: expected an integer >= 0, got {workers!r}")
        if workers is not None and scheduler is not None:
            raise ValueError("workers and scheduler: give one (the cluster has its own workers)")
        if backend is None:
            backend = "serial" if workers == 0 else "dask"
        if backend not in BACKENDS:
            raise ValueError(f"backend: {backend!r} is not one of {', '.join(BACKENDS)}")
        if backend == "dask":
            try:
                import distributed  # noqa: F401
            except ImportError:
                backend = "pool"  # same interface, same results
        if scheduler is not None and backend != "dask":
            raise ValueError(f"scheduler: needs the dask backend, not {backend}")
        if not chunk_s > 0:
            raise ValueError(f"chunk_s: must be > 0, got {chunk_s!r}")
        self.backend, self.scheduler, self.chunk_s = backend, scheduler, float(chunk_s)
        self.workers = 0 if backend == "serial" else (workers or os.cpu_count() or 1)
        self.dashboard_address = dashboard_address
        self._cluster = self._client = self._ex = None

    # ------------------------------------------------------------------ lifecycle
    def __enter__(self) -> "Engine":
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def start(self) -> None:
        if self._ex is not None:
            return
        if self.backend == "serial":
            _warm()
            self._ex = _Serial()
        elif self.backend == "pool":
            self._ex = _Pool(self.workers)
        else:
            self._ex = self._dask()

    def _dask(self):
        import logging

        from distributed import Client, LocalCluster
        if self.scheduler is None:
            self._cluster = LocalCluster(n_workers=self.workers, threads_per_worker=1,
                                         processes=True, host="127.0.0.1",
                                         dashboard_address=self.dashboard_address,
                                         silence_logs=logging.ERROR,
                                         # no dashboard: its HTTP server (health routes)
                                         # still listens; on a free port of 127.0.0.1
                                         scheduler_kwargs=None if self.dashboard_address
                                         else {"dashboard_address": "127.0.0.1:0"})
            self._client = Client(self._cluster)
        else:
            self._client = Client(self.scheduler)
            self.workers = max(1, sum(w.get("nthreads", 1) for w in
                                      self._client.scheduler_info()["workers"].values()))
        self._client.register_plugin(WarmPlant(), name=WarmPlant.name)
        return _Dask(self._client)

    def close(self) -> None:
        if self._ex is not None:
            self._ex.close()
        if self._client is not None:
            self._client.close()
        if self._cluster is not None:
            self._cluster.close()
        self._ex = self._client = self._cluster = None

    # ------------------------------------------------------------------ work
    def imap(self, func: Callable, items: Iterable, chunk: int | None = None
             ) -> Iterator[tuple[int, object]]:
        """(index, func(item)) pairs in completion order. func must be picklable (a
        module-level function). chunk: items per chunk (None: sized to chunk_s)."""
        for start, out in self.imap_chunks(func, items, chunk):
            for i, r in enumerate(out):
                yield start + i, r

    def imap_chunks(self, func: Callable, items: Iterable, chunk: int | None = None,
                    on_error: Callable | None = None, in_flight: int | None = None
                    ) -> Iterator[tuple[int, list]]:
        """(start index, [func(item), ...]) per finished chunk, in completion order. The serial
        backend yields every item as it finishes (a chunk of one). A chunk that fails as a whole
        (its worker died, and Dask's retries on other workers too) raises, or with on_error
        gives [on_error(item, exc), ...] for its items and the rest goes on.
        in_flight: chunks submitted and not yet handed back (None: 2 per worker, so a worker
        never waits for its next one); the next is submitted only when the consumer asks for
        more, so what it has done with the chunks yielded so far (committed them) is done."""
        self.start()
        items = list(items)
        n = len(items)
        for name, v in (("chunk", chunk), ("in_flight", in_flight)):
            if v is not None and (isinstance(v, bool) or not isinstance(v, int) or v < 1):
                raise ValueError(f"{name}: expected an integer >= 1, got {v!r}")
        if self.backend == "serial":
            for i, x in enumerate(items):
                yield i, _guarded(func, [x], on_error)[0]
            return
        w = max(1, self.workers)
        size = chunk or max(1, min(4, n // (2 * w)))  # a probe first: its time sizes the rest
        sized = chunk is not None
        window = in_flight or 2 * w
        pos, pending = 0, {}
        ex = self._ex

        def submit(k):
            nonlocal pos
            fut = ex.submit(_run_chunk, func, items[pos:pos + k])
            pending[fut] = (pos, k)
            pos += k

        while pos < n and len(pending) < (window if sized else min(w, window)):
            submit(size)
        while pending:
            for fut in ex.wait_first(pending):
                start, k = pending.pop(fut)
                try:
                    out, elapsed = fut.result()
                except Exception as e:  # noqa: BLE001 - handed to on_error when given
                    if on_error is None:
                        raise
                    out, elapsed = [on_error(x, e) for x in items[start:start + k]], 0.0
                yield start, out
                if not sized and out and elapsed > 0:
                    sized = True
                    size = max(1, round(self.chunk_s * len(out) / max(elapsed, 1e-6)))
                # guided: never more than an even share of what is left, so the tail is short
                while pos < n and len(pending) < window:
                    submit(size if chunk else min(size, max(1, math.ceil((n - pos) / (2 * w)))))

    def map(self, func: Callable, items: Iterable, chunk: int | None = None,
            progress: Callable[[int, int], None] | None = None) -> list:
        """[func(item) for item in items], in order, on the workers."""
        items = list(items)
        out = [None] * len(items)
        done = 0
        for i, r in self.imap(func, items, chunk):
            out[i] = r
            done += 1
            if progress is not None:
                progress(done, len(items))
        return out

    def run_cases(self, cases: Iterable[dict], chunk: int | None = None,
                  progress: Callable[[int, int], None] | None = None) -> list[dict]:
        """One offline drop per case (bench.sweep.cases) -> its result row, in order. The cases
        are checked here first: a malformed one raises CaseError before anything runs."""
        from .cases import check_case, error_row, run_case
        cases = list(cases)
        for i, c in enumerate(cases):
            check_case(c, f"case {i}")
        out = [None] * len(cases)
        done = 0
        for start, rows in self.imap_chunks(run_case, cases, chunk, on_error=error_row):
            out[start:start + len(rows)] = rows
            done += len(rows)
            if progress is not None:
                progress(done, len(cases))
        return out


class _Pool:
    def __init__(self, workers: int):
        self.ex = ProcessPoolExecutor(max_workers=workers, initializer=_warm)

    def submit(self, fn, *args):
        return self.ex.submit(fn, *args)

    def wait_first(self, pending):
        return _cf_wait(list(pending), return_when=FIRST_COMPLETED).done

    def close(self):
        self.ex.shutdown(cancel_futures=True)


class _Dask:
    def __init__(self, client):
        self.client = client

    def submit(self, fn, *args):
        return self.client.submit(fn, *args, pure=False)

    def wait_first(self, pending):
        from distributed import wait
        return wait(list(pending), return_when="FIRST_COMPLETED").done

    def close(self):
        pass
