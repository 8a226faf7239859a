"""Everything the daemon keeps on disk, so that nothing learned is lost.

The data directory holds:
- ``brain.npz``: the checkpoint, ``agent.to_state()`` arrays plus a JSON header stored as the
  uint8 array ``__header__``; ``brain.npz.prev`` is the one before it.
- ``runs.sqlite``: one row per iteration (WAL mode), plus an event log.
- ``config.json``: the settings, agent config and robot of the current run.
- ``token``: the bearer token (mode 0600).
- ``estop``: present while an E-stop is engaged; a restart then keeps torque off. Engaging it
  renames ``.estop.ready`` (written in advance) to ``estop``, so it needs no free space.
- ``archive/<time>/``: earlier runs moved aside by ``--fresh`` or ``--brain``.

Order and recovery rule. After each iteration the DB row is committed first, then the
checkpoint is written. A crash between the two leaves row n with checkpoint n-1, never the
reverse. On start the checkpoint is the truth: rows after its iteration are deleted (at most the
one in flight), and the move it recorded as pending is executed again, so at most one iteration
is lost.
A commit whose checkpoint fails takes its row back (``Store.commit``), so retries on a full
disk never leave more than that one row.

Storage trouble (a full or read-only disk) never stops a state change: the event log and the
E-stop marker are best effort and the failure is kept in ``Store.storage_error`` for
/api/status and /api/health. Everything in the data directory is private: the directory is
0700 and every file in it 0600, whether it existed before or not.
"""
from __future__ import annotations

import contextlib
import json
import logging
import os
import secrets
import shutil
import sqlite3
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from core.checkpoint import (  # noqa: F401 - the file format lives below server and lab; re-exported
    CHECKPOINT_FORMAT,
    CHECKPOINT_NAME,
    HEADER_KEY,
    CheckpointMismatchError,
    atomic_write,
    check_compatible,
    checkpoint_header,
    dumps,
    encode_checkpoint,
    fsync_dir,
    json_default,
    read_checkpoint,
    robot_identity,
)
from hardware.errors import BadConfigError

log = logging.getLogger(__name__)

DB_NAME = "runs.sqlite"
CONFIG_NAME = "config.json"
TOKEN_NAME = "token"
ESTOP_NAME = "estop"  # present while an E-stop is engaged, so it outlives a restart
ESTOP_READY = ".estop.ready"  # the marker written in advance; engaging renames it to ESTOP_NAME
ESTOP_SIZE = 256  # bytes of the marker, rewritten in place (no new disk blocks)
WRITE_PROBE_BYTES = 64 * 1024  # start-up check: room for about one checkpoint
DIR_MODE, FILE_MODE = 0o700, 0o600
# Rows after the checkpoint that recovery may drop: the one in flight. More means the files
# were mixed up by hand, and deleting them would destroy data.
MAX_ORPHAN_ROWS = 1


@dataclass
class IterationRow:
    """One row of the iteration table: the attempt s_i -> s_g that ended in s_f."""

    iteration: int
    time: float
    s_i: int | None  # state the attempt started from (None on the first turn)
    s_g: int | None  # goal state of the attempt
    s_f: int  # state reached
    success: bool | None
    x_try: list[float] | None  # posture sent (after clamping)
    x_reached: list[float]  # posture measured after t_rest
    g: list[float]
    reward_s: float | None
    reward_sa: float | None
    reward: float | None
    mode: str  # "learn" or "goto"
    metrics: dict[str, Any]


_SCHEMA = """
CREATE TABLE IF NOT EXISTS iterations (
    iteration INTEGER PRIMARY KEY,
    time REAL NOT NULL,
    s_i INTEGER, s_g INTEGER, s_f INTEGER NOT NULL, success INTEGER,
    x_try TEXT, x_reached TEXT NOT NULL, g TEXT NOT NULL,
    reward_s REAL, reward_sa REAL, reward REAL,
    mode TEXT NOT NULL,
    metrics TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS events (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    time REAL NOT NULL,
    kind TEXT NOT NULL,
    detail TEXT NOT NULL
);
"""


