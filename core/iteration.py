"""The robot's half of one learning iteration (thesis section 3.2.6), in one place.

An iteration is: step 1, observe (tilt, g3 and the servo positions) and turn the sensors into
global coordinates ``g = space.global_from_sensors(tilt, g3)``; steps 2-7, ``agent.step(x, g)``
(``brain``); steps 8-11, move to the chosen posture for t_move, hold, and rest for t_rest. The
daemon (``server.runtime``), offline training (``lab.train``) and the go-to tests
(``lab.evaluate``) all run these two functions around their ``agent.step``.
"""
from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np


def _no_mark(phase: str) -> None:
    pass


async def act(robot: Any, x_target: np.ndarray, t_move: float, t_rest: float,
              mark: Callable[[str], None] = _no_mark, on_moved: Callable[[], None] | None = None) -> np.ndarray:
    """Steps 8-11: move to ``x_target`` for ``t_move``, hold, rest ``t_rest``; returns what was sent.

    ``mark`` is told each phase as it starts; ``on_moved`` runs once the robot took the move.
    """
    mark("move")
    x_sent = await robot.move(x_target, t_move)
    if on_moved is not None:
        on_moved()
    mark("hold")
    await robot.hold()
    mark("rest")
    await robot.rest(t_rest)
    return x_sent


async def observe(robot: Any, space: Any, mark: Callable[[str], None] = _no_mark) -> tuple[Any, np.ndarray]:
    """Step 1: an observation and its global coordinates."""
    mark("observe")
    obs = await robot.observe()
    return obs, np.asarray(space.global_from_sensors(obs.tilt, obs.g3), dtype=float)
