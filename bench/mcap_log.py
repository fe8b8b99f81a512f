"""MCAP run log: JSON-schema channels (Foxglove plots them), written on a thread.

The loop calls `log(topic, t_ns, obj)`, which only does a `put_nowait` on a bounded queue: a full
queue drops the record and counts it, it never blocks the loop. The writer thread serialises to JSON
and closes a chunk every `flush_s` of log time (and on size), flushing it to the OS, so a crash or a
kill -9 loses at most the last chunk (~flush_s).

`read_log` reads a log back, tolerating a truncated file (everything up to the last complete chunk)
and refusing hostile ones (bad magic, huge records, decompression bombs) with a one-line `LogError`,
in bounded memory.
"""
from __future__ import annotations

import json
import os
import queue
import struct
import threading
import time
from dataclasses import dataclass, field
from typing import Any

from mcap.exceptions import McapError
from mcap.records import Chunk, Footer, Message, Metadata, Schema, Channel, Statistics
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType, Writer

PROFILE = ""  # plain JSON messages; no ROS profile

_NUM = {"type": "number"}
_INT = {"type": "integer"}
_BOOL = {"type": "boolean"}
_STR = {"type": "string"}


def _obj(props: dict, extra: bool = False) -> dict:
    s = {"type": "object", "properties": props}
    if extra:
        s["additionalProperties"] = True
    return s


_FRAME = _obj({"ts": _NUM, "id": _INT, "dlc": _INT, "data": _STR})

# topic -> (schema name, JSON schema). Every message also carries `t` (run time, s, 0 = release).
TOPICS: dict[str, tuple[str, dict]] = {
    "/can/rx": ("dropbench.CanFrames",
                _obj({"t": _NUM, "cycle": _INT, "frames": {"type": "array", "items": _FRAME}})),
    "/can/tx": ("dropbench.CanFrames",
                _obj({"t": _NUM, "cycle": _INT, "frames": {"type": "array", "items": _FRAME}})),
    "/sensors": ("dropbench.Sensors",
                 _obj({"t": _NUM, "cycle": _INT, "acc_mq": _NUM, "acc_ms": _NUM,
                       "acc_mns": _NUM, "force": _NUM, "stroke": _NUM, "valid": _BOOL,
                       "acc_mq_kin": _NUM})),
    "/controller": ("dropbench.Controller",
                    _obj({"t": _NUM, "cycle": _INT, "dt": _NUM, "state": _STR,
                          "current_mA": _NUM, "force_N": _NUM, "enable": _BOOL, "mode": _INT,
                          "target_force_N": _NUM, "internals": _obj({}, extra=True)}, True)),
    "/timing": ("dropbench.Timing",
                _obj({"t": _NUM, "cycle": _INT, "lateness_us": _NUM, "compute_us": _NUM,
                      "skipped": _INT, "log_dropped": _INT})),
    "/state": ("dropbench.State", _obj({"t": _NUM, "from": _STR, "to": _STR, "reason": _STR})),
    "/events": ("dropbench.Event",
                _obj({"t": _NUM, "kind": _STR, "code": _STR, "channel": _STR,
                      "message": _STR}, True)),
    "/estimator": ("dropbench.Estimator",
                   _obj({"t": _NUM, "cycle": _INT, "x1": _NUM, "x2": _NUM, "x3": _NUM,
                         "x4": _NUM, "x5": _NUM, "x6": _NUM, "stroke_hat": _NUM,
                         "v_rel_hat": _NUM})),
    "/valve_status": ("dropbench.ValveStatus", _obj({"t": _NUM}, True)),
}


class LogError(ValueError):
    """A log file that cannot be read (one-line message naming the file)."""


