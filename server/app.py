"""The HTTP and websocket API (docs/interfaces.md), thin routes over ``Runtime``.

Domain errors become HTTP errors only here: CommandError -> 409, InvalidTargetError -> 422.
"""
from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import sqlite3
import time
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any, Literal
from urllib.parse import urlencode

import httpx
from fastapi import APIRouter, FastAPI, HTTPException, Query, Request, WebSocket, status
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, RedirectResponse, Response
from fastapi.staticfiles import StaticFiles
from pydantic import BaseModel, ValidationError

from brain.learner import PRESETS, differences
from server.api_history import INT64
from server.api_history import router as history_router
from server.commands import Command, GotoBody, Strict, run_command
from server.deps import Authorized, RuntimeDep, SettingsDep, host_allowed, origin_allowed, token_ok
from server.hub import until_first
from server.persistence import dumps
from server.runtime import MODES, CommandError, InvalidTargetError, Runtime
from server.settings import Settings
from server.view_bridge import COOKIE, ViewBridge

log = logging.getLogger(__name__)

WEB_DIR = Path(__file__).resolve().parent.parent / "web"


# ------------------------------------------------------------------ models
class Storage(BaseModel):
    ok: bool  # the last write to the data directory succeeded
    error: str | None  # the last failed write, until one succeeds
    free_bytes: int | None


class Health(BaseModel):
    """``ok``: learning (or in a go-to), making progress, storage writable; else ``reason``.
    ``watchdog``: what the systemd watchdog is told (docs/daemon.md, "Health and watchdog")."""

    ok: bool
    mode: str
    phase: str
    watchdog: bool
    reason: str | None
    storage: Storage


class Status(BaseModel):
    mode: Literal[MODES]  # type: ignore[valid-type]
    iteration: int
    state: int | None
    goal: int | None
    g: list[float] | None
    phase: str
    fault: str | None
    robot: dict[str, Any]
    goto: dict[str, Any] | None
    clients: int
    storage: Storage


class Ack(BaseModel):
    ok: bool = True
    mode: str
    goto: dict[str, Any] | None = None


class CheckpointOut(BaseModel):
    iteration: int
    path: str
    bytes: int
    seconds: float


class Maps(BaseModel):
    geometry: dict[str, Any]
    mass: list[float]
    v_s: list[float]
    p_fail: list[float]


class Metrics(BaseModel):
    metrics: list[dict[str, Any]]
    next_since: int | None = None  # more rows may follow: ask again with since=next_since


class ErrorOut(BaseModel):
    detail: str


class ValidationErrorItem(BaseModel):
    loc: list[str | int]
    msg: str
    type: str


class ValidationErrorOut(BaseModel):
    detail: list[ValidationErrorItem]


# What each route can answer besides 200 (the OpenAPI schema lists them).
E401 = {401: {"model": ErrorOut, "description": "missing or wrong bearer token"}}
E409 = {409: {"model": ErrorOut, "description": "the current mode cannot take this command"}}
E422 = {422: {"model": ValidationErrorOut, "description": "invalid parameters or body; nothing changed"}}
METRICS_PAGE = 1000  # the most rows one GET /api/metrics returns


class ConfigOut(BaseModel):
    settings: dict[str, Any]
    agent: dict[str, Any]
    robot: dict[str, Any]
    viser_url: str | None
    t_move: float
    t_rest: float
    learner: str
    learner_differs: dict[str, Any]  # the learning fields that differ from the thesis's defaults
    learner_beyond: dict[str, Any]  # those that differ from the learner's own preset (thesis or extended)


# ------------------------------------------------------------------ commands
async def _rest_command(runtime: Runtime, cmd: str, goto: GotoBody | None = None) -> dict[str, Any]:
    try:
        return await run_command(runtime, cmd, goto)
    except InvalidTargetError as exc:
        raise HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT, str(exc)) from exc
    except CommandError as exc:
        raise HTTPException(status.HTTP_409_CONFLICT, str(exc)) from exc


