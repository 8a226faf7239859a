"""The real Bioloid: AX-12A bus + Arduino accelerometer behind the one ``Robot`` contract.

Build it from a TOML file with ``DynamixelRobot.from_config("hardware/configs/bioloid.toml")``,
or pass a ``DynamixelBus`` and an ``Accelerometer`` in (tests do, with emulated devices).

Resting and faults: a ``hardware.thermal.ThermalGuard`` sees every temperature reading and the
status error bits. When it says "cooldown" or "rest", the robot turns torque off (or holds, per
config) and ``move()`` raises ``RestRequired`` (a ``ServoFaultError``) carrying the decision,
until the guard says "ok"; the next ``move()`` then takes hold of the present posture, turns
torque back on and carries on. ``health()["thermal"]`` shows the state for /api/status.
"""
from __future__ import annotations

import asyncio
import logging
import time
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
                 guard: ThermalGuard | None = None, clock: Callable[[], float] = time.monotonic) -> None:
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

    @classmethod
    def from_config(cls, path: str | Path | RobotConfig, *, servo_port: str | None = None,
                    accel_port: str | None = None) -> DynamixelRobot:
        """The robot described by a TOML file (ports may be overridden)."""
        cfg = path if isinstance(path, RobotConfig) else load_config(path)
        if accel_port:
            cfg = cfg.model_copy(update={"accelerometer": cfg.accelerometer.model_copy(update={"port": accel_port})})
        return cls(cfg, build_bus(cfg, servo_port), Accelerometer(cfg.accelerometer))

    # -- lifetime -------------------------------------------------------------------------------
    def set_motion_permit(self, permit: MotionPermit) -> None:
        super().set_motion_permit(permit)
        self.bus.motion_permit = permit

    async def connect(self) -> None:
        # Sensor first: if it is missing we fail before any servo stiffens.
        await self.accel.connect()
        try:
            await self.bus.connect(torque=True)
            self._last_state = await self.bus.read_state()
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

    async def observe(self) -> Observation:
        state = await self.bus.read_state()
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
                state = self._last_state = await self.bus.read_state()
            d = await self._check_thermal(state)
            if not d.ok:
                raise RestRequired(d)
            return
        # Resting: judge on fresh temperatures, not on the ones that started the rest.
        state = self._last_state = await self.bus.read_state()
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
        await self._gate()
        await self.bus.write_goal(ticks)
        self.iteration += 1
        await self._wait(t_move)
        return ticks_to_x(ticks, self.specs)  # what was sent, after clamping and rounding

    async def hold(self) -> None:
        if not self.guard.current.ok and self.config.thermal.on_fault == "torque_off":
            return  # writing a goal would switch torque back on (AX-12A does that) mid-rest
        await self.bus.hold()

    async def rest(self, t_rest: float) -> None:
        await self._wait(t_rest)

    async def _wait(self, seconds: float) -> None:
        """Sleep, polling present positions for the live view when configured."""
        end = self.clock() + max(0.0, seconds)
        while True:
            left = end - self.clock()
            if left <= 0:
                return
            if not self._poll_s:
                await asyncio.sleep(left)
                return
            await asyncio.sleep(min(self._poll_s, left))
            if end - self.clock() > 0:
                try:
                    await self.bus.read_positions()
                except CommunicationError as exc:  # the next real call will report it
                    log.debug("live poll: %s", exc)
                    await asyncio.sleep(max(0.0, end - self.clock()))
                    return

    async def torque_off(self) -> None:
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
