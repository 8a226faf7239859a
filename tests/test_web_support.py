"""Shared helpers for the dashboard and 3D-view tests (no tests of its own).

- ``cartesian_geometry`` / ``spherical_geometry`` build dicts of the documented
  ``space.describe()`` shape (docs/interfaces.md) for when the brain is not importable.
- ``FakeDaemon`` is a small FastAPI app with the documented REST endpoints and websocket,
  served by a real uvicorn on a free localhost port in a thread, producing synthetic
  iterations. It records every mutating request so the browser tests can check what the page
  sent, and it honours pause/resume/goto the way the real daemon's modes are documented.
- ``start_uvicorn`` serves any ASGI app that way (also used for the real daemon).
"""
from __future__ import annotations

import asyncio
import contextlib
import math
import socket
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
# Module level on purpose: with postponed annotations FastAPI resolves `Request`/`WebSocket`
# through the module globals, and a local import would turn them into query parameters.
from contextlib import asynccontextmanager
from fastapi import FastAPI, HTTPException, Request, WebSocket
from fastapi.staticfiles import StaticFiles

ROOT = Path(__file__).resolve().parents[1]
WEB_DIR = ROOT / "web"
CHROMIUM = Path("/usr/bin/chromium")
# Browser tests skip, with this reason, only where Chromium is missing (.ci/run installs it).
needs_chromium = pytest.mark.skipif(
    not CHROMIUM.exists(), reason="needs Debian's Chromium at /usr/bin/chromium (apt-get install chromium)")
BROWSER_MARKS = [pytest.mark.browser, needs_chromium]
CHROMIUM_ARGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
]
POSTURES = {"back": (0.0, -1.0), "belly": (0.0, 1.0), "left": (-0.98, 0.2),
            "right": (0.98, 0.2), "sitting": (0.0, -0.14), "head": (0.0, -0.14)}  # head: 2-axis reading


# ----------------------------------------------------------------------------- browser
@pytest.fixture(scope="module")
def browser():
    """One headless Chromium per test module (import this fixture into the module)."""
    from playwright.sync_api import sync_playwright  # noqa: PLC0415

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        yield b
        b.close()


@contextlib.contextmanager
def new_page(browser: Any, width: int = 1500, height: int = 1000, **ctx_options: Any) -> Iterator[Any]:
    """A page in a fresh browser context; ``page.errors`` collects its console errors."""
    ctx = browser.new_context(viewport={"width": width, "height": height}, **ctx_options)
    pg = ctx.new_page()
    pg.errors = collect_errors(pg)
    try:
        yield pg
    finally:
        ctx.close()


@pytest.fixture
def page(browser):
    """A fresh browser context and page; ``page.errors`` collects its console errors."""
    with new_page(browser) as pg:
        yield pg


def open_live(page: Any, url: str, token: str | None, min_iteration: int = 1, timeout: float = 15000) -> None:
    """Open the dashboard (with ``?token=`` when given) and wait until iterations stream in."""
    page.goto(url + (f"/?token={token}" if token else "/"))
    page.wait_for_function(
        "n => document.body.dataset.conn === 'live' && Number(document.body.dataset.iteration) >= n",
        arg=min_iteration, timeout=timeout)


