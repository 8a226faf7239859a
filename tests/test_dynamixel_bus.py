"""DynamixelBus against the AX-12A emulator on a pty, through the real dynamixel-sdk."""
from __future__ import annotations

import asyncio
import logging
import sys
import time
from collections.abc import Iterator

import numpy as np
import pytest
from dynamixel_sdk import PacketHandler, PortHandler

from hardware.dynamixel import (AX12A, DynamixelBus, GentlePortHandler, ServoCheckError,
                                check_latency_timer, decode_error)
from hardware.errors import CommunicationError, DeviceNotConnectedError
from tests.emulators.ax12 import (ERR_OVERHEAT, ERR_OVERLOAD, ERR_VOLTAGE, READ, SYNC_WRITE,
                                  WRITE, AX12Emulator)

IDS = [1, 2, 3, 4, 5, 6]


@pytest.fixture
def emu() -> Iterator[AX12Emulator]:
    e = AX12Emulator(IDS, speed_scale=20).start()
    yield e
    e.stop()


def make_bus(emu: AX12Emulator, ids: list[int] | None = None, plain_sdk: bool = False,
             **kw: object) -> DynamixelBus:
    """A bus on the emulator; ``plain_sdk`` uses the SDK's own PortHandler unchanged."""
    kw.setdefault("reconnect_min_s", 0.05)
    kw.setdefault("reconnect_max_s", 0.2)
    # A generous reply timeout: the emulator thread shares a loaded machine with other tests.
    port = PortHandler(emu.port) if plain_sdk else GentlePortHandler(emu.port, reply_timeout_ms=100)
    return DynamixelBus(port, PacketHandler(1.0), ids or IDS, **kw)  # type: ignore[arg-type]


def run(coro):  # noqa: ANN001, ANN201 - tiny helper
    return asyncio.run(coro)


@pytest.fixture
def quick_thread_switches() -> Iterator[None]:
    """The SDK's own PortHandler waits for a reply in a tight loop that holds the GIL (the reason
    for GentlePortHandler), so the emulator thread in this process can miss the SDK's 34 ms reply
    timeout on a loaded machine (CI once saw four servos "no answer"): let threads switch sooner."""
    before = sys.getswitchinterval()
    sys.setswitchinterval(0.0005)
    yield
    sys.setswitchinterval(before)


def test_connect_configures_every_servo(emu: AX12Emulator, quick_thread_switches: None) -> None:
    # more attempts than the default too: what this test checks is what connect writes
    async def go() -> None:
        bus = make_bus(emu, plain_sdk=True, torque_limit=700, compliance_margin=2, compliance_slope=64,
                       punch=40, retries=6)
        await bus.connect()
        for i in IDS:
            t = emu.servos[i].table
            assert t[AX12A["return_delay_time"].address] == 0, "return delay must be forced to 0"
            assert int.from_bytes(t[34:36], "little") == 700
            assert (t[26], t[27], t[28], t[29]) == (2, 2, 64, 64)
            assert int.from_bytes(t[48:50], "little") == 40
            assert t[24] == 1, "torque on after connect"
        h = bus.health()
        assert [s["model"] for s in h["servos"]] == [12] * len(IDS)
        assert all(s["temperature_limit"] == 70 and s["alarm_shutdown"] == 0x24 for s in h["servos"])
        await bus.close()
        assert all(emu.servos[i].table[24] == 0 for i in IDS), "close turns torque off"
    run(go())


def test_torque_on_holds_present_position_no_jump(emu: AX12Emulator) -> None:
    # A stale goal from an earlier session must not make the limb jump at torque-on.
    emu.servos[2].table[30:32] = (900).to_bytes(2, "little")
    emu.set_present(2, 300)

    async def go() -> None:
        bus = make_bus(emu)
        await bus.connect()
        await asyncio.sleep(0.1)
        pos = await bus.read_positions()
        assert abs(int(pos[1]) - 300) <= 1
        await bus.close()
    run(go())


def test_missing_and_wrong_servos_refused_in_one_message(emu: AX12Emulator) -> None:
    emu.set_model(3, 29)  # an MX-28 where an AX-12A should be
    emu.servos[5].table[6:10] = bytes(4)  # wheel mode
    emu.clear_log()

    async def go() -> None:
        bus = make_bus(emu, ids=IDS + [7, 8])
        with pytest.raises(ServoCheckError) as ei:
            await bus.connect()
        err = ei.value
        assert set(err.problems) == {3, 5, 7, 8}
        msg = str(err)
        assert "4 servo(s)" in msg and "id 3" in msg and "model number 29" in msg
        assert "id 7" in msg and "id 8" in msg and "no answer" in msg and "wheel mode" in msg
        with pytest.raises(DeviceNotConnectedError):
            await bus.read_positions()
    run(go())
    # Refusing to start means no servo was stiffened.
    assert not [w for w in emu.writes_to(24) if w.data == b"\x01"]


