"""The real Bioloid: AX-12A bus + Arduino accelerometer behind the one ``Robot`` contract.

Build it from a TOML file with ``DynamixelRobot.from_config("hardware/configs/bioloid.toml")``,
or pass a ``DynamixelBus`` and an ``Accelerometer`` in (tests do, with emulated devices).

Resting and faults: a ``hardware.thermal.ThermalGuard`` sees every temperature reading and the
status error bits. When it says "cooldown" or "rest", the robot turns torque off (or holds, per
config) and ``move()`` raises ``RestRequired`` (a ``ServoFaultError``) carrying the decision,
until the guard says "ok"; the next ``move()`` then takes hold of the present posture, turns
torque back on and carries on. ``health()["thermal"]`` shows the state for /api/status.

Timing of one iteration (``overlap=True``, the default): the AX-12A has no bulk read, so a hold
and an observation cost 18 exchanges each, which on a slow bus (late or lost replies) would
come on top of t_move + t_rest. Instead the rest window is counted from the end of the move
window, so the hold's exchanges run inside it; the state is read in the last part of t_rest
(started ``observe_lead_s`` before its end, learnt from recent reads) so that ``observe()``
finds it ready; and live-view polls read servo by servo up to a deadline, so none runs past
the window it sits in. ``overlap=False`` restores the plain sequence: rest starts when
``rest()`` is called, ``observe()`` reads after it, polls finish whatever the deadline.
"""
from __future__ import annotations

import asyncio
import logging
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from hardware.accelerometer import Accelerometer
from hardware.config import RobotConfig, load_config
from hardware.dynamixel import BusState, DynamixelBus, GentlePortHandler
from hardware.errors import CommunicationError
from hardware.interlock import MotionPermit
from hardware.preprocess import stretch_g3, ticks_to_rad, ticks_to_x, x_to_ticks
from hardware.robot import LiveSample, Observation, Robot, RobotInfo
from hardware.thermal import RestRequired, ThermalDecision, ThermalGuard

log = logging.getLogger(__name__)

READ_HISTORY = 10  # state reads remembered to time the next one
READ_GUARD_S = 0.005  # slack on top of the slowest recent read
PREFETCH_FRESH_S = 0.5  # a state read at the end of a rest serves an observe() this soon after it


def build_bus(cfg: RobotConfig, port: str | None = None) -> DynamixelBus:
    """A ``DynamixelBus`` on the real dynamixel-sdk objects for this config."""
    from dynamixel_sdk import PacketHandler

    m = cfg.motion
    return DynamixelBus(
        GentlePortHandler(port or cfg.bus.port, cfg.bus.reply_timeout_ms),
        PacketHandler(cfg.bus.protocol), cfg.ids, cfg.names,
        baudrate=cfg.bus.baudrate, retries=cfg.bus.retries, moving_speed=m.moving_speed,
        torque_limit=m.torque_limit, compliance_margin=m.compliance_margin,
        compliance_slope=m.compliance_slope, punch=m.punch,
        temperature_limit_c=cfg.thermal.temperature_limit_c,
        reconnect_min_s=cfg.bus.reconnect_min_s, reconnect_max_s=cfg.bus.reconnect_max_s)


def build_guard(cfg: RobotConfig) -> ThermalGuard:
    t = cfg.thermal
    return ThermalGuard(t.temperature_limit_c, t.resume_below_c, t.min_cooldown_s,
                        t.rest_every, t.rest_seconds)