def wait_until(cond: Any, timeout: float = 5.0) -> bool:
    """Poll ``cond()`` from the test thread until true or ``timeout`` seconds passed."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.05)
    return False


def collect_errors(page: Any) -> list[str]:
    """Console errors and uncaught exceptions of a page, as they happen."""
    errors: list[str] = []
    page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    page.on("pageerror", lambda e: errors.append(str(e)))
    return errors


# ----------------------------------------------------------------------------- geometry
def cartesian_geometry(nx: int = 5, ny: int = 5, nz: int = 1,
                       unreachable: tuple[tuple[int, int], ...] = ()) -> dict[str, Any]:
    """A cartesian grid over [-1, 1]^2 (x nz layers of g3); ``unreachable`` lists 1-based (k1, k2)."""
    states, unr = [], []
    index = 0
    for k3 in range(1, nz + 1):
        for k2 in range(1, ny + 1):
            for k1 in range(1, nx + 1):
                x0, x1 = -1 + 2 * (k1 - 1) / nx, -1 + 2 * k1 / nx
                y0, y1 = -1 + 2 * (k2 - 1) / ny, -1 + 2 * k2 / ny
                poly = [[x0, y0], [x1, y0], [x1, y1], [x0, y1]]
                k = [k1, k2, k3]
                if (k1, k2) in unreachable:
                    unr.append({"k": k, "polygon": poly})
                    continue
                g = [(x0 + x1) / 2, (y0 + y1) / 2]
                if nz > 1:
                    g.append(-1 + (2 * k3 - 1) / nz)
                states.append({"index": index, "k": k, "g": g, "layer": k3 - 1, "polygon": poly})
                index += 1
    return {"kind": "cartesian", "shape": [nx, ny, nz], "n": index, "dim_g": 3 if nz > 1 else 2,
            "states": states, "unreachable": unr}


def spherical_geometry(n_phi: int = 13, n_theta: int = 3) -> dict[str, Any]:
    """Ring sectors of thesis section 2.x (Fig 2.9): rings of equal theta, as many sectors per
    ring as keeps the states about equally large, projected to the tilt plane (r = sin theta)."""
    edges = np.linspace(0.0, math.pi / 2, n_theta + 1)
    omega = [math.cos(edges[i]) - math.cos(edges[i + 1]) for i in range(n_theta)]
    states, unr = [], []
    index = 0
    for k1 in range(1, n_theta + 1):
        t0, t1 = edges[k1 - 1], edges[k1]
        n_k = max(1, round(omega[k1 - 1] / omega[-1] * n_phi))
        r0, r1 = math.sin(t0), math.sin(t1)
        for k2 in range(1, n_phi + 1):
            if k2 > n_k:
                continue
            p0, p1 = 2 * math.pi * (k2 - 1) / n_k, 2 * math.pi * k2 / n_k
            steps = max(2, int(math.degrees(p1 - p0) / 6))
            arc = np.linspace(p0, p1, steps + 1)
            outer = [[r1 * math.cos(a), r1 * math.sin(a)] for a in arc]
            inner = [[0.0, 0.0]] if r0 == 0 else [[r0 * math.cos(a), r0 * math.sin(a)] for a in arc[::-1]]
            theta_c = (t0 + t1) / 2
            phi_c = (p0 + p1) / 2 * n_k / n_phi
            g = [1 - 4 * theta_c / math.pi, phi_c / math.pi - 1]
            states.append({"index": index, "k": [k1, k2, 1], "g": g, "layer": 0, "polygon": outer + inner})
            index += 1
    return {"kind": "spherical", "shape": [n_phi, n_theta, 1], "n": index, "dim_g": 2,
            "states": states, "unreachable": unr}


def real_geometry(grid: str) -> dict[str, Any] | None:
    """The brain's own describe() once it exists, else None."""
    try:
        from brain import Agent, AgentConfig  # noqa: PLC0415
    except Exception:
        return None
    try:
        return Agent(AgentConfig(grid=grid)).space.describe()
    except Exception:
        return None


