"""The accelerometer line protocol and reader, against the emulated Arduino on a pty."""
from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Callable, Iterator

import numpy as np
import pytest

from hardware.accelerometer import Accelerometer, DeviceMessage, LineParser, Ready, Sample
from hardware.config import AccelConfig
from hardware.errors import CommunicationError, DeviceNotConnectedError
from tests.emulators.arduino import ArduinoAccelEmulator, sample_line


def cfg(port: str, **kw: object) -> AccelConfig:
    base: dict[str, object] = dict(port=port, ready_timeout_s=1.0, stale_after_s=0.3,
                                   reconnect_min_s=0.05, reconnect_max_s=0.2)
    base.update(kw)
    return AccelConfig(**base)  # type: ignore[arg-type]


async def until(pred: Callable[[], bool], timeout: float = 3.0) -> bool:
    """Poll a condition: timings on a shared, loaded CI machine vary."""
    end = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > end:
            return False
        await asyncio.sleep(0.01)
    return True


@pytest.fixture
def board() -> Iterator[ArduinoAccelEmulator]:
    b = ArduinoAccelEmulator((250, -500), rate_hz=200).start()
    yield b
    b.stop()


# -- the parser ---------------------------------------------------------------------------------

def test_parser_reads_lines_split_anywhere() -> None:
    stream = b"READY curiosom-accel 1 k=4\n" + sample_line([12, -34]) + sample_line([0, 1000])
    p = LineParser()
    events = [ev for b in stream for ev in p.feed(bytes([b]))]  # one byte at a time
    assert events == [Ready(1, "k=4"), Sample((12, -34)), Sample((0, 1000))]


def test_parser_resynchronises_after_garbage() -> None:
    p = LineParser()
    good = sample_line([111, 222])
    lost = sample_line([333, 444]).replace(b"33", b"3", 1)  # a byte lost on the wire
    flipped = sample_line([555, 666]).replace(b"5", b"7", 1)
    events = p.feed(b"\x00\xff\xfe noise" + good          # glued to noise: still found
                    + b"#" * 500                         # a long run without newline
                    + b"\n" + lost + flipped + b"2 -17*4\n"  # a tail from mid-line
                    + b"E nopulse x\n" + sample_line([1, 2, 3]) + good)
    assert events == [Sample((111, 222)), DeviceMessage("nopulse x"), Sample((1, 2, 3)), Sample((111, 222))]
    assert p.bad_checksum == 2
    assert p.garbage >= 2


def test_parser_ready_after_bootloader_noise() -> None:
    p = LineParser()
    assert p.feed(b"\xf0\x00\x7fREADY curiosom-accel 1\n") == [Ready(1, "")]


def test_axis_mapping_calibration_swap_sign() -> None:
    acc = Accelerometer(AccelConfig(port="x", zero=[10.0, -20.0], one_g=[990.0, 1020.0],
                                    swap_xy=True, sign=[-1, 1]))
    # sensor (x, y) = (10 + 495, -20 + 255) -> calibrated (0.5, 0.25) -> swapped (0.25, 0.5)
    # -> signed (-0.25, 0.5)
    assert np.allclose(acc.to_tilt((505, 235)), [-0.25, 0.5])
    # clipped to (1, -1) -> swapped (-1, 1) -> signed (1, 1)
    assert np.allclose(acc.to_tilt((5000, -5000)), [1.0, 1.0])


# -- the reader against the emulated board ----------------------------------------------------

def test_waits_for_ready_and_ignores_what_came_before(board: ArduinoAccelEmulator) -> None:
    board.boot_s = 0.3
    board.boot_noise = b"\x00" + sample_line([999, 999])  # a stale line must not count

    async def go() -> None:
        acc = Accelerometer(cfg(board.port))
        t = time.monotonic()
        await acc.connect()
        assert time.monotonic() - t >= 0.25, "connect returned before the board's READY"
        await asyncio.sleep(0.1)
        v = acc.read()
        assert np.allclose(v, [0.25, -0.5]), v
        assert acc.health()["sessions"] == 1 and board.resets == 1
        await acc.close()
    asyncio.run(go())


def test_weighted_mean_of_the_stack(board: ArduinoAccelEmulator) -> None:
    async def go() -> None:
        acc = Accelerometer(cfg(board.port, lam=0.5))
        await acc.connect()
        await asyncio.sleep(0.1)
        acc.read()  # clears the stack to the newest value (0.25, -0.5)
        board.set_mg(750, 500)
        await asyncio.sleep(0.1)
        v = acc.read()
        # Mostly the new value (lam = 0.5 forgets fast), never beyond it.
        assert 0.7 < v[0] <= 0.75 and 0.45 < v[1] <= 0.5, v
        await acc.close()
    asyncio.run(go())


