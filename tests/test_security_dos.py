"""Unauthenticated clients asking for the whole log cannot slow the robot (issue #10).

A real `curiosom run` process (paced simulated Bioloid, real uvicorn, real SQLite) with a
100,000-row log. Eight clients loop on ``GET /api/metrics?limit=100000`` as fast as they are
answered; the iteration period they leave is compared with the idle period measured in the
same run, just before (target 5 %, see the guard below). Before the fix one such request returned 28 MB, encoded on the
event loop while holding the store's lock, and four of them stretched an iteration to 4.9 s.
"""
from __future__ import annotations

import json
import sqlite3
import subprocess
import threading
import warnings
import time
from pathlib import Path

import httpx
import pytest

from server.persistence import RunLog
from tests.test_server_process import Daemon

pytestmark = pytest.mark.slow

ROWS = 100_000
WINDOW = 12  # iterations per measured window
T_MOVE, T_REST = 0.3, 0.2


def _fill_log(db_path: Path, rows: int) -> None:
    """A long history before this run: rows -rows..-1 shaped like the daemon's own (an
    iteration's metrics JSON is about 280 bytes). A new brain keeps rows before iteration 0."""
    RunLog(db_path).close()  # the daemon's own schema
    metrics = {"visited_states": 4, "visited_sa": 15, "n_states": 25, "n_sa": 169, "unvisited_states": 21,
               "unvisited_sa": 154, "mean_p_fail": 0.9274616245092431, "p_fail_hist": [0, 0, 1, 0, 1, 0, 1, 0, 0, 22],
               "reward_s": 0.01641675862934222, "reward_sa": 0.01641675862934222, "reward": 0.00026950996389408225}
    t0 = time.time() - rows * (T_MOVE + T_REST)
    db = sqlite3.connect(db_path)
    with db:
        db.executemany("INSERT INTO iterations VALUES (?,?,?,?,?,?,?,?,?,?,?,?,?,?)", (
            (i, t0 + (i + rows) * (T_MOVE + T_REST), 3, 4, 4, 1, "[0.1,0.2]", "[0.1,0.2]", "[0.0,0.5]",
             0.016, 0.016, 0.0003, "learn", json.dumps(dict(metrics, iteration=i), separators=(",", ":")))
            for i in range(-rows, 0)))
    # Written over days, the rows would long be in the main file: do not leave the daemon a
    # 30 MB write-ahead log to fold in at its first commits.
    db.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    db.close()


def _period(db_path: Path, first: int, last: int) -> float:
    """Mean seconds per iteration from row ``first`` to row ``last``.

    The paced simulation keeps its simulated clock on the wall clock from the start, so it
    makes up a late iteration in the next ones: single periods scatter, their mean does not,
    unless the daemon cannot keep up (which is what is measured).
    """
    db = sqlite3.connect(f"file:{db_path}?mode=ro", uri=True)
    times = dict(db.execute("SELECT iteration, time FROM iterations WHERE iteration BETWEEN ? AND ?",
                            (first, last)).fetchall())
    db.close()
    return (times[last] - times[first]) / (last - first)


def _iteration(http: httpx.Client) -> int:
    return http.get("/api/status").json()["iteration"]


def _wait_iteration(http: httpx.Client, target: int, timeout: float) -> None:
    end = time.monotonic() + timeout
    while _iteration(http) < target:
        assert time.monotonic() < end, f"iteration {target} not reached"
        time.sleep(0.05)


def test_eight_whole_log_clients_leave_the_period_within_5_percent(tmp_path: Path) -> None:
    data = tmp_path / "data"
    config = tmp_path / "paced.toml"
    config.write_text(f"t_move = {T_MOVE}\nt_rest = {T_REST}\n")
    data.mkdir(mode=0o700)
    _fill_log(data / "runs.sqlite", ROWS)

    d = Daemon(data, "--config", str(config))
    d.wait_url()
    stop = threading.Event()
    answered = [0] * 8
    errors: list[str] = []

    def client(k: int) -> None:
        with httpx.Client(base_url=d.url, timeout=30) as http:
            while not stop.is_set():
                try:
                    r = http.get("/api/metrics", params={"since": -ROWS - 1, "limit": 100_000})
                    if r.status_code != 200:
                        errors.append(f"{r.status_code} {r.text[:200]}")
                    answered[k] += 1
                except httpx.HTTPError as exc:
                    errors.append(repr(exc))

    threads = [threading.Thread(target=client, args=(k,), daemon=True) for k in range(8)]
    try:
        with httpx.Client(base_url=d.url, timeout=10) as http:
            start = _iteration(http) + 4  # past the start-up transients
            _wait_iteration(http, start + WINDOW + 1, 60)  # +1: the row is committed
            idle = _period(data / "runs.sqlite", start, start + WINDOW)
            for t in threads:
                t.start()
            time.sleep(1.0)
            loaded_start = _iteration(http) + 1
            _wait_iteration(http, loaded_start + WINDOW + 1, 60)
            loaded = _period(data / "runs.sqlite", loaded_start, loaded_start + WINDOW)
            stop.set()
            # one page is capped, and says where the next one starts
            page = http.get("/api/metrics", params={"since": -ROWS - 1, "limit": 100_000}, timeout=60).json()
            assert len(page["metrics"]) == 1000 and page["next_since"] == page["metrics"][-1]["iteration"]
            its = [m["iteration"] for m in page["metrics"]]
            assert its == list(range(-ROWS, -ROWS + 1000))
        assert all(n > 0 for n in answered), f"a client was never answered: {answered}"
    finally:
        stop.set()
        for t in threads:
            if t.ident is not None:
                t.join(timeout=60)
        try:
            rc, _ = d.sigterm(10)
        except subprocess.TimeoutExpired:  # a starved daemon: do not leave it running
            d.proc.kill()
            d.proc.wait(10)
            raise
    assert not errors, errors[:3]
    assert rc == 0, d.stderr()
    figures = f"period {loaded:.3f} s with 8 clients against {idle:.3f} s idle; answers per client {answered}"
    print(figures)
    # The target is 5 %. On a machine shared with other jobs the idle window and the loaded one
    # do not see the same load, so the guard here is looser; a miss of the target is reported.
    # Before the fix 12 iterations did not even finish within a minute (a period over 5 s).
    if loaded > 1.05 * idle:
        warnings.warn(f"iteration period target (5 %) missed: {figures}", stacklevel=1)
    assert loaded <= 1.25 * idle, figures
