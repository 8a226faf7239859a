"""Feeds the 3D view (server/viser_view.py, its own threads) from the runtime's pub-sub.

The bridge is one more subscriber of the hub: live samples become poses, iterations become
maps and status. Its update calls only store data and return, so the loop never waits on
rendering. The view's buttons run on viser's threads and are handed to our event loop with
``run_coroutine_threadsafe``.

viser has no login and no Origin check, so it listens on 127.0.0.1 only and browsers reach it
through the daemon's own port (``/view/``, ``server/app.py``), behind the same Host, Origin and
token checks as the rest of the API. The proxy adds a secret header to the upstream handshake
of an authenticated client only, and the view's buttons call back only for a connection that
carried it: an unauthenticated client through the proxy can watch but never move the robot,
and its GUI updates are dropped before viser applies them to the shared controls
(``ViserView._guard_incoming``). A second secret header goes with every relayed connection, and
viser closes any connection without it before sending it anything: a page that talks to
viser's port directly (another site, DNS rebinding) cannot even watch.
"""
from __future__ import annotations

import asyncio
import contextlib
import importlib
import json
import logging
import secrets
from typing import Any

import httpx

from hardware.postures import posture_names
from server.commands import GotoBody, run_command
from server.hub import until_first
from server.runtime import Runtime
from server.settings import Settings

log = logging.getLogger(__name__)

CONTROL_HEADER = "x-curiosom-view"  # upstream handshake header of an authenticated client
RELAY_HEADER = "x-curiosom-relay"  # upstream handshake header of every connection the proxy relays
COOKIE = "curiosom_view"  # the browser's proof of a token, set by GET /view/?token=...
# viser's client sends whole scenes (meshes) in one message; its own server allows 50 MB.
MAX_MESSAGE = 50 * 1024 * 1024


