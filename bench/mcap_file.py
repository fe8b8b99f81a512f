"""The MCAP file of a run log: its header, the schemas and channels of bench.log_schema.TOPICS,
the metadata and attachments, then one JSON message at a time in chunks that the writer
(bench.mcap_log) closes by count and log time, and the summary at the end.

No compression: the log's writer shares the GIL with the loop, and a crash then loses only what
was not yet flushed, never a chunk that cannot be decoded.

Records are encoded by orjson: a tenth of the standard library's time (0.14-0.38 us against
1.7-4.6 us a record here), a third of what a record costs the writer in all (docs/performance.md),
and always strict JSON (a non-finite float is null, the log's convention for NaN: Foxglove's
parser refuses the standard library's `NaN`). Its floats are the shortest that read back to the
same double, as `repr`'s, so bench-replay's bit-exactness does not depend on the encoder.
"""
from __future__ import annotations

import json
import os

import orjson
from mcap.writer import CompressionType, Writer

from .log_schema import TOPICS, attachment

PROFILE = ""  # plain JSON messages; no ROS profile
_OPT = orjson.OPT_SERIALIZE_NUMPY  # numpy scalars (a law's internals) as the numbers they are


def encode(obj) -> bytes:
    """A record as the log's JSON message. What orjson refuses (a key that is not a string, an
    int beyond 64 bits) is written as the standard library writes it, never lost."""
    try:
        return orjson.dumps(obj, option=_OPT)
    except TypeError:
        return json.dumps(obj).encode()


class McapFile:
    """`path` opened for writing, its header, schemas, channels, `metadata` ({name: {key: value}})
    and `attachments` ((name, path or bytes, media_type), stamped `t0_ns`) written and flushed.
    `chunk_span_s`: a chunk holding that much log time is due to be closed (`chunk_due`)."""

    def __init__(self, path: str, metadata: dict[str, dict[str, str]] | None, attachments,
                 t0_ns: int, chunk_size: int, chunk_span_s: float):
        atts = [attachment(*a) for a in attachments]  # (unreadable file: raised before opening)
        self._f = open(path, "wb")
        self.writer = Writer(self._f, chunk_size=chunk_size, compression=CompressionType.NONE)
        self.writer.start(profile=PROFILE, library="dropbench")
        self._channels: dict[str, int] = {}
        schema_ids: dict[str, int] = {}
        for topic, (name, schema) in TOPICS.items():
            if name not in schema_ids:
                schema_ids[name] = self.writer.register_schema(
                    name=name, encoding="jsonschema", data=json.dumps(schema).encode())
            self._channels[topic] = self.writer.register_channel(
                topic=topic, message_encoding="json", schema_id=schema_ids[name])
        for name, data in (metadata or {}).items():
            self.writer.add_metadata(name, {str(k): str(v) for k, v in data.items()})
        for name, data, media_type in atts:
            self.writer.add_attachment(t0_ns, t0_ns, name, media_type, data)
        self._f.flush()
        self._seq: dict[str, int] = {t: 0 for t in TOPICS}
        self._span_ns = chunk_span_s * 1e9
        self.chunk_n = 0  # messages in the open chunk
        self.chunk_t0: int | None = None  # log time (ns) of its first message
        self.chunk_wall = 0.0  # perf_counter when it was opened
        self.chunk_due = False  # chunk_span_s of log time in it

    def add(self, topic: str, log_ns: int, obj: dict, now: float) -> bytes:
        """Write `obj` as JSON on `topic` at `log_ns` (`now`: perf_counter s); returns the bytes."""
        seq = self._seq[topic] = self._seq[topic] + 1
        data = encode(obj)
        self.writer.add_message(channel_id=self._channels[topic], log_time=log_ns, data=data,
                                publish_time=log_ns, sequence=seq)
        if self.chunk_n == 0:
            self.chunk_t0, self.chunk_wall = log_ns, now
        elif log_ns - self.chunk_t0 >= self._span_ns:
            self.chunk_due = True  # close by log time as well
        self.chunk_n += 1
        return data

    def close_chunk(self) -> None:
        """Close the open chunk and flush it to the OS."""
        # mcap's Writer closes chunks by size only; close the open one by time and count as well
        # (private method, guarded: with another mcap version we fall back to the size limit).
        self.chunk_n = 0
        self.chunk_due = False
        fin = getattr(self.writer, "_Writer__finalize_chunk", None)
        if fin is not None:
            fin()
        self._f.flush()

    def finish(self, summary: bool) -> None:
        """Write the summary and footer (only if `summary`: a writer that lost records leaves the
        file to read as cut, not as complete), flush, fsync. `close()` after it, whatever it
        raised."""
        if summary:
            self.writer.finish()
        self._f.flush()
        os.fsync(self._f.fileno())

    def close(self) -> None:
        self._f.close()
