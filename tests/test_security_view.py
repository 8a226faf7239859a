"""No web page can move the robot through the 3D view (issue #10).

A real daemon (fast simulated Bioloid, real uvicorn, real viser) is put in E-stop; then a real
websocket client that speaks viser's own protocol (zstd + msgpack frames down, msgpack up)
presses the view's "Resume" button, the press that used to clear a persisted E-stop. Only a
client with the right Origin *and* the token may make it count: through the daemon's proxy
with a foreign Origin (refused at the handshake), with no token or a wrong one, with a foreign
Host, and straight at viser's private port, the robot stays stopped with torque off.
"""
from __future__ import annotations

import time
from typing import Any

import httpx
import pytest

viser = pytest.importorskip("viser")
msgpack = pytest.importorskip("msgspec.msgpack")
zstandard = pytest.importorskip("zstandard")
from websockets.exceptions import InvalidStatus  # noqa: E402
from websockets.sync.client import ClientConnection, connect  # noqa: E402

from tests.test_web_support import REAL_TOKEN, RealDaemon, wait_until  # noqa: E402

SUBPROTOCOL = f"viser-v{viser.__version__}"


@pytest.fixture(scope="module")
def real(tmp_path_factory):
    d = RealDaemon(tmp_path_factory.mktemp("security-view"), viser=True)
    try:
        assert d.view is not None and d.view.running, "the daemon did not start the 3D view"
        yield d
    finally:
        d.stop()


def _frames(ws: ClientConnection, seconds: float) -> list[dict[str, Any]]:
    """viser messages received within ``seconds`` (its wire format: two little-endian sizes,
    the zstd-compressed msgpack payload, then raw buffers)."""
    out: list[dict[str, Any]] = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        try:
            raw = ws.recv(timeout=max(0.01, end - time.monotonic()))
        except TimeoutError:
            break
        assert isinstance(raw, bytes)
        size, csize = int.from_bytes(raw[:8], "little"), int.from_bytes(raw[8:16], "little")
        inner = zstandard.ZstdDecompressor().decompress(raw[16:16 + csize], max_output_size=size)
        out.extend(msgpack.decode(inner)["messages"])
    return out


def _press(ws: ClientConnection, label: str) -> None:
    """Do what viser's page does: report a camera (the client then counts as connected), find
    the button among the GUI messages, and send its click."""
    buttons: dict[str, str] = {}
    deadline = time.monotonic() + 15
    while label not in buttons and time.monotonic() < deadline:
        for m in _frames(ws, 0.5):
            if m.get("type") == "GuiButtonMessage":
                buttons[m["props"]["label"]] = m["uuid"]
    assert label in buttons, f"no {label!r} button in the view's messages ({sorted(buttons)})"
    ws.send(msgpack.encode({"type": "ViewerCameraMessage", "wxyz": [1.0, 0.0, 0.0, 0.0],
                            "position": [1.0, 0.0, 0.5], "fov": 1.0, "near": 0.01, "far": 100.0,
                            "image_height": 480, "image_width": 640, "look_at": [0.0, 0.0, 0.0],
                            "up_direction": [0.0, 0.0, 1.0]}))
    _frames(ws, 0.3)
    ws.send(msgpack.encode({"type": "GuiUpdateMessage", "uuid": buttons[label], "updates": {"value": True}}))
    _frames(ws, 0.3)


def _stop(real: RealDaemon) -> None:
    r = httpx.post(real.url + "/api/stop", headers={"Authorization": f"Bearer {REAL_TOKEN}"}, timeout=10)
    assert r.status_code == 200, r.text
    assert real.runtime.mode == "stopped" and real.runtime.store.estop_engaged


def _still_stopped(real: RealDaemon, refused_before: int) -> None:
    # The press reached viser (it counted a refusal) and nothing happened to the robot.
    assert wait_until(lambda: real.view.view.refused > refused_before, 5), "the press never reached the view"
    time.sleep(0.5)  # a command would have been scheduled on the daemon's loop by now
    assert real.runtime.mode == "stopped"
    assert real.runtime.store.estop_engaged, "the persisted E-stop was cleared"


