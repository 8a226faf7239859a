"""DynamixelRobot on emulated hardware: the robot contract, motion, tilt, g3 and resting."""
from __future__ import annotations

import asyncio
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from hardware.config import load_config
from hardware.errors import CommunicationError, DeviceNotConnectedError
from hardware.preprocess import stretch_g3, ticks_to_x, x_to_ticks
from hardware.real_robot import DynamixelRobot
from hardware.thermal import RestRequired
from tests.emulators import EmulatedRig, emulated_robot
from tests.emulators.ax12 import ERR_OVERLOAD, READ
from tests.robot_contract import check_robot_contract


@pytest.fixture
def rig(tmp_path: Path) -> Iterator[EmulatedRig]:
    with emulated_robot(tmp_path, speed_scale=20.0) as r:
        yield r


def goals(rig: EmulatedRig) -> np.ndarray:
    with rig.servos.lock:
        return np.array([rig.servos.servos[i].word(30) for i in sorted(rig.servos.servos)])


def torques(rig: EmulatedRig) -> list[int]:
    with rig.servos.lock:
        return [s.table[24] for s in rig.servos.servos.values()]


def test_robot_contract(rig: EmulatedRig) -> None:
    check_robot_contract(lambda seed: DynamixelRobot.from_config(rig.config_path), deterministic=False)


def test_info_readable_while_disconnected(rig: EmulatedRig) -> None:
    robot = DynamixelRobot.from_config(rig.config_path)
    assert robot.info.kind == "dynamixel" and robot.info.dim_x == 18 and robot.info.has_g3
    assert robot.info.servo_names[0] == "r_shoulder_pitch"
    with pytest.raises(DeviceNotConnectedError):
        asyncio.run(robot.move(np.zeros(18), 0.0))


def test_move_sends_clamped_ticks_and_body_follows(rig: EmulatedRig) -> None:
    async def go() -> None:
        robot = DynamixelRobot.from_config(rig.config_path)
        await robot.connect()
        try:
            wish = np.linspace(-1.5, 1.5, 18)
            sent = await robot.move(wish, 0.4)
            assert np.all(np.abs(sent) <= 1.0) and sent[0] == -1.0 and sent[-1] == 1.0
            expected = x_to_ticks(wish, robot.specs)
            assert np.array_equal(goals(rig), expected), "the emulator got what move() said it sent"
            assert np.allclose(ticks_to_x(expected, robot.specs), sent)
            # Every goal stays inside its pair's safe range (mirrored for the right side).
            for s, g in zip(robot.specs, goals(rig)):
                m = 1023 - g if s.mirrored else g
                assert s.x_min <= m <= s.x_max
            await robot.hold()
            await robot.rest(0.1)
            obs = await robot.observe()
            assert np.allclose(obs.x, sent, atol=0.02), obs.x - sent
            assert robot.live().joints is not None
        finally:
            await robot.close()
        assert torques(rig) == [0] * 18
    asyncio.run(go())


def test_tilt_and_g3_come_from_the_devices(rig: EmulatedRig) -> None:
    cfg = load_config(rig.config_path)
    assert cfg.g3 is not None
    idx = cfg.g3_indices()

    async def go() -> None:
        robot = DynamixelRobot.from_config(rig.config_path)
        await robot.connect()
        try:
            rig.accel.set_mg(0, 1000)  # lying on the belly
            for posture, g3_expected in ((cfg.g3.stretched, 1.0), (cfg.g3.bundled, -1.0)):
                x = np.zeros(18)
                x[idx] = posture
                await robot.move(x, 0.3)
                await robot.rest(0.1)
                obs = await robot.observe()
                assert obs.g3 == pytest.approx(stretch_g3(obs.x[idx], np.array(cfg.g3.stretched),
                                                          np.array(cfg.g3.bundled)))
                assert obs.g3 == pytest.approx(g3_expected, abs=0.03)
                assert np.allclose(obs.tilt, [0.0, 1.0], atol=0.01)
            assert obs.extra["temperature"] == [30.0] * 18
        finally:
            await robot.close()
    asyncio.run(go())


@pytest.mark.parametrize("fault", ["hot", "overload"])
def test_fault_rests_with_torque_off_and_resumes(rig: EmulatedRig, fault: str) -> None:
    async def go() -> None:
        robot = DynamixelRobot.from_config(rig.config_path)
        await robot.connect()
        try:
            await robot.move(np.zeros(18), 0.1)
            if fault == "hot":
                rig.servos.set_temperature(5, 64)  # above the config's 60 C, below the servo's 70
            else:
                rig.servos.set_error(5, ERR_OVERLOAD)
            await robot.observe()
            assert torques(rig) == [0] * 18, "resting means limp on every servo"
            with pytest.raises(RestRequired) as ei:
                await robot.move(np.full(18, 0.5), 0.1)
            d = ei.value.decision
            assert d.action == "cooldown" and d.hot == (5,) and d.resume_at is not None
            assert robot.health()["fault"].startswith("cooldown")
            await robot.hold()  # must not re-stiffen a resting robot
            assert torques(rig) == [0] * 18
            # Cooling down: still refused while warm...
            rig.servos.set_temperature(5, 55)
            rig.servos.set_error(5, 0)
            await asyncio.sleep(0.6)  # past min_cooldown_s = 0.5
            with pytest.raises(RestRequired, match="not below"):
                await robot.move(np.full(18, 0.5), 0.1)
            # ... and resumed when every servo is below resume_below_c.
            rig.servos.set_temperature(5, 40)
            sent = await robot.move(np.full(18, 0.5), 0.2)
            assert torques(rig) == [1] * 18
            assert np.array_equal(goals(rig), x_to_ticks(sent, robot.specs))
            assert robot.health()["fault"] is None
            assert robot.health()["thermal"]["episodes"] == 1
        finally:
            await robot.close()
    asyncio.run(go())