class ViewBridge:
    def __init__(self, runtime: Runtime, settings: Settings) -> None:
        self.runtime = runtime
        self.settings = settings
        self.view: Any = None
        self._task: asyncio.Task[None] | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        # Both live only in this process's memory: a restart invalidates every session.
        self._control_secret = secrets.token_urlsafe(32)
        self._relay_secret = secrets.token_urlsafe(32)
        self.cookie_value = secrets.token_urlsafe(32)
        self._http: httpx.AsyncClient | None = None

    async def start(self) -> bool:
        """Start the view if it is installed; False (and a log line) when it cannot run."""
        try:
            module = importlib.import_module("server.viser_view")
        except ImportError as exc:
            log.warning("3D view unavailable: %s", exc)
            return False
        self._loop = asyncio.get_running_loop()
        robot = self.runtime.robot
        mj_model = getattr(robot, "mj_model", None)
        if callable(mj_model):
            model: Any = mj_model()
        else:  # the real Bioloid is drawn with the simulated body's geometry
            from hardware.sim import BIOLOID_XML

            model = BIOLOID_XML
        controls = {"on_pause": lambda: self._command("pause"),
                    "on_resume": lambda: self._command("resume"),
                    "on_stop": lambda: self._command("stop"),
                    "on_goto": lambda body: self._command("goto", body),
                    "control_header": (CONTROL_HEADER, self._control_secret),
                    "connect_header": (RELAY_HEADER, self._relay_secret)}
        # a full-sphere (3-axis) state space can also aim at standing on the head
        if getattr(self.runtime.agent.space, "full_sphere", False):
            controls["postures"] = posture_names(3)
        try:
            # Building the scene and binding the port take a moment: off the event loop.
            # Loopback only, whatever the daemon binds: browsers come through the proxy.
            self.view = await asyncio.to_thread(
                module.ViserView, "127.0.0.1", self.settings.viser_port, model,
                self.runtime.geometry, **controls)
        except Exception as exc:
            log.error("could not start the 3D view (continuing without it): %s", exc)
            return False
        self._http = httpx.AsyncClient(base_url=self.view.url, timeout=10.0)
        self.runtime.viser_url = self.view.url
        self.view.update_status(self.runtime.status())
        self._task = self._loop.create_task(self._pump(), name="curiosom-view")
        log.info("3D view at %s", self.view.url)
        return True

    async def stop(self) -> None:
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
        if self.view is not None:
            with contextlib.suppress(Exception):
                await asyncio.wait_for(asyncio.to_thread(self.view.close), 3.0)
            self.runtime.viser_url = None
        if self._http is not None:
            await self._http.aclose()

    @property
    def running(self) -> bool:
        return self.view is not None and self._http is not None

    def cookie_ok(self, value: str | None) -> bool:
        return bool(value) and secrets.compare_digest(value.encode(), self.cookie_value.encode())

    # ------------------------------------------------------------ the proxy
    async def fetch(self, path: str, query: str) -> httpx.Response:
        """GET one file of viser's page (its client bundle) from its private port."""
        assert self._http is not None
        return await self._http.get("/" + path + (f"?{query}" if query else ""),
                                    headers={"accept-encoding": "identity"})

    async def relay(self, browser: Any, authenticated: bool) -> None:
        """Join an accepted-to-be browser websocket (Starlette) to viser's, both ways.

        Only an authenticated client's upstream handshake carries the control header.
        """
        import websockets  # viser's own dependency  # noqa: PLC0415

        assert self.view is not None
        headers = {RELAY_HEADER: self._relay_secret,
                   **({CONTROL_HEADER: self._control_secret} if authenticated else {})}
        offered = list(browser.scope.get("subprotocols") or [])
        try:
            upstream = await websockets.connect(
                self.view.url.replace("http://", "ws://"), additional_headers=headers,
                subprotocols=offered or None, max_size=MAX_MESSAGE, compression=None,
                open_timeout=5)
        except Exception as exc:
            log.warning("3D view proxy: viser refused the connection: %s", exc)
            await browser.close(code=1011, reason="3D view unavailable")
            return
        await browser.accept(subprotocol=upstream.subprotocol)

        async def down() -> None:
            async for message in upstream:
                if isinstance(message, bytes):
                    await browser.send_bytes(message)
                else:
                    await browser.send_text(message)

        async def up() -> None:
            while True:
                event = await browser.receive()
                if event["type"] == "websocket.disconnect":
                    return
                data = event.get("bytes")
                await upstream.send(data if data is not None else event.get("text") or "")

        try:
            await until_first(down(), up())
        finally:
            code = upstream.close_code
            with contextlib.suppress(Exception):
                await upstream.close()
            with contextlib.suppress(Exception):  # 1005/1006 are never sent on the wire
                await browser.close(code=1000 if code in (None, 1005, 1006, 1015) else code)

    async def _pump(self) -> None:
        while True:
            sub = self.runtime.hub.subscribe()
            try:
                while (text := await sub.get()) is not None:
                    self._apply(json.loads(text))
            finally:
                sub.close()
            if sub.reason == "closing":
                return
            # dropped (a burst outran us): subscribe again, the next messages carry full state

    def _apply(self, msg: dict[str, Any]) -> None:
        kind = msg.get("type")
        if kind == "live":
            self.view.update_pose(joints=msg.get("joints"), tilt=msg.get("tilt"))
        elif kind == "iteration":
            maps = msg["maps"]
            self.view.update_maps(maps["mass"], maps["v_s"], msg.get("state"), msg.get("next_goal"))
            self.view.update_status(self.runtime.status())
        elif kind == "status":
            self.view.update_status({k: v for k, v in msg.items() if k != "type"})

    def _command(self, cmd: str, body: dict[str, Any] | None = None) -> None:
        """Called on a viser thread: run the command on our loop, log what failed."""
        assert self._loop is not None

        async def go() -> None:
            try:
                await run_command(self.runtime, cmd, GotoBody(**body) if body is not None else None)
            except Exception as exc:
                log.warning("3D view command %s %s refused: %s", cmd, body or "", exc)

        asyncio.run_coroutine_threadsafe(go(), self._loop)
