"""Read-only routes behind the dashboard's researcher features (docs/dashboard.md).

- ``GET /api/events``: the run's event log (faults, rests, E-stops, go-tos, resumes), newest
  first, paged by id.
- ``GET /api/runs``: the current run and the runs ``--fresh`` moved to ``DATA_DIR/archive/``.
- ``GET /api/runs/{name}/metrics``: one run's metrics, paged like ``/api/metrics``.
- ``GET /api/export/metrics?format=csv|jsonl&run=``: a whole run's iterations as one download.
- ``GET /api/goto/preview``: what a go-to would start with (target, p(reach)) without starting it.
- ``POST /api/speed`` (token): the simulator's pace, ``{"speed": 4}`` or ``{"speed": "fast"}``.

Like every GET route the reads need no token; the speed is a command and needs it. The SQLite reads use their own read-only connection
on a worker thread (or, for the download, page by page in Starlette's thread pool), so a long
history never blocks the event loop; nothing here writes.
"""
from __future__ import annotations

import asyncio
import csv
import io
import json
import re
import sqlite3
from collections.abc import Iterator
from pathlib import Path
from typing import Any, Literal

from fastapi import APIRouter, HTTPException, Query, status
from fastapi.responses import StreamingResponse
from pydantic import Field

from hardware.errors import BadConfigError
from server.commands import Posture, Strict
from server.deps import Authorized, RuntimeDep
from server.persistence import CONFIG_NAME, DB_NAME
from server.runtime import InvalidTargetError

router = APIRouter(prefix="/api")

CURRENT = "current"
_RUN_NAME = re.compile(r"^[0-9]{8}-[0-9]{6}(\.[0-9]+)?$")  # Store.archive_current's names
EXPORT_PAGE = 2000  # rows read per query of a download
# The fixed columns of an iteration row; the metrics dict is spread after them.
ROW_COLUMNS = ("iteration", "time", "s_i", "s_g", "s_f", "success", "mode", "reward_s", "reward_sa", "reward")


# ------------------------------------------------------------------ SQLite, read-only
def _connect(db: Path) -> sqlite3.Connection:
    if not db.exists():
        raise FileNotFoundError(db)
    con = sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=5)
    con.row_factory = sqlite3.Row
    return con


def _query(db: Path, sql: str, args: tuple[Any, ...]) -> list[sqlite3.Row]:
    try:
        con = _connect(db)
    except FileNotFoundError:
        return []
    try:
        return con.execute(sql, args).fetchall()
    except sqlite3.OperationalError:  # a run that never created its tables
        return []
    finally:
        con.close()


def _run_dir(runtime: Any, name: str) -> Path:
    """The data directory of run ``name``; 404 unless it is the current one or an archived one."""
    if name == CURRENT:
        return Path(runtime.store.dir)
    if not _RUN_NAME.match(name):
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"no run named {name!r}")
    path = Path(runtime.store.dir) / "archive" / name
    if not path.is_dir():
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"no run named {name!r}")
    return path


def _summary(name: str, path: Path) -> dict[str, Any]:
    rows = _query(path / DB_NAME, "SELECT COUNT(*) AS n, MIN(iteration) AS first, MAX(iteration) AS last, "
                  "MIN(time) AS t0, MAX(time) AS t1 FROM iterations", ())
    info: dict[str, Any] = dict(rows[0]) if rows else {"n": 0, "first": None, "last": None, "t0": None, "t1": None}
    grid = None
    try:
        cfg = json.loads((path / CONFIG_NAME).read_text())
        grid = (cfg.get("settings") or {}).get("grid")
    except (OSError, ValueError, AttributeError):
        pass
    return {"name": name, "iterations": info["n"], "first": info["first"], "last": info["last"],
            "started": info["t0"], "ended": info["t1"], "grid": grid}


