"""The websocket protocol against the fast simulation, and the slow-client rule of the hub."""
from __future__ import annotations

import asyncio
import time
from typing import Any

import pytest
from starlette.websockets import WebSocketDisconnect

from server.hub import Hub
from tests.fakes import daemon

TOKEN = "t" * 32


@pytest.fixture(scope="module")
def sim(tmp_path_factory: pytest.TempPathFactory):
    with daemon(tmp_path_factory.mktemp("ws"), paused=True, live_hz=20.0,
                allowed_hosts=("testserver",)) as (client, runtime):
        yield client, runtime


def next_of(ws, kind: str, limit: int = 500, seen: list[dict[str, Any]] | None = None) -> dict[str, Any]:
    """The next message of this type; the ones skipped are appended to ``seen``."""
    for _ in range(limit):
        msg = ws.receive_json()
        if msg["type"] == kind:
            return msg
        if seen is not None:
            seen.append(msg)
    raise AssertionError(f"no {kind!r} message in {limit}")


def test_hello_then_live_at_least_10_hz(sim) -> None:
    client, runtime = sim
    with client.websocket_connect("/ws") as ws:
        hello = ws.receive_json()
        assert hello["type"] == "hello"
        assert hello["boot"] == runtime.boot and len(runtime.boot) == 16
        assert hello["status"]["mode"] == "paused"
        assert hello["geometry"]["n"] == len(hello["maps"]["mass"]) == runtime.agent.space.n
        t0 = time.monotonic()
        live = [next_of(ws, "live") for _ in range(15)]
        rate = len(live) / (time.monotonic() - t0)
        assert rate >= 10.0, f"live stream at {rate:.1f} Hz"
        assert len(live[-1]["tilt"]) == 2 and len(live[-1]["g"]) == 2
        assert len(live[-1]["joints"]) == runtime.robot.info.dim_x


def test_commands_with_token_and_iteration_messages(sim) -> None:
    client, runtime = sim
    with client.websocket_connect("/ws") as ws:
        ws.receive_json()  # hello
        ws.send_json({"cmd": "resume", "token": TOKEN})
        skipped: list[dict[str, Any]] = []
        assert next_of(ws, "ack", seen=skipped)["cmd"] == "resume"
        # the mode change was announced to every client (before the ack to the sender)
        assert any(m["type"] == "status" and m["mode"] == "learning" for m in skipped)
        it = next_of(ws, "iteration")
        for key in ("iteration", "state", "prev_state", "goal", "next_goal", "success", "mode",
                    "maps", "metrics"):
            assert key in it, key
        assert it["metrics"]["iteration"] == it["iteration"]
        assert len(it["maps"]["mass"]) == runtime.agent.space.n
        ws.send_json({"cmd": "pause", "token": TOKEN})
        assert next_of(ws, "ack")["cmd"] == "pause"
    assert runtime.mode == "paused"


@pytest.mark.parametrize("msg", [
    {"cmd": "resume"}, {"cmd": "resume", "token": "nope-nope-nope-nope"},
    {"cmd": "goto", "state": 3}, {"cmd": "explode", "token": TOKEN},
    {"cmd": "goto", "token": TOKEN, "state": 99}, {"cmd": "goto", "token": TOKEN, "state": "3"},
    {"cmd": "pause", "token": TOKEN, "extra": 1}, {"cmd": "goto", "token": TOKEN},
])
def test_rejected_commands_change_nothing(sim, msg: dict[str, Any]) -> None:
    client, runtime = sim
    with client.websocket_connect("/ws") as ws:
        ws.receive_json()
        ws.send_json(msg)
        err = next_of(ws, "error")
        assert err["detail"]
    assert runtime.mode == "paused" and runtime.agent.goto_state is None


def test_bad_json_is_an_error_not_a_disconnect(sim) -> None:
    client, _ = sim
    with client.websocket_connect("/ws") as ws:
        ws.receive_json()
        ws.send_text("{not json")
        assert "JSON" in next_of(ws, "error")["detail"]
        ws.send_text("[1, 2]")
        assert next_of(ws, "error")


def test_connection_token_authorises_commands(sim) -> None:
    client, runtime = sim
    with client.websocket_connect(f"/ws?token={TOKEN}") as ws:
        ws.receive_json()
        ws.send_json({"cmd": "checkpoint"})
        ack = next_of(ws, "ack")
        assert ack["iteration"] == runtime.iteration and ack["bytes"] > 0


def test_wrong_connection_token_is_refused(sim) -> None:
    client, _ = sim
    with pytest.raises(WebSocketDisconnect) as exc:
        with client.websocket_connect("/ws?token=wrong") as ws:
            ws.receive_json()
    assert exc.value.code == 1008


@pytest.mark.parametrize("origin", ["http://evil.example", "http://testserver.evil.example",
                                    "null", "file://", "http://testserver:9999"])
def test_foreign_origin_is_refused(sim, origin: str) -> None:
    client, _ = sim
    with pytest.raises(WebSocketDisconnect) as exc:
        with client.websocket_connect("/ws", headers={"origin": origin}) as ws:
            ws.receive_json()
    assert exc.value.code == 1008


def test_own_origin_is_accepted(sim) -> None:
    client, _ = sim
    with client.websocket_connect("/ws", headers={"origin": "http://testserver"}) as ws:
        assert ws.receive_json()["type"] == "hello"


def test_rebinding_name_is_refused_on_loopback(tmp_path) -> None:
    # A page at http://attacker.example:8000 whose name resolves to 127.0.0.1 sends Origin and
    # Host that agree; on a loopback bind only loopback names are ours.
    with daemon(tmp_path, paused=True) as (client, _):
        hdr = {"origin": "http://attacker.example:8000", "host": "attacker.example:8000"}
        with pytest.raises(WebSocketDisconnect):
            with client.websocket_connect("/ws", headers=hdr) as ws:
                ws.receive_json()
        hdr = {"origin": "http://127.0.0.1:8000", "host": "127.0.0.1:8000"}
        with client.websocket_connect("/ws", headers=hdr) as ws:
            assert ws.receive_json()["type"] == "hello"


def test_slow_client_is_dropped_and_publish_never_blocks() -> None:
    async def scenario() -> None:
        hub = Hub(maxsize=8)
        slow, fast = hub.subscribe(), hub.subscribe()
        got: list[str] = []

        async def reader() -> None:
            while (m := await fast.get()) is not None:
                got.append(m)

        task = asyncio.create_task(reader())
        t0 = time.perf_counter()
        for i in range(100):
            hub.publish({"type": "live", "i": i})
            await asyncio.sleep(0)  # the fast reader keeps up, the slow one never reads
        elapsed = time.perf_counter() - t0
        assert slow.dropped.is_set() and "too slow" in slow.reason
        assert len(hub) == 1 and hub.dropped_total == 1
        assert await slow.get() is None  # its pump ends at once, the queue was freed
        hub.close_all()
        await task
        assert len(got) == 100
        assert elapsed < 0.5

    asyncio.run(scenario())
