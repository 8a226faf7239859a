"""``curiosom run``: one asyncio process with the robot, the learning loop and the web API.

Start-up checks (bad settings, a checkpoint that does not fit, a port in use) happen before
anything moves, and end with exit status 2 and one line. SIGTERM/SIGINT: abort the move, hold,
checkpoint, torque off, then close the server; exit 0.
"""
from __future__ import annotations

import argparse
import asyncio
import contextlib
import logging
import signal
import socket
import sqlite3
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from types import SimpleNamespace
from typing import TYPE_CHECKING, Any

import uvicorn

from hardware.errors import BadConfigError
from hardware.robot import Robot, RobotInfo
from server.api_history import experiment_spec
from server.app import create_app
from server.cli import CliError
from server.learner_flags import add_learner_arguments, add_parameter_arguments, add_tilt_axes_argument, with_learner
from server.persistence import (
    CheckpointMismatchError,
    Resume,
    Store,
    load_or_create_token,
    robot_identity,
)
from server.runtime import Runtime
from server.settings import MAX_SPEED, MIN_SPEED, Settings, load_settings

if TYPE_CHECKING:
    from brain import Agent

log = logging.getLogger(__name__)

DEFAULT_ROBOT_CONFIG = Path(__file__).resolve().parent.parent / "hardware" / "configs" / "bioloid.toml"
SHUTDOWN_BUDGET_S = 4.0  # the robot must be safe and the checkpoint written within this


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("run", help="run the daemon: robot, learning loop, dashboard",
                       description="Start the learning daemon and print the dashboard URL.")
    p.add_argument("--robot", choices=["sim", "dynamixel"], default=None, help="backend (default sim)")
    p.add_argument("--config", type=Path, default=None, metavar="FILE",
                   help="TOML settings file, or a robot description (hardware/configs/*.toml)")
    p.add_argument("--data-dir", type=Path, default=None, metavar="DIR",
                   help="checkpoint, log and token (default $STATE_DIRECTORY or $XDG_DATA_HOME/curiosom)")
    p.add_argument("--host", default=None, help="bind address (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=None, help="port (default 8000; 0 picks one)")
    p.add_argument("--fast", action="store_true", default=None, help="simulation not paced to the wall clock")
    p.add_argument("--speed", type=_speed, default=None, metavar="X|fast",
                   help="simulated seconds per real second (default 1, real time); fast: as fast as it goes")
    p.add_argument("--fresh", action="store_true", default=None,
                   help="start a new brain; the old run is moved to DATA_DIR/archive/")
    p.add_argument("--brain", type=Path, default=None, metavar="FILE", help="start from a pre-trained checkpoint")
    p.add_argument("--grid", default=None, help='state grid, e.g. "5x5", "7x7", "13x3s", "5x5x3"')
    p.add_argument("--iterations", type=int, default=None, metavar="N", help="stop after N iterations")
    add_tilt_axes_argument(p)
    p.add_argument("--seed", type=int, default=None, help="seed of the agent and the simulation")
    p.add_argument("--paused", action="store_true", default=None,
                   help="start paused (e.g. to place the robot), resume from the dashboard")
    p.add_argument("--no-viser", dest="viser", action="store_false", default=None, help="no 3D view")
    p.add_argument("--viser-port", type=int, default=None, metavar="PORT", help="port of the 3D view (default 8080)")
    p.add_argument("--compare", type=Path, action="append", default=None, metavar="DIR",
                   help="a `curiosom experiment` output to overlay on the dashboard's charts (repeatable)")
    add_learner_arguments(p, chooser=True)
    add_parameter_arguments(p)
    p.set_defaults(func=cmd_run)


def cmd_run(args: argparse.Namespace) -> int:
    overrides = {k: getattr(args, k) for k in ("robot", "data_dir", "host", "port", "fast", "fresh",
                                               "brain", "grid", "iterations", "seed", "viser", "paused",
                                               "viser_port", "compare")}
    if args.speed == "fast":
        overrides["fast"] = True
    try:
        settings = with_tilt_axes(with_learner(load_settings(args.config, overrides), args), args.tilt_axes)
        if isinstance(args.speed, float):
            if settings.robot != "sim":
                raise BadConfigError("--speed is for the simulator; a real robot moves in real time")
            # The simulator's own pacing factor (robot_options.t_scale), paced again if --fast was set.
            settings = settings.model_copy(update={
                "fast": False, "robot_options": {**settings.robot_options, "t_scale": args.speed}})
        for d in settings.compare:  # before anything starts: a wrong DIR is one line, exit 2
            experiment_spec(d)
        prepared = prepare(settings)
    except BadConfigError as exc:
        raise CliError(str(exc)) from exc
    # Bind before the robot is connected: a port in use must not cost a single movement.
    sock = bind(settings.host, settings.port)
    return asyncio.run(serve(*prepared, sock=sock))


def _speed(text: str) -> float | str:
    if text == "fast":
        return text
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"a number > 0 or 'fast', not {text!r}") from None
    if not (MIN_SPEED <= value <= MAX_SPEED):
        raise argparse.ArgumentTypeError(f"a number in [{MIN_SPEED:g}, {MAX_SPEED:g}] or 'fast', not {text!r}")
    return value