class DynamixelRobot(Robot):
    """Bioloid Premium with 18 AX-12A servos and a 2-axis accelerometer (thesis section 3.1)."""

    def __init__(self, config: RobotConfig, bus: DynamixelBus, accel: Accelerometer,
                 guard: ThermalGuard | None = None, clock: Callable[[], float] = time.monotonic,
                 *, overlap: bool = True) -> None:
        if bus.ids != config.ids:
            raise ValueError(f"bus ids {bus.ids} differ from config ids {config.ids}")
        self.config = config
        self.bus = bus
        self.accel = accel
        self.guard = guard or build_guard(config)
        self.clock = clock
        self.specs = config.servo_specs()
        self._g3_idx = config.g3_indices()
        self._g3 = config.g3
        self.info = RobotInfo(name=config.name, servo_names=tuple(config.names),
                              tilt_axes=config.accelerometer.axes, has_g3=config.g3 is not None,
                              kind="dynamixel")
        self.iteration = 0  # moves sent, for the rest schedule
        self._last_state: BusState | None = None
        self._poll_s = 1.0 / config.bus.live_poll_hz if config.bus.live_poll_hz > 0 else 0.0
        self.overlap = overlap
        self._reply_timeout_s = config.bus.reply_timeout_ms / 1000.0
        self._move_end: float | None = None  # end of the last completed move window
        self._prefetch: tuple[float, BusState | CommunicationError] | None = None  # (rest end, reading)
        self._read_s: deque[float] = deque(maxlen=READ_HISTORY)  # recent state-read durations

    @classmethod
    def from_config(cls, path: str | Path | RobotConfig, *, servo_port: str | None = None,
                    accel_port: str | None = None, overlap: bool = True) -> DynamixelRobot:
        """The robot described by a TOML file (ports may be overridden)."""
        cfg = path if isinstance(path, RobotConfig) else load_config(path)
        if accel_port:
            cfg = cfg.model_copy(update={"accelerometer": cfg.accelerometer.model_copy(update={"port": accel_port})})
        return cls(cfg, build_bus(cfg, servo_port), Accelerometer(cfg.accelerometer), overlap=overlap)

    # -- lifetime -------------------------------------------------------------------------------
    def set_motion_permit(self, permit: MotionPermit) -> None:
        super().set_motion_permit(permit)
        self.bus.motion_permit = permit

    async def connect(self) -> None:
        # Sensor first: if it is missing we fail before any servo stiffens.
        await self.accel.connect()
        try:
            await self.bus.connect(torque=True)
            self._last_state = await self._read_state()
        except BaseException:
            await self.bus.close()
            await self.accel.close()
            raise

    async def close(self) -> None:
        await self.bus.close()  # torque off on every servo that answers, then release
        await self.accel.close()

    # -- observing ------------------------------------------------------------------------------
    def _g3_of(self, x: np.ndarray) -> float | None:
        if self._g3 is None:
            return None
        return stretch_g3(x[self._g3_idx], np.asarray(self._g3.stretched), np.asarray(self._g3.bundled))

    async def _read_state(self) -> BusState:
        """One state read of every servo, timed so the next one can start early enough."""
        t0 = self.clock()
        state = await self.bus.read_state()
        self._read_s.append(self.clock() - t0)
        return state

    @property
    def observe_lead_s(self) -> float:
        """How long before the end of t_rest the observation's state read starts: the slowest
        of the recent reads plus a little slack (18 exchanges of about 1 ms before any read)."""
        slowest = max(self._read_s) if self._read_s else 0.002 * len(self.bus.ids)
        return slowest + READ_GUARD_S

    def _take_prefetch(self) -> BusState | None:
        """The state read at the end of the last rest, if that rest just ended."""
        pre, self._prefetch = self._prefetch, None
        if pre is None:
            return None
        rest_end, got = pre
        if self.clock() - rest_end > PREFETCH_FRESH_S:
            return None  # something came between the rest and this observe: read again
        if isinstance(got, CommunicationError):
            raise got
        return got

    async def observe(self) -> Observation:
        state = self._take_prefetch() or await self._read_state()
        self._last_state = state
        await self._check_thermal(state)
        tilt = self.accel.read()
        x = ticks_to_x(state.positions, self.specs)
        return Observation(
            x=x, tilt=tilt, g3=self._g3_of(x), joints=ticks_to_rad(state.positions), t=self.clock(),
            extra={"ticks": state.positions.tolist(), "temperature": state.temperatures.tolist(),
                   "load": state.loads.tolist(), "voltage": state.voltages.tolist(),
                   "thermal": self.guard.current.action})

    # -- thermal policy -------------------------------------------------------------------------
    def _decide(self, state: BusState) -> ThermalDecision:
        temps = {i: float(t) for i, t in zip(self.bus.ids, state.temperatures)}
        return self.guard.decide(temps, self.bus.error_bytes(), self.clock(), self.iteration)

    async def _enter_rest(self, d: ThermalDecision) -> None:
        log.warning("servos need rest (%s): %s; %s", d.action, d.reason,
                    "torque off" if self.config.thermal.on_fault == "torque_off" else "holding")
        if self.config.thermal.on_fault == "torque_off":
            await self.bus.torque_off()
        else:
            await self.bus.hold()

    async def _check_thermal(self, state: BusState) -> ThermalDecision:
        was_ok = self.guard.current.ok
        d = self._decide(state)
        if was_ok and not d.ok:
            await self._enter_rest(d)
        return d

    async def _gate(self) -> None:
        """Before a move: raise RestRequired while resting; resume cleanly when allowed."""
        if self.guard.current.ok:
            state = self._last_state
            if state is None:
                state = self._last_state = await self._read_state()
            d = await self._check_thermal(state)
            if not d.ok:
                raise RestRequired(d)
            return
        # Resting: judge on fresh temperatures, not on the ones that started the rest.
        state = self._last_state = await self._read_state()
        d = self._decide(state)
        if not d.ok:
            raise RestRequired(d)
        log.info("servos rested; resuming")
        await self.bus.torque_on()  # goal := present, then torque on: no jump

    # -- moving ---------------------------------------------------------------------------------
    async def move(self, x: np.ndarray, t_move: float) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        if x.shape != (self.info.dim_x,):
            raise ValueError(f"posture needs shape ({self.info.dim_x},), got {x.shape}")
        ticks = x_to_ticks(x, self.specs)  # clamps to [-1, 1] and the safe ranges; rejects NaN
        self._move_end = self._prefetch = None
        await self._gate()
        await self.bus.write_goal(ticks)
        self.iteration += 1
        end = self.clock() + max(0.0, t_move)
        await self._wait_until(end, polls_until=end)
        self._move_end = end  # only a whole move window anchors the rest that follows
        return ticks_to_x(ticks, self.specs)  # what was sent, after clamping and rounding

    async def hold(self) -> None:
        self._prefetch = None
        if not self.guard.current.ok and self.config.thermal.on_fault == "torque_off":
            return  # writing a goal would switch torque back on (AX-12A does that) mid-rest
        await self.bus.hold()

    async def rest(self, t_rest: float) -> None:
        t_rest = max(0.0, t_rest)
        if not self.overlap:
            self._move_end = None
            end = self.clock() + t_rest
            await self._wait_until(end, polls_until=end)
            return
        # The rest window starts where the move window ended: the hold ran inside it.
        start = self._move_end if self._move_end is not None else self.clock()
        self._move_end = None
        end = start + t_rest
        read_at = max(start, end - self.observe_lead_s)
        # A poll that lost a reply may run one reply timeout (plus its retry) past its deadline.
        await self._wait_until(read_at, polls_until=read_at - 2 * self._reply_timeout_s)
        try:
            state: BusState | CommunicationError = await self._read_state()
        except CommunicationError as exc:
            state = exc  # observe() reports it
        self._prefetch = (end, state)
        await self._wait_until(end, polls_until=None)

    async def _wait_until(self, end: float, polls_until: float | None) -> None:
        """Sleep until ``end``, polling present positions for the live view until ``polls_until``.

        With ``overlap`` a poll reads servo by servo and stops at ``polls_until``, so it never
        delays what comes after the window; without, a poll runs to the end, as it used to.
        """
        while True:
            now = self.clock()
            left = end - now
            if left <= 0:
                return
            if not self._poll_s or polls_until is None or now >= polls_until:
                await asyncio.sleep(left)
                return
            await asyncio.sleep(min(self._poll_s, left))
            if self.clock() < polls_until:
                try:
                    await self.bus.read_positions(deadline=polls_until if self.overlap else None)
                except CommunicationError as exc:  # the next real call will report it
                    log.debug("live poll: %s", exc)
                    polls_until = None  # no more polls in this window

    async def torque_off(self) -> None:
        self._move_end = self._prefetch = None  # a limp body: no rest or reading carries over
        await self.bus.torque_off()

    # -- streaming and status -------------------------------------------------------------------
    def live(self) -> LiveSample:
        pos = self.bus.last_positions
        return LiveSample(tilt=self.accel.latest, joints=None if pos is None else ticks_to_rad(pos),
                          t=self.clock())

    def health(self) -> dict[str, Any]:
        th = self.guard.as_dict()
        ra = th.get("resume_at")
        th["resume_in_s"] = None if ra is None else max(0.0, float(ra) - self.clock())  # type: ignore[arg-type]
        fault = None
        if self.bus.lost:
            fault = "servo bus lost"
        elif self.accel.started and not self.accel.connected:
            fault = "accelerometer lost"
        elif not self.guard.current.ok:
            fault = f"{self.guard.current.action}: {self.guard.current.reason}"
        return {"kind": "dynamixel", "iteration": self.iteration, "fault": fault, "thermal": th,
                "bus": self.bus.health(), "accelerometer": self.accel.health()}