def test_scheduled_rest_after_n_iterations(tmp_path: Path) -> None:
    over = {"thermal": {"rest_every": 3, "rest_seconds": 0.4}}
    with emulated_robot(tmp_path, overrides=over) as rig:
        async def go() -> None:
            robot = DynamixelRobot.from_config(rig.config_path)
            await robot.connect()
            try:
                for _ in range(3):
                    await robot.move(np.zeros(18), 0.0)
                t0 = time.monotonic()
                with pytest.raises(RestRequired) as ei:
                    await robot.move(np.zeros(18), 0.0)
                assert ei.value.decision.action == "rest"
                assert ei.value.decision.resume_at == pytest.approx(t0 + 0.4, abs=0.1)
                assert torques(rig) == [0] * 18
                await asyncio.sleep(0.45)
                await robot.move(np.zeros(18), 0.0)
                assert robot.iteration == 4
            finally:
                await robot.close()
        asyncio.run(go())


def test_connect_refuses_without_accelerometer(tmp_path: Path) -> None:
    with emulated_robot(tmp_path, overrides={"accelerometer": {"ready_timeout_s": 0.3}}) as rig:
        rig.accel.unplug()

        async def go() -> None:
            robot = DynamixelRobot.from_config(rig.config_path)
            with pytest.raises(CommunicationError, match="accelerometer"):
                await robot.connect()
        asyncio.run(go())
        assert torques(rig) == [0] * 18, "no servo stiffens when the sensor is missing"


def test_bus_unplug_is_reported_and_recovered(rig: EmulatedRig) -> None:
    async def go() -> None:
        robot = DynamixelRobot.from_config(rig.config_path)
        await robot.connect()
        try:
            rig.servos.unplug()
            with pytest.raises(CommunicationError):
                await robot.observe()
            assert robot.health()["fault"] == "servo bus lost"
            await robot.torque_off()  # must not raise
            rig.servos.replug()
            assert await robot.bus.wait_connected(timeout=3.0)
            obs = await robot.observe()
            assert obs.x.shape == (18,) and robot.health()["fault"] is None
        finally:
            await robot.close()
    asyncio.run(go())


def reads_of(rig: EmulatedRig) -> int:
    with rig.servos.lock:
        return sum(1 for inst, _ in rig.servos.instructions if inst == READ)


@pytest.mark.parametrize("overlap", [True, False])
def test_observation_is_read_at_the_end_of_the_rest(rig: EmulatedRig, overlap: bool) -> None:
    # Issue 10: the 18 state reads of observe() came after t_rest. With overlap they run in
    # the last part of the rest window, so observe() itself sends nothing on the bus.
    async def go() -> None:
        robot = DynamixelRobot.from_config(rig.config_path, overlap=overlap)
        await robot.connect()
        try:
            for _ in range(2):
                sent = await robot.move(np.full(18, 0.3), 0.2)
                await robot.hold()
                await robot.rest(0.3)
                rig.servos.clear_log()
                obs = await robot.observe()
                assert reads_of(rig) == (0 if overlap else 18)
                assert np.allclose(obs.x, sent, atol=0.02)
            # Anything between the rest and the observation makes it read afresh.
            await robot.rest(0.1)
            await robot.hold()
            rig.servos.clear_log()
            await robot.observe()
            assert reads_of(rig) >= 18
        finally:
            await robot.close()
    asyncio.run(go())


def test_a_failed_read_at_the_end_of_the_rest_is_reported_by_observe(rig: EmulatedRig) -> None:
    async def go() -> None:
        robot = DynamixelRobot.from_config(rig.config_path)
        await robot.connect()
        try:
            await robot.move(np.zeros(18), 0.1)
            await robot.hold()
            rig.servos.remove(5)
            await robot.rest(0.2)  # the rest itself completes
            with pytest.raises(CommunicationError, match="servo 5"):
                await robot.observe()
        finally:
            await robot.close()
    asyncio.run(go())


def test_bus_work_overlaps_the_move_and_rest_windows(tmp_path: Path) -> None:
    # Every reply 15 ms late: a hold and an observation cost 18 x 15 ms = 0.27 s each. With
    # overlap the iteration lasts t_move + t_rest; without, both come on top (plus polls).
    # Compared against each other, not against a fixed time, on the same emulated bus.
    async def iteration(robot: DynamixelRobot) -> float:
        t = time.monotonic()
        await robot.move(np.zeros(18), 0.3)
        await robot.hold()
        await robot.rest(0.7)
        await robot.observe()
        return time.monotonic() - t

    def period(overlap: bool) -> float:
        with emulated_robot(tmp_path / str(overlap)) as rig:
            async def go() -> float:
                robot = DynamixelRobot.from_config(rig.config_path, overlap=overlap)
                await robot.connect()
                rig.servos.set_noise(delay_s=0.015)
                try:
                    await iteration(robot)  # the first one learns how long a read takes
                    return await iteration(robot)
                finally:
                    rig.servos.set_noise()
                    await robot.close()
            return asyncio.run(go())
    plain, overlapped = period(False), period(True)
    print(f"iteration with 15 ms replies: {plain:.3f} s plain, {overlapped:.3f} s overlapped")
    assert plain - overlapped > 0.3, (plain, overlapped)
