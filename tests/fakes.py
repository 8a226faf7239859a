"""Test doubles and builders for the daemon tests.

``FakeRobot`` is a tiny hand-written ``hardware.robot.Robot`` whose faults can be injected
(the simulation cannot be told to lose its bus). ``daemon`` builds the real settings, store,
runtime and app over a robot, as ``curiosom run`` does, for TestClient tests.
"""
from __future__ import annotations

import asyncio
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
from fastapi.testclient import TestClient

from hardware.robot import LiveSample, Observation, Robot, RobotInfo
from server.app import create_app
from server.persistence import robot_identity
from server.runtime import Runtime
from server.settings import Settings


class FakeRobot(Robot):
    """Tilt is a fixed smooth function of the posture, so the agent can learn something.

    Inject faults by setting ``fail_next_move`` (an exception raised by the next move), or
    ``rest_moves`` (that many moves raise it, e.g. ``RestRequired``). Calls are recorded.
    """

    def __init__(self, dim_x: int = 6, name: str = "fake", seed: int = 0) -> None:
        self.info = RobotInfo(name=name, servo_names=tuple(f"s{i}" for i in range(dim_x)),
                              tilt_axes=2, has_g3=False, kind="fake")
        self._w = np.random.default_rng(seed).normal(size=(2, dim_x))
        self.x = np.zeros(dim_x)
        self.t = 0.0
        self.connected = False
        self.torque = False
        self.calls: list[str] = []
        self.fail_next_move: BaseException | None = None
        self.rest_moves = 0
        self.rest_error: BaseException | None = None

    def _tilt(self) -> np.ndarray:
        return np.tanh(self._w @ self.x)

    async def connect(self) -> None:
        self.calls.append("connect")
        self.connected = self.torque = True

    async def close(self) -> None:
        self.calls.append("close")
        self.connected = self.torque = False

    async def observe(self) -> Observation:
        self.calls.append("observe")
        return Observation(x=self.x.copy(), tilt=self._tilt(), t=self.t)

    async def move(self, x: np.ndarray, t_move: float) -> np.ndarray:
        self.calls.append("move")
        if self.fail_next_move is not None:
            exc, self.fail_next_move = self.fail_next_move, None
            raise exc
        if self.rest_moves > 0:
            self.rest_moves -= 1
            assert self.rest_error is not None
            raise self.rest_error
        self.torque = True
        self.x = np.clip(np.asarray(x, dtype=float), -1, 1)
        self.t += t_move
        await asyncio.sleep(0)
        return self.x.copy()

    async def hold(self) -> None:
        self.calls.append("hold")

    async def rest(self, t_rest: float) -> None:
        self.calls.append("rest")
        self.t += t_rest
        await asyncio.sleep(0)

    async def torque_off(self) -> None:
        self.calls.append("torque_off")
        self.torque = False

    def live(self) -> LiveSample:
        return LiveSample(tilt=self._tilt(), joints=self.x.copy(), t=self.t)

    def health(self) -> dict[str, Any]:
        return {"torque": self.torque, "connected": self.connected}


def settings_for(tmp: Path, **over: Any) -> Settings:
    """Test settings: fast, no 3D view, data in ``tmp``."""
    values: dict[str, Any] = {"data_dir": tmp, "fast": True, "viser": False, "token": "t" * 32}
    values.update(over)
    return Settings(**values)


@contextmanager
def daemon(tmp: Path, robot: Robot | None = None, web: bool = False,
           **over: Any) -> Iterator[tuple[TestClient, Runtime]]:
    """A started app (lifespan run) over the simulation, or over ``robot`` when given.

    ``web`` also serves the dashboard (web/) at / as ``curiosom run`` does.
    """
    from server import run

    settings = settings_for(tmp, **over)
    if robot is None:
        settings, store, robot, agent, resume, cfg = run.prepare(settings)
    else:
        store = run.Store(settings.data_dir)
        ident = robot_identity(robot.info)
        resume = store.open_run({"grid": settings.grid, "robot": ident}, fresh=settings.fresh)
        agent, cfg = run.make_agent(settings, robot.info, resume)
    runtime = Runtime(robot, agent, store, settings, resume, agent_config=cfg)
    app = create_app(runtime, settings) if web else create_app(runtime, settings, web_dir=None)
    # A loopback Host, as a browser on the robot PC sends (the app refuses other names).
    with TestClient(app, base_url="http://127.0.0.1") as client:
        yield client, runtime


def auth(settings_or_token: Settings | str) -> dict[str, str]:
    token = settings_or_token if isinstance(settings_or_token, str) else settings_or_token.token
    return {"Authorization": f"Bearer {token}"}
