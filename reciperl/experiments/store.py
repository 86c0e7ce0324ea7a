"""The results store: one SQLite database per sweep (``<sweep_dir>/results.sqlite``).

One row per run: identity (run id, env, seed, overrides, the exact recipe YAML and its hash), state
(``pending`` -> ``running`` -> ``done`` | ``failed``, attempts, who holds it, timestamps) and results
(final deterministic score over the evaluation episodes, a summary of the learning curve, the run
directory; full curves stay in each run's ``metrics.csv``).

Concurrency: the database is in WAL mode and every process (driver, each worker) opens its own
connection. Every write is one ``BEGIN IMMEDIATE`` transaction, so a claim (read the status, then mark
the run ``running`` with a fresh claim token) is atomic across processes: a run is handed to at most one
worker. Results are only accepted from the holder of the current claim, so a worker whose claim was
taken over can never record a second result. A ``running`` run whose worker died (same host: its pid is
gone; any host: no heartbeat for ``stale_after`` seconds) is *reclaimable*: the next claim takes it
over and the run resumes from its checkpoint.
"""

from __future__ import annotations

import json
import os
import socket
import sqlite3
import threading
import time
import uuid
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator

STATUSES = ("pending", "running", "done", "failed")
HOST = socket.gethostname()

SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (
    key   TEXT PRIMARY KEY,
    value TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS runs (
    run_id        TEXT PRIMARY KEY,
    env           TEXT NOT NULL,
    seed          INTEGER NOT NULL,
    draw          INTEGER NOT NULL DEFAULT 0,
    base          TEXT NOT NULL,
    overrides     TEXT NOT NULL,              -- JSON: everything the run changes on top of the base
    cell          TEXT NOT NULL DEFAULT '{}', -- JSON: the grid cell
    toggles       TEXT NOT NULL DEFAULT '{}', -- JSON: the random toggle draw {name: bool}
    recipe_hash   TEXT NOT NULL,
    recipe_yaml   TEXT NOT NULL,
    steps         INTEGER NOT NULL,
    eval_episodes INTEGER NOT NULL,
    status        TEXT NOT NULL DEFAULT 'pending' CHECK (status IN ('pending', 'running', 'done', 'failed')),
    attempts      INTEGER NOT NULL DEFAULT 0,  -- claims so far
    completions   INTEGER NOT NULL DEFAULT 0,  -- results recorded (1 when done, never more)
    claim         TEXT,
    worker_host   TEXT,
    worker_pid    INTEGER,
    created_at    REAL NOT NULL,
    started_at    REAL,
    heartbeat_at  REAL,
    finished_at   REAL,
    resumed_from  INTEGER,                     -- env steps restored from a checkpoint by the last attempt
    score_mean    REAL,
    score_std     REAL,
    score_episodes INTEGER,
    curve         TEXT,                        -- JSON summary of charts/episodic_return
    wall_time     REAL,
    run_dir       TEXT,
    error         TEXT
);
CREATE INDEX IF NOT EXISTS runs_status ON runs (status);
"""

JSON_COLUMNS = ("overrides", "cell", "toggles", "curve")
TABLES = ("meta", "runs")


class StoreError(ValueError):
    """A sweep's results database cannot be used (not SQLite, damaged, foreign tables, locked); names the file and the fix."""


def _fix(path: Path) -> str:
    return (f"move it aside (mv {path} {path}.bad) and run `reciperl sweep run FILE` again (each run continues from "
            f"its checkpoint under {path.parent / 'runs'}), or use another --sweeps-dir")


def disk_fault(e: BaseException) -> str | None:
    """What a full disk or a file-size limit looks like from SQLite (SQLITE_FULL, SQLITE_IOERR): the cause to name.

    SQLite reports ENOSPC as "database or disk is full" and a failed write (ENOSPC, EFBIG, EIO) as
    "disk I/O error"; neither means the database is damaged, so they must not get the "move it
    aside" advice, which would throw away good results.
    """
    msg = str(e).lower()
    code = getattr(e, "sqlite_errorcode", None)
    if code == 13 or "disk is full" in msg:  # SQLITE_FULL
        return "no space left on the disk: free space (df -h) and run the command again; nothing was lost"
    if (code is not None and code & 0xFF == 10) or "disk i/o error" in msg:  # SQLITE_IOERR and its extended codes
        return ("a disk I/O error, usually a full disk or a file-size limit (ulimit -f): free space or raise the "
                "limit and run the command again; nothing was lost")
    return None


def _store_error(path: Path, e: sqlite3.Error) -> StoreError:
    msg = str(e)
    fault = disk_fault(e)
    if fault is not None:
        return StoreError(f"sweep store {path} cannot be written ({msg}): {fault}")
    if "locked" in msg or "busy" in msg:
        return StoreError(f"sweep store {path} stayed locked by another process ({msg}); wait for the other "
                          "reciperl sweep command to finish, or stop it")
    if isinstance(e, sqlite3.OperationalError) and "unable to open" in msg:
        return StoreError(f"sweep store {path} cannot be opened ({msg}); check that its folder is writable")
    return StoreError(f"sweep store {path} is damaged or not a reciperl results database ({msg}); {_fix(path)}")


@contextmanager
def _guard(path: Path) -> Iterator[None]:
    """SQLite errors of a damaged or foreign database as one StoreError naming the file."""
    try:
        yield
    except sqlite3.Error as e:
        raise _store_error(path, e) from None


def pid_alive(pid: int) -> bool:
    """Whether ``pid`` is a live (non-zombie) process on this host."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return True


class Store:
    """A connection to a sweep's results database (one per process / thread)."""

    def __init__(self, path: str | Path, stale_after: float = 300.0, timeout: float = 60.0) -> None:
        self.path = Path(path)
        if self.path.is_dir():
            raise StoreError(f"sweep store {self.path} is a directory, not a SQLite file; {_fix(self.path)}")
        if self.path.parent.exists() and not self.path.parent.is_dir():
            raise StoreError(f"sweep store {self.path}: {self.path.parent} is a file, not a folder; use another --sweeps-dir")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.stale_after = stale_after
        # autocommit mode: transactions are explicit (BEGIN IMMEDIATE ... COMMIT) in transaction()
        self.conn = sqlite3.connect(str(self.path), timeout=timeout, isolation_level=None, check_same_thread=False)
        try:
            with _guard(self.path):
                self.conn.row_factory = sqlite3.Row
                self.conn.execute("PRAGMA journal_mode=WAL")
                self.conn.execute("PRAGMA synchronous=NORMAL")
                self.conn.execute(f"PRAGMA busy_timeout={int(timeout * 1000)}")
                with self.transaction() as c:
                    self._check_schema(c)
                    for stmt in SCHEMA.split(";"):
                        if stmt.strip():
                            c.execute(stmt)
        except BaseException:
            self.conn.close()
            raise

    def _check_schema(self, c: sqlite3.Connection) -> None:
        """A new database gets the schema; one with tables must be a results store (both tables, every column)."""
        tables = {r[0] for r in c.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
        if not tables:
            return
        missing = [t for t in TABLES if t not in tables]
        if missing:
            what = (f"holds the tables {', '.join(sorted(tables))}" if not tables & set(TABLES)
                    else f"misses its table{'s' if len(missing) > 1 else ''} {', '.join(missing)}")
            raise StoreError(f"sweep store {self.path} is not a complete reciperl results database (it {what}); {_fix(self.path)}")
        want = {line.split()[0] for line in SCHEMA.split("CREATE TABLE IF NOT EXISTS runs (", 1)[1].split(");", 1)[0].splitlines()
                if line.strip() and not line.strip().startswith("--")}
        have = {r[1] for r in c.execute("PRAGMA table_info(runs)")}
        lost = sorted(want - have)
        if lost:
            shown = ", ".join(lost[:5]) + (f" and {len(lost) - 5} more" if len(lost) > 5 else "")
            raise StoreError(f"sweep store {self.path} has a runs table without the column(s) {shown} "
                             f"(damaged, or written by another program); {_fix(self.path)}")

    # ------------------------------------------------------------------ plumbing
    @contextmanager
    def transaction(self) -> Iterator[sqlite3.Connection]:
        """One write transaction; takes the write lock up front, rolls back on any exception.

        A SQLite error (a damaged database, a lock held past the timeout) is raised as a StoreError.
        """
        with _guard(self.path):
            self.conn.execute("BEGIN IMMEDIATE")
        try:
            yield self.conn
        except BaseException as e:
            try:
                self.conn.execute("ROLLBACK")
            except sqlite3.Error:
                pass  # nothing to roll back (the failed statement ended the transaction)
            if isinstance(e, sqlite3.Error):
                raise _store_error(self.path, e) from None
            raise
        else:
            with _guard(self.path):
                self.conn.execute("COMMIT")

    def close(self) -> None:
        self.conn.close()

    def __enter__(self) -> "Store":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    @property
    def journal_mode(self) -> str:
        with _guard(self.path):
            return self.conn.execute("PRAGMA journal_mode").fetchone()[0]

    # ------------------------------------------------------------------ meta
    def get_meta(self, key: str, default: Any = None) -> Any:
        with _guard(self.path):
            row = self.conn.execute("SELECT value FROM meta WHERE key = ?", (key,)).fetchone()
        return json.loads(row[0]) if row else default

    def set_meta(self, **values: Any) -> None:
        with self.transaction() as c:
            for k, v in values.items():
                c.execute("INSERT INTO meta (key, value) VALUES (?, ?) ON CONFLICT (key) DO UPDATE SET value = excluded.value",
                          (k, json.dumps(v)))

    # ------------------------------------------------------------------ rows
    def add_runs(self, rows: list[dict[str, Any]]) -> int:
        """Insert planned runs as ``pending``; runs already present are left as they are."""
        now = time.time()
        cols = ("run_id", "env", "seed", "draw", "base", "overrides", "cell", "toggles", "recipe_hash",
                "recipe_yaml", "steps", "eval_episodes")
        sql = f"INSERT OR IGNORE INTO runs ({', '.join(cols)}, created_at) VALUES ({', '.join('?' * len(cols))}, ?)"
        with self.transaction() as c:
            before = c.total_changes
            c.executemany(sql, [tuple(_enc(k, r[k]) for k in cols) + (now,) for r in rows])
            return c.total_changes - before

    def get(self, run_id: str) -> dict[str, Any] | None:
        with _guard(self.path):
            row = self.conn.execute("SELECT * FROM runs WHERE run_id = ?", (run_id,)).fetchone()
        return _dec(row) if row else None

    def rows(self, run_ids: list[str] | None = None, status: str | None = None) -> list[dict[str, Any]]:
        sql, args = "SELECT * FROM runs", []
        if status is not None:
            sql += " WHERE status = ?"
            args.append(status)
        with _guard(self.path):
            out = [_dec(r) for r in self.conn.execute(sql + " ORDER BY created_at, rowid", args)]
        if run_ids is not None:
            pos = {rid: i for i, rid in enumerate(run_ids)}
            out = sorted((r for r in out if r["run_id"] in pos), key=lambda r: pos[r["run_id"]])
        return out

    def counts(self, run_ids: list[str] | None = None) -> dict[str, int]:
        n = {s: 0 for s in STATUSES}
        for r in self.rows(run_ids):
            n[r["status"]] += 1
        return n

    # ------------------------------------------------------------------ claims
    def reclaimable(self, row: dict[str, Any] | sqlite3.Row, now: float | None = None) -> bool:
        """A ``running`` run whose worker is gone (dead pid on this host, or a stale heartbeat)."""
        if row["status"] != "running":
            return False
        if row["worker_host"] == HOST and row["worker_pid"] and not pid_alive(int(row["worker_pid"])):
            return True
        last = row["heartbeat_at"] or row["started_at"] or 0.0
        return (now or time.time()) - last > self.stale_after

    def claim(self, run_id: str, host: str = HOST, pid: int | None = None, retry_failed: bool = False) -> str | None:
        """Atomically take ``run_id`` if it is pending (or failed, or reclaimable); returns the claim token."""
        pid = os.getpid() if pid is None else pid
        with self.transaction() as c:
            row = c.execute("SELECT * FROM runs WHERE run_id = ?", (run_id,)).fetchone()
            if row is None:
                raise KeyError(f"run {run_id} is not in {self.path}")
            ok = row["status"] == "pending" or (retry_failed and row["status"] == "failed") or self.reclaimable(row)
            if not ok:
                return None
            token = uuid.uuid4().hex
            now = time.time()
            c.execute(
                "UPDATE runs SET status = 'running', claim = ?, worker_host = ?, worker_pid = ?, attempts = attempts + 1, "
                "started_at = ?, heartbeat_at = ?, finished_at = NULL, error = NULL WHERE run_id = ?",
                (token, host, pid, now, now, run_id),
            )
            return token

    def heartbeat(self, run_id: str, claim: str) -> bool:
        with self.transaction() as c:
            cur = c.execute("UPDATE runs SET heartbeat_at = ? WHERE run_id = ? AND claim = ? AND status = 'running'",
                            (time.time(), run_id, claim))
            return cur.rowcount == 1

    def mark_done(self, run_id: str, claim: str, result: dict[str, Any]) -> bool:
        """Record a finished run's results; refused (False) unless ``claim`` still holds the run."""
        with self.transaction() as c:
            cur = c.execute(
                "UPDATE runs SET status = 'done', completions = completions + 1, finished_at = ?, score_mean = ?, "
                "score_std = ?, score_episodes = ?, curve = ?, wall_time = ?, run_dir = ?, resumed_from = ?, "
                "error = NULL WHERE run_id = ? AND claim = ? AND status = 'running'",
                (time.time(), result.get("score_mean"), result.get("score_std"), result.get("score_episodes"),
                 json.dumps(result.get("curve") or {}), result.get("wall_time"), result.get("run_dir"),
                 result.get("resumed_from"), run_id, claim),
            )
            return cur.rowcount == 1

    def mark_interrupted(self, run_id: str, claim: str, note: str | None, run_dir: str | None = None) -> bool:
        """Give ``run_id`` back after an interrupt: ``pending`` with ``note`` (None: a plain pending run).

        Only the claim's holder can; the run continues from its checkpoint on ``sweep resume``.
        """
        with self.transaction() as c:
            cur = c.execute(
                "UPDATE runs SET status = 'pending', claim = NULL, heartbeat_at = ?, error = ?, run_dir = COALESCE(?, run_dir) "
                "WHERE run_id = ? AND claim = ? AND status = 'running'",
                (time.time(), note, run_dir, run_id, claim),
            )
            return cur.rowcount == 1

    def mark_failed(self, run_id: str, claim: str, error: str, run_dir: str | None = None) -> bool:
        with self.transaction() as c:
            cur = c.execute(
                "UPDATE runs SET status = 'failed', finished_at = ?, error = ?, run_dir = COALESCE(?, run_dir) "
                "WHERE run_id = ? AND claim = ? AND status = 'running'",
                (time.time(), error, run_dir, run_id, claim),
            )
            return cur.rowcount == 1

    def reset_failed(self, run_ids: list[str] | None = None) -> int:
        """Failed runs back to ``pending`` (``resume`` retries them); returns how many."""
        with self.transaction() as c:
            if run_ids is None:
                return c.execute("UPDATE runs SET status = 'pending' WHERE status = 'failed'").rowcount
            n = 0
            for rid in run_ids:
                n += c.execute("UPDATE runs SET status = 'pending' WHERE status = 'failed' AND run_id = ?", (rid,)).rowcount
            return n


class Heartbeat:
    """A daemon thread that keeps claims fresh (its own connection) until :meth:`stop`."""

    def __init__(self, db: str | Path, claims: dict[str, str] | None = None, interval: float = 10.0) -> None:
        self.db, self.interval = db, interval
        self.claims: dict[str, str] = dict(claims or {})
        self.lock = threading.Lock()
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._loop, daemon=True, name="reciperl-heartbeat")
        self.thread.start()

    def add(self, run_id: str, claim: str) -> None:
        with self.lock:
            self.claims[run_id] = claim

    def remove(self, run_id: str) -> None:
        with self.lock:
            self.claims.pop(run_id, None)

    def _loop(self) -> None:
        store = None
        try:
            while not self._stop.wait(self.interval):
                with self.lock:
                    items = list(self.claims.items())
                if not items:
                    continue
                if store is None:
                    try:
                        store = Store(self.db)
                    except StoreError:
                        continue  # the driver reports a damaged store; keep trying quietly
                for rid, claim in items:
                    try:
                        store.heartbeat(rid, claim)
                    except (sqlite3.Error, StoreError):
                        pass  # a busy database: the next beat will do
        finally:
            if store is not None:
                store.close()

    def stop(self) -> None:
        self._stop.set()
        self.thread.join(timeout=5)


def _enc(key: str, v: Any) -> Any:
    return json.dumps(v, sort_keys=True) if key in JSON_COLUMNS else v


def _dec(row: sqlite3.Row) -> dict[str, Any]:
    d = dict(row)
    for k in JSON_COLUMNS:
        if d.get(k) is not None:
            d[k] = json.loads(d[k])
    return d


__all__ = ["Store", "StoreError", "Heartbeat", "STATUSES", "HOST", "pid_alive"]
