"""The HTTP and websocket API (docs/interfaces.md), thin routes over ``Runtime``.

Domain errors become HTTP errors only here: CommandError -> 409, InvalidTargetError -> 422.
"""
from __future__ import annotations

import asyncio
import contextlib
import json
import logging
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any, Literal

from fastapi import APIRouter, FastAPI, HTTPException, Query, WebSocket, WebSocketDisconnect, status
from fastapi.staticfiles import StaticFiles
from pydantic import BaseModel, ValidationError

from server.api_history import router as history_router
from server.commands import Command, GotoBody, Strict, run_command
from server.deps import Authorized, RuntimeDep, SettingsDep, origin_allowed, token_ok
from server.persistence import dumps
from server.runtime import MODES, CommandError, InvalidTargetError, Runtime
from server.settings import Settings
from server.view_bridge import ViewBridge

log = logging.getLogger(__name__)

WEB_DIR = Path(__file__).resolve().parent.parent / "web"


# ------------------------------------------------------------------ models
class Health(BaseModel):
    ok: bool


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


class ConfigOut(BaseModel):
    settings: dict[str, Any]
    agent: dict[str, Any]
    robot: dict[str, Any]
    viser_url: str | None
    t_move: float
    t_rest: float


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
async def health(runtime: RuntimeDep) -> Health:
    return Health(ok=runtime.healthy())


@api.get("/status", response_model=Status)
async def get_status(runtime: RuntimeDep) -> dict[str, Any]:
    return runtime.status()


@api.post("/pause", response_model=Ack, dependencies=[Authorized])
async def pause(runtime: RuntimeDep) -> dict[str, Any]:
    return await _rest_command(runtime, "pause")


@api.post("/resume", response_model=Ack, dependencies=[Authorized])
async def resume(runtime: RuntimeDep) -> dict[str, Any]:
    return await _rest_command(runtime, "resume")


@api.post("/stop", response_model=Ack, dependencies=[Authorized])
async def stop(runtime: RuntimeDep) -> dict[str, Any]:
    """E-stop: torque off now; learning stays stopped until resume."""
    return await _rest_command(runtime, "stop")


@api.post("/checkpoint", response_model=CheckpointOut, dependencies=[Authorized])
async def checkpoint(runtime: RuntimeDep) -> dict[str, Any]:
    return await _rest_command(runtime, "checkpoint")


@api.post("/goto", response_model=Ack, dependencies=[Authorized])
async def goto(runtime: RuntimeDep, body: GotoBody) -> dict[str, Any]:
    """Go to a state (index, grid position k, or named posture) with the frozen hyperSOM."""
    return await _rest_command(runtime, "goto", body)


@api.get("/maps", response_model=Maps)
async def maps(runtime: RuntimeDep) -> dict[str, Any]:
    return runtime.maps()


@api.get("/metrics", response_model=Metrics)
async def metrics(runtime: RuntimeDep, since: int = Query(-1, description="iterations > since"),
                  limit: int = Query(10_000, ge=1, le=100_000)) -> dict[str, Any]:
    rows = await asyncio.to_thread(runtime.metrics_since, since, limit)
    return {"metrics": rows}


@api.get("/config", response_model=ConfigOut)
async def config(runtime: RuntimeDep, settings: SettingsDep) -> dict[str, Any]:
    return {"settings": settings.public(), "agent": runtime.agent_config,
            "robot": runtime.robot_identity(), "viser_url": runtime.viser_url,
            "t_move": settings.t_move, "t_rest": settings.t_rest}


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

    tasks = [asyncio.create_task(pump()), asyncio.create_task(listen()),
             asyncio.create_task(sub.dropped.wait())]
    try:
        await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
    finally:
        for t in tasks:
            t.cancel()
        for t in tasks:
            with contextlib.suppress(asyncio.CancelledError, WebSocketDisconnect, Exception):
                await t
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
    app.include_router(api)
    app.include_router(history_router)  # read-only: events, runs, export, go-to preview
    app.include_router(ws_router)
    if web_dir is not None and web_dir.is_dir():
        # Mounted last so /api and /ws win; html=True serves index.html at /.
        app.mount("/", StaticFiles(directory=web_dir, html=True), name="web")
    return app