# ----------------------------------------------------------------------------- serving
def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class UvicornThread:
    """A real uvicorn serving ``app`` on 127.0.0.1:<free port> in a daemon thread."""

    def __init__(self, app: Any, port: int | None = None) -> None:
        import uvicorn  # noqa: PLC0415

        self.port = port or free_port()
        config = uvicorn.Config(app, host="127.0.0.1", port=self.port, log_level="warning",
                                lifespan="on", ws="auto")
        self.server = uvicorn.Server(config)
        self.loop: asyncio.AbstractEventLoop | None = None  # the server's loop, once started
        self.thread = threading.Thread(target=lambda: asyncio.run(self._serve()), name="uvicorn-test", daemon=True)

    async def _serve(self) -> None:
        self.loop = asyncio.get_running_loop()
        await self.server.serve()

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def start(self) -> "UvicornThread":
        self.thread.start()
        deadline = time.monotonic() + 60  # the 3D view makes start-up slow on a loaded machine
        while not self.server.started:
            if time.monotonic() > deadline or not self.thread.is_alive():
                raise RuntimeError("uvicorn did not start")
            time.sleep(0.02)
        return self

    def call(self, fn: Any, timeout: float = 10) -> Any:
        """Run ``fn()`` on the server's loop (for what must start there) and return its result."""
        async def run() -> Any:
            return fn()
        return asyncio.run_coroutine_threadsafe(run(), self.loop).result(timeout)

    def stop(self) -> None:
        self.server.should_exit = True
        self.thread.join(timeout=10)


