"""Hostile input to the REST API (issue #10): never a 5xx, never a foreign Host.

Hand-picked bodies that used to give 500 (non-finite numbers, a lone surrogate, an integer
past SQLite's range), the OpenAPI schema's status codes and go-to's "exactly one of", the Host
check on every route (DNS rebinding), and schemathesis over the whole schema against a real
uvicorn serving the real app over the simulated Bioloid.
"""
from __future__ import annotations

import json
from typing import Any

import httpx
import pytest
from starlette.websockets import WebSocketDisconnect

from tests.fakes import auth, daemon
from tests.test_server_api import status

TOKEN = "t" * 32
H = auth(TOKEN)


@pytest.fixture(scope="module")
def sim(tmp_path_factory: pytest.TempPathFactory):
    with daemon(tmp_path_factory.mktemp("security-api"), paused=True) as (client, runtime):
        yield client, runtime


@pytest.mark.parametrize("raw", [
    b'{"state": NaN}', b'{"state": Infinity}', b'{"state": -Infinity}', b'{"state": 1e400}',
    b'{"state": "\\ud800"}', b'{"posture": "\\udfff"}', b'{"\\ud800": 1}', b'{"k": [NaN, 1]}',
    b'{"state": 1, "max_steps": 1e400}',
])
def test_non_finite_and_surrogate_bodies_are_422_with_json(sim, raw: bytes) -> None:
    client, runtime = sim
    before = status(client)
    r = client.post("/api/goto", content=raw, headers={**H, "content-type": "application/json"})
    assert r.status_code == 422, r.text
    detail = json.loads(r.content)["detail"]  # strict JSON: no NaN, valid UTF-8
    assert detail and all(isinstance(d["msg"], str) for d in detail)
    after = status(client)
    assert after["mode"] == before["mode"] and after["goto"] == before["goto"]


@pytest.mark.parametrize("since", ["9223372036854775808", "-9223372036854775809", str(10 ** 30)])
def test_metrics_since_out_of_range_is_422(sim, since: str) -> None:
    client, _ = sim
    r = client.get("/api/metrics", params={"since": since})
    assert r.status_code == 422, r.text
    assert client.get("/api/metrics", params={"since": str(2 ** 63 - 1)}).json()["metrics"] == []


@pytest.mark.parametrize("path, params", [
    ("/api/events", {"before": "9223372036854775808"}),
    ("/api/runs/current/metrics", {"since": "99999999999999999999"}),
    ("/api/runs/current/metrics", {"since": str(-2 ** 63 - 1)}),
    ("/api/experiments/0/curves", {"setting": "a", "since": str(2 ** 63)}),
])
def test_history_bounds_past_sqlite_integers_are_422(sim, path: str, params: dict[str, str]) -> None:
    client, _ = sim
    r = client.get(path, params=params)
    assert r.status_code == 422, (r.status_code, r.text)  # was 500: an OverflowError in SQLite


@pytest.fixture(scope="module")
def real(tmp_path_factory: pytest.TempPathFactory):
    from tests.test_web_support import RealDaemon

    d = RealDaemon(tmp_path_factory.mktemp("security-real"), viser=True)
    try:
        assert d.view is not None and d.view.running
        yield d
    finally:
        d.stop()


def test_a_control_character_in_a_view_path_is_404_not_500(real) -> None:
    for bad in ("%00", "a%0Ab", "%7F"):
        r = httpx.get(real.url + "/view/" + bad, timeout=10)
        assert r.status_code == 404, (bad, r.status_code, r.text)
    assert httpx.get(real.url + "/view/", timeout=10).status_code == 200  # viser's page itself


def test_only_our_own_pages_may_frame_ours(real) -> None:
    for path in ("/", "/api/status", "/view/"):
        r = httpx.get(real.url + path, timeout=10)
        assert r.headers.get("x-frame-options") == "SAMEORIGIN", (path, dict(r.headers))
        assert r.headers.get("content-security-policy") == "frame-ancestors 'self'", path


def test_debug_logging_never_shows_handshake_headers() -> None:
    import logging

    from server.cli import main

    logging.getLogger("websockets").setLevel(logging.DEBUG)
    assert main(["-v"]) == 2  # no command: help, after the logging is set up
    assert logging.getLogger("websockets").getEffectiveLevel() >= logging.INFO


