"""The 3D view bridge: the daemon starts server/viser_view.py and feeds it from the pub-sub."""
from __future__ import annotations

import socket
import threading

import httpx
import pytest

from tests.fakes import daemon
from tests.test_server_api import status, wait_for

pytest.importorskip("viser")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_view_is_served_fed_and_its_buttons_reach_the_runtime(tmp_path) -> None:
    port = free_port()
    with daemon(tmp_path, viser=True, viser_port=port) as (client, runtime):
        bridge = client.app.state.view
        assert bridge is not None and bridge.view is not None
        cfg = client.get("/api/config").json()
        # browsers get the view through the daemon's port; viser itself listens on loopback
        assert cfg["viser_url"] == "/view/"
        assert runtime.viser_url == f"http://127.0.0.1:{port}"
        assert httpx.get(runtime.viser_url, timeout=5).status_code == 200
        page = client.get("/view/")
        assert page.status_code == 200 and "<html" in page.text.lower()
        # iterations reach the view as maps, live samples as poses
        wait_for(lambda: bridge.view.maps_pushed is not None and bridge.view.frames > 3, what="view updates")
        # a GUI button runs on a viser thread; the command lands on the daemon's loop
        threading.Thread(target=bridge._command, args=("pause",)).start()
        wait_for(lambda: status(client)["mode"] == "paused", what="pause from the view")
        threading.Thread(target=bridge._command, args=("goto", {"posture": "back"})).start()
        wait_for(lambda: status(client)["goto"] is not None, what="go-to from the view")
    assert runtime.viser_url is None