def with_tilt_axes(settings: Settings, axes: int | None) -> Settings:
    """``--tilt-axes``: the simulator's ``robot_options.tilt_axes`` (a real robot's come from its
    description's ``[accelerometer] axes``)."""
    if axes is None:
        return settings
    if settings.robot != "sim":
        raise BadConfigError("--tilt-axes is for the simulator; a real robot's axes are "
                             "[accelerometer] axes in its description")
    return settings.model_copy(update={"robot_options": {**settings.robot_options, "tilt_axes": axes}})


def check_tilt_axes(grid: str, axes: Any) -> None:
    """BadConfigError when the grid cannot read a tilt of ``axes`` axes (docs/algorithm.md L7).

    A malformed grid or axes value is left to the check that names it (AgentConfig, SimRobot).
    """
    from brain.states import tilt_axes_problem

    try:
        problem = tilt_axes_problem(grid, axes) if axes in (2, 3) else None
    except ValueError:
        return
    if problem:
        raise BadConfigError(problem)


def bind(host: str, port: int) -> socket.socket:
    """The listening socket for uvicorn; CliError with one line if it cannot be had."""
    try:
        family = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)[0][0]
        sock = socket.socket(family, socket.SOCK_STREAM)
    except OSError as exc:
        raise CliError(f"cannot listen on {host}:{port}: {exc}") from exc
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # restart while old sockets linger
    try:
        sock.bind((host.strip("[]"), port))
    except OSError as exc:
        sock.close()
        raise CliError(f"cannot listen on {host}:{port}: {exc.strerror}") from exc
    return sock


def make_robot(settings: Settings) -> Robot:
    """The backend named in the settings; ``robot_options`` are its keyword arguments."""
    opts: dict[str, Any] = dict(settings.robot_options)
    if settings.robot == "sim":
        from hardware.sim import SimRobot

        opts.setdefault("seed", settings.seed)
        return SimRobot(paced=not settings.fast, **opts)
    from hardware.real_robot import DynamixelRobot

    return DynamixelRobot.from_config(opts.pop("config", DEFAULT_ROBOT_CONFIG), **opts)


def agent_config(settings: Settings, info: RobotInfo) -> Any:
    """The brain.AgentConfig of this run; BadConfigError for a bad [agent] table."""
    from brain import AgentConfig

    fixed = {"grid", "dim_x"} & set(settings.agent)
    if fixed:
        raise BadConfigError(f"[agent] may not set {sorted(fixed)}: grid is --grid, dim_x is the robot's")
    try:
        return AgentConfig(grid=settings.grid, dim_x=info.dim_x, seed=settings.seed, **settings.agent)
    except (TypeError, ValueError) as exc:
        raise BadConfigError(f"[agent]: {exc}") from exc


def agent_from_checkpoint(header: dict[str, Any], arrays: dict[str, Any], source: Path | None,
                          cfg: Any) -> Agent:
    """The brain in a checkpoint; BadConfigError naming what is missing or wrong in it."""
    from brain import Agent
    from brain.learner import LearnerMismatchError

    try:
        return Agent.from_state(header["agent"], arrays, expect=cfg)
    except LearnerMismatchError as exc:  # a whole brain of another learner: not damaged, no fallback
        raise CheckpointMismatchError(
            f"{source}: {exc}; run with the flags or [agent] options it was made with, or start "
            f"over with --fresh (keeps the old files)") from exc
    except KeyError as exc:
        raise BadConfigError(f"{source}: damaged checkpoint, {exc.args[0]!r} is missing") from exc
    except (ValueError, TypeError, IndexError) as exc:
        raise BadConfigError(f"{source}: damaged checkpoint, {exc}") from exc


def make_agent(settings: Settings, info: RobotInfo, resume: Resume) -> tuple[Agent, dict[str, Any]]:
    """A new agent for this robot, or the one in the checkpoint."""
    from brain import Agent

    cfg = agent_config(settings, info)
    if resume.header is None:
        return Agent(cfg), cfg.to_dict()
    agent = agent_from_checkpoint(resume.header, resume.arrays or {}, resume.source, cfg)
    if settings.agent and agent.config.to_dict() != cfg.to_dict():
        log.warning("resuming: the checkpoint's agent parameters are kept, [agent] is ignored")
    return agent, agent.config.to_dict()