# ------------------------------------------------------------------ routes
api = APIRouter(prefix="/api")


@api.get("/health", response_model=Health)
async def health(runtime: RuntimeDep) -> dict[str, Any]:
    return runtime.health()


@api.get("/status", response_model=Status)
async def get_status(runtime: RuntimeDep) -> dict[str, Any]:
    return runtime.status()


@api.post("/pause", response_model=Ack, dependencies=[Authorized], responses={**E401, **E409})
async def pause(runtime: RuntimeDep) -> dict[str, Any]:
    return await _rest_command(runtime, "pause")


@api.post("/resume", response_model=Ack, dependencies=[Authorized], responses={**E401, **E409})
async def resume(runtime: RuntimeDep) -> dict[str, Any]:
    return await _rest_command(runtime, "resume")


@api.post("/stop", response_model=Ack, dependencies=[Authorized], responses={**E401, **E409})
async def stop(runtime: RuntimeDep) -> dict[str, Any]:
    """E-stop: torque off now; learning stays stopped until resume."""
    return await _rest_command(runtime, "stop")


@api.post("/checkpoint", response_model=CheckpointOut, dependencies=[Authorized], responses=E401)
async def checkpoint(runtime: RuntimeDep) -> dict[str, Any]:
    return await _rest_command(runtime, "checkpoint")


@api.post("/goto", response_model=Ack, dependencies=[Authorized], responses={**E401, **E409, **E422})
async def goto(runtime: RuntimeDep, body: GotoBody) -> dict[str, Any]:
    """Go to a state (index, grid position k, or named posture) with the frozen hyperSOM."""
    return await _rest_command(runtime, "goto", body)


@api.get("/maps", response_model=Maps)
async def maps(runtime: RuntimeDep) -> dict[str, Any]:
    return runtime.maps()


@api.get("/metrics", response_model=Metrics, responses=E422)
async def metrics(request: Request, runtime: RuntimeDep,
                  since: int = Query(-1, ge=-INT64, lt=INT64, description="iterations > since"),
                  limit: int = Query(METRICS_PAGE, ge=1, description=f"rows, at most {METRICS_PAGE} (a larger "
                                     "limit is cut to that); page on with since=next_since")) -> Response:
    # One page at a time, read off the event loop, and the gate kept shut twice as long again
    # after each page: however many clients ask, reading the log takes a third of one core.
    async with request.app.state.metrics_gate:
        t0 = time.monotonic()
        body = await asyncio.to_thread(_metrics_page, runtime, since, min(limit, METRICS_PAGE))
        await asyncio.sleep(2 * (time.monotonic() - t0))
    return Response(body, media_type="application/json")


def _metrics_page(runtime: Runtime, since: int, limit: int) -> bytes:
    """One page of the log as JSON bytes, spliced by SQLite from the rows' stored JSON text.

    Its own read-only connection: in WAL mode a reader never blocks the loop's writes. One
    aggregate row instead of a Python object per row keeps this thread off the GIL while
    SQLite works, so a crowd of readers does not slow the event loop either (parsing and
    re-encoding 1000 rows held the GIL long enough to stretch the iteration period).
    ``iteration`` is the rowid: the inner scan, and so the concatenation, runs in its order.
    """
    db = sqlite3.connect(f"file:{runtime.store.db_path}?mode=ro", uri=True)
    try:
        count, last, joined = db.execute(
            "SELECT count(*), max(iteration), group_concat(metrics, ',') FROM (SELECT iteration, metrics "
            "FROM iterations WHERE iteration > ? ORDER BY iteration LIMIT ?)", (since, limit)).fetchone()
    finally:
        db.close()
    next_since = last if count == limit else None
    return b"".join([b'{"metrics":[', (joined or "").encode(), b'],"next_since":',
                     b"null" if next_since is None else str(next_since).encode(), b"}"])