def _runs(runtime: Any) -> list[dict[str, Any]]:
    out = [_summary(CURRENT, Path(runtime.store.dir))]
    archive = Path(runtime.store.dir) / "archive"
    if archive.is_dir():
        names = sorted((p.name for p in archive.iterdir() if p.is_dir() and _RUN_NAME.match(p.name)), reverse=True)
        out += [_summary(n, archive / n) for n in names]
    return out


def _flat(row: sqlite3.Row) -> dict[str, Any]:
    out = {k: row[k] for k in ROW_COLUMNS}
    if out["success"] is not None:
        out["success"] = bool(out["success"])
    try:
        metrics = json.loads(row["metrics"])
    except (TypeError, ValueError):
        metrics = {}
    for k, v in metrics.items():
        if k not in out and not isinstance(v, (list, dict)):
            out[k] = v
    return out


def _export_rows(db: Path) -> Iterator[dict[str, Any]]:
    since = -1
    while True:
        rows = _query(db, f"SELECT {', '.join(ROW_COLUMNS)}, metrics FROM iterations WHERE iteration > ? "
                      "ORDER BY iteration LIMIT ?", (since, EXPORT_PAGE))
        if not rows:
            return
        for r in rows:
            yield _flat(r)
        since = rows[-1]["iteration"]


def _jsonl(db: Path) -> Iterator[str]:
    for row in _export_rows(db):
        yield json.dumps(row, allow_nan=False, default=str) + "\n"


def _csv(db: Path) -> Iterator[str]:
    buf = io.StringIO()
    writer: csv.DictWriter[str] | None = None
    for row in _export_rows(db):
        if writer is None:  # the first row fixes the columns; a later new key is left out
            writer = csv.DictWriter(buf, fieldnames=list(row), extrasaction="ignore", lineterminator="\n")
            writer.writeheader()
        writer.writerow(row)
        if buf.tell() > 64_000:
            yield buf.getvalue()
            buf.seek(0)
            buf.truncate()
    if writer is None:
        buf.write(",".join(ROW_COLUMNS) + "\n")
    yield buf.getvalue()


# ------------------------------------------------------------------ routes
def _iteration_at(con: sqlite3.Connection, t: float, lo: int, hi: int) -> int:
    """The last iteration committed at or before time ``t`` (lo - 1 if none): a binary search
    over the primary key, since iterations are committed in time order."""
    ans = lo - 1
    while lo <= hi:
        mid = (lo + hi) // 2
        row = con.execute("SELECT iteration, time FROM iterations WHERE iteration >= ? ORDER BY iteration LIMIT 1",
                          (mid,)).fetchone()
        if row is None or row[1] > t:
            hi = mid - 1
        else:
            ans = row[0]
            lo = row[0] + 1
    return ans


def _events(db: Path, before: int | None, limit: int) -> list[dict[str, Any]]:
    try:
        con = _connect(db)
    except FileNotFoundError:
        return []
    try:
        sql = "SELECT id, time, kind, detail FROM events"
        args: tuple[Any, ...] = ()
        if before is not None:
            sql += " WHERE id < ?"
            args = (before,)
        rows = [dict(r) for r in con.execute(sql + " ORDER BY id DESC LIMIT ?", (*args, limit)).fetchall()]
        lo, hi = con.execute("SELECT MIN(iteration), MAX(iteration) FROM iterations").fetchone()
        for r in rows:  # where on the charts' iteration axis it happened
            r["iteration"] = None if lo is None else max(0, _iteration_at(con, r["time"], lo, hi))
        return rows
    except sqlite3.OperationalError:
        return []
    finally:
        con.close()


@router.get("/events")
async def events(runtime: RuntimeDep, run: str = Query(CURRENT, description="run name from /api/runs"),
                 before: int | None = Query(None, ge=1, description="events with id < before"),
                 limit: int = Query(200, ge=1, le=2000)) -> dict[str, Any]:
    """Newest first, each with the last iteration before it; ``next`` is the ``before`` of the
    following page (None at the end)."""
    out = await asyncio.to_thread(_events, _run_dir(runtime, run) / DB_NAME, before, limit)
    return {"events": out, "next": out[-1]["id"] if len(out) == limit else None}


