"""Result tables: rows (dicts of scalars) -> CSV (always) or Parquet (with pyarrow), and back.

Columns: the case's keys in order of first appearance, then every metric column (empty where a
row has none: a failed drop), then `outcome` and `error`. Floats are written with repr (shortest
round-trip): the same rows give the same bytes, whatever produced them.
"""
from __future__ import annotations

import csv
import io
import os

from sim_plant.metrics import METRIC_KEYS

from .cases import EXTRA_METRICS, RESULT_KEYS

METRIC_COLUMNS = tuple(METRIC_KEYS) + EXTRA_METRICS


def columns(rows: list[dict]) -> list[str]:
    fixed = set(METRIC_COLUMNS) | set(RESULT_KEYS)
    seen: dict[str, None] = {}
    for r in rows:
        for k in r:
            if k not in fixed:
                seen.setdefault(k)
    return list(seen) + list(METRIC_COLUMNS) + list(RESULT_KEYS)


def _cell(v) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return repr(v)
    return str(v)


def to_csv(rows: list[dict]) -> str:
    cols = columns(rows)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(cols)
    for r in rows:
        w.writerow([_cell(r.get(c)) for c in cols])
    return buf.getvalue()


def write_table(rows: list[dict], path: str | os.PathLike) -> str:
    """Write rows to `path`: .parquet (needs pyarrow) or anything else as CSV. -> the path."""
    path = os.fspath(path)
    if path.endswith(".parquet"):
        try:
            import pyarrow as pa
            import pyarrow.parquet as pq
        except ImportError:
            raise RuntimeError(f"{path}: Parquet needs pyarrow (pip install pyarrow); "
                               "write .csv instead") from None
        cols = columns(rows)
        pq.write_table(pa.table({c: [r.get(c) for r in rows] for c in cols}), path)
        return path
    with open(path, "w", newline="", encoding="utf-8") as f:
        f.write(to_csv(rows))
    return path


def _parse(text: str):
    if text == "":
        return None
    if text in ("True", "False"):
        return text == "True"
    for conv in (int, float):
        try:
            return conv(text)
        except ValueError:
            pass
    return text


def read_csv(path: str | os.PathLike) -> list[dict]:
    """A table written by write_table back as rows (numbers, bools and None restored)."""
    with open(path, newline="", encoding="utf-8") as f:
        return [{k: _parse(v) for k, v in r.items()} for r in csv.DictReader(f)]