@api.get("/config", response_model=ConfigOut)
async def config(runtime: RuntimeDep, settings: SettingsDep) -> dict[str, Any]:
    return {"settings": settings.public(), "agent": runtime.agent_config,
            "robot": runtime.robot_identity(), "viser_url": VIEW_PATH if runtime.viser_url else None,
            "t_move": settings.t_move, "t_rest": settings.t_rest,
            "learner": runtime.agent_config.get("learner", "thesis"),
            "learner_differs": differences(runtime.agent_config),
            "learner_beyond": differences(runtime.agent_config, _preset_of(runtime.agent_config))}


def _preset_of(cfg: dict[str, Any]) -> str:
    name = cfg.get("learner", "thesis")
    return name if name in PRESETS else "thesis"


# ------------------------------------------------------------------ websocket
class WsCommand(Strict):
    cmd: Command
    token: str | None = None


ws_router = APIRouter()


@ws_router.websocket("/ws")
async def websocket_endpoint(websocket: WebSocket, runtime: RuntimeDep, settings: SettingsDep,
                             token: str | None = None) -> None:
    if not origin_allowed(websocket, settings):
        log.warning("websocket from origin %r refused", websocket.headers.get("origin"))
        await websocket.close(code=status.WS_1008_POLICY_VIOLATION, reason="origin not allowed")
        return
    await websocket.accept()
    if token is not None and not token_ok(settings, token):
        # Closed after accept, so a browser sees code 1008 (the dashboard then asks for the
        # token); a close before accept reaches page scripts only as 1006.
        await websocket.close(code=status.WS_1008_POLICY_VIOLATION, reason="wrong token")
        return
    sub = runtime.hub.subscribe()
    sub.offer(dumps(runtime.hello()))

    async def pump() -> None:
        while (text := await sub.get()) is not None:
            await websocket.send_text(text)

    async def listen() -> None:
        while True:
            reply = await _ws_command(runtime, settings, await websocket.receive_text(),
                                      connection_token_ok=token is not None)
            if not sub.offer(dumps(reply)):
                return

    try:
        await until_first(pump(), listen(), sub.dropped.wait())
    finally:
        sub.close()
        if sub.dropped.is_set():
            reason = "server shutting down" if sub.reason == "closing" else sub.reason
            code = status.WS_1001_GOING_AWAY if sub.reason == "closing" else status.WS_1008_POLICY_VIOLATION
            with contextlib.suppress(Exception):
                await asyncio.wait_for(websocket.close(code=code, reason=reason), 1.0)


async def _ws_command(runtime: Runtime, settings: Settings, text: str,
                      connection_token_ok: bool) -> dict[str, Any]:
    try:
        data = json.loads(text)
        if not isinstance(data, dict):
            raise ValueError("a command is a JSON object")
    except ValueError as exc:
        return {"type": "error", "detail": f"bad JSON: {exc}"}
    except RecursionError:
        return {"type": "error", "detail": "bad JSON: nested too deeply"}
    cmd_fields = {k: data.pop(k) for k in ("cmd", "token") if k in data}
    try:
        command = WsCommand(**cmd_fields)
        body = GotoBody(**data) if command.cmd == "goto" else None
        if command.cmd != "goto" and data:
            raise ValueError(f"unexpected fields for {command.cmd}: {sorted(data)}")
    except (ValidationError, ValueError) as exc:
        return {"type": "error", "cmd": cmd_fields.get("cmd"), "detail": str(exc)}
    # the connection's ?token= (checked at connect) or the command's own token
    if not (connection_token_ok or token_ok(settings, command.token)):
        return {"type": "error", "cmd": command.cmd, "detail": "missing or wrong token"}
    try:
        result = await run_command(runtime, command.cmd, body)
    except (CommandError, InvalidTargetError) as exc:
        return {"type": "error", "cmd": command.cmd, "detail": str(exc)}
    return {"type": "ack", "cmd": command.cmd, **result}


# ------------------------------------------------------------------ the 3D view, proxied
VIEW_PATH = "/view/"
view_router = APIRouter(include_in_schema=False)


