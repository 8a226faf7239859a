"""The one async robot contract that the learning loop and the daemon use for every backend.

A backend is the MuJoCo simulation (``hardware.sim``), the Dynamixel bus plus Arduino
accelerometer (``hardware.dynamixel``), or a test fake. All pass ``tests/robot_contract.py``.

Coordinates (thesis section 2.3):
- ``x``: the direct coordinate, one value per servo in [-1, 1], after right-side mirroring and
  rescaling of each symmetric pair's safe range (``hardware.preprocess``).
- ``tilt``: the filtered accelerometer reading rescaled to [-1, 1] per axis, 2 axes
  (thesis) or 3 (the optional 3-axis sensor of section 6.2.1). Back is about (0, -1),
  belly (0, +1), left side (-1, 0.2), right side (+1, 0.2), sitting (0, -0.14).
- ``g3``: the optional stretched-out parameter of eq 2.44, or None.
The mapping from (tilt, g3) to the global coordinate g of a state space lives in ``brain.states``.
"""
from __future__ import annotations

import abc
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hardware.interlock import MotionPermit


@dataclass(frozen=True)
class RobotInfo:
    """What a robot is, readable while it is disconnected."""

    name: str
    servo_names: tuple[str, ...]
    tilt_axes: int = 2
    has_g3: bool = True
    kind: str = "sim"  # "sim", "dynamixel" or "fake"

    @property
    def dim_x(self) -> int:
        return len(self.servo_names)


@dataclass
class Observation:
    """One resting reading: what the robot reports after t_rest."""

    x: np.ndarray  # measured posture, shape (dim_x,), in [-1, 1]
    tilt: np.ndarray  # shape (tilt_axes,), in [-1, 1]
    g3: float | None = None
    joints: np.ndarray | None = None  # joint angles in radians, for the 3D view
    t: float = 0.0  # robot clock, seconds
    extra: dict[str, Any] = field(default_factory=dict)  # backend-specific (ground truth in sim)


@dataclass
class LiveSample:
    """A fast snapshot for the 10 Hz stream; never blocks on the bus."""

    tilt: np.ndarray
    joints: np.ndarray | None
    t: float


class Robot(abc.ABC):
    """Async robot. Every method may be awaited from the daemon's single event loop."""

    info: RobotInfo
    motion_permit: MotionPermit | None = None  # the daemon's E-stop interlock, if given

    def set_motion_permit(self, permit: MotionPermit) -> None:
        """Take the daemon's E-stop interlock; a backend that writes to servos from another
        thread checks it right before every torque-on or goal write (hardware.interlock)."""
        self.motion_permit = permit

    @abc.abstractmethod
    async def connect(self) -> None:
        """Open devices, check them, and turn torque on."""

    @abc.abstractmethod
    async def close(self) -> None:
        """Turn torque off (on every servo, even faulty ones) and release devices."""

    @abc.abstractmethod
    async def observe(self) -> Observation:
        """Read the current posture x, tilt and g3."""

    @abc.abstractmethod
    async def move(self, x: np.ndarray, t_move: float) -> np.ndarray:
        """Command posture ``x`` and let the servos move for ``t_move`` seconds.

        Returns the posture actually sent, after clamping to [-1, 1] and the safe limits.
        """

    @abc.abstractmethod
    async def hold(self) -> None:
        """Hold the current position (goal := present), as the thesis does after t_move."""

    @abc.abstractmethod
    async def rest(self, t_rest: float) -> None:
        """Wait ``t_rest`` seconds for the body to settle before a reading."""

    @abc.abstractmethod
    async def torque_off(self) -> None:
        """Turn torque off on every servo. Must not raise for a partly faulty bus."""

    @abc.abstractmethod
    def live(self) -> LiveSample:
        """Latest tilt and joint angles for streaming; cheap and non-blocking."""

    def health(self) -> dict[str, Any]:
        """Backend health for /api/status (temperatures, error counts, divergences...)."""
        return {}
