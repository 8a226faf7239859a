"""server/api_history.py through the real app, runtime, brain and SQLite store (fast simulation).

The dashboard's event log, run history, exports, go-to preview and speed control.
"""
from __future__ import annotations

import csv
import io
import json
import time
from pathlib import Path

import pytest

from tests.fakes import auth, daemon

TOKEN = "h" * 32
H = auth(TOKEN)


def wait_for(pred, timeout: float = 20.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if v := pred():
            return v
        time.sleep(0.01)
    raise AssertionError("timed out")


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory):
    """A first run of a few iterations, archived by a --fresh second run that is then used."""
    tmp: Path = tmp_path_factory.mktemp("history")
    with daemon(tmp, fast=True, token=TOKEN, iterations=6) as (client, runtime):
        wait_for(lambda: runtime.iteration >= 6)
    with daemon(tmp, fast=True, token=TOKEN, fresh=True, paused=True) as (client, runtime):
        client.post("/api/resume", headers=H)
        wait_for(lambda: runtime.iteration >= 4)
        client.post("/api/pause", headers=H)
        wait_for(lambda: client.get("/api/status").json()["phase"] == "idle")
        yield client, runtime


def test_runs_list_the_current_and_the_archived_run(runs) -> None:
    client, runtime = runs
    listed = client.get("/api/runs").json()["runs"]
    assert [r["name"] for r in listed][0] == "current" and len(listed) == 2
    cur, old = listed
    assert cur["iterations"] == runtime.iteration and cur["first"] == 1 and cur["grid"] == "5x5"
    assert old["iterations"] >= 6 and old["first"] == 1 and old["started"] < cur["started"]
    rows = client.get(f"/api/runs/{old['name']}/metrics", params={"since": 2, "limit": 3}).json()["metrics"]
    assert [m["iteration"] for m in rows] == [3, 4, 5]
    # Names are checked: no path outside the archive, no unknown run.
    for bad in ("%2e%2e", "20990101-000000", "archive", "..%2Fcurrent"):
        assert client.get(f"/api/runs/{bad}/metrics").status_code == 404


def test_events_are_paged_newest_first(runs) -> None:
    client, runtime = runs
    assert client.post("/api/stop", headers=H).status_code == 200
    assert client.post("/api/resume", headers=H).status_code == 200
    client.post("/api/pause", headers=H)
    ev = client.get("/api/events").json()
    kinds = [e["kind"] for e in ev["events"]]
    # where each happened on the iteration axis: the stop came after 4 iterations
    assert 4 <= ev["events"][1]["iteration"] <= ev["events"][0]["iteration"] <= runtime.iteration
    assert kinds[:2] == ["resume", "stop"] and all({"id", "time", "kind", "detail"} <= set(e) for e in ev["events"])
    ids = [e["id"] for e in ev["events"]]
    assert ids == sorted(ids, reverse=True) and ev["next"] is None
    page = client.get("/api/events", params={"limit": 1}).json()
    assert len(page["events"]) == 1 and page["next"] == ids[0]
    rest = client.get("/api/events", params={"before": page["next"], "limit": 100}).json()["events"]
    assert [e["id"] for e in rest] == ids[1:]
    assert client.get("/api/events", params={"limit": 0}).status_code == 422


def test_attempts_are_the_logs_last_iterations_newest_first(runs) -> None:
    client, runtime = runs
    got = client.get("/api/attempts", params={"limit": 3}).json()
    assert got["run"] == "current" and len(got["attempts"]) == 3
    its = [a["iteration"] for a in got["attempts"]]
    assert its == sorted(its, reverse=True) and its[0] == runtime.iteration
    rows = {int(r["iteration"]): r for r in csv.DictReader(io.StringIO(client.get("/api/export/metrics").text))}
    for a in got["attempts"]:
        r = rows[a["iteration"]]
        logged = [None if r[k] == "" else int(r[k]) for k in ("s_i", "s_g", "s_f")]
        assert [a["prev_state"], a["goal"], a["state"]] == logged and a["mode"] == r["mode"]
        # a move after a resume or the first one is no attempt (the E-stop above makes one here)
        assert a["success"] == (None if a["goal"] is None else a["state"] == a["goal"])
    first = client.get("/api/attempts", params={"limit": 2000}).json()["attempts"][-1]
    assert first["iteration"] == 1 and first["success"] is None and first["prev_state"] is None
    old = client.get("/api/runs").json()["runs"][1]["name"]
    assert client.get("/api/attempts", params={"run": old}).json()["attempts"][0]["iteration"] >= 6
    assert client.get("/api/attempts", params={"limit": 0}).status_code == 422
    assert client.get("/api/attempts", params={"run": "nope"}).status_code == 404