def test_garbage_and_corruption_in_the_stream(board: ArduinoAccelEmulator) -> None:
    async def go() -> None:
        acc = Accelerometer(cfg(board.port))
        await acc.connect()
        board.inject(b"\xde\xad\xbe\xef" * 30)  # too long for a line: dropped with what follows
        await asyncio.sleep(0.05)
        board.corrupt_lines(5)
        board.split_lines(5)
        await asyncio.sleep(0.1)
        board.inject(b"A 1 2\n")  # no checksum: not a sample
        n0 = acc.health()["samples"]
        await asyncio.sleep(0.2)
        h = acc.health()
        assert h["bad_checksum"] == 5 and h["garbage"] >= 1, h
        assert h["samples"] > n0 + 10, "good lines keep coming through"
        
        assert np.allclose(acc.read(), [0.25, -0.5])
        await acc.close()
    asyncio.run(go())


def test_no_ready_line_is_a_clear_error() -> None:
    with ArduinoAccelEmulator(ready_line=b"Hello from some other sketch\n") as b:
        async def go() -> None:
            acc = Accelerometer(cfg(b.port, ready_timeout_s=0.4))
            with pytest.raises(CommunicationError, match="READY"):
                await acc.connect()
            with pytest.raises(DeviceNotConnectedError):
                acc.read()
        asyncio.run(go())


def test_unplug_stale_then_reconnect(board: ArduinoAccelEmulator) -> None:
    async def go() -> None:
        acc = Accelerometer(cfg(board.port))
        await acc.connect()
        await asyncio.sleep(0.05)
        acc.read()
        board.unplug()
        cpu0 = time.process_time()
        await asyncio.sleep(0.6)
        assert time.process_time() - cpu0 < 0.25, "reconnecting must not spin"
        with pytest.raises(CommunicationError, match="old"):
            acc.read()
        assert not acc.connected and acc.health()["open_failures"] >= 2
        board.set_mg(0, 1000)
        board.replug()
        assert await until(lambda: acc.connected and (acc.health()["age_s"] or 9.0) < 0.05)
        await asyncio.sleep(0.05)
        assert acc.health()["sessions"] == 2
        assert np.allclose(acc.read(), [0.0, 1.0], atol=0.01)
        await acc.close()
    asyncio.run(go())


def test_silent_board_is_reopened(board: ArduinoAccelEmulator) -> None:
    # A hung sketch: the reader gives up after ready_timeout_s and re-opens, which resets it.
    async def go() -> None:
        acc = Accelerometer(cfg(board.port, ready_timeout_s=0.3))
        await acc.connect()
        board.silent = True
        await asyncio.sleep(0.5)
        assert board.resets >= 2, "a silent board must be re-opened (which resets it)"
        board.silent = False
        assert await until(lambda: acc.connected and (acc.health()["age_s"] or 9.0) < 0.1)
        assert board.resets >= 2
        acc.read()
        await acc.close()
    asyncio.run(go())


# -- the rate the filter is sized for ---------------------------------------------------------

def test_a_rest_of_one_second_fills_the_stack_at_the_sensor_rate() -> None:
    # The sketch sends about 100 values/s (tests/test_accelerometer_sketch.py); the emulator
    # does the same here. One read after a 1 s rest (t_rest of the thesis) then averages
    # about the 100 values the stack of eq 2.29 holds.
    with ArduinoAccelEmulator((0, -1000), rate_hz=100) as b:
        async def go() -> None:
            acc = Accelerometer(cfg(b.port, stale_after_s=1.0))
            await acc.connect()
            await asyncio.sleep(0.3)
            acc.read()
            await asyncio.sleep(1.0)
            assert np.allclose(acc.read(), [0.0, -1.0])
            assert 70 <= acc.filter.last_read_n <= 100, acc.filter.last_read_n
            rate = acc.health()["rate_hz"]
            assert rate is not None and 70 <= rate <= 130, rate
            await acc.close()
        asyncio.run(go())


def test_a_slow_sketch_is_reported(caplog: pytest.LogCaptureFixture) -> None:
    # The old pulseIn() sketch managed 10-15 values/s: a stack of 100 then spans 7-10 s. The
    # reader's clock is read once per value; stepping it 80 ms a call plays 12.5 values/s.
    with ArduinoAccelEmulator((0, -1000), rate_hz=400) as b:
        async def go() -> None:
            t = [0.0]

            def clock() -> float:
                t[0] += 0.08
                return t[0]
            acc = Accelerometer(cfg(b.port, stale_after_s=1e6), clock=clock)
            with caplog.at_level(logging.WARNING, logger="hardware.accelerometer"):
                await acc.connect()
                assert await until(lambda: acc.parser.samples > 150)
            assert acc.rate_hz == pytest.approx(12.5)
            assert sum("values/s" in r.message for r in caplog.records) == 1
            await acc.close()
        asyncio.run(go())
