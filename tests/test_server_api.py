"""REST API against the fast MuJoCo simulation, through the real app, runtime, brain and store."""
from __future__ import annotations

import sqlite3
import time
from collections.abc import Callable
from typing import Any

import pytest

from server.persistence import read_checkpoint
from tests.fakes import auth, daemon

TOKEN = "t" * 32
H = auth(TOKEN)


def wait_for(pred: Callable[[], Any], timeout: float = 10.0, what: str = "condition") -> Any:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        v = pred()
        if v:
            return v
        time.sleep(0.005)
    raise AssertionError(f"timed out waiting for {what}")


@pytest.fixture(scope="module")
def sim(tmp_path_factory: pytest.TempPathFactory):
    """One simulated daemon for the module, started paused so tests control progress."""
    with daemon(tmp_path_factory.mktemp("api"), paused=True) as (client, runtime):
        yield client, runtime


def status(client) -> dict[str, Any]:
    r = client.get("/api/status")
    assert r.status_code == 200
    return r.json()


def test_openapi_lists_every_endpoint(sim) -> None:
    client, _ = sim
    paths = client.get("/openapi.json").json()["paths"]
    expected = {"/api/health": "get", "/api/status": "get", "/api/pause": "post",
                "/api/resume": "post", "/api/stop": "post", "/api/checkpoint": "post",
                "/api/goto": "post", "/api/maps": "get", "/api/metrics": "get", "/api/config": "get"}
    for path, method in expected.items():
        assert method in paths.get(path, {}), f"{method.upper()} {path} missing from OpenAPI"
    # the go-to body is documented with its fields, and mutating routes declare the bearer scheme
    goto = paths["/api/goto"]["post"]
    assert "requestBody" in goto and goto.get("security")


def test_learning_progresses_and_is_logged(sim) -> None:
    client, runtime = sim
    assert status(client)["mode"] == "paused"
    start = status(client)["iteration"]
    assert client.post("/api/resume", headers=H).json()["mode"] == "learning"
    st = wait_for(lambda: (s := status(client))["iteration"] >= start + 5 and s, what="5 iterations")
    client.post("/api/pause", headers=H)
    wait_for(lambda: status(client)["phase"] == "idle", what="the iteration in flight to commit")
    assert st["state"] is not None and len(st["g"]) == 2 and st["robot"]["kind"] == "sim"
    rows = client.get("/api/metrics", params={"since": start}).json()["metrics"]
    its = [m["iteration"] for m in rows]
    assert its == sorted(its) and its[0] == start + 1 and len(its) >= 5
    assert client.get("/api/metrics", params={"since": its[-2]}).json()["metrics"][0]["iteration"] == its[-1]
    maps = client.get("/api/maps").json()
    n = maps["geometry"]["n"]
    assert len(maps["mass"]) == len(maps["v_s"]) == len(maps["p_fail"]) == n == 25
    assert sum(maps["mass"]) > 0  # the hyperSOM has learned masses
    # the SQLite log holds one row per iteration with the attempt's parts
    db = sqlite3.connect(runtime.store.db_path)
    row = db.execute("SELECT s_i, s_g, s_f, x_try, x_reached, g, mode FROM iterations "
                     "WHERE iteration=?", (its[-1],)).fetchone()
    assert row[2] is not None and row[3] is not None and row[6] == "learn"


def test_pause_stops_iterations(sim) -> None:
    client, _ = sim
    client.post("/api/resume", headers=H)
    wait_for(lambda: status(client)["phase"] in ("move", "rest", "observe", "commit"), what="running")
    assert client.post("/api/pause", headers=H).json()["mode"] == "paused"
    wait_for(lambda: status(client)["phase"] == "idle", what="loop idle")
    it = status(client)["iteration"]
    time.sleep(0.3)
    assert status(client)["iteration"] == it


@pytest.mark.parametrize("path", ["/api/pause", "/api/resume", "/api/stop", "/api/checkpoint", "/api/goto"])
@pytest.mark.parametrize("headers", [{}, {"Authorization": "Bearer wrong-token-wrong-token"},
                                     {"Authorization": f"Basic {TOKEN}"}])