def test_a_surrogate_token_or_deep_json_on_the_websocket_gets_an_error_reply(real) -> None:
    """Both used to close the socket without a word (real uvicorn; a receive that times out
    fails the test instead of hanging it)."""
    from websockets.sync.client import connect

    def reply(ws: Any, kind: str) -> dict[str, Any]:
        for _ in range(200):
            msg = json.loads(ws.recv(timeout=10))
            if msg["type"] == kind:
                return msg
        raise AssertionError(f"no {kind!r} reply")

    with connect(real.url.replace("http://", "ws://") + "/ws", open_timeout=10) as ws:
        reply(ws, "hello")
        ws.send('{"cmd": "resume", "token": "\\ud800"}')
        assert "token" in reply(ws, "error")["detail"]
        ws.send("[" * 20000 + "]" * 20000)
        assert "nested" in reply(ws, "error")["detail"]
        ws.send('{"cmd": "pause", "token": "nope"}')  # still connected, still answering
        assert reply(ws, "error")["cmd"] == "pause"


@pytest.mark.parametrize("speed", [1e-300, 5e-324, 0.009])
def test_a_speed_too_slow_to_move_is_422(sim, speed: float) -> None:
    client, runtime = sim
    before = runtime.robot.t_scale
    r = client.post("/api/speed", json={"speed": speed}, headers=H)
    assert r.status_code == 422 and "0.01" in r.text, r.text
    assert runtime.robot.t_scale == before
    assert client.post("/api/speed", json={"speed": 0.01}, headers=H).status_code == 200
    assert client.post("/api/speed", json={"speed": "fast"}, headers=H).status_code == 200


def test_openapi_lists_real_status_codes_and_goto_exactly_one(sim) -> None:
    client, _ = sim
    paths = client.get("/openapi.json").json()["paths"]
    want = {("/api/pause", "post"): {"401", "409"}, ("/api/resume", "post"): {"401", "409"},
            ("/api/stop", "post"): {"401", "409"}, ("/api/checkpoint", "post"): {"401"},
            ("/api/goto", "post"): {"401", "409", "422"}, ("/api/metrics", "get"): {"422"}}
    for (path, method), codes in want.items():
        listed = set(paths[path][method]["responses"])
        assert codes <= listed, f"{method.upper()} {path} lists {sorted(listed)}"
    body = paths["/api/goto"]["post"]["requestBody"]["content"]["application/json"]["schema"]
    if "$ref" in body:
        name = body["$ref"].rsplit("/", 1)[1]
        body = client.get("/openapi.json").json()["components"]["schemas"][name]
    branches = body["oneOf"]
    assert sorted(b["required"][0] for b in branches) == ["cancel", "k", "posture", "state"]
    # each branch wants its field non-null, so a null is "not given" as in the API
    assert all("null" not in json.dumps(b) for b in branches)


ROUTES = [("get", "/api/health"), ("get", "/api/status"), ("get", "/api/maps"), ("get", "/api/metrics"),
          ("get", "/api/config"), ("get", "/api/skills"), ("get", "/openapi.json"), ("get", "/view/"), ("post", "/api/pause"),
          ("post", "/api/goto")]


@pytest.mark.parametrize("method,path", ROUTES)
@pytest.mark.parametrize("host", ["evil.example", "evil.example:8000", "127.0.0.1.evil.example",
                                  "localhost.evil.example", "", "127.0.0.1:notaport", "user@127.0.0.1"])
def test_a_foreign_host_is_refused_on_every_route(sim, method: str, path: str, host: str) -> None:
    client, runtime = sim
    before = status(client)
    r = client.request(method, path, headers={**H, "host": host}, json={"posture": "back"} if method == "post" else None)
    assert r.status_code == 400, (host, r.status_code, r.text)
    assert "Host" in r.json()["detail"]
    assert status(client)["mode"] == before["mode"]


API_ROUTES = [r for r in ROUTES if r[1].startswith("/api/")] + [("get", "/api/goto/preview?posture=back"),
                                                                ("get", "/api/export/metrics"), ("post", "/api/stop")]


@pytest.mark.parametrize("method,path", API_ROUTES)
@pytest.mark.parametrize("site", ["cross-site", "same-site"])
def test_another_sites_page_gets_nothing_from_the_api(sim, method: str, path: str, site: str) -> None:
    """A page of another site (or port) can make a browser send a GET here (a no-cors fetch,
    an <img>) without reading the answer; the browser says so, and nothing runs."""
    client, runtime = sim
    before = status(client)
    calls = []
    real = runtime.believed_skills
    runtime.believed_skills = lambda: calls.append(1) or real()  # type: ignore[method-assign]
    try:
        r = client.request(method, path, headers={**H, "sec-fetch-site": site},
                           json={"posture": "back"} if method == "post" else None)
    finally:
        del runtime.believed_skills
    assert r.status_code == 403, (site, r.status_code, r.text)
    assert r.json()["detail"] == f"a {site} request: this daemon's API answers its own pages only (Sec-Fetch-Site)"
    assert calls == [] and status(client)["mode"] == before["mode"] == "paused"


