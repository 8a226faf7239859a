"""Read-only routes behind the dashboard's researcher features (docs/dashboard.md).

- ``GET /api/events``: the run's event log (faults, rests, E-stops, go-tos, resumes), newest
  first, paged by id.
- ``GET /api/runs``: the current run and the runs ``--fresh`` moved to ``DATA_DIR/archive/``.
- ``GET /api/runs/{name}/metrics``: one run's metrics, paged like ``/api/metrics``.
- ``GET /api/export/metrics?format=csv|jsonl&run=``: a whole run's iterations as one download.
- ``GET /api/attempts?run=&limit=``: the last attempts (from, aimed at, where it ended, success,
  learn or go-to), newest first: the dashboard's *Recent attempts* after a reload.
- ``GET /api/goto/preview``: what a go-to would start with (target, p(reach)) without starting it.
- ``POST /api/speed`` (token): the simulator's pace, ``{"speed": 4}`` or ``{"speed": "fast"}``.
- ``GET /api/experiments``: the ``curiosom experiment`` output directories given with
  ``curiosom run --compare DIR`` (or ``compare = [...]`` in the config file), with their settings.
- ``GET /api/experiments/{id}/curves?setting=&since=&limit=``: one setting's curves over its
  seeds per iteration (mean, smallest and largest), paged like ``/api/metrics``.

Like every GET route the reads need no token; the speed is a command and needs it. The SQLite reads use their own read-only connection
on a worker thread (or, for the download, page by page in Starlette's thread pool), so a long
history never blocks the event loop; nothing here writes.
"""
from __future__ import annotations

import asyncio
import csv
import functools
import io
import json
import re
import sqlite3
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any, Literal

from fastapi import APIRouter, HTTPException, Query, status
from fastapi.responses import StreamingResponse
from pydantic import Field

from hardware.errors import BadConfigError
from server.commands import Posture, Strict
from server.deps import Authorized, RuntimeDep, SettingsDep
from server.persistence import CONFIG_NAME, DB_NAME
from server.runtime import InvalidTargetError
from server.settings import MAX_SPEED, MIN_SPEED

INT64 = 2 ** 63  # SQLite's integers: a query bound outside them is a 422, not an OverflowError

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


# ------------------------------------------------------------------ experiment reports
# The layout `curiosom experiment` writes (lab/experiment.py; server/ does not import lab/).
EXP_SPEC, EXP_RESULTS, EXP_CELLS, EXP_CELL = "experiment.json", "results.json", "cells", "cell.json"
# The per-iteration curves of a cell (cell.json "curve") and what the charts draw from them.
CURVE_KEYS = ("visited_states", "visited_sa", "mean_p_fail")


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        return None
    except (OSError, ValueError) as exc:
        raise BadConfigError(f"{path}: unreadable ({exc})") from exc


def experiment_spec(d: Path) -> dict[str, Any]:
    """The spec of the experiment output directory ``d`` (its experiment.json, else the first spec
    in results.json); BadConfigError, one line, when ``d`` is not such a directory."""
    d = Path(d)
    if not d.is_dir():
        raise BadConfigError(f"--compare {d}: no such directory")
    spec = _read_json(d / EXP_SPEC)
    if spec is None:
        results = _read_json(d / EXP_RESULTS)
        specs = results.get("specs") if isinstance(results, dict) else None
        spec = specs[0] if isinstance(specs, list) and len(specs) == 1 else None
    if not (isinstance(spec, dict) and isinstance(spec.get("settings"), list)
            and all(isinstance(s, dict) and isinstance(s.get("name"), str) for s in spec["settings"])):
        raise BadConfigError(f"--compare {d}: not a `curiosom experiment` output "
                             f"(no {EXP_SPEC}, and no {EXP_RESULTS} of one experiment)")
    train = [s for s in spec["settings"] if s.get("command", "train") == "train"]
    if not train:
        raise BadConfigError(f"--compare {d}: experiment {spec.get('name')!r} has no training setting, so no curves")
    if not any(_curve_sources(d, s["name"]) for s in train):
        raise BadConfigError(f"--compare {d}: experiment {spec.get('name')!r} has no curves yet "
                             f"(no finished {EXP_CELLS}/<setting>/seed-N/{EXP_CELL}, no \"curves\" in {EXP_RESULTS})")
    return spec


