"""The E-stop interlock between the daemon and a robot backend.

The daemon owns one ``MotionPermit`` and hands it to the robot (``Robot.set_motion_permit``).
An E-stop revokes it at once, from the event loop; a person's resume grants it again. A backend
that talks to the servos from a worker thread checks it right before every write that can make
a servo move or stiffen (torque on, a goal position), so a stop that lands in the middle of a
connect, a reconnect or a move blocks every such write that was not yet sent. Torque off is
never checked: it is always allowed.
"""
from __future__ import annotations

import threading

from hardware.errors import CuriosomError


class MotionInhibitedError(CuriosomError):
    """A torque-on or goal write was refused because the E-stop is engaged."""


class MotionPermit:
    """A thread-safe flag: may servos get torque or a goal right now?"""

    def __init__(self, granted: bool = True) -> None:
        self._granted = threading.Event()
        if granted:
            self._granted.set()

    @property
    def granted(self) -> bool:
        return self._granted.is_set()

    def grant(self) -> None:
        self._granted.set()

    def revoke(self) -> None:
        self._granted.clear()

    def check(self, what: str) -> None:
        """Raise MotionInhibitedError unless granted; call right before the write."""
        if not self._granted.is_set():
            raise MotionInhibitedError(f"{what} refused: the E-stop is engaged")