def test_export_has_every_iteration_as_csv_and_jsonl(runs, monkeypatch) -> None:
    import server.api_history as h

    monkeypatch.setattr(h, "EXPORT_PAGE", 2)  # so the download is read in several pages
    client, runtime = runs
    r = client.get("/api/export/metrics", params={"format": "csv"})
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/csv")
    assert "attachment" in r.headers["content-disposition"]
    rows = list(csv.DictReader(io.StringIO(r.text)))
    assert [int(x["iteration"]) for x in rows] == list(range(1, runtime.iteration + 1))
    assert {"s_f", "mode", "reward_s", "unvisited_states", "mean_p_fail"} <= set(rows[0])
    lines = client.get("/api/export/metrics", params={"format": "jsonl"}).text.splitlines()
    assert [json.loads(x)["iteration"] for x in lines] == list(range(1, runtime.iteration + 1))
    old = client.get("/api/runs").json()["runs"][1]["name"]
    assert len(client.get("/api/export/metrics", params={"run": old}).text.splitlines()) == 1 + 6
    assert client.get("/api/export/metrics", params={"format": "xml"}).status_code == 422


def test_goto_preview_starts_nothing(runs) -> None:
    client, runtime = runs
    before = client.get("/api/status").json()
    pv = client.get("/api/goto/preview", params={"posture": "back"}).json()
    assert 0 <= pv["target"] < 25 and 0.0 <= pv["p_reach"] <= 1.0 and pv["max_steps"] >= 1
    here = client.get("/api/goto/preview", params={"state": runtime.state}).json()
    assert here["target"] == runtime.state and here["visited"] is True and here["route"] == []
    # the plan is the planner's greedy route from where the body is, chained state to state
    far = client.get("/api/goto/preview", params={"state": (runtime.state + 12) % 25}).json()
    q, _ = runtime.agent.goto_plan(far["target"], far["max_steps"])
    want = runtime.agent.planner.greedy_route(far["target"], q, runtime.state, far["max_steps"])
    assert far["route"] == [list(r) for r in want]
    for (a, b, _), (c, _, _) in zip(far["route"], far["route"][1:]):
        assert b == c
    after = client.get("/api/status").json()
    assert after["mode"] == before["mode"] == "paused" and after["goto"] == before["goto"]
    assert client.get("/api/goto/preview", params={"state": 99}).status_code == 422
    assert client.get("/api/goto/preview").status_code == 422
    assert client.get("/api/goto/preview", params={"posture": "upside-down"}).status_code == 422


def test_goto_preview_and_skills_show_g6s_recorded_routes(tmp_path) -> None:
    """The extended learner's go-to follows recorded hops first (G6): the preview names the route
    it starts on and the skills say per leg whether one is recorded; both as the brain finds them."""
    import numpy as np

    from brain import Agent, AgentConfig
    from brain.learner import PRESETS

    with daemon(tmp_path, fast=True, token=TOKEN, agent=dict(PRESETS["extended"])) as (client, runtime):
        wait_for(lambda: runtime.iteration >= 3)
        client.post("/api/pause", headers=H)
        wait_for(lambda: client.get("/api/status").json()["phase"] == "idle")
        agent = runtime.agent
        assert agent.config.goto_landings
        here = runtime.state
        far, mid = (here + 12) % 25, (here + 6) % 25
        agent.landings.count.clear(), agent.landings.x.clear()
        agent.landings._out = None
        assert client.get("/api/goto/preview", params={"state": far}).json()["hops"] is None
        agent.landings.record(here, mid, np.zeros(agent.config.dim_x))
        agent.landings.record(mid, far, np.zeros(agent.config.dim_x))
        pv = client.get("/api/goto/preview", params={"state": far}).json()
        assert pv["hops"] == [mid, far] == agent.recorded_route(here, far)
        assert client.get("/api/goto/preview", params={"state": here}).json()["hops"] == []
        st = runtime.resolve_target
        names = ("back", "right", "left", "belly", "sitting")
        for a in names:  # every leg of every test recorded, one hop each
            for b in names:
                if st(posture=a) != st(posture=b):
                    agent.landings.record(st(posture=a), st(posture=b), np.zeros(agent.config.dim_x))
        runtime._skills = None  # the skills' answer is cached per brain iteration
        sk = client.get("/api/skills").json()
        for t in sk["tests"]:
            want = [agent.recorded_route(sk["states"][a], sk["states"][b]) for a, b in zip(t["route"], t["route"][1:])]
            assert t["hops"] == want and t["recorded"] is True and all(len(h) == 1 for h in want)
    assert Agent(AgentConfig(grid="5x5")).recorded_route(0, 5) is None  # no G6: nothing to say
    with daemon(tmp_path / "thesis", fast=True, token=TOKEN, paused=True, agent=dict(PRESETS["thesis"])) as (client, _):
        assert all("hops" not in t for t in client.get("/api/skills").json()["tests"])