def test_unsupported_baudrate_is_a_clear_error(emu: AX12Emulator) -> None:
    async def go() -> None:
        bus = make_bus(emu, baudrate=123456)
        with pytest.raises(CommunicationError, match="123456 bps"):
            await bus.connect()
    run(go())


def test_goal_and_speed_go_out_in_one_sync_write(emu: AX12Emulator) -> None:
    async def go() -> None:
        bus = make_bus(emu)
        await bus.connect()
        emu.clear_log()
        goal = np.array([100, 200, 300, 600, 700, 800])
        speed = np.array([50, 100, 150, 200, 250, 300])
        await bus.write_goal(goal, speed)
        emu.wait_until(lambda: len(emu.instructions) >= 1)
        with emu.lock:
            insts = list(emu.instructions)
        assert insts == [(SYNC_WRITE, 0xFE)], f"expected one broadcast Sync Write, saw {insts}"
        recs = emu.writes_to(30, "sync_write")
        assert [(r.id, int.from_bytes(r.data[:2], "little"), int.from_bytes(r.data[2:], "little"))
                for r in recs] == list(zip(IDS, goal.tolist(), speed.tolist()))
        # The emulated servos move toward the goal over time (speed_scale 20: well within 0.6 s).
        await asyncio.sleep(0.6)
        after = await bus.read_positions()
        assert np.all(np.abs(after - goal) <= 2), after
        await bus.close()
    run(go())


def test_state_is_read_servo_by_servo(emu: AX12Emulator) -> None:
    emu.set_temperature(4, 47)

    async def go() -> None:
        bus = make_bus(emu)
        await bus.connect()
        emu.clear_log()
        st = await bus.read_state()
        with emu.lock:
            insts = list(emu.instructions)
        assert insts == [(READ, i) for i in IDS]
        assert st.temperatures.tolist() == [30, 30, 30, 47, 30, 30]
        assert np.allclose(st.voltages, 12.0)
        assert st.positions.shape == (len(IDS),)
        assert bus.health()["servos"][3]["temperature"] == 47
        await bus.close()
    run(go())


def test_error_bits_decoded_and_counted_per_servo(emu: AX12Emulator) -> None:
    assert decode_error(0x24) == ["overheating", "overload"]
    assert len(decode_error(0x7F)) == 7 and decode_error(0) == []

    async def go() -> None:
        bus = make_bus(emu)
        await bus.connect()
        emu.set_error(2, ERR_OVERLOAD | ERR_VOLTAGE)
        emu.set_temperature(5, 75)  # above the servo's own 70 C limit: overheating bit
        await bus.read_state()
        await bus.read_state()
        by_id = {s["id"]: s for s in bus.health()["servos"]}
        assert by_id[2]["status_errors"] == {"input_voltage": 2, "overload": 2}
        assert by_id[2]["last_error"] == ["input_voltage", "overload"]
        assert by_id[5]["status_errors"] == {"overheating": 2}
        assert all(not by_id[i]["status_errors"] for i in (1, 3, 4, 6))
        assert bus.error_bytes()[5] & ERR_OVERHEAT
        # The alarm-shutdown mask made the servos cut their own torque.
        assert emu.servos[2].table[24] == 0 and emu.servos[5].table[24] == 0
        await bus.close()
    run(go())


def test_retries_are_bounded_and_counted(emu: AX12Emulator) -> None:
    async def go() -> None:
        bus = make_bus(emu, retries=2)
        await bus.connect()
        emu.clear_log()
        emu.drop_replies(4, n=1000)
        t = time.monotonic()
        with pytest.raises(CommunicationError, match=r"servo 4 .*3 attempts: timeout"):
            await bus.read_positions()
        assert time.monotonic() - t < 1.0
        emu.wait_until(lambda: sum(1 for inst, i in emu.instructions if inst == READ and i == 4) >= 4)
        with emu.lock:
            reads_to_4 = sum(1 for inst, i in emu.instructions if inst == READ and i == 4)
        assert reads_to_4 == 4  # 3 attempts, then one more after the resync pause
        assert bus.health()["servos"][3]["comm_errors"] == {"timeout": 4}
        assert bus.read_recoveries == 0
        with emu.lock:
            emu._drop.clear()
        # A corrupted reply is retried and the reading still arrives.
        emu.corrupt_replies(5, n=1)
        pos = await bus.read_positions()
        assert pos.shape == (len(IDS),)
        assert bus.health()["servos"][4]["comm_errors"] == {"corrupt": 1}
        await bus.close()
    run(go())