@router.get("/runs")
async def runs(runtime: RuntimeDep) -> dict[str, Any]:
    return {"runs": await asyncio.to_thread(_runs, runtime)}


@router.get("/runs/{name}/metrics")
async def run_metrics(runtime: RuntimeDep, name: str, since: int = Query(-1, description="iterations > since"),
                      limit: int = Query(10_000, ge=1, le=100_000)) -> dict[str, Any]:
    db = _run_dir(runtime, name) / DB_NAME
    rows = await asyncio.to_thread(
        _query, db, "SELECT metrics FROM iterations WHERE iteration > ? ORDER BY iteration LIMIT ?", (since, limit))
    return {"run": name, "metrics": [json.loads(r["metrics"]) for r in rows]}


@router.get("/export/metrics")
async def export_metrics(runtime: RuntimeDep, format: Literal["csv", "jsonl"] = "csv",
                         run: str = Query(CURRENT)) -> StreamingResponse:
    """One row per iteration: the log's columns, then the metrics. Streamed page by page."""
    db = _run_dir(runtime, run) / DB_NAME
    body = _csv(db) if format == "csv" else _jsonl(db)
    media = "text/csv" if format == "csv" else "application/x-ndjson"
    fname = f"curiosom-{run}-metrics.{format}"
    # A sync iterator: Starlette pulls it in its thread pool, off the event loop.
    return StreamingResponse(body, media_type=media,
                             headers={"Content-Disposition": f'attachment; filename="{fname}"'})


@router.get("/goto/preview")
async def goto_preview(runtime: RuntimeDep, state: int | None = Query(None, ge=0),
                       posture: Posture | None = None) -> dict[str, Any]:
    """The target and the probability that the go-to policy reaches it from the current state
    within the step limit, as ``POST /api/goto`` would start it; nothing is started. Computed on
    the loop because it reads the live brain (a value iteration over the states, milliseconds)."""
    if (state is None) == (posture is None):
        raise HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT, "give exactly one of state, posture")
    try:
        target = runtime.resolve_target(state, None, posture)
    except InvalidTargetError as exc:
        raise HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT, str(exc)) from exc
    agent = runtime.agent
    if not 0 <= target < agent.space.n:
        raise HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT, f"state {target} is outside 0..{agent.space.n - 1}")
    steps = int(agent.config.goto_max_steps)
    _, q = agent.planner.goto_values(target)
    reach = agent.planner.reach_probability(target, q, horizon=steps)
    here = runtime.state
    p = float(reach[here]) if here is not None else 0.0
    visited = bool(agent.visits[target] > 0)
    return {"target": target, "posture": posture, "from": here, "p_reach": p, "max_steps": steps,
            "visited": visited, "reachable": bool(visited and p >= agent.config.goto_min_p)}


class SpeedBody(Strict):
    speed: float | Literal["fast"] = Field(description="simulated seconds per real second, or fast")


@router.post("/speed", dependencies=[Authorized])
async def set_speed(runtime: RuntimeDep, body: SpeedBody) -> dict[str, Any]:
    """Pace the simulator at ``speed`` x real time from now on (``fast``: unpaced), as ``--speed``."""
    robot = runtime.robot
    if not callable(getattr(robot, "set_speed", None)):
        raise HTTPException(status.HTTP_409_CONFLICT, "only the simulator's speed can be set; a real robot moves in real time")
    speed = body.speed
    if speed != "fast" and not 0 < float(speed) <= 1000:
        raise HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT, f"speed must be in (0, 1000] or 'fast', not {speed}")
    try:
        robot.set_speed(None if speed == "fast" else float(speed))
    except BadConfigError as exc:
        raise HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT, str(exc)) from exc
    runtime.store.event("speed", str(speed))
    return {"ok": True, "speed": speed, "health": robot.health()}