def _reach(planner, start: int, target: int, steps: int) -> float:
    """An oracle for one leg: the thesis's go-to values, then the greedy policy's reach."""
    _, q = planner.goto_values(target)
    return float(planner.reach_probability(target, q, horizon=steps)[start])


def test_skills_are_the_brains_belief_of_the_thesis_tests_and_change_nothing(runs) -> None:
    import numpy as np

    from brain import Agent
    from tests.learner_golden import run

    client, runtime = runs
    agent = runtime.agent
    trained = Agent(agent.config)
    run(trained, steps=400, goto_at=-1)  # a brain that knows some ways around
    _, arrays = trained.to_state()
    agent.planner.load_arrays(arrays)
    agent.visits[:] = trained.visits
    before = {k: v.copy() for k, v in agent.planner.arrays().items()}
    status = client.get("/api/status").json()
    sk = client.get("/api/skills").json()
    names = [t["name"] for t in sk["tests"]]
    assert names == ["back->right", "right->back", "back->left", "left->back", "back->belly", "belly->back",
                     "roll cw", "roll ccw", "back->sitting"]
    st, steps = sk["states"], sk["max_steps"]
    assert steps == agent.config.goto_max_steps and set(st) == {"back", "right", "left", "belly", "sitting"}
    assert st["back"] == runtime.resolve_target(posture="back") and len(set(st.values())) == 5
    by = {t["name"]: t for t in sk["tests"]}
    for t in sk["tests"]:
        route = t["route"]
        want = [_reach(agent.planner, st[a], st[b], steps) for a, b in zip(route, route[1:])]
        assert t["legs"] == pytest.approx(want, abs=1e-12) and t["p"] == pytest.approx(float(np.prod(want)))
        assert t["visited"] == all(agent.visits[st[n]] > 0 for n in route)
    assert by["roll cw"]["route"] == ["back", "right", "belly", "left", "back"] and len(by["roll ccw"]["legs"]) == 4
    assert max(t["p"] for t in sk["tests"]) > 0.1  # the trained brain believes in some of them
    after = client.get("/api/status").json()
    assert after["mode"] == status["mode"] == "paused" and after["goto"] == status["goto"]
    assert all(np.array_equal(before[k], v) for k, v in agent.planner.arrays().items())


def test_skills_are_computed_once_per_brain_iteration(runs, monkeypatch) -> None:
    client, runtime = runs
    agent = runtime.agent
    plans = []
    real = agent.goto_plan
    monkeypatch.setattr(agent, "goto_plan", lambda *a, **k: plans.append(a) or real(*a, **k))
    monkeypatch.setattr(agent, "iteration", agent.iteration + 1)  # as a step would: the cached answer is stale
    first = client.get("/api/skills").json()
    assert len(plans) == 5  # one plan per named target
    for _ in range(20):  # polling, or a page hammering the route, costs nothing more
        assert client.get("/api/skills").json() == first
    assert len(plans) == 5
    monkeypatch.setattr(agent, "iteration", agent.iteration + 1)
    client.get("/api/skills")
    assert len(plans) == 10


def test_speed_needs_the_token_and_paces_the_simulator(runs) -> None:
    client, runtime = runs
    assert client.post("/api/speed", json={"speed": 4}).status_code == 401
    assert client.post("/api/speed", json={"speed": 0}, headers=H).status_code == 422
    assert client.post("/api/speed", json={"speed": "slow"}, headers=H).status_code == 422
    assert runtime.robot.paced is False  # unchanged by the refused ones
    r = client.post("/api/speed", json={"speed": 4}, headers=H).json()
    assert r["health"]["paced"] is True and r["health"]["t_scale"] == 4.0
    assert client.post("/api/speed", json={"speed": "fast"}, headers=H).json()["health"]["paced"] is False
    assert "speed" in [e["kind"] for e in client.get("/api/events").json()["events"]]