# ----------------------------------------------------------------------------- fake daemon
class FakeDaemon:
    """Synthetic iterations behind the documented protocol.

    ``period`` seconds per iteration while learning (or in goto); live samples at 20 Hz.
    """

    def __init__(self, geometry: dict[str, Any], token: str = "s3cret", period: float = 0.1,
                 viser_url: str | None = None, seed: int = 0, metrics_limit: int = 10_000) -> None:
        self.metrics_limit = metrics_limit  # rows per /api/metrics answer, like the daemon's cap
        self.metrics_empty = 0  # so many /api/metrics calls (after the 503s) find no rows yet: a lagging log
        self.metrics_fail = 0  # so many /api/metrics calls answer 503 first
        self.geometry = geometry
        self.token = token
        self.period = period
        self.viser_url = viser_url
        self.n = len(geometry["states"])
        self.rng = np.random.default_rng(seed)
        self.mass = np.zeros(self.n)
        self.v_s = self.rng.uniform(0, 0.2, self.n)
        self.mode = "learning"
        self.iteration = 0
        self.state = 0
        self.goal = 1 % self.n
        self.goto: dict[str, Any] | None = None
        self.metrics: list[dict[str, Any]] = []
        self.attempts: list[dict[str, Any]] = []  # /api/attempts, as the run log holds them
        self.goto_route: list[list[Any]] = []  # a go-to's plan ([state, goal, P_SA] per attempt), when a test sets it
        self.posts: list[dict[str, Any]] = []  # {path, body, auth}
        self.metric_queries: list[int] = []
        self.ws_tokens: list[str | None] = []
        self.accept_ws = True
        self.p_reach: dict[int, float] = {}  # per go-to target; 0.5 where not given
        self.goto_max_steps = 30
        self.robot_config: dict[str, Any] = {"name": "fake", "tilt_axes": 2}  # /api/config's robot
        self.learner: dict[str, Any] = {}  # /api/config's learner and learner_differs, when a test sets them
        self.skills: list[dict[str, Any]] = []  # /api/skills's tests, when a test sets them
        self.hops: dict[int, list[int]] = {}  # per go-to target, G6's recorded route in the preview
        # If set, a go-to's step succeeds with this probability whatever p_reach says: a test
        # can show a p(reach) that needs no confirmation yet keep the go-to running.
        self.goto_step_success: float | None = None
        self.viser_loads = 0  # GET /viser-stub: how often the page (re)loaded its 3D view
        self.events: list[dict[str, Any]] = []  # the event log, oldest first
        self.started = time.time()
        self.boot = "boot-0"  # the daemon process's id in hello; a test's restart changes it
        self.archived: dict[str, list[dict[str, Any]]] = {}  # run name -> its metrics rows
        self._clients: set[Any] = set()
        self._lock = threading.Lock()
        self.app = self._build_app()

    # -- the synthetic learner
    def p_fail(self) -> np.ndarray:
        # Eq 3.9 with m' = 0.6 and lambda = 0.8: an unvisited state fails for sure.
        m, mp, lam = self.mass, 0.6, 0.8
        return mp / ((1 - lam) * m + mp)

    def maps(self) -> dict[str, list[float]]:
        return {"mass": self.mass.tolist(), "v_s": self.v_s.tolist(), "p_fail": self.p_fail().tolist()}

    def status(self) -> dict[str, Any]:
        return {"mode": self.mode, "iteration": self.iteration, "state": self.state, "goal": self.goal,
                "g": self.geometry["states"][self.state]["g"],
                "robot": {"name": "fake", "kind": "fake", "temperature_c": 38.5}, "goto": self.goto}

    def _step(self) -> dict[str, Any]:
        with self._lock:
            self.iteration += 1
            prev = self.state
            if self.goto and not self.goto.get("done"):
                p_success = self.p_reach.get(self.goal, 0.5) if self.goto_step_success is None else self.goto_step_success
            else:
                p_success = 0.6
            success = bool(self.rng.random() < p_success)
            # a failed attempt ends anywhere but at its goal (and, in a go-to, not at its target)
            self.state = self.goal if success else int((self.goal + self.rng.integers(1, self.n)) % self.n)
            if not success and self.goto and not self.goto.get("done") and self.state == self.goto["target"]:
                self.state = int((self.state + 1 + (self.state + 1 == self.goal)) % self.n)
            self.mass[self.state] += 1.0
            self.mass *= 0.995
            self.v_s = 0.9 * self.v_s + 0.1 * self.rng.uniform(0, 1, self.n) / (1 + self.mass)
            tried = self.goal
            if self.goto is not None and not self.goto.get("done"):
                self.goto["steps"] += 1
                self.goal = self.goto["target"]
                if self.state == self.goto["target"]:
                    self.goto["reached"] = self.goto["done"] = True
                elif self.goto["steps"] >= self.goto["max_steps"]:
                    self.goto["done"] = True
                if self.goto["done"]:  # like the runtime: stay there, paused
                    self.mode = "paused"
                    self._event("goto", f"target {self.goto['target']} ended: "
                                + ("reached" if self.goto["reached"] else "step limit"))
            else:
                self.goal = int(np.argmax(self.v_s))
                if self.goal == self.state:
                    self.goal = int(self.rng.integers(self.n))
            unvisited = int(np.sum(self.mass == 0))
            met = {"iteration": self.iteration, "visited_states": self.n - unvisited, "visited_sa": 0,
                   "n_states": self.n, "n_sa": self.n * 5, "unvisited_states": unvisited,
                   "unvisited_sa": max(0, self.n * 5 - self.iteration), "mean_p_fail": float(self.p_fail().mean()),
                   "reward_s": float(self.rng.exponential(1.0 / (1 + 0.05 * self.iteration))),
                   "reward_sa": float(self.rng.exponential(0.5 / (1 + 0.05 * self.iteration))), "reward": 0.0}
            self.metrics.append(met)
            self.attempts.append({"iteration": self.iteration, "prev_state": prev, "goal": tried, "state": self.state,
                                  "success": success, "mode": "goto" if self.goto else "learn"})
            return {"type": "iteration", "iteration": self.iteration, "state": self.state, "prev_state": prev,
                    "goal": tried, "next_goal": self.goal, "success": success,
                    "mode": self.mode, "attempt_mode": "goto" if self.goto else "learn",
                    "goto": dict(self.goto) if self.goto else None, "maps": self.maps(), "metrics": met}

    def _live(self, t: float) -> dict[str, Any]:
        s = self.geometry["states"][self.state]
        xs = [p[0] for p in s["polygon"]]
        ys = [p[1] for p in s["polygon"]]
        x = (min(xs) + max(xs)) / 2 + 0.05 * math.cos(3 * t)
        y = (min(ys) + max(ys)) / 2 + 0.05 * math.sin(3 * t)
        return {"type": "live", "t": t, "g": s["g"], "tilt": [x, y], "joints": [0.0] * 4}

    async def _broadcast(self, msg: dict[str, Any]) -> None:
        for ws in list(self._clients):
            try:
                await ws.send_json(msg)
            except Exception:
                self._clients.discard(ws)

    async def _run(self) -> None:
        t0 = time.monotonic()
        next_it = t0 + self.period
        while True:
            await asyncio.sleep(0.05)
            now = time.monotonic()
            await self._broadcast(self._live(now - t0))
            if now >= next_it:
                next_it = now + self.period
                if self.mode in ("learning", "goto"):
                    await self._broadcast(self._step())

    async def drop_clients(self, refuse_for: float) -> None:
        """Close every socket and refuse new ones for a while (a daemon restart, say)."""
        self.accept_ws = False
        for ws in list(self._clients):
            self._clients.discard(ws)
            try:
                await ws.close(code=1012)
            except Exception:
                pass
        await asyncio.sleep(refuse_for)
        self.accept_ws = True

    def _event(self, kind: str, detail: str = "") -> None:
        self.events.append({"id": len(self.events) + 1, "time": time.time(), "kind": kind, "detail": detail,
                            "iteration": self.iteration})

    def _target(self, body: dict[str, Any]) -> int:
        if "state" in body:
            return int(body["state"])
        if "posture" in body:
            return self._posture_state(body["posture"])
        raise ValueError("goto needs state, k or posture")

    def preview(self, body: dict[str, Any]) -> dict[str, Any]:
        target = self._target(body)
        p = self.p_reach.get(target, 0.5)
        return {"target": target, "posture": body.get("posture"), "from": self.state, "p_reach": p,
                "max_steps": self.goto_max_steps, "visited": p > 0, "reachable": p >= 0.25,
                "hops": self.hops.get(target)}

    # -- commands, shared by REST and websocket
    def _command(self, cmd: str, body: dict[str, Any]) -> dict[str, Any]:
        with self._lock:
            if cmd not in ("checkpoint", "goto"):
                self._event(cmd)
            if cmd == "pause":
                self.mode = "paused"
            elif cmd == "resume":
                self.mode, self.goto = "learning", None
            elif cmd == "stop":
                self.mode = "stopped"
            elif cmd == "checkpoint":
                return {"ok": True, "path": "runs/fake/checkpoint-%d.npz" % self.iteration}
            elif cmd == "goto":
                if body.get("cancel"):
                    self.mode, self.goto = "learning", None
                else:
                    target = self._target(body)
                    p = self.p_reach.get(target, 0.5)
                    self.mode = "goto"
                    self.goto = {"target": target, "reached": False, "done": False, "reachable": p >= 0.25,
                                 "p_reach": p, "steps": 0, "max_steps": int(body.get("max_steps", self.goto_max_steps)),
                                 "route": list(self.goto_route)}
                    if "posture" in body:
                        self.goto["posture"] = body["posture"]
                    self._event("goto", f"target {target}")
            return {"ok": True, "mode": self.mode}

    def _posture_state(self, name: str) -> int:
        x, y = POSTURES[name]
        best = min(self.geometry["states"],
                   key=lambda s: sum((np.mean([p[i] for p in s["polygon"]]) - v) ** 2 for i, v in enumerate((x, y))))
        return int(best["index"])

    def _build_app(self) -> Any:
        daemon = self

        @asynccontextmanager
        async def lifespan(app: FastAPI):
            task = asyncio.create_task(daemon._run())
            daemon.loop = asyncio.get_running_loop()
            yield
            task.cancel()

        app = FastAPI(lifespan=lifespan)

        async def mutate(cmd: str, request: Request) -> dict[str, Any]:
            auth = request.headers.get("authorization")
            try:
                body = await request.json()
            except Exception:
                body = {}
            daemon.posts.append({"path": request.url.path, "body": body, "auth": auth})
            if auth != f"Bearer {daemon.token}":
                raise HTTPException(401, "missing or wrong token")
            try:
                result = daemon._command(cmd, body or {})
            except (ValueError, KeyError) as exc:
                raise HTTPException(400, str(exc)) from exc
            await daemon._broadcast({"type": "status", **daemon.status()})
            return result

        for cmd in ("pause", "resume", "stop", "checkpoint", "goto"):
            async def endpoint(request: Request, cmd: str = cmd) -> dict[str, Any]:
                return await mutate(cmd, request)
            app.add_api_route(f"/api/{cmd}", endpoint, methods=["POST"])

        @app.get("/api/health")
        async def health() -> dict[str, Any]:
            return {"ok": True}

        @app.get("/api/status")
        async def status() -> dict[str, Any]:
            return daemon.status()

        @app.get("/api/maps")
        async def maps() -> dict[str, Any]:
            return {"geometry": daemon.geometry, **daemon.maps()}

        @app.get("/api/metrics")
        async def metrics(since: int = -1, limit: int = 10_000) -> dict[str, Any]:
            daemon.metric_queries.append(since)
            if daemon.metrics_fail > 0:
                daemon.metrics_fail -= 1
                from fastapi import HTTPException  # noqa: PLC0415

                raise HTTPException(503, "the log is busy")
            if daemon.metrics_empty > 0:
                daemon.metrics_empty -= 1
                return {"metrics": []}
            rows = [m for m in daemon.metrics if m["iteration"] > since]
            return {"metrics": rows[:min(limit, daemon.metrics_limit)]}

        @app.get("/api/goto/preview")
        async def goto_preview(state: int | None = None, posture: str | None = None) -> dict[str, Any]:
            return daemon.preview({"state": state} if state is not None else {"posture": posture})

        @app.get("/api/skills")
        async def skills() -> dict[str, Any]:
            return {"iteration": daemon.iteration, "max_steps": daemon.goto_max_steps, "states": {},
                    "tests": daemon.skills}

        @app.get("/api/attempts")
        async def attempts(limit: int = 80) -> dict[str, Any]:
            return {"run": "current", "attempts": daemon.attempts[::-1][:limit]}

        @app.get("/api/events")
        async def events(limit: int = 200) -> dict[str, Any]:
            return {"events": daemon.events[::-1][:limit], "next": None}

        @app.get("/api/runs")
        async def runs() -> dict[str, Any]:
            first = daemon.metrics[0]["iteration"] if daemon.metrics else None
            out = [{"name": "current", "iterations": len(daemon.metrics), "first": first,
                    "last": daemon.iteration or None, "started": daemon.started if first else None,
                    "ended": time.time() if first else None, "grid": daemon.geometry["kind"]}]
            for name, rows in daemon.archived.items():
                out.append({"name": name, "iterations": len(rows), "first": rows[0]["iteration"],
                            "last": rows[-1]["iteration"], "started": daemon.started - 3600,
                            "ended": daemon.started - 60, "grid": daemon.geometry["kind"]})
            return {"runs": out}

        @app.get("/api/experiments")
        async def experiments() -> dict[str, Any]:
            return {"experiments": []}

        @app.get("/api/runs/{name}/metrics")
        async def run_metrics(name: str, since: int = -1, limit: int = 10_000) -> dict[str, Any]:
            if name not in daemon.archived:
                raise HTTPException(404, f"no run named {name!r}")
            rows = [m for m in daemon.archived[name] if m["iteration"] > since]
            return {"run": name, "metrics": rows[:min(limit, daemon.metrics_limit)]}

        @app.get("/viser-stub")
        async def viser_stub() -> Any:
            from fastapi.responses import HTMLResponse  # noqa: PLC0415

            daemon.viser_loads += 1
            return HTMLResponse("<!doctype html><title>3D</title><p>3D view stub</p>")

        @app.get("/api/config")
        async def config() -> dict[str, Any]:
            return {"viser_url": daemon.viser_url, "grid": daemon.geometry["kind"], "robot": daemon.robot_config,
                    **daemon.learner}

        @app.websocket("/ws")
        async def ws(websocket: WebSocket) -> None:
            if not daemon.accept_ws:
                await websocket.close(code=1013)
                return
            await websocket.accept()
            daemon.ws_tokens.append(websocket.query_params.get("token"))
            given = websocket.query_params.get("token")
            if given is not None and given != daemon.token:  # as server/app.py: after accept, 1008
                await websocket.close(code=1008, reason="wrong token")
                return
            await websocket.send_json({"type": "hello", "boot": daemon.boot, "status": daemon.status(),
                                       "geometry": daemon.geometry, "maps": daemon.maps()})
            daemon._clients.add(websocket)
            try:
                while True:
                    msg = await websocket.receive_json()
                    if msg.get("token") != daemon.token:
                        await websocket.send_json({"type": "error", "detail": "bad token"})
                        continue
                    body = {k: v for k, v in msg.items() if k not in ("cmd", "token")}
                    daemon._command(msg.get("cmd", ""), body)
                    await websocket.send_json({"type": "ack", "cmd": msg.get("cmd")})
                    await daemon._broadcast({"type": "status", **daemon.status()})
            except Exception:
                daemon._clients.discard(websocket)

        app.mount("/", StaticFiles(directory=str(WEB_DIR), html=True), name="web")
        return app

    def call(self, coro: Any, timeout: float = 10) -> Any:
        """Run a coroutine on the server's loop from the test thread."""
        return asyncio.run_coroutine_threadsafe(coro, self.loop).result(timeout)