@pytest.mark.parametrize("fault", ["corrupt", "drop"])
def test_three_bad_replies_in_a_row_cost_one_read_not_a_fault(emu: AX12Emulator, fault: str) -> None:
    # Issue 10: one servo's reply corrupted three times in a row used to exhaust the 3
    # attempts and raise, which the daemon turns into a fault, torque off and a reconnect.
    async def go() -> None:
        bus = make_bus(emu, retries=2)
        await bus.connect()
        clean = []
        for _ in range(3):
            t = time.monotonic()
            await bus.read_state()
            clean.append(time.monotonic() - t)
        (emu.corrupt_replies if fault == "corrupt" else emu.drop_replies)(3, n=3)
        t = time.monotonic()
        st = await bus.read_state()
        took = time.monotonic() - t
        assert st.positions.shape == (len(IDS),) and bus.connected and not bus.lost
        assert bus.read_recoveries == 1
        kind = "corrupt" if fault == "corrupt" else "timeout"
        assert bus.health()["servos"][2]["comm_errors"] == {kind: 3}
        assert bus.health()["read_recoveries"] == 1
        # The cost is three failed exchanges and the pause, well under a second.
        assert took < 1.5, (took, clean)
        print(f"{fault} x3: read_state {took * 1e3:.0f} ms (clean {min(clean) * 1e3:.0f} ms)")
        await bus.close()
    run(go())


def test_torque_off_reaches_every_servo_despite_errors(emu: AX12Emulator) -> None:
    async def go() -> None:
        bus = make_bus(emu)
        await bus.connect()
        assert all(emu.servos[i].table[24] == 1 for i in IDS)
        emu.clear_log()
        emu.drop_replies(3, n=1000)  # deaf to us: never confirms
        emu.corrupt_replies(1, n=1000)
        emu.set_error(6, ERR_OVERLOAD)
        failed = await bus.torque_off()  # must not raise
        assert set(failed) == {1, 3}, failed
        assert emu.wait_until(lambda: all(emu.servos[i].table[24] == 0 for i in IDS)), "every servo must be limp"
        with emu.lock:
            written = {i for inst, i in emu.instructions if inst == WRITE}
        assert written == set(IDS), "each servo is addressed on its own after the broadcast"
        with emu.lock:
            emu._drop.clear()
            emu._corrupt.clear()
        await bus.close()
    run(go())


def test_unplug_gives_fault_mode_then_reconnects_without_spinning(emu: AX12Emulator) -> None:
    async def go() -> None:
        bus = make_bus(emu)
        await bus.connect()
        emu.unplug()
        with pytest.raises(CommunicationError, match="lost"):
            await bus.read_positions()
        assert bus.lost and bus.health()["lost"]
        t = time.monotonic()
        with pytest.raises(CommunicationError, match="reconnecting"):
            await bus.read_state()  # fails fast while lost
        assert time.monotonic() - t < 0.05
        assert (await bus.torque_off())  # reports, does not raise
        cpu0, wall0 = time.process_time(), time.monotonic()
        await asyncio.sleep(1.0)
        cpu = time.process_time() - cpu0
        assert cpu < 0.3 * (time.monotonic() - wall0), f"{cpu:.2f} s CPU in 1 s while unplugged"
        attempts = bus.reconnect_attempts
        assert 2 <= attempts <= 12, f"backoff: {attempts} attempts in ~1 s"
        emu.replug()
        assert await bus.wait_connected(timeout=3.0)
        pos = await bus.read_positions()
        assert pos.shape == (len(IDS),)
        assert bus.reconnects == 1 and not bus.health()["lost"]
        # Torque was on before the loss, so it is restored (holding the present posture).
        assert all(emu.servos[i].table[24] == 1 for i in IDS)
        await bus.close()
    run(go())


def test_latency_timer_check_warns_with_udev_rule(tmp_path, caplog) -> None:  # noqa: ANN001
    (tmp_path / "ttyUSB3").mkdir()
    (tmp_path / "ttyUSB3" / "latency_timer").write_text("16\n")
    (tmp_path / "ttyUSB4").mkdir()
    (tmp_path / "ttyUSB4" / "latency_timer").write_text("1\n")
    with caplog.at_level(logging.WARNING, logger="hardware.dynamixel"):
        assert check_latency_timer("/dev/ttyUSB3", tmp_path) == 16
        assert check_latency_timer("/dev/ttyUSB4", tmp_path) == 1
        assert check_latency_timer("/dev/pts/9", tmp_path) is None
    warnings = [r.getMessage() for r in caplog.records]
    assert len(warnings) == 1
    assert "16 ms" in warnings[0] and 'ATTR{latency_timer}="1"' in warnings[0]



def test_late_replies_are_not_taken_for_later_answers(emu: AX12Emulator) -> None:
    async def go() -> None:
        bus = make_bus(emu, ids=[2])  # reply timeout 100 ms, 3 attempts + 1 after a 20 ms pause
        await bus.connect()
        emu.delay_replies(2, 0.45)  # every answer comes after we gave up on it
        with pytest.raises(CommunicationError, match="servo 2"):
            await bus.read_positions()
        emu.delay_replies(2, 0.0)
        emu.set_temperature(2, 44)
        # The four late 2-byte position replies arrive while we wait for the 8-byte state
        # reply; they have the right id, so only their length gives them away.
        st = await bus.read_state()
        assert st.temperatures.tolist() == [44] and np.allclose(st.voltages, 12.0)
        assert bus.health()["servos"][0]["comm_errors"].get("corrupt", 0) >= 1
        await bus.close()
    run(go())