def _view_ws(real: RealDaemon, query: str = "", **kw: Any) -> ClientConnection:
    return connect(real.url.replace("http://", "ws://") + "/view" + query,
                   subprotocols=[SUBPROTOCOL], open_timeout=10, **kw)


def test_a_foreign_origin_is_refused_at_the_handshake(real) -> None:
    with pytest.raises(InvalidStatus) as err:
        _view_ws(real, origin="http://evil.example")
    assert err.value.response.status_code == 403
    # with the token too: a page of another site never gets the view's socket
    with pytest.raises(InvalidStatus):
        _view_ws(real, f"?token={REAL_TOKEN}", origin="http://evil.example")


def test_a_foreign_host_is_refused(real) -> None:
    with pytest.raises(InvalidStatus):
        _view_ws(real, additional_headers={"Host": "rebind.example"})
    r = httpx.get(real.url + "/view/", headers={"Host": "rebind.example"}, timeout=10)
    assert r.status_code == 400


def test_a_wrong_token_is_refused(real) -> None:
    with pytest.raises(InvalidStatus):
        _view_ws(real, "?token=" + "x" * 32, origin=real.url)
    assert httpx.get(real.url + "/view/?token=" + "x" * 32, timeout=10).status_code == 401


def test_without_the_token_the_view_can_watch_but_not_resume(real) -> None:
    _stop(real)
    before = real.view.view.refused
    with _view_ws(real, origin=real.url) as ws:
        _press(ws, "Resume")
    _still_stopped(real, before)


def test_viser_own_port_closes_a_connection_that_did_not_come_through_the_daemon(real) -> None:
    """A page of another site (or one reached by DNS rebinding) that talks to viser's port gets
    nothing: not the scene, the robot's pose or the maps, and no press."""
    from websockets.exceptions import ConnectionClosed

    _stop(real)
    before = real.view.view.refused
    direct = real.runtime.viser_url.replace("http://", "ws://")
    got: list[Any] = []
    with connect(direct, subprotocols=[SUBPROTOCOL], origin="http://evil.example", open_timeout=10) as ws:
        with pytest.raises(ConnectionClosed) as closed:
            for _ in range(100):
                got.append(ws.recv(timeout=10))
    assert closed.value.rcvd is not None and closed.value.rcvd.code == 1008, closed.value
    assert got == [], f"viser sent {len(got)} message(s) before closing"
    assert real.view.view.refused > before
    assert real.runtime.mode == "stopped" and real.runtime.store.estop_engaged


def test_with_origin_and_token_the_press_resumes(real) -> None:
    _stop(real)
    # the dashboard's way: the page proves the token once and gets a cookie for the socket
    page = httpx.get(real.url + f"/view/?token={REAL_TOKEN}", timeout=10, follow_redirects=False)
    assert page.status_code == 303 and page.headers["location"] == "/view/"
    cookie = page.headers["set-cookie"]
    assert "HttpOnly" in cookie and "SameSite=strict" in cookie.replace("Strict", "strict")
    assert httpx.get(real.url + "/view/", timeout=10).status_code == 200  # viser's page
    value = cookie.split(";")[0]
    with _view_ws(real, origin=real.url, additional_headers={"Cookie": value}) as ws:
        _press(ws, "Resume")
        assert wait_until(lambda: real.runtime.mode == "learning", 10), real.runtime.mode
    assert not real.runtime.store.estop_engaged
    # a non-browser client may give the token in the address instead
    _stop(real)
    with _view_ws(real, f"?token={REAL_TOKEN}") as ws:
        _press(ws, "Resume")
        assert wait_until(lambda: real.runtime.mode == "learning", 10), real.runtime.mode