class McapLog:
    """Writer-thread MCAP logger. Use as a context manager or call `close()`."""

    def __init__(self, path: str, metadata: dict[str, dict[str, str]] | None = None,
                 queue_size: int = 50_000, flush_s: float = 0.05,
                 chunk_size: int = 256 * 1024, t0_ns: int | None = None,
                 thread_priority: int = 0):
        self.path = os.fspath(path)
        self._f = open(self.path, "wb")
        # No compression: the writer thread shares the GIL with the loop, and a crash then loses
        # only what was not yet flushed, never a chunk that cannot be decoded.
        self._w = Writer(self._f, chunk_size=chunk_size, compression=CompressionType.NONE)
        self._w.start(profile=PROFILE, library="dropbench")
        self._channels: dict[str, int] = {}
        schema_ids: dict[str, int] = {}
        for topic, (name, schema) in TOPICS.items():
            if name not in schema_ids:
                schema_ids[name] = self._w.register_schema(
                    name=name, encoding="jsonschema", data=json.dumps(schema).encode())
            self._channels[topic] = self._w.register_channel(
                topic=topic, message_encoding="json", schema_id=schema_ids[name])
        for name, data in (metadata or {}).items():
            self._w.add_metadata(name, {str(k): str(v) for k, v in data.items()})
        self._f.flush()
        self.t0_ns = time.time_ns() if t0_ns is None else int(t0_ns)
        self.flush_s = float(flush_s)
        self._q: queue.Queue = queue.Queue(maxsize=queue_size)
        self.dropped = 0
        self.written = 0
        self.error: str | None = None  # set if the writer thread failed (disk full...)
        self._closed = False
        self._seq: dict[str, int] = {t: 0 for t in TOPICS}
        # With a SCHED_FIFO loop the writer must be real-time too (just below it): a normal thread
        # preempted while it holds the GIL would stall the loop behind every other process.
        self.thread_priority = int(thread_priority)
        self.priority_error: str | None = None
        self._thread = threading.Thread(target=self._run, name="mcap-writer", daemon=True)
        self._thread.start()

    # --- loop side (never blocks) ---------------------------------------------------------
    def log(self, topic: str, t_s: float, obj) -> bool:
        """Queue one record at time `t_s` (s since the log's t0). False if dropped.

        `obj` is a dict, or a `(fn, arg)` pair the writer thread turns into one (`fn(arg)`), so
        the loop does not pay for the conversion."""
        try:
            self._q.put_nowait(((topic, t_s, obj),))
            return True
        except queue.Full:
            self.dropped += 1
            return False

    def log_many(self, records: list) -> bool:
        """Queue a cycle's records `[(topic, t_s, obj), ...]` in one go (one lock, one slot)."""
        if not records:
            return True
        try:
            self._q.put_nowait(records)
            return True
        except queue.Full:
            self.dropped += len(records)
            return False

    # --- writer thread ----------------------------------------------------------------------
    def _run(self) -> None:
        if self.thread_priority > 0:
            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.thread_priority))
            except (OSError, AttributeError) as e:
                self.priority_error = str(e)
        last_chunk = None
        dumps = json.dumps
        while True:
            try:
                item = self._q.get(timeout=self.flush_s)
            except queue.Empty:
                item = ()
            if item is None:
                break
            if self.error is not None:
                continue  # keep draining so the loop never sees a full queue because of us
            try:
                for topic, t_s, obj in item:
                    if type(obj) is tuple:
                        obj = obj[0](obj[1])
                    log_ns = self.t0_ns + max(0, int(round(t_s * 1e9)))
                    seq = self._seq[topic] = self._seq[topic] + 1
                    self._w.add_message(channel_id=self._channels[topic], log_time=log_ns,
                                        data=dumps(obj).encode(), publish_time=log_ns,
                                        sequence=seq)
                    self.written += 1
                    if last_chunk is None:
                        last_chunk = log_ns
                    elif log_ns - last_chunk >= self.flush_s * 1e9:
                        self._flush_chunk()
                        last_chunk = log_ns
                if not item and self.written:
                    self._flush_chunk()  # idle: push what we have to disk
            except Exception as e:  # disk full, closed fd...: report, keep the loop alive
                self.error = f"{type(e).__name__}: {e}"

    def _flush_chunk(self) -> None:
        # mcap's Writer closes chunks by size only; close the open one by time as well (private
        # method, guarded: with another mcap version we fall back to the size limit alone).
        fin = getattr(self._w, "_Writer__finalize_chunk", None)
        if fin is not None:
            fin()
        self._f.flush()

    def close(self) -> dict:
        """Drain the queue, write the summary, fsync, close. Returns counts."""
        if self._closed:
            return self.stats()
        self._closed = True
        self._q.put(None)  # blocking put: closing is not on the loop's clock
        self._thread.join()
        try:
            if self.error is None:  # a writer that lost records must not write a footer: the
                self._w.finish()    # file then reads as cut (truncated), not as complete
            self._f.flush()
            os.fsync(self._f.fileno())
        except Exception as e:
            self.error = self.error or f"{type(e).__name__}: {e}"
        finally:
            self._f.close()
        return self.stats()

    def stats(self) -> dict:
        return {"written": self.written, "dropped": self.dropped, "error": self.error}

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