def prepare(settings: Settings) -> tuple[Settings, Store, Robot, Agent, Resume, dict[str, Any]]:
    """Everything that can refuse to start, before anything binds a port or moves a servo.

    A data directory that cannot be written (full, read-only, not ours) is a BadConfigError
    with one line, like every other refused start.
    """
    try:
        return _prepare(settings)
    except (OSError, sqlite3.Error) as exc:
        detail = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
        where = getattr(exc, "filename", None) or settings.data_dir
        raise BadConfigError(f"data directory {settings.data_dir} unusable: {where}: {detail}") from exc


def _prepare(settings: Settings) -> tuple[Settings, Store, Robot, Agent, Resume, dict[str, Any]]:
    if settings.robot == "sim":  # refused before the data directory is created
        check_tilt_axes(settings.grid, settings.robot_options.get("tilt_axes", 2))
    # A bad [agent] table too: dim_x is the robot's, and no other field's check depends on it.
    agent_config(settings, SimpleNamespace(dim_x=1))  # type: ignore[arg-type]
    store = Store(settings.data_dir)
    store.check_writable()
    if settings.token is None:
        settings = settings.model_copy(update={"token": load_or_create_token(store.dir)})
    robot = make_robot(settings)
    cfg = agent_config(settings, robot.info)
    check_tilt_axes(settings.grid, robot.info.tilt_axes)  # a real robot's axes are in its description

    def whole_brain(header: dict[str, Any], arrays: dict[str, Any], path: Path) -> None:
        agent_from_checkpoint(header, arrays, path, cfg)  # a damaged one falls back to .prev

    resume = store.open_run({"grid": settings.grid, "robot": robot_identity(robot.info)},
                            fresh=settings.fresh, brain=settings.brain, validate=whole_brain)
    agent, agent_cfg = make_agent(settings, robot.info, resume)
    store.write_config({"settings": settings.public(), "agent": agent_cfg,
                        "robot": robot_identity(robot.info), "started": time.time(),
                        "resumed_from": str(resume.source) if resume.source else None})
    return settings, store, robot, agent, resume, agent_cfg


class _Server(uvicorn.Server):
    """uvicorn without its signal handling: ours makes the robot safe first."""

    @contextlib.contextmanager
    def capture_signals(self) -> Iterator[None]:
        yield


async def serve(settings: Settings, store: Store, robot: Robot, agent: Agent, resume: Resume,
                agent_cfg: dict[str, Any], sock: socket.socket) -> int:
    loop = asyncio.get_running_loop()
    server: _Server | None = None

    def finish() -> None:
        if server is not None:
            server.should_exit = True

    runtime = Runtime(robot, agent, store, settings, resume, on_finished=finish, agent_config=agent_cfg)
    app = create_app(runtime, settings)
    config = uvicorn.Config(app, host=settings.host, port=settings.port, lifespan="on",
                            log_level="warning", timeout_graceful_shutdown=1, ws_ping_interval=20)
    server = _Server(config)
    stopping: list[asyncio.Task[None]] = []

    async def safe_stop(sig: signal.Signals) -> None:
        log.info("%s: stopping", sig.name)
        try:
            await asyncio.wait_for(runtime.shutdown(), SHUTDOWN_BUDGET_S)
        except Exception:
            log.exception("shutdown did not complete cleanly")
        server.should_exit = True

    def on_signal(sig: signal.Signals) -> None:
        if stopping:  # a second signal: stop waiting for clients
            server.force_exit = True
            return
        stopping.append(loop.create_task(safe_stop(sig)))

    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, on_signal, sig)
    url_task = loop.create_task(_announce(server, settings, sock.getsockname()[1]))
    try:
        await server.serve(sockets=[sock])
    finally:
        url_task.cancel()
        for sig in (signal.SIGTERM, signal.SIGINT):
            loop.remove_signal_handler(sig)
    if stopping:
        await stopping[0]
    return 0


async def _announce(server: uvicorn.Server, settings: Settings, port: int) -> None:
    """Print the dashboard URL (with the token) once the server accepts connections."""
    while not server.started:
        await asyncio.sleep(0.02)
    host = settings.host if ":" not in settings.host else f"[{settings.host}]"
    log.info("learning with %s in %s", "fast simulation" if settings.fast and settings.robot == "sim"
             else settings.robot, settings.data_dir)
    # The one print, after all start-up output (the 3D view's banner, which names its own port,
    # came during the lifespan) and set apart: the line a user (and the tests) look for.
    url = f"curiosom: dashboard at http://{host}:{port}/?token={settings.token}"
    # The URL first in this write: a reader going line by line (select + readline) sees it.
    print(f"{url}\n{'^' * min(len(url), 100)} open this address (the 3D view is embedded in it)\n", flush=True)


if __name__ == "__main__":  # python -m server.run ... behaves like `curiosom run ...`
    from server.cli import main

    sys.exit(main(["run", *sys.argv[1:]]))