def test_a_closed_view_socket_leaves_no_connection_behind(real) -> None:
    live = real.view.view.server._websock_server._live_connections  # viser's table of clients
    wait_until(lambda: not live, 10)  # the earlier tests' sockets may still be closing
    before = len(live)
    with _view_ws(real, origin=real.url) as ws:
        assert _frames(ws, 1.0), "the proxy relayed nothing"
        assert wait_until(lambda: len(live) == before + 1, 5)
    # the browser went away: the proxy closes its upstream connection too
    assert wait_until(lambda: len(live) == before, 10), f"{len(live)} viser connections, {before} before"


def _controls(ws: ClientConnection) -> dict[str, str]:
    """The view's GUI elements (buttons, the dropdown) by label, from the messages it sends."""
    found: dict[str, str] = {}
    deadline = time.monotonic() + 15
    while not {"Pause", "Posture"} <= set(found) and time.monotonic() < deadline:
        for m in _frames(ws, 0.5):
            if m.get("type") in ("GuiButtonMessage", "GuiDropdownMessage"):
                found[m["props"]["label"]] = m["uuid"]
    assert {"Pause", "Posture"} <= set(found), sorted(found)
    return found


def test_a_client_without_the_token_cannot_tamper_with_the_view_controls_or_share_the_view(real) -> None:
    """viser applies a client's GUI update to the shared state for any field: without the guard a
    page (then on viser's own port, now closed to it) picked where the operator's next go-to went
    (the dropdown's value) and disabled Pause (its callbacks overwritten). From a client that
    came through the proxy without the token such messages are dropped before viser sees them,
    and no client may open a share tunnel."""
    view = real.view.view
    shares: list[int] = []
    view.server.request_share_url = lambda *a, **k: shares.append(1)  # viser's share handler calls this
    posture = view._dd_posture.value
    before = view.refused
    with _view_ws(real, origin=real.url) as ws:  # through the proxy, no token: watch-only
        ids = _controls(ws)
        other = next(p for p in ("sitting", "belly", "left") if p != posture)
        ws.send(msgpack.encode({"type": "GuiUpdateMessage", "uuid": ids["Posture"], "updates": {"value": other}}))
        ws.send(msgpack.encode({"type": "GuiUpdateMessage", "uuid": ids["Pause"], "updates": {"update_cb": []}}))
        ws.send(msgpack.encode({"type": "ShareUrlRequest"}))
        wait_until(lambda: view.refused >= before + 3 or view._dd_posture.value != posture, 5)
    assert view._dd_posture.value == posture, "a foreign page changed the go-to dropdown"
    assert view.refused >= before + 3, view.refused - before
    # an operator (token) still pauses with the view's button, and may not share it either
    r = httpx.post(real.url + "/api/resume", headers={"Authorization": f"Bearer {REAL_TOKEN}"}, timeout=10)
    assert r.status_code == 200, r.text
    assert wait_until(lambda: real.runtime.mode == "learning", 10), real.runtime.mode
    with _view_ws(real, f"?token={REAL_TOKEN}") as ws:
        _press(ws, "Pause")
        assert wait_until(lambda: real.runtime.mode == "paused", 10), "Pause lost its callback"
        ws.send(msgpack.encode({"type": "ShareUrlRequest"}))
        _frames(ws, 0.5)
    time.sleep(0.3)
    assert shares == [], "a client opened a share tunnel"


def test_the_view_e_stop_stops_for_the_operator_only(real) -> None:
    r = httpx.post(real.url + "/api/resume", headers={"Authorization": f"Bearer {REAL_TOKEN}"}, timeout=10)
    assert r.status_code == 200, r.text
    assert wait_until(lambda: real.runtime.mode == "learning", 10), real.runtime.mode
    before = real.view.view.refused
    with _view_ws(real, origin=real.url) as ws:  # no token: watch-only
        _press(ws, "E-STOP")
    assert wait_until(lambda: real.view.view.refused > before, 5), "the press never reached the view"
    time.sleep(0.5)
    assert real.runtime.mode == "learning" and not real.runtime.store.estop_engaged
    with _view_ws(real, f"?token={REAL_TOKEN}") as ws:
        _press(ws, "E-STOP")
        assert wait_until(lambda: real.runtime.mode == "stopped", 10), real.runtime.mode
    assert real.runtime.store.estop_engaged