def test_mutating_endpoints_need_the_token(sim, path: str, headers: dict[str, str]) -> None:
    client, runtime = sim
    before = status(client)["mode"]
    r = client.post(path, headers=headers, json={"state": 1} if path.endswith("goto") else None)
    assert r.status_code == 401
    assert r.headers.get("www-authenticate") == "Bearer"
    assert status(client)["mode"] == before and runtime.agent.goto_state is None


@pytest.mark.parametrize("path", ["/api/pause", "/api/resume", "/api/stop", "/api/checkpoint", "/api/goto"])
@pytest.mark.parametrize("origin", ["http://evil.example", "null", "http://127.0.0.1:9999"])
def test_a_foreign_origin_is_refused_even_with_the_token(sim, path: str, origin: str) -> None:
    client, runtime = sim
    before = status(client)["mode"]
    r = client.post(path, headers={**H, "Origin": origin}, json={"state": 1} if path.endswith("goto") else None)
    assert r.status_code == 403 and "origin" in r.json()["detail"]
    assert status(client)["mode"] == before and runtime.agent.goto_state is None
    # the page the daemon served (Origin = the Host it was sent to) may
    if path == "/api/checkpoint":
        same = client.post(path, headers={**H, "Host": "127.0.0.1:8000", "Origin": "http://127.0.0.1:8000"})
        assert same.status_code == 200


@pytest.mark.parametrize("body", [
    {"state": 25}, {"state": -1}, {"state": "3"}, {"state": 2.0}, {"state": True},
    {"k": [6, 1]}, {"k": [0, 2]}, {"k": [1]}, {"k": [1, 2, 3, 4]}, {"posture": "upside-down"},
    {"state": 1, "posture": "back"}, {}, {"target": 3}, {"state": 3, "speed": 1},
    {"cancel": False}, {"state": 3, "max_steps": 0},
])
def test_bad_goto_is_422_and_changes_nothing(sim, body: dict[str, Any]) -> None:
    client, runtime = sim
    before = status(client)
    r = client.post("/api/goto", headers=H, json=body)
    assert r.status_code == 422, r.text
    assert r.json()["detail"]  # a message says what is wrong
    after = status(client)
    assert (after["mode"], after["goto"], after["iteration"]) == (before["mode"], before["goto"], before["iteration"])
    assert runtime.agent.goto_state is None


def test_goto_named_posture_runs_frozen_and_pauses_at_the_end(sim) -> None:
    client, runtime = sim
    client.post("/api/pause", headers=H)
    som_before = runtime.agent.som.x.copy()
    r = client.post("/api/goto", headers=H, json={"posture": "belly", "max_steps": 4})
    assert r.status_code == 200, r.text
    target = r.json()["goto"]["target"]
    # belly is tilt (0, +1): the state whose cell holds that point
    g = runtime.geometry["states"][target]["g"]
    assert g[1] > 0.5 and abs(g[0]) < 0.3
    assert r.json()["mode"] == "goto"  # (the fast sim may be done before the next request)
    st = wait_for(lambda: (s := status(client))["mode"] == "paused" and s, what="go-to to end")
    assert st["goto"]["target"] == target and st["goto"]["done"]
    assert (st["goto"]["reached"] and st["state"] == target) or st["goto"]["steps"] == 4
    db = sqlite3.connect(runtime.store.db_path)
    # status runs ahead of the log by the commit in flight
    wait_for(lambda: db.execute("SELECT MAX(iteration) FROM iterations").fetchone()[0] == st["iteration"])
    modes = [m for (m,) in db.execute("SELECT mode FROM iterations ORDER BY iteration DESC LIMIT ?",
                                      (st["goto"]["steps"],))]
    # every go-to step is logged as such (none when the attempt planned before got there)
    assert modes == ["goto"] * st["goto"]["steps"]
    # section 3.2.5: the hyperSOM is frozen while going to a state; steps of learn mode may
    # only come from the one attempt planned before the go-to started
    assert (runtime.agent.som.x != som_before).sum() <= runtime.agent.config.dim_x