# ----------------------------------------------------------------------------- the real daemon
REAL_TOKEN = "r" * 32


def sample_skills() -> list[dict[str, Any]]:
    """/api/skills's tests for a brain that believes in some of them (the fake daemon's skills)."""
    def skill(name: str, route: list[str], legs: list[float], visited: bool = True) -> dict[str, Any]:
        return {"name": name, "route": route, "legs": legs, "p": float(np.prod(legs)), "visited": visited}

    return [skill("back->right", ["back", "right"], [0.9]), skill("right->back", ["right", "back"], [0.7]),
            skill("back->left", ["back", "left"], [0.6]), skill("left->back", ["left", "back"], [0.2]),
            skill("back->belly", ["back", "belly"], [0.1]), skill("belly->back", ["belly", "back"], [0.55]),
            skill("roll cw", ["back", "right", "belly", "left", "back"], [0.9, 0.8, 0.9, 0.9]),
            skill("roll ccw", ["back", "left", "belly", "right", "back"], [0.6, 0.1, 0.5, 0.9]),
            skill("back->sitting", ["back", "sitting"], [0.05], visited=False)]


class RealDaemon:
    """``create_app`` over the simulated Bioloid in fast mode, served by a real uvicorn.

    With ``viser=True`` the app's own lifespan starts the 3D view (``server.view_bridge``
    feeding ``server.viser_view.ViserView``) on a free port; ``view`` is that bridge.
    """

    def __init__(self, tmp: Path, grid: str = "5x5", viser: bool = False, **over: Any) -> None:
        from server import run  # noqa: PLC0415
        from server.app import create_app  # noqa: PLC0415
        from server.runtime import Runtime  # noqa: PLC0415
        from server.settings import Settings  # noqa: PLC0415

        values: dict[str, Any] = {"data_dir": tmp, "fast": True, "viser": viser, "token": REAL_TOKEN,
                                  "grid": grid, "viser_port": free_port()}
        values.update(over)
        settings, store, robot, agent, resume, cfg = run.prepare(Settings(**values))
        self.settings = settings
        self.runtime = Runtime(robot, agent, store, settings, resume, agent_config=cfg)
        self.app = create_app(self.runtime, settings)
        self.server = UvicornThread(self.app).start()
        self.url = self.server.url
        self.view = getattr(self.app.state, "view", None)

    def stop(self) -> None:
        self.server.stop()