@pytest.mark.parametrize("site", ["same-origin", "none", None])
def test_our_own_pages_typed_addresses_and_scripts_are_served(sim, site: str | None) -> None:
    client, _ = sim
    headers = {"sec-fetch-site": site} if site else {}
    assert client.get("/api/skills", headers=headers).status_code == 200
    assert client.get("/openapi.json", headers=headers).status_code == 200
    # the dashboard itself may be opened from a link on another site; only /api/ is guarded
    assert client.get("/view/", headers={"sec-fetch-site": "cross-site"}).status_code != 403


@pytest.mark.parametrize("host", ["127.0.0.1:8000", "localhost", "LOCALHOST:1", "[::1]:8000", "127.0.0.2"])
def test_loopback_hosts_are_served(sim, host: str) -> None:
    client, _ = sim
    assert client.get("/api/health", headers={"host": host}).status_code == 200


def test_the_websocket_refuses_a_foreign_host(sim) -> None:
    client, _ = sim
    with pytest.raises(WebSocketDisconnect):
        with client.websocket_connect("/ws", headers={"host": "rebind.example"}) as ws:
            ws.receive_text()
    with client.websocket_connect("/ws", headers={"host": "localhost:8000"}) as ws:
        assert json.loads(ws.receive_text())["type"] == "hello"


def test_configured_names_are_served(tmp_path) -> None:
    with daemon(tmp_path, allowed_hosts=("robot.lan",)) as (client, _):
        assert client.get("/api/status", headers={"host": "robot.lan:8000"}).status_code == 200
        assert client.get("/api/status", headers={"host": "other.lan"}).status_code == 400
    # a wildcard bind serves IP addresses (a rebinding page needs a name), not other names
    with daemon(tmp_path, host="0.0.0.0") as (client, _):
        assert client.get("/api/status", headers={"host": "192.168.1.20:8000"}).status_code == 200
        assert client.get("/api/status", headers={"host": "[fe80::1]:8000"}).status_code == 200
        assert client.get("/api/status", headers={"host": "evil.example"}).status_code == 400


# ----------------------------------------------------------------------------- schemathesis
schemathesis = pytest.importorskip("schemathesis")
from hypothesis import HealthCheck, Phase, given, settings  # noqa: E402
from hypothesis.errors import Unsatisfiable  # noqa: E402
from schemathesis.generation import GenerationMode  # noqa: E402

from tests.test_web_support import RealDaemon  # noqa: E402


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    d = RealDaemon(tmp_path_factory.mktemp("schemathesis"), paused=True, token=TOKEN)
    yield d
    d.stop()


# Bounded and repeatable: a fixed number of cases per operation and mode, derandomized, no
# shrinking phase (a failure still shows its case); the whole run takes seconds, not minutes.
FUZZ = settings(max_examples=12, derandomize=True, deadline=None, phases=[Phase.explicit, Phase.generate],
                suppress_health_check=list(HealthCheck), database=None)


def test_schemathesis_finds_no_server_error(served) -> None:
    schema = schemathesis.openapi.from_url(served.url + "/openapi.json")
    operations = [r.ok() for r in schema.get_all_operations()]
    assert len(operations) >= 10
    seen: dict[int, int] = {}
    for op in operations:
        for mode in (GenerationMode.POSITIVE, GenerationMode.NEGATIVE):
            @FUZZ
            @given(case=op.as_strategy(generation_mode=mode))
            def check(case: Any) -> None:
                # with the token, so bodies reach validation and the runtime, not only the 401
                response = case.call(base_url=served.url, headers=H, timeout=10)
                seen[response.status_code] = seen.get(response.status_code, 0) + 1
                assert response.status_code < 500, \
                    f"{case.method} {case.formatted_path}: {response.status_code} {response.text[:300]}"
                ctype = response.headers.get("content-type") or [""]  # schemathesis: lists of values
                if str(ctype[0] if isinstance(ctype, list) else ctype).startswith("application/json"):
                    # strict JSON (no NaN), whatever was sent
                    json.loads(response.text, parse_constant=lambda c: pytest.fail(f"{c} from {case.formatted_path}"))
            try:
                check()
            except Unsatisfiable:
                # nothing to make wrong: an operation without parameters or body
                assert mode == GenerationMode.NEGATIVE, f"{op.method} {op.path}"
    # the run reached past the front door: successes and refusals of bodies both happened
    assert seen.get(200) and seen.get(422), seen
    # an E-stop still works after all that
    r = httpx.post(served.url + "/api/stop", headers=H, timeout=10)
    assert r.status_code == 200 and r.json()["mode"] == "stopped"