# --- reading -----------------------------------------------------------------------------------

@dataclass
class LogData:
    path: str
    metadata: dict = field(default_factory=dict)  # name -> {key: value}
    messages: dict = field(default_factory=dict)  # topic -> [(log_time_ns, obj)]
    truncated: bool = False  # the file ended before its footer (crash): read up to that point
    has_summary: bool = False
    schemas: dict = field(default_factory=dict)  # topic -> schema name

    def topic(self, name: str) -> list:
        return [obj for _, obj in self.messages.get(name, [])]


def read_log(path: str, max_file_bytes: int = 1 << 30, max_record_bytes: int = 64 << 20,
             topics: set | None = None) -> LogData:
    """Read every message of `path` (or only `topics`). Truncated files: up to the last complete
    record, `truncated=True`. Anything else malformed: `LogError`."""
    where = os.fspath(path)
    try:
        size = os.path.getsize(where)
        f = open(where, "rb")
    except OSError as e:
        raise LogError(f"{where}: cannot open log: {e.strerror or e}") from None
    if size > max_file_bytes:
        f.close()
        raise LogError(f"{where}: log is {size} bytes, above the {max_file_bytes}-byte limit")
    out = LogData(path=where)
    channels: dict[int, Channel] = {}
    schemas: dict[int, Schema] = {}
    done = False
    with f:
        try:
            head = f.read(8)
            f.seek(0)
            if head != b"\x89MCAP0\r\n":
                raise LogError(f"{where}: not an MCAP file (bad magic)")
            reader = StreamReader(f, emit_chunks=True, record_size_limit=max_record_bytes)
            for rec in reader.records:
                if isinstance(rec, Chunk):
                    if rec.compression not in ("", "zstd", "lz4"):
                        raise LogError(f"{where}: unsupported chunk compression "
                                       f"{rec.compression!r}")
                    if rec.uncompressed_size > max_record_bytes:
                        raise LogError(f"{where}: chunk of {rec.uncompressed_size} bytes "
                                       f"uncompressed, above the {max_record_bytes}-byte limit")
                    inner = breakup_chunk(rec, validate_crc=True)
                else:
                    inner = [rec]
                for r in inner:
                    if isinstance(r, Schema):
                        schemas[r.id] = r
                    elif isinstance(r, Channel):
                        channels[r.id] = r
                    elif isinstance(r, Message):
                        _add_message(out, r, channels, schemas, topics, where)
                    elif isinstance(r, Metadata):
                        out.metadata[r.name] = dict(r.metadata)
                    elif isinstance(r, Statistics):
                        out.has_summary = True
                    elif isinstance(r, Footer):
                        done = True
        except LogError:
            raise
        except (McapError, EOFError, ValueError, KeyError, IndexError, OverflowError,
                MemoryError, UnicodeDecodeError, struct.error) as e:
            # A failure with the file read to its end is a cut file (crash, kill -9): keep what
            # was complete. Anywhere else the file is corrupt or hostile.
            if f.tell() >= size:
                out.truncated = True
            else:
                raise LogError(f"{where}: malformed MCAP at byte {f.tell()}: "
                               f"{type(e).__name__}: {e}") from None
    if not done:
        out.truncated = True
    return out


def _add_message(out: LogData, r: Message, channels, schemas, topics, where) -> None:
    ch = channels.get(r.channel_id)
    if ch is None:
        raise LogError(f"{where}: message on unknown channel id {r.channel_id}")
    if topics is not None and ch.topic not in topics:
        return
    if ch.message_encoding != "json":
        raise LogError(f"{where}: {ch.topic}: message encoding {ch.message_encoding!r}, "
                       "expected json")
    try:
        obj = json.loads(r.data)
    except (ValueError, UnicodeDecodeError, RecursionError) as e:  # (nesting bomb: recursion)
        raise LogError(f"{where}: {ch.topic}: message {r.sequence} is not valid JSON: "
                       f"{str(e)[:100]}") from None
    if not isinstance(obj, dict):
        raise LogError(f"{where}: {ch.topic}: message {r.sequence} is not a JSON object")
    sch = schemas.get(ch.schema_id)
    out.schemas[ch.topic] = sch.name if sch else ""
    out.messages.setdefault(ch.topic, []).append((r.log_time, obj))
