"""Reading a run log back (bench.mcap_log writes it): `read_log(path) -> LogData`; `path` may be
the run's folder (bench-run --out), which holds it as LOG_NAME.

A truncated file (a crash, kill -9) is read up to its last complete record (`truncated=True`);
hostile ones (bad magic, huge records, decompression bombs) are refused with a one-line
`LogError`, in bounded memory. `require=RUN_METADATA` (or `check_metadata(data)`) refuses a log
without a bench-run's metadata, and says so when the file was cut before them (a run killed as
it started).
"""
from __future__ import annotations

import json
import os
import struct
from dataclasses import dataclass, field

from mcap.exceptions import McapError
from mcap.records import (Attachment, Channel, Chunk, Footer, Header, Message, Metadata, Schema,
                          Statistics)
from mcap.stream_reader import StreamReader, breakup_chunk


LOG_NAME = "log.mcap"  # a run folder's log
# the metadata bench-run writes before its first message (bench.run.drop), in that order, and
# the keys of each a replay needs: {record name: keys}
RUN_METADATA = {"run": ("drop_height_m", "sample_rate_hz", "controller", "actuator"),
                "config": ("json",), "rig": (), "calibration": ("json",)}
_HEAD = (Header, Schema, Channel, Metadata, Attachment)  # what comes before the first message


class LogError(ValueError):
    """A log file that cannot be read (one-line message naming the file)."""


@dataclass
class LogData:
    path: str
    metadata: dict = field(default_factory=dict)  # name -> {key: value}
    messages: dict = field(default_factory=dict)  # topic -> [(log_time_ns, obj)]
    truncated: bool = False  # the file ended before its footer (crash): read up to that point
    has_summary: bool = False
    schemas: dict = field(default_factory=dict)  # topic -> schema name
    attachments: dict = field(default_factory=dict)  # name -> (media_type, bytes)
    size: int = 0  # bytes in the file
    head_read: bool = False  # a record past the header, metadata and attachments was read

    def topic(self, name: str) -> list:
        return [obj for _, obj in self.messages.get(name, [])]

    def events(self, kind: str) -> list:
        """The run's `/events` records of one kind ("fault", "tare", "end", ...), in order."""
        return [e for e in self.topic("/events") if e.get("kind") == kind]

    def rest(self) -> dict | None:
        """The rig's readings at rest, from the last tare event (None: the run never tared)."""
        return next((e["rest"] for e in reversed(self.events("tare"))
                     if isinstance(e.get("rest"), dict)), None)


def log_file(path) -> str:
    """The log a path names: a run folder's LOG_NAME, else the path itself."""
    where = os.fspath(path)
    return os.path.join(where, LOG_NAME) if os.path.isdir(where) else where


def read_log(path: str, max_file_bytes: int = 1 << 30, max_record_bytes: int = 64 << 20,
             topics: set | None = None, require: dict | None = None) -> LogData:
    """Read every message of `path` (or only `topics`). Truncated files: up to the last complete
    record, `truncated=True`. Anything else malformed: `LogError`. `require`: the metadata the
    caller needs (`check_metadata`; RUN_METADATA: a bench-run log's)."""
    where = log_file(path)
    if os.path.isdir(path) and not os.path.isfile(where):
        raise LogError(f"{os.fspath(path)}: a folder without {LOG_NAME} (not a bench-run run "
                       "folder)")
    try:
        size = os.path.getsize(where)
        f = open(where, "rb")
    except OSError as e:
        raise LogError(f"{where}: cannot open log: {e.strerror or e}") from None
    if size > max_file_bytes:
        f.close()
        raise LogError(f"{where}: log is {size} bytes, above the {max_file_bytes}-byte limit")
    out = LogData(path=where, size=size)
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
                if not out.head_read and not isinstance(rec, _HEAD):
                    out.head_read = True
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
                    elif isinstance(r, Attachment):
                        out.attachments[r.name] = (r.media_type, bytes(r.data))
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
    if require:
        check_metadata(out, require)
    return out


def check_metadata(data: LogData, require: dict = RUN_METADATA) -> None:
    """`LogError` (one line, naming the file once) unless `data` holds each metadata record
    `require` names ({name: keys}) with those keys. A file cut before the end of its
    metadata says so, and how many bytes it has: a run killed as it started, not a foreign log."""
    for name in require:
        rec = data.metadata.get(name)
        if rec is None and data.truncated and not data.head_read:
            where = "inside" if data.metadata else "before"
            raise LogError(f"{data.path}: log cut {where} its metadata ({data.size} bytes, no "
                           f"{name!r} record)")
        if rec is None:
            raise LogError(f"{data.path}: missing {name!r} (not a bench-run log?)")
        for key in require[name]:
            if key not in rec:
                raise LogError(f"{data.path}: {name}: missing {key!r} (not a bench-run log?)")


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
