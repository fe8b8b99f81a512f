"""The campaign index: one SQLite file (`DIR/campaign.sqlite`), a row per completed drop.

Why SQLite (the standard library's sqlite3) and not DuckDB: the index is written one drop at a
time, possibly for days on the rig PC, and must survive kill -9 and power cuts: SQLite's
transactions (WAL journal, synchronous=FULL, one commit per drop) are made for that, it needs no
extra dependency, and any tool reads it (sqlite3 CLI, pandas.read_sql, DuckDB's sqlite
scanner). DuckDB is a column store for analytics over millions of rows; a
campaign has hundreds to tens of thousands, which the report reads in milliseconds either way.

Table `drops`: primary key (configuration, height_m, repeat), so no drop can be recorded twice;
`outcome` is ok | fault | error, `reason` the one-line cause of a failure, one REAL/INTEGER column
per metric (METRIC_COLUMNS), `row_json` the whole result row. `repeat` counts from 0 (run folders
and drop lines from 1); `run_dir` / `log` are relative to the campaign folder (older indexes: as
--out was typed; loopdrop.drop_path opens both). Table `meta`: the campaign file's
text and its plan (resume refuses a different plan).

`Index(path, readonly=True)` (the report) never writes, and creates nothing beside the file:
SQLite's `mode=ro` on a WAL database still creates the -wal and -shm files (and leaves them), and
cannot open it at all on read-only media (unable to open database file) or in a read-only
folder (attempt to write a readonly database) without them. Without a -wal file every commit is
in the main file, so it is opened `immutable=1`: no journal, no locks, no side files. With one (a
campaign running, or killed), `mode=ro` reads the commits still in it.
"""
from __future__ import annotations

import json
import sqlite3
import time
from contextlib import contextmanager
from pathlib import Path

from bench.sweep.table import METRIC_COLUMNS

INDEX_NAME = "campaign.sqlite"
KEY_COLUMNS = ("configuration", "height_m", "repeat")
COLUMNS = KEY_COLUMNS + ("seed", "outcome", "reason", "run_dir", "log", "finished_utc",
                         "wall_s") + METRIC_COLUMNS
_TYPES = {"configuration": "TEXT NOT NULL", "height_m": "REAL NOT NULL",
          "repeat": "INTEGER NOT NULL", "seed": "INTEGER NOT NULL", "outcome": "TEXT NOT NULL",
          "reason": "TEXT", "run_dir": "TEXT", "log": "TEXT", "finished_utc": "TEXT",
          "wall_s": "REAL"}
_QUOTED = ", ".join(f'"{c}"' for c in COLUMNS)


class IndexFileError(RuntimeError):
    """The index file is not a SQLite database, or cannot be opened or read (one line)."""


class IndexWriteError(RuntimeError):
    """Finished drops could not be recorded (disk full, the file gone read-only): the campaign
    stops there; what was committed before stays."""


class Index:
    def __init__(self, path: str | Path, readonly: bool = False):
        self.path = Path(path)
        with self._reading():
            self.db = self._open_readonly() if readonly else self._open_for_writing()
            # read-only, a file without our tables is no campaign (and gets none)
            self.tables = {r[0] for r in self.db.execute(
                "SELECT name FROM sqlite_master WHERE type = 'table'")}

    def _open_for_writing(self) -> sqlite3.Connection:
        db = sqlite3.connect(str(self.path), isolation_level=None)  # explicit transactions
        db.execute("PRAGMA journal_mode=WAL")
        db.execute("PRAGMA synchronous=FULL")
        cols = ", ".join(f'"{c}" {_TYPES.get(c, "REAL")}' for c in COLUMNS)
        db.execute(f"CREATE TABLE IF NOT EXISTS drops ({cols}, row_json TEXT NOT NULL, "
                   "PRIMARY KEY (configuration, height_m, repeat))")
        db.execute("CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT)")
        # an index from before a metric was added (a campaign resumed across an upgrade): the
        # column added, its earlier drops NULL there (their row_json never had it)
        have = {r[1] for r in db.execute("PRAGMA table_info(drops)")}
        for c in COLUMNS:
            if c not in have:
                db.execute(f'ALTER TABLE drops ADD COLUMN "{c}" {_TYPES.get(c, "REAL")}')
        return db

    def _open_readonly(self) -> sqlite3.Connection:
        wal = self.path.with_name(self.path.name + "-wal")
        uri = self.path.resolve().as_uri()  # percent-encodes ?, # and spaces in the path
        if not (wal.is_file() and wal.stat().st_size > 0):
            return sqlite3.connect(uri + "?immutable=1", uri=True)
        db = sqlite3.connect(uri + "?mode=ro", uri=True)
        try:
            db.execute("SELECT 1 FROM sqlite_master").fetchall()  # reads the -wal: may fail
        except sqlite3.OperationalError as e:
            db.close()
            raise IndexFileError(f"{self.path}: cannot read the commits in {wal.name} here ({e}; "
                                 f"SQLite needs to create {self.path.name}-shm): report on a "
                                 "writable copy of the folder") from None
        return db

    @contextmanager
    def _reading(self):
        """sqlite3's errors on a bad file (a text file, a truncated copy) as one line."""
        try:
            yield
        except sqlite3.DatabaseError as e:
            raise IndexFileError(f"{self.path}: not a readable campaign index ({e})") from None

    def close(self) -> None:
        self.db.close()

    # ------------------------------------------------------------------ meta
    def meta(self, key: str) -> str | None:
        if "meta" not in self.tables:
            return None
        with self._reading():
            r = self.db.execute("SELECT value FROM meta WHERE key = ?", (key,)).fetchone()
        return None if r is None else r[0]

    def set_meta(self, items: dict) -> None:
        with self.db:
            self.db.execute("BEGIN")
            self.db.executemany("INSERT OR REPLACE INTO meta VALUES (?, ?)", list(items.items()))

    # ------------------------------------------------------------------ drops
    def done(self) -> set[tuple]:
        """Keys (configuration, height_m, repeat) of every recorded drop."""
        with self._reading():
            return {tuple(r) for r in self.db.execute(
                "SELECT configuration, height_m, repeat FROM drops")}

    def add(self, rows: list[dict]) -> None:
        """Record finished drops in one transaction (all or none after a crash)."""
        stamp = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
        q = (f"INSERT INTO drops ({_QUOTED}, row_json) "
             f"VALUES ({', '.join('?' * (len(COLUMNS) + 1))})")
        vals = []
        for r in rows:
            r = {**r, "finished_utc": r.get("finished_utc") or stamp}
            vals.append([_sql(r.get(c)) for c in COLUMNS]
                        + [json.dumps(r, sort_keys=True, default=str)])
        try:
            with self.db:
                self.db.execute("BEGIN IMMEDIATE")
                self.db.executemany(q, vals)
        except sqlite3.Error as e:  # (the transaction is rolled back: none of these rows)
            raise IndexWriteError(f"{self.path}: {len(rows)} finished drop(s) not recorded: "
                                  f"{e}") from None

    def rows(self) -> list[dict]:
        """Every recorded drop as its result row, in key order."""
        if "drops" not in self.tables:
            return []
        with self._reading():
            return [json.loads(r[0]) for r in self.db.execute(
                "SELECT row_json FROM drops ORDER BY configuration, height_m, repeat")]


def _sql(v):
    if isinstance(v, bool):
        return int(v)
    return v


def open_index(out_dir: str | Path) -> Index:
    return Index(Path(out_dir) / INDEX_NAME)