def _curve_sources(d: Path, setting: str) -> int:
    """How many seeds' curves there are for ``setting`` (cells, or the results.json summary)."""
    n = sum(1 for _ in (d / EXP_CELLS / setting).glob(f"seed-*/{EXP_CELL}"))
    if n:
        return n
    results = _read_json(d / EXP_RESULTS) if (d / EXP_RESULTS).exists() else None
    curves = (results or {}).get("curves", {}).get(setting) if isinstance(results, dict) else None
    return int(curves.get("seeds", 0)) if isinstance(curves, dict) else 0


def aggregate_curves(curves: Sequence[dict[str, Any]], n_states: int, n_sa: int,
                     step: int = 1) -> dict[str, Any]:
    """Mean, smallest and largest over seeds at each iteration, over the iterations every seed
    has, for every ``CURVE_KEYS`` and for the unvisited counts the dashboard draws (n - visited).
    ``step`` keeps every step-th iteration (and the last). Columns: ``iteration`` and, per
    key, ``key``, ``key_lo``, ``key_hi``."""
    n = min((len(c["iteration"]) for c in curves), default=0)
    if n == 0:
        return {"seeds": 0, "iteration": []}
    idx = list(range(0, n, max(1, step)))
    if idx[-1] != n - 1:
        idx.append(n - 1)
    out: dict[str, Any] = {"seeds": len(curves), "n_states": n_states, "n_sa": n_sa,
                           "iteration": [int(curves[0]["iteration"][i]) for i in idx]}
    totals = {"visited_states": ("unvisited_states", n_states), "visited_sa": ("unvisited_sa", n_sa)}
    for key in CURVE_KEYS:
        cols = [[float(c[key][i]) for c in curves] for i in idx]
        names = [(key, lambda v: v)]
        if key in totals:
            name, total = totals[key]
            names.append((name, lambda v, t=total: t - v))
        for name, f in names:
            vals = [[f(v) for v in col] for col in cols]
            out[name] = [round(sum(v) / len(v), 6) for v in vals]
            out[name + "_lo"] = [round(min(v), 6) for v in vals]
            out[name + "_hi"] = [round(max(v), 6) for v in vals]
    return out


def _cell_curves(d: Path, spec: dict[str, Any], setting: str) -> dict[str, Any] | None:
    seeds = set(spec.get("seeds", []))
    cells = []
    for p in (d / EXP_CELLS / setting).glob(f"seed-*/{EXP_CELL}"):
        try:
            c = json.loads(p.read_text())
        except (OSError, ValueError):
            continue  # a cell being written
        if c.get("status") == "ok" and isinstance(c.get("curve"), dict) and (not seeds or c.get("seed") in seeds):
            cells.append(c)
    if not cells:
        return None
    cells.sort(key=lambda c: c["seed"])
    out = aggregate_curves([c["curve"] for c in cells], int(cells[0]["n_states"]), int(cells[0]["n_sa"]))
    out["seed_list"] = [c["seed"] for c in cells]
    return out


@functools.lru_cache(maxsize=16)
def _setting_curves(d: Path, setting: str, stamp: tuple[float, ...]) -> dict[str, Any] | None:
    """One setting's aggregated curves: from its cells when there are any, else from the
    ``curves`` results.json keeps (lab/report.py). Cached per directory and file times."""
    spec = experiment_spec(d)
    if not any(s["name"] == setting for s in spec["settings"]):
        return None
    got = _cell_curves(d, spec, setting)
    if got is None:
        results = _read_json(d / EXP_RESULTS)
        got = (results or {}).get("curves", {}).get(setting) if isinstance(results, dict) else None
    return got