def _bridge(conn: Request | WebSocket) -> ViewBridge | None:
    bridge = getattr(conn.app.state, "view", None)
    return bridge if bridge is not None and bridge.running else None


@view_router.get("/view")
async def view_root() -> RedirectResponse:
    return RedirectResponse(VIEW_PATH, status.HTTP_307_TEMPORARY_REDIRECT)


@view_router.get("/view/{path:path}")
async def view_page(request: Request, path: str, settings: SettingsDep, token: str | None = None) -> Response:
    """viser's page. ``?token=`` proves the token once: it becomes a cookie (HttpOnly,
    SameSite=Strict, this process only) and the address loses it again."""
    bridge = _bridge(request)
    if bridge is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, "the 3D view is not running")
    if token is not None:
        if not token_ok(settings, token):
            raise HTTPException(status.HTTP_401_UNAUTHORIZED, "wrong token for the 3D view")
        rest = [(k, v) for k, v in request.query_params.multi_items() if k != "token"]
        target = VIEW_PATH + path + ("?" + urlencode(rest) if rest else "")
        response = RedirectResponse(target, status.HTTP_303_SEE_OTHER)
        response.set_cookie(COOKIE, bridge.cookie_value, httponly=True, samesite="strict", path="/view")
        return response
    if any(ord(c) < 0x20 or c == "\x7f" for c in path):  # no file of viser's page has one
        raise HTTPException(status.HTTP_404_NOT_FOUND, "no such file in the 3D view")
    try:
        upstream = await bridge.fetch(path, request.url.query)
    except httpx.InvalidURL as exc:
        raise HTTPException(status.HTTP_404_NOT_FOUND, "no such file in the 3D view") from exc
    except httpx.HTTPError as exc:
        raise HTTPException(status.HTTP_502_BAD_GATEWAY, f"the 3D view did not answer: {type(exc).__name__}") from exc
    keep = {k: v for k, v in upstream.headers.items() if k.lower() in ("content-type", "cache-control")}
    return Response(upstream.content, upstream.status_code, keep)


@view_router.websocket("/view")
async def view_socket(websocket: WebSocket, settings: SettingsDep, token: str | None = None) -> None:
    """viser's websocket: Origin checked at the handshake, then relayed to viser; only a
    client with the token (``?token=`` or the cookie) may press the view's buttons."""
    bridge = _bridge(websocket)
    if bridge is None:
        await websocket.close(code=status.WS_1011_INTERNAL_ERROR, reason="the 3D view is not running")
        return
    if not origin_allowed(websocket, settings):
        log.warning("3D view websocket from origin %r refused", websocket.headers.get("origin"))
        await websocket.close(code=status.WS_1008_POLICY_VIOLATION, reason="origin not allowed")
        return
    if token is not None and not token_ok(settings, token):
        await websocket.close(code=status.WS_1008_POLICY_VIOLATION, reason="wrong token")
        return
    authenticated = token is not None or bridge.cookie_ok(websocket.cookies.get(COOKIE))
    await bridge.relay(websocket, authenticated)


# ------------------------------------------------------------------ hardening
def _json_safe(text: Any) -> str:
    """Text that can always be written as JSON (a lone surrogate cannot be UTF-8)."""
    return str(text).encode("utf-8", "backslashreplace").decode("utf-8")


async def _validation_error(_request: Request, exc: RequestValidationError) -> JSONResponse:
    """422 without echoing the input: NaN, 1e400 (inf) or a lone surrogate in the body cannot
    be written back as JSON, and the default handler then failed with a 500."""
    detail = [{"loc": [x if isinstance(x, int) else _json_safe(x) for x in e.get("loc", ())],
               "msg": _json_safe(e.get("msg", "")), "type": _json_safe(e.get("type", ""))}
              for e in exc.errors()]
    return JSONResponse({"detail": detail}, status.HTTP_422_UNPROCESSABLE_CONTENT)