# ----------------------------------------------------------------------------- screenshots
def make_screenshots(out: Path = ROOT / "docs", seconds: float = 25.0, grid: str = "13x3s") -> None:
    """docs/dashboard.png (1280x800), docs/dashboard-phone.png (390x844) and docs/viser.png from
    the real daemon after ``seconds`` of fast learning:
    ``.venv/bin/python -m tests.test_web_support [seconds] [grid]``.

    The desktop picture includes the embedded 3D view; headless Chromium renders viser's WebGL
    in software, so the picture waits for the frame's canvas to fade in and allows a long
    screenshot. The 3D view also gets its own picture (a smaller viewport).
    The desktop picture compares the run with Experiment 1's spherical 13x3 setting
    (docs/experiments/exp1, ``--compare``)."""
    import tempfile  # noqa: PLC0415

    from playwright.sync_api import sync_playwright  # noqa: PLC0415

    # viser warns about software WebGL (headless has no GPU); not what the picture is for.
    hide = ".mantine-Notifications-root { display: none !important; }"
    with tempfile.TemporaryDirectory() as tmp, sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        exp1 = ROOT / "docs" / "experiments" / "exp1"
        compare = [exp1] if (exp1 / "results.json").exists() else []
        from brain.learner import PRESETS  # noqa: PLC0415
        from server.learner_flags import DEFAULT_LEARNER  # noqa: PLC0415

        # the learner `make run` runs
        d = RealDaemon(Path(tmp) / "dash", grid=grid, viser=True, compare=compare,
                       agent=dict(PRESETS[DEFAULT_LEARNER]))
        try:
            page = b.new_page(viewport={"width": 1280, "height": 800})
            page.goto(d.url + f"/?token={REAL_TOKEN}")
            frame = page.frame_locator("#viser-frame")
            frame.locator("canvas").first.wait_for(timeout=60000)
            time.sleep(seconds)
            frame.locator("body").evaluate(
                "(b, css) => { const s = document.createElement('style'); s.textContent = css; b.appendChild(s); }", hide)
            page.wait_for_function(
                "() => { const c = document.querySelector('#viser-frame').contentDocument.querySelector('canvas');"
                " return c && getComputedStyle(c).opacity === '1'; }", timeout=180000)
            if compare and grid == "13x3s":
                page.wait_for_selector("#compare-exp option[value='0/spherical-13x3']", state="attached", timeout=10000)
                page.select_option("#compare-exp", "0/spherical-13x3")
                time.sleep(4.5)  # until the toast has gone
            # Hover a cell so the picture shows the tooltip too.
            x, y = page.evaluate("window.curiosom.project('mass', 0, 0.35, 0.55)")
            page.mouse.move(x, y)
            time.sleep(0.5)
            page.screenshot(path=str(out / "dashboard.png"), full_page=True, timeout=180000)
            phone = b.new_page(viewport={"width": 390, "height": 844}, is_mobile=True, has_touch=True)
            phone.goto(d.url + f"/?token={REAL_TOKEN}")
            time.sleep(4)
            phone.screenshot(path=str(out / "dashboard-phone.png"))
        finally:
            d.stop()
        d = RealDaemon(Path(tmp) / "view", grid=grid, viser=True)
        try:
            v = b.new_page(viewport={"width": 960, "height": 600})
            v.goto(d.runtime.viser_url)
            v.wait_for_selector("canvas", timeout=60000)
            v.add_style_tag(content=hide)
            # viser fades its canvas in; wait until it is fully drawn (slow in software WebGL)
            v.wait_for_function("getComputedStyle(document.querySelector('canvas')).opacity === '1'", timeout=120000)
            time.sleep(max(4.0, seconds / 4))  # learning goes on: V_S and mass on the tiles
            v.screenshot(path=str(out / "viser.png"), timeout=180000)
        finally:
            d.stop()
        b.close()


if __name__ == "__main__":
    import sys

    make_screenshots(seconds=float(sys.argv[1]) if len(sys.argv) > 1 else 25.0,
                     grid=sys.argv[2] if len(sys.argv) > 2 else "13x3s")