class RunLog:
    """The SQLite iteration log. Safe to call from the loop thread and one writer thread."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self._lock = threading.Lock()
        # Created 0600 before SQLite opens it: SQLite gives its -wal and -shm files the
        # database file's mode.
        os.close(os.open(self.path, os.O_RDWR | os.O_CREAT, FILE_MODE))
        self._db = sqlite3.connect(self.path, check_same_thread=False, isolation_level=None)
        self._db.execute("PRAGMA journal_mode=WAL")
        # FULL: a committed row survives power loss too, like the fsynced checkpoint after it.
        self._db.execute("PRAGMA synchronous=FULL")
        self._db.executescript(_SCHEMA)

    def close(self) -> None:
        with self._lock:
            self._db.close()

    def append(self, row: IterationRow) -> None:
        with self._lock:
            self._db.execute(
                "INSERT INTO iterations VALUES (?,?,?,?,?,?,?,?,?,?,?,?,?,?)",
                (row.iteration, row.time, row.s_i, row.s_g, row.s_f,
                 None if row.success is None else int(row.success),
                 None if row.x_try is None else dumps(row.x_try), dumps(row.x_reached),
                 dumps(row.g), row.reward_s, row.reward_sa, row.reward, row.mode,
                 dumps(row.metrics)))

    def event(self, kind: str, detail: str = "") -> None:
        with self._lock:
            self._db.execute("INSERT INTO events (time, kind, detail) VALUES (?,?,?)",
                             (time.time(), kind, detail))

    def last_iteration(self) -> int | None:
        with self._lock:
            (n,) = self._db.execute("SELECT MAX(iteration) FROM iterations").fetchone()
        return n

    def count(self) -> int:
        with self._lock:
            (n,) = self._db.execute("SELECT COUNT(*) FROM iterations").fetchone()
        return int(n)

    def count_after(self, iteration: int) -> int:
        """Rows after ``iteration``; not last_iteration() - iteration, since the rows of failed
        checkpoints are taken back and leave gaps (Store.commit)."""
        with self._lock:
            (n,) = self._db.execute("SELECT COUNT(*) FROM iterations WHERE iteration > ?", (iteration,)).fetchone()
        return int(n)

    def delete_after(self, iteration: int) -> int:
        with self._lock:
            cur = self._db.execute("DELETE FROM iterations WHERE iteration > ?", (iteration,))
        return cur.rowcount

    def metrics_since(self, since: int, limit: int) -> list[dict[str, Any]]:
        with self._lock:
            rows = self._db.execute(
                "SELECT metrics FROM iterations WHERE iteration > ? ORDER BY iteration LIMIT ?",
                (since, limit)).fetchall()
        return [json.loads(m) for (m,) in rows]

    def integrity_ok(self) -> bool:
        with self._lock:
            (res,) = self._db.execute("PRAGMA integrity_check").fetchone()
        return res == "ok"


def load_or_create_token(data_dir: Path) -> str:
    """The bearer token of this data directory, created on first start with mode 0600."""
    path = Path(data_dir) / TOKEN_NAME
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except FileExistsError:
        token = path.read_text().strip()
        if path.stat().st_mode & 0o077:
            log.warning("%s is readable by others; tightening it to 0600", path)
            path.chmod(0o600)
        if len(token) < 16:
            raise BadConfigError(f"{path} holds no usable token; delete it to get a new one")
        return token
    token = secrets.token_urlsafe(24)
    with os.fdopen(fd, "w") as f:
        f.write(token + "\n")
        f.flush()
        os.fsync(f.fileno())
    return token


Validator = Callable[[dict[str, Any], dict[str, np.ndarray], Path], None]


@dataclass
class Resume:
    """What the start-up found on disk."""

    header: dict[str, Any] | None  # checkpoint header, None for a new brain
    arrays: dict[str, np.ndarray] | None
    source: Path | None  # the file it came from
    dropped_rows: int = 0  # rows after the checkpoint deleted by the recovery rule


class Store:
    """The data directory: checkpoint, iteration log, config snapshot, token."""

    def __init__(self, data_dir: Path) -> None:
        self.dir = Path(data_dir)
        self.dir.mkdir(parents=True, exist_ok=True, mode=DIR_MODE)
        self.checkpoint_path = self.dir / CHECKPOINT_NAME
        self.db_path = self.dir / DB_NAME
        self._log: RunLog | None = None
        self._write_lock = threading.Lock()
        # A row whose checkpoint failed and that could not be taken back at once (the disk was
        # full for the DELETE too): rows after this iteration go before the next row is added.
        self._take_back_after: int | None = None
        self.last_checkpoint_s = 0.0  # seconds the last checkpoint write took
        self.last_checkpoint_bytes = 0
        self.storage_error: str | None = None  # the last failed write, until one succeeds
        self._tighten()
        self._prepare_estop()

    # -- storage condition -------------------------------------------------------------------
    def _tighten(self) -> None:
        """Directory 0700 and every file in it 0600, also in a directory made by someone else."""
        for root, dirs, files in os.walk(self.dir):
            for name, want in [(root, DIR_MODE)] + [(os.path.join(root, f), FILE_MODE) for f in files]:
                try:
                    st = os.lstat(name)
                    if not os.path.islink(name) and st.st_mode & 0o777 != want:
                        os.chmod(name, want)
                except OSError as exc:
                    log.warning("cannot set mode %o on %s: %s", want, name, exc.strerror)
            dirs[:] = [d for d in dirs if not os.path.islink(os.path.join(root, d))]

    def check_writable(self) -> None:
        """Start-up check: BadConfigError (one line) if the data directory cannot take a write."""
        probe = self.dir / f".write-probe.{os.getpid()}"
        try:
            fd = os.open(probe, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, FILE_MODE)
            try:
                os.write(fd, b"\0" * WRITE_PROBE_BYTES)
                os.fsync(fd)
            finally:
                os.close(fd)
        except OSError as exc:
            raise BadConfigError(f"data directory {self.dir} is not writable: {exc.strerror}") from exc
        finally:
            with contextlib.suppress(OSError):
                probe.unlink()

    def _failed(self, what: str, exc: BaseException) -> None:
        text = f"{what}: {exc}"
        if text != self.storage_error:
            log.error("storage: %s", text)
        self.storage_error = text

    def _succeeded(self) -> None:
        if self.storage_error is not None:
            log.warning("storage: writes succeed again (was: %s)", self.storage_error)
        self.storage_error = None

    def storage(self) -> dict[str, Any]:
        """For /api/status and /api/health: ok, the last error, free bytes on the disk."""
        try:
            free: int | None = shutil.disk_usage(self.dir).free
        except OSError:
            free = None
        return {"ok": self.storage_error is None, "error": self.storage_error, "free_bytes": free}

    def event(self, kind: str, detail: str = "") -> bool:
        """Log an event, best effort: a full or read-only disk must not stop what it records."""
        try:
            self.log.event(kind, detail)
        except (sqlite3.Error, OSError) as exc:
            self._failed(f"event {kind!r} not logged", exc)
            return False
        return True

    @property
    def log(self) -> RunLog:
        if self._log is None:
            self._log = RunLog(self.db_path)
        return self._log

    def close(self) -> None:
        if self._log is not None:
            if self._take_back_after is not None:  # a row of a failed checkpoint is still there: once more
                after, self._take_back_after = self._take_back_after, None
                self._take_back(after)
            self._log.close()
            self._log = None

    def archive_current(self) -> Path | None:
        """Move this run's files to archive/<time>/ so a new run starts clean; none is deleted."""
        names = [CHECKPOINT_NAME, CHECKPOINT_NAME + ".prev", DB_NAME, DB_NAME + "-wal",
                 DB_NAME + "-shm", CONFIG_NAME]
        self.close()  # first: closing the last connection folds the -wal file into the DB
        present = [n for n in names if (self.dir / n).exists()]
        if not present:
            return None
        dest = self.dir / "archive" / time.strftime("%Y%m%d-%H%M%S")
        suffix = 0
        while dest.exists():
            suffix += 1
            dest = dest.with_name(f"{dest.name.split('.')[0]}.{suffix}")
        dest.mkdir(parents=True, mode=DIR_MODE)
        for n in present:
            shutil.move(str(self.dir / n), dest / n)
        fsync_dir(self.dir)
        return dest

    def latest_checkpoint(self, validate: Validator | None = None
                          ) -> tuple[dict[str, Any], dict[str, np.ndarray], Path] | None:
        """The newest usable checkpoint; falls back to .prev if the newest is damaged.

        ``validate(header, arrays, path)`` may raise BadConfigError for a checkpoint that reads
        but does not hold a whole brain (missing or wrong-shaped arrays): that one is damaged
        too. A CheckpointMismatchError (another grid or robot) is raised, not skipped. None if
        there is no checkpoint at all; BadConfigError (one line with every problem) if there
        are some but none is usable.
        """
        problems: list[str] = []
        for path in (self.checkpoint_path, self.checkpoint_path.with_name(CHECKPOINT_NAME + ".prev")):
            if path.is_dir():
                raise BadConfigError(f"{path} is a directory, not a checkpoint; move it out of {self.dir}")
            try:
                header, arrays = read_checkpoint(path)
                if validate is not None:
                    validate(header, arrays, path)
            except FileNotFoundError:
                continue
            except CheckpointMismatchError:
                raise
            except BadConfigError as exc:
                log.error("%s; trying the previous checkpoint", exc)
                problems.append(str(exc))
                continue
            return header, arrays, path
        if problems:  # never overwrite a brain that someone may still want to rescue
            raise BadConfigError(f"no usable checkpoint: {'; '.join(problems)}; restore one or start "
                                 f"over with --fresh (keeps the old files)")
        return None

    def open_run(self, expected: dict[str, Any], fresh: bool = False,
                 brain: Path | None = None, validate: Validator | None = None) -> Resume:
        """Decide where the brain comes from and make the log agree with it.

        ``expected`` has ``grid`` and ``robot`` ({kind, name, dim_x}) of this run; ``validate``
        checks that a checkpoint's arrays make a brain (see ``latest_checkpoint``).
        Raises CheckpointMismatchError / BadConfigError for files that do not fit.
        """
        if brain is not None:
            if Path(brain).is_dir():
                raise BadConfigError(f"--brain {brain} is a directory, not a checkpoint")
            header, arrays = read_checkpoint(Path(brain))
            # A pre-trained brain may come from another robot kind (sim -> real), not another body.
            check_compatible(header, expected, Path(brain), check_robot=False)
            if validate is not None:
                validate(header, arrays, Path(brain))
            moved = self.archive_current()
            if moved:
                log.info("moved the previous run to %s", moved)
            self.log.event("start", f"from pre-trained brain {brain} at iteration {header.get('iteration')}")
            return Resume(header, arrays, Path(brain))
        if fresh:
            moved = self.archive_current()
            if moved:
                log.info("--fresh: moved the previous run to %s", moved)
            self.log.event("start", "fresh")
            return Resume(None, None, None)
        def fits(header: dict[str, Any], arrays: dict[str, np.ndarray], path: Path) -> None:
            check_compatible(header, expected, path)
            if validate is not None:
                validate(header, arrays, path)

        found = self.latest_checkpoint(fits)
        last_row = self.log.last_iteration()
        if found is None:
            rows = self.log.count_after(0)
            if rows > MAX_ORPHAN_ROWS:
                raise BadConfigError(
                    f"{self.db_path} records {rows} iterations but there is no checkpoint in "
                    f"{self.dir}; restore brain.npz or start over with --fresh (keeps the old files)")
            dropped = self.log.delete_after(0)
            self.log.event("start", "new brain")
            return Resume(None, None, None, dropped)
        header, arrays, path = found
        check_compatible(header, expected, path)
        it = int(header["iteration"])
        orphans = self.log.count_after(it)
        if orphans > MAX_ORPHAN_ROWS + (path != self.checkpoint_path):
            raise BadConfigError(
                f"{self.db_path} records iteration {last_row} but checkpoint {path} is at {it}; "
                f"refusing to delete {orphans} rows. Start over with --fresh (keeps the old files)")
        dropped = self.log.delete_after(it)
        if dropped:
            log.warning("dropped %d log row(s) after checkpoint iteration %d (crash recovery)", dropped, it)
        self.log.event("start", f"resumed from {path.name} at iteration {it}, dropped {dropped}")
        return Resume(header, arrays, path, dropped)

    def commit(self, row: IterationRow | None, header: dict[str, Any],
               arrays: dict[str, np.ndarray]) -> None:
        """Row first, then the checkpoint (see the module docstring for why).

        When the checkpoint is not written (a full disk), the row is taken back, so the log is
        never more than the one row in flight ahead of the checkpoint on disk: a daemon that
        retries by itself and fails again, then is restarted once space is freed, resumes
        from its checkpoint instead of refusing to drop several rows. The rows of iterations
        whose checkpoint failed are missing from the log; the next checkpoint that is written
        holds what the brain learnt in them.
        """
        with self._write_lock:
            appended = False
            try:
                if self._take_back_after is not None:
                    self.log.delete_after(self._take_back_after)
                    self._take_back_after = None
                if row is not None:
                    self.log.append(row)
                    appended = True
                t0 = time.perf_counter()
                data = encode_checkpoint(header, arrays)
                atomic_write(self.checkpoint_path, data, mode=FILE_MODE, keep_prev=True)
            except (sqlite3.Error, OSError) as exc:
                if appended and row is not None:
                    self._take_back(row.iteration - 1)
                self._failed("checkpoint not written", exc)
                raise
            self._succeeded()
            self.last_checkpoint_s = time.perf_counter() - t0
            self.last_checkpoint_bytes = len(data)

    def _take_back(self, after: int) -> None:
        """Delete the log rows after ``after`` (the row of a failed checkpoint); if the disk
        refuses that too, remember it for the next commit."""
        try:
            self.log.delete_after(after)
        except sqlite3.Error as exc:
            log.warning("storage: could not take back the row of a failed checkpoint (%s); "
                        "will before the next row", exc)
            self._take_back_after = after

    @property
    def estop_engaged(self) -> bool:
        return os.path.lexists(self.dir / ESTOP_NAME)

    def _prepare_estop(self) -> bool:
        """Write the marker in advance (``.estop.ready``), while there is room; best effort."""
        ready = self.dir / ESTOP_READY
        try:
            if ready.is_file() and ready.stat().st_size == ESTOP_SIZE:
                return True
            atomic_write(ready, _estop_text("(time not recorded)"), mode=FILE_MODE)
        except OSError as exc:
            log.warning("cannot prepare the E-stop marker %s: %s", ready, exc.strerror)
            return False
        return True

    def set_estop(self, engaged: bool, why: str = "", durable: bool = True) -> bool:
        """Persist the E-stop: a daemon restarted by systemd or by hand must not start moving.

        Engaging needs no free space: the marker written in advance is renamed to ``estop``
        (an empty ``estop`` is created if there is none) and then filled in place with the
        time and reason. Releasing renames it back, so the next E-stop finds it ready. Never
        raises; False (and ``storage_error``) when the disk did not take it.

        ``durable=False`` only renames: no fsync, so it takes microseconds and can come before
        the torque-off. From then on a restarted daemon (after a crash or kill) finds the
        marker; the call with ``durable=True`` that follows also survives a power cut.
        """
        path, ready = self.dir / ESTOP_NAME, self.dir / ESTOP_READY
        try:
            if engaged:
                if not self.estop_engaged:
                    try:
                        os.replace(ready, path)
                    except FileNotFoundError:  # none prepared: an empty file needs no data block
                        os.close(os.open(path, os.O_WRONLY | os.O_CREAT, FILE_MODE))
                if not durable:
                    return True
                with contextlib.suppress(OSError):  # the text is a nicety, the name is the marker
                    if path.stat().st_size == ESTOP_SIZE:
                        _overwrite(path, _estop_text(why))
                fsync_dir(self.dir)
            elif self.estop_engaged:
                if path.is_file() and path.stat().st_size == ESTOP_SIZE and not ready.exists():
                    os.replace(path, ready)  # keep its disk block for the next E-stop
                else:
                    path.unlink()
                fsync_dir(self.dir)
                self._prepare_estop()
        except OSError as exc:
            self._failed(f"E-stop marker not {'written' if engaged else 'removed'}", exc)
            return False
        return True

    def write_config(self, snapshot: dict[str, Any]) -> None:
        atomic_write(self.dir / CONFIG_NAME, json.dumps(snapshot, indent=2, default=json_default).encode(),
                     mode=FILE_MODE)


def _estop_text(why: str) -> bytes:
    line = f"E-stop engaged {time.strftime('%Y-%m-%d %H:%M:%S')} {why}"[:ESTOP_SIZE - 1]
    return (line.ljust(ESTOP_SIZE - 1) + "\n").encode()


def _overwrite(path: Path, data: bytes) -> None:
    """Rewrite an existing file of the same size in place: no new disk blocks."""
    fd = os.open(path, os.O_WRONLY)
    try:
        os.pwrite(fd, data, 0)
        os.fsync(fd)
    finally:
        os.close(fd)