def _stamp(d: Path, setting: str) -> tuple[float, ...]:
    paths = [d / EXP_RESULTS, d / EXP_CELLS / setting, *(d / EXP_CELLS / setting).glob(f"seed-*/{EXP_CELL}")]
    return tuple(p.stat().st_mtime if p.exists() else 0.0 for p in paths)


def _experiments(dirs: Sequence[Path]) -> list[dict[str, Any]]:
    out = []
    for i, d in enumerate(dirs):
        try:
            spec = experiment_spec(d)
        except BadConfigError as exc:  # removed or rewritten since the daemon started
            out.append({"id": i, "dir": str(d), "error": str(exc)})
            continue
        settings = [{"name": s["name"], "iterations": s.get("iterations"), "seeds": _curve_sources(d, s["name"])}
                    for s in spec["settings"] if s.get("command", "train") == "train"]
        out.append({"id": i, "dir": str(d), "name": spec.get("name"), "title": spec.get("title"),
                    "section": spec.get("section"), "settings": [s for s in settings if s["seeds"]]})
    return out


def _curve_page(d: Path, setting: str, since: int, limit: int) -> dict[str, Any] | None:
    got = _setting_curves(d, setting, _stamp(d, setting))
    if got is None:
        return None
    its = got["iteration"]
    cols = [k for k in got if isinstance(got[k], list) and len(got[k]) == len(its) and k != "iteration"]
    rows = []
    for i, it in enumerate(its):
        if it > since:
            rows.append({"iteration": it, **{k: got[k][i] for k in cols}})
            if len(rows) == limit:
                break
    return {"seeds": got.get("seeds"), "seed_list": got.get("seed_list"), "n_states": got.get("n_states"),
            "n_sa": got.get("n_sa"), "curves": rows,
            "next": rows[-1]["iteration"] if len(rows) == limit and rows[-1]["iteration"] != its[-1] else None}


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
                 before: int | None = Query(None, ge=1, lt=INT64, description="events with id < before"),
                 limit: int = Query(200, ge=1, le=2000)) -> dict[str, Any]:
    """Newest first, each with the last iteration before it; ``next`` is the ``before`` of the
    following page (None at the end)."""
    out = await asyncio.to_thread(_events, _run_dir(runtime, run) / DB_NAME, before, limit)
    return {"events": out, "next": out[-1]["id"] if len(out) == limit else None}


@router.get("/attempts")
async def attempts(runtime: RuntimeDep, run: str = Query(CURRENT, description="run name from /api/runs"),
                   limit: int = Query(80, ge=1, le=2000)) -> dict[str, Any]:
    """The run's last ``limit`` iterations as attempts, newest first: ``prev_state`` -> ``goal``
    ended in ``state`` (``success`` None for a move that was no attempt, such as the first)."""
    rows = await asyncio.to_thread(
        _query, _run_dir(runtime, run) / DB_NAME,
        "SELECT iteration, s_i, s_g, s_f, success, mode FROM iterations ORDER BY iteration DESC LIMIT ?", (limit,))
    return {"run": run, "attempts": [
        {"iteration": r["iteration"], "prev_state": r["s_i"], "goal": r["s_g"], "state": r["s_f"],
         "success": None if r["success"] is None else bool(r["success"]), "mode": r["mode"]} for r in rows]}


@router.get("/runs")
async def runs(runtime: RuntimeDep) -> dict[str, Any]:
    return {"runs": await asyncio.to_thread(_runs, runtime)}


@router.get("/runs/{name}/metrics")
async def run_metrics(runtime: RuntimeDep, name: str, since: int = Query(-1, ge=-INT64, lt=INT64, description="iterations > since"),
                      limit: int = Query(10_000, ge=1, le=100_000)) -> dict[str, Any]:
    db = _run_dir(runtime, name) / DB_NAME
    rows = await asyncio.to_thread(
        _query, db, "SELECT metrics FROM iterations WHERE iteration > ? ORDER BY iteration LIMIT ?", (since, limit))
    return {"run": name, "metrics": [json.loads(r["metrics"]) for r in rows]}