def test_goto_by_k_and_cancel(sim) -> None:
    client, runtime = sim
    r = client.post("/api/goto", headers=H, json={"k": [3, 3], "max_steps": 500})
    assert r.status_code == 200
    assert r.json()["goto"]["target"] == runtime.agent.space.index_of_k([3, 3])
    r = client.post("/api/goto", headers=H, json={"cancel": True})
    assert r.status_code == 200 and r.json()["mode"] == "paused"
    assert runtime.agent.goto_state is None
    assert client.post("/api/goto", headers=H, json={"cancel": True}).status_code == 409


def test_checkpoint_endpoint_writes_the_current_brain(sim) -> None:
    client, runtime = sim
    r = client.post("/api/checkpoint", headers=H)
    assert r.status_code == 200
    out = r.json()
    header, arrays = read_checkpoint(runtime.store.checkpoint_path)
    assert header["iteration"] == out["iteration"] == status(client)["iteration"]
    assert header["agent"]["iteration"] == out["iteration"] and out["bytes"] > 1000
    assert "som.x" in arrays


def test_config_and_health(sim) -> None:
    client, runtime = sim
    cfg = client.get("/api/config").json()
    assert "viser_url" in cfg and cfg["t_move"] == 1.0 and cfg["t_rest"] == 1.0
    assert cfg["agent"]["grid"] == "5x5" and cfg["agent"]["dim_x"] == runtime.robot.info.dim_x
    assert TOKEN not in client.get("/api/config").text  # the secret is never served
    assert cfg["settings"]["token_configured"] is True
    h = client.get("/api/health").json()
    assert h["watchdog"] and h["storage"]["ok"] and h["ok"] == (h["mode"] in ("learning", "goto"))


def test_stop_is_torque_off_until_resume(sim) -> None:
    client, runtime = sim
    it0 = status(client)["iteration"]
    client.post("/api/resume", headers=H)
    # (mid-move aborts: test_server_faults' hung move and the paced SIGTERM process test)
    wait_for(lambda: status(client)["iteration"] > it0, what="learning")
    r = client.post("/api/stop", headers=H)
    assert r.status_code == 200 and r.json()["mode"] == "stopped"
    st = status(client)
    assert st["robot"]["health"]["torque"] is False and st["phase"] == "idle"
    it = st["iteration"]
    assert client.post("/api/pause", headers=H).status_code == 409  # stays stopped
    assert client.post("/api/goto", headers=H, json={"state": 3}).status_code == 409
    time.sleep(0.3)
    assert status(client)["iteration"] == it and status(client)["robot"]["health"]["torque"] is False
    assert client.post("/api/resume", headers=H).json()["mode"] == "learning"
    wait_for(lambda: status(client)["iteration"] > it + 1, what="learning after resume")
    assert status(client)["robot"]["health"]["torque"] is True
    client.post("/api/pause", headers=H)


def test_pretrained_brain_starts_where_it_was(tmp_path) -> None:
    """--brain FILE (thesis Experiment 3): the new run continues that brain's iterations."""
    with daemon(tmp_path / "a", paused=True) as (client, runtime):
        client.post("/api/resume", headers=H)
        wait_for(lambda: status(client)["iteration"] >= 4, what="iterations")
        client.post("/api/pause", headers=H)
        wait_for(lambda: status(client)["phase"] == "idle", what="idle")
        trained = runtime.agent.som.x.copy()
        n = status(client)["iteration"]
    with daemon(tmp_path / "b", paused=True, brain=tmp_path / "a" / "brain.npz") as (client, runtime):
        assert status(client)["iteration"] == n
        assert (runtime.agent.som.x == trained).all()
        client.post("/api/resume", headers=H)
        wait_for(lambda: status(client)["iteration"] > n, what="learning on")
        client.post("/api/pause", headers=H)
    with daemon(tmp_path / "b", paused=True) as (client, runtime):  # and resumes as itself
        assert status(client)["iteration"] > n


def test_dashboard_is_served_at_root_and_api_routes_win(tmp_path) -> None:
    with daemon(tmp_path, paused=True, web=True) as (client, _):
        r = client.get("/")
        assert r.status_code == 200 and "text/html" in r.headers["content-type"]
        assert client.get("/app.js").status_code == 200
        assert client.get("/api/health").json()["reason"] == "paused"  # the API, not a file
        assert client.get("/no-such-file").status_code == 404