# Only our own pages may frame ours (the dashboard frames /view/): a page of another site
# cannot lay the dashboard under its own (clickjacking).
FRAME_HEADERS = [(b"x-frame-options", b"SAMEORIGIN"), (b"content-security-policy", b"frame-ancestors 'self'")]


# What a browser says of a request's initiator (Fetch Metadata): "same-origin" for our own
# pages, "none" for a typed address or a bookmark; no header from curl, scripts and older
# browsers. A page of another site (or of another port: "same-site") may still make a browser
# send GETs here, a no-cors fetch or an <img>, even though it can never read the answer; such
# requests are refused before any route runs, so they cannot make the daemon work (a value
# iteration on the event loop, a whole-run export) while people stand next to the robot.
FOREIGN_FETCH_SITES = (b"cross-site", b"same-site")


class HostCheck:
    """Refuse every request whose Host is not one of our names (DNS rebinding), HTTP and
    websocket alike, and every /api/ request a browser says another site's page made, before
    any route runs; every HTTP answer says who may frame it."""

    def __init__(self, app: Any, settings: Settings) -> None:
        self.app = app
        self.settings = settings

    async def __call__(self, scope: dict[str, Any], receive: Any, send: Any) -> None:
        if scope["type"] in ("http", "websocket"):
            host = next((v.decode("latin-1") for k, v in scope.get("headers", ()) if k == b"host"), None)
            if not host_allowed(host, self.settings):
                log.warning("request with Host %r refused", host)
                if scope["type"] == "websocket":
                    await send({"type": "websocket.close", "code": status.WS_1008_POLICY_VIOLATION,
                                "reason": "host not allowed"})
                    return
                response = JSONResponse({"detail": f"Host {_json_safe(host)!r} is not one of this daemon's "
                                                   "names (see allowed_hosts)"}, status.HTTP_400_BAD_REQUEST)
                await response(scope, receive, send)
                return
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        site = next((v for k, v in scope.get("headers", ()) if k == b"sec-fetch-site"), None)
        if site in FOREIGN_FETCH_SITES and scope.get("path", "").startswith("/api/"):
            log.warning("%s %s from a %s page refused", scope.get("method"), scope.get("path"), site.decode())
            response = JSONResponse({"detail": f"a {site.decode()} request: this daemon's API answers its own "
                                               "pages only (Sec-Fetch-Site)"}, status.HTTP_403_FORBIDDEN)
            await response(scope, receive, send)
            return

        async def framed(message: dict[str, Any]) -> None:
            if message["type"] == "http.response.start":
                message = {**message, "headers": [*message.get("headers", ()), *FRAME_HEADERS]}
            await send(message)
        await self.app(scope, receive, framed)


# ------------------------------------------------------------------ app
def create_app(runtime: Runtime, settings: Settings, web_dir: Path | None = WEB_DIR) -> FastAPI:
    """The app over one runtime; the lifespan starts and stops the runtime (and the 3D view)."""

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        await runtime.start()
        view = ViewBridge(runtime, settings) if settings.viser else None
        if view is not None:
            await view.start()
        app.state.view = view
        try:
            yield
        finally:
            # The robot first: torque off and the checkpoint must not wait on the view.
            await runtime.shutdown()
            if view is not None:
                await view.stop()

    app = FastAPI(title="curiosom", version="0.1.0", lifespan=lifespan,
                  description="Curiosity-driven self-organisation daemon (Loviken 2015).")
    app.state.runtime = runtime
    app.state.settings = settings
    app.state.view = None
    app.state.metrics_gate = asyncio.Semaphore(1)
    app.add_exception_handler(RequestValidationError, _validation_error)  # type: ignore[arg-type]
    app.add_middleware(HostCheck, settings=settings)
    app.include_router(api)
    app.include_router(history_router)  # read-only: events, runs, export, go-to preview
    app.include_router(ws_router)
    app.include_router(view_router)
    if web_dir is not None and web_dir.is_dir():
        # Mounted last so /api and /ws win; html=True serves index.html at /.
        app.mount("/", StaticFiles(directory=web_dir, html=True), name="web")
    return app