@router.get("/experiments")
async def experiments(settings: SettingsDep) -> dict[str, Any]:
    """The experiment output directories to compare with (``--compare``), each with the
    training settings that have curves and how many seeds each has."""
    return {"experiments": await asyncio.to_thread(_experiments, settings.compare)}


@router.get("/experiments/{exp_id}/curves")
async def experiment_curves(settings: SettingsDep, exp_id: int, setting: str,
                            since: int = Query(-1, ge=-INT64, lt=INT64, description="iterations > since"),
                            limit: int = Query(10_000, ge=1, le=100_000)) -> dict[str, Any]:
    """One setting's curves per iteration over its seeds: for visited/unvisited states and
    state-actions and the mean failure probability, the mean (``key``) and the smallest and
    largest seed (``key_lo``, ``key_hi``). ``next`` is the ``since`` of the following page."""
    if not 0 <= exp_id < len(settings.compare):
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"no experiment {exp_id}; see /api/experiments")
    d = Path(settings.compare[exp_id])
    try:
        page = await asyncio.to_thread(_curve_page, d, setting, since, limit)
    except BadConfigError as exc:
        raise HTTPException(status.HTTP_404_NOT_FOUND, str(exc)) from exc
    if page is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"experiment {exp_id} has no curves for setting {setting!r}")
    return {"experiment": exp_id, "setting": setting, **page}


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
    """The target, the probability that the go-to policy reaches it from the current state
    within the step limit, and its plan from there (``route``, [state, goal, P_SA] per attempt
    if each succeeds), as ``POST /api/goto`` would start it; with G6 (the extended learner),
    ``hops``, the recorded hops it follows first (None when it has none); nothing is started. Computed on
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
    q, reach = agent.goto_plan(target, steps)  # what POST /api/goto would start, G2 included
    here = runtime.state
    p = float(reach[here]) if here is not None else 0.0
    visited = bool(agent.visits[target] > 0)
    route = [] if here is None else [list(r) for r in agent.planner.greedy_route(target, q, here, steps)]
    # G6: the recorded hops the go-to would follow first (None: no G6, or no recorded route)
    hops = None if here is None else agent.recorded_route(here, target)
    return {"target": target, "posture": posture, "from": here, "p_reach": p, "max_steps": steps,
            "visited": visited, "reachable": bool(visited and p >= agent.config.goto_min_p), "route": route,
            "hops": hops}


@router.get("/skills")
async def skills(runtime: RuntimeDep) -> dict[str, Any]:
    """What the brain believes of the thesis's go-to tests (section 5.3.3) now: per test its route
    of named postures, each leg's probability that go-to reaches it within the step limit, and
    their product ``p``. From the live brain's P_SA (a few value iterations, on the loop, as
    the preview is); nothing is started. ``curiosom evaluate`` tests the same on the body."""
    return runtime.believed_skills()


class SpeedBody(Strict):
    speed: float | Literal["fast"] = Field(description="simulated seconds per real second, or fast")


@router.post("/speed", dependencies=[Authorized])
async def set_speed(runtime: RuntimeDep, body: SpeedBody) -> dict[str, Any]:
    """Pace the simulator at ``speed`` x real time from now on (``fast``: unpaced), as ``--speed``."""
    robot = runtime.robot
    if not callable(getattr(robot, "set_speed", None)):
        raise HTTPException(status.HTTP_409_CONFLICT, "only the simulator's speed can be set; a real robot moves in real time")
    speed = body.speed
    if speed != "fast" and not MIN_SPEED <= float(speed) <= MAX_SPEED:
        raise HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT,
                            f"speed must be in [{MIN_SPEED:g}, {MAX_SPEED:g}] or 'fast', not {speed}")
    try:
        robot.set_speed(None if speed == "fast" else float(speed))
    except BadConfigError as exc:
        raise HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT, str(exc)) from exc
    runtime.store.event("speed", str(speed))
    return {"ok": True, "speed": speed, "health": robot.health()}
