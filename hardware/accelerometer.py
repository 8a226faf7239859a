"""The Memsic 2125 accelerometer behind an Arduino Uno, read over USB serial (section 2.3.2).

Line protocol (version 1, ASCII, one message per ``\\n``-terminated line, see docs/hardware.md):

- ``READY curiosom-accel 1 ...`` once after every reset. Opening the port toggles DTR, which
  resets the Uno, so every (re)connect waits for this line and ignores anything before it.
- ``A <x> <y>*HH`` one peak-filtered value per axis in mg (1000 ~ 1 g), ``HH`` = XOR of all
  bytes before ``*`` as two upper-case hex digits. A 3-axis sensor sends three values.
- ``E <text>`` a problem on the board (e.g. ``E nopulse x``: a sensor pin stays flat).

The Arduino does steps 1-2 of section 2.3.2 (closest-of-k peak filter and scaling to mg); here
the calibration maps mg to [-1, 1] per robot axis and ``hardware.sensor.TiltFilter`` keeps the
stack for the weighted mean of eq 2.29, taken when the agent asks for a reading.
"""
from __future__ import annotations

import asyncio
import logging
import re
import time
from collections import deque
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from hardware.config import AccelConfig
from hardware.errors import CommunicationError, DeviceNotConnectedError
from hardware.sensor import TiltFilter, rescale

try:
    import serial_asyncio_fast as serial_asyncio
except ImportError:  # pragma: no cover - the older, slower package has the same API
    import serial_asyncio  # type: ignore[no-redef]

log = logging.getLogger(__name__)

PROTOCOL_VERSION = 1
# The filter's stack (eq 2.29, 100 values) is sized for about 100 values a second, the
# Memsic 2125's own rate, which curiosom_accel.ino reaches by timing both axes on interrupts.
EXPECTED_RATE_HZ = 100.0
SLOW_RATE_HZ = 50.0  # below this for RATE_WINDOW values: warn (an old, pulseIn()-based sketch)
RATE_WINDOW = 100
MAX_LINE = 80  # longer than any valid line; a longer run without newline is garbage
_SAMPLE = re.compile(rb"A (-?\d{1,5}) (-?\d{1,5})(?: (-?\d{1,5}))?\*([0-9A-F]{2})")
_READY = re.compile(rb"READY curiosom-accel (\d+)(.*)")


@dataclass(frozen=True)
class Sample:
    values: tuple[int, ...]  # mg per sensor axis


@dataclass(frozen=True)
class Ready:
    version: int
    info: str


@dataclass(frozen=True)
class DeviceMessage:
    text: str


Event = Sample | Ready | DeviceMessage


def line_checksum(payload: bytes) -> int:
    """XOR of the bytes of a line before ``*``."""
    c = 0
    for b in payload:
        c ^= b
    return c


class LineParser:
    """Bytes in, events out; survives garbage, partial lines and lost bytes.

    Each complete line is searched for a message start (``A ``, ``READY``, ``E ``), so garbage
    glued in front of a line (bootloader noise after a reset) costs nothing; samples must match
    the exact grammar and checksum, so a line with lost or flipped bytes is dropped.
    """

    def __init__(self) -> None:
        self._buf = bytearray()
        self._discarding = False  # inside an over-long run: drop until the next newline
        self.samples = 0
        self.bad_checksum = 0
        self.garbage = 0

    def reset(self) -> None:
        """Forget a partial line (a new connection starts mid-nothing); keep the counters."""
        self._buf.clear()
        self._discarding = False

    def feed(self, data: bytes) -> list[Event]:
        out: list[Event] = []
        self._buf.extend(data)
        while True:
            nl = self._buf.find(b"\n")
            if nl < 0:
                break
            line = bytes(self._buf[:nl]).rstrip(b"\r")
            del self._buf[:nl + 1]
            if self._discarding:
                self._discarding = False
                self.garbage += 1
                # The tail after the garbage may still hold a whole message.
            ev = self._line(line)
            if ev is not None:
                out.append(ev)
        if len(self._buf) > MAX_LINE:
            self._buf.clear()
            self._discarding = True
        return out

    def _line(self, line: bytes) -> Event | None:
        k = line.rfind(b"READY curiosom-accel")
        if k >= 0:
            m = _READY.fullmatch(line[k:])
            if m:
                return Ready(int(m.group(1)), m.group(2).decode("ascii", "replace").strip())
        k = line.rfind(b"A ")
        if k >= 0:
            m = _SAMPLE.fullmatch(line[k:])
            if m:
                payload = line[k:line.rfind(b"*")]
                if line_checksum(payload) != int(m.group(4), 16):
                    self.bad_checksum += 1
                    return None
                vals = tuple(int(g) for g in m.groups()[:3] if g is not None)
                self.samples += 1
                return Sample(vals)
        if line.startswith(b"E "):
            return DeviceMessage(line[2:].decode("ascii", "replace"))
        if line:
            self.garbage += 1
        return None


Opener = Callable[..., Awaitable[tuple[asyncio.StreamReader, asyncio.StreamWriter]]]


class Accelerometer:
    """Streams tilt from the Arduino in a background task; reconnects with back-off."""

    def __init__(self, cfg: AccelConfig, *, opener: Opener | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.cfg = cfg
        self._open: Opener = opener or serial_asyncio.open_serial_connection
        self.clock = clock
        self.filter = TiltFilter(axes=cfg.axes, lam=cfg.lam, stack=cfg.stack)
        self._zero = np.asarray(cfg.zero, dtype=float)
        self._one_g = np.asarray(cfg.one_g, dtype=float)
        self._sign = np.asarray(cfg.sign, dtype=float)
        self._task: asyncio.Task[None] | None = None
        self._ready = asyncio.Event()
        self._streaming = False
        self._last_sample_t: float | None = None
        self.parser = LineParser()
        self.sessions = 0  # READY lines seen: 1 + reconnects
        self.open_failures = 0
        self.device_messages: list[str] = []
        self.last_error = ""
        self._sample_times: deque[float] = deque(maxlen=RATE_WINDOW)
        self._rate_warned = False

    def to_tilt(self, mg: tuple[int, ...] | np.ndarray) -> np.ndarray:
        """Sensor mg -> robot tilt in [-1, 1]: calibrate per sensor axis, then swap and sign."""
        v = rescale(np.asarray(mg, dtype=float)[: self.cfg.axes], self._zero, self._one_g)
        if self.cfg.swap_xy:
            v[[0, 1]] = v[[1, 0]]
        return v * self._sign

    # -- lifetime -------------------------------------------------------------------------------
    async def connect(self) -> None:
        """Start streaming; returns once the board said READY, else CommunicationError."""
        if self._task is None:
            self._ready = asyncio.Event()
            self._task = asyncio.get_running_loop().create_task(self._run(), name="accel-reader")
        try:
            await asyncio.wait_for(self._ready.wait(), self.cfg.ready_timeout_s)
        except asyncio.TimeoutError:
            await self.close()
            raise CommunicationError(
                f"accelerometer on {self.cfg.port}: no 'READY curiosom-accel' line within "
                f"{self.cfg.ready_timeout_s:g} s (is curiosom_accel.ino flashed, baud "
                f"{self.cfg.baudrate}?){': ' + self.last_error if self.last_error else ''}") from None

    async def close(self) -> None:
        task, self._task = self._task, None
        if task is not None:
            task.cancel()
            try:
                await task
            except (asyncio.CancelledError, Exception):
                pass
        self._streaming = False

    @property
    def connected(self) -> bool:
        """True while READY was seen on the current connection."""
        return self._streaming

    @property
    def started(self) -> bool:
        """True between connect() and close(), connected or reconnecting."""
        return self._task is not None

    async def _run(self) -> None:
        delay = self.cfg.reconnect_min_s
        while True:
            try:
                reader, writer = await self._open(url=self.cfg.port, baudrate=self.cfg.baudrate)
            except (OSError, ValueError) as exc:  # SerialException is an OSError
                self.open_failures += 1
                self.last_error = f"open failed: {exc}"
                log.debug("accelerometer: %s (retry in %.1f s)", self.last_error, delay)
                await asyncio.sleep(delay)  # back-off: the port may reappear when re-plugged
                delay = min(delay * 2, self.cfg.reconnect_max_s)
                continue
            try:
                got_data = await self._session(reader)
            except (OSError, asyncio.IncompleteReadError) as exc:
                self.last_error = f"read failed: {exc}"
                got_data = self._last_sample_t is not None
                log.warning("accelerometer on %s lost: %s", self.cfg.port, exc)
            finally:
                self._streaming = False
                writer.close()
            if got_data:
                delay = self.cfg.reconnect_min_s
            await asyncio.sleep(delay)
            delay = min(delay * 2, self.cfg.reconnect_max_s)

    async def _session(self, reader: asyncio.StreamReader) -> bool:
        """Read one connection until EOF, error or silence; True when samples came."""
        parser = self.parser
        parser.reset()
        ready = False
        got = False
        while True:
            try:
                # asyncio.timeout, not wait_for: in 3.11 wait_for can swallow a cancellation
                # that races with arriving data, and close() would then wait forever.
                async with asyncio.timeout(self.cfg.ready_timeout_s):
                    data = await reader.read(256)
            except TimeoutError:
                # No READY after the reset, or the stream stopped: re-open (resets the board).
                self.last_error = "no data" if ready else "no READY line"
                log.warning("accelerometer on %s: %s for %.1f s, re-opening", self.cfg.port,
                            self.last_error, self.cfg.ready_timeout_s)
                return got
            if not data:
                self.last_error = "end of stream"
                return got
            for ev in parser.feed(data):
                if isinstance(ev, Ready):
                    if ev.version != PROTOCOL_VERSION:
                        self.last_error = f"protocol version {ev.version}, expected {PROTOCOL_VERSION}"
                        log.error("accelerometer: %s; re-flash curiosom_accel.ino", self.last_error)
                        ready = False
                        continue
                    ready = True
                    self.last_error = ""
                    # Values from before a reconnect are from another moment: start a new stack.
                    self.filter = TiltFilter(axes=self.cfg.axes, lam=self.cfg.lam, stack=self.cfg.stack)
                    self.sessions += 1
                    self._sample_times.clear()
                    self._streaming = True
                    self._ready.set()
                    log.info("accelerometer on %s ready (%s)", self.cfg.port, ev.info or "no info")
                elif isinstance(ev, Sample) and ready:
                    if len(ev.values) != self.cfg.axes:
                        parser.garbage += 1
                        continue
                    self.filter.push_value(self.to_tilt(ev.values))
                    self._last_sample_t = self.clock()
                    self._sample_times.append(self._last_sample_t)
                    self._check_rate()
                    got = True
                elif isinstance(ev, DeviceMessage):
                    log.warning("accelerometer board: %s", ev.text)
                    self.device_messages = (self.device_messages + [ev.text])[-10:]

    @property
    def rate_hz(self) -> float | None:
        """Values per second over the last ``RATE_WINDOW`` values of this session."""
        t = self._sample_times
        if len(t) < 2 or t[-1] <= t[0]:
            return None
        return (len(t) - 1) / (t[-1] - t[0])

    def _check_rate(self) -> None:
        if self._rate_warned or len(self._sample_times) < RATE_WINDOW:
            return
        rate = self.rate_hz
        if rate is not None and rate < SLOW_RATE_HZ:
            self._rate_warned = True
            log.warning("accelerometer on %s sends %.0f values/s; the tilt filter (a stack of %d, "
                        "eq 2.29) assumes about %.0f: flash the current curiosom_accel.ino",
                        self.cfg.port, rate, self.cfg.stack, EXPECTED_RATE_HZ)

    # -- readings -----------------------------------------------------------------------------
    def _check_fresh(self) -> None:
        if self._task is None:
            raise DeviceNotConnectedError("accelerometer is not connected")
        if self._last_sample_t is None:
            raise CommunicationError(f"accelerometer on {self.cfg.port}: no data yet")
        age = self.clock() - self._last_sample_t
        if age > self.cfg.stale_after_s:
            raise CommunicationError(
                f"accelerometer on {self.cfg.port}: last value {age:.1f} s old ({self.last_error or 'stalled'})")

    def read(self) -> np.ndarray:
        """Weighted mean of the values since the last read (eq 2.29); raises if stale."""
        self._check_fresh()
        return self.filter.read()

    @property
    def latest(self) -> np.ndarray:
        """Newest value, for live views; never raises."""
        return self.filter.latest.copy()

    def health(self) -> dict[str, Any]:
        age = None if self._last_sample_t is None else self.clock() - self._last_sample_t
        return {
            "port": self.cfg.port, "connected": self._streaming, "sessions": self.sessions,
            "age_s": age, "rate_hz": self.rate_hz, "samples": self.parser.samples, "bad_checksum": self.parser.bad_checksum,
            "garbage": self.parser.garbage, "open_failures": self.open_failures,
            "last_error": self.last_error, "device_messages": list(self.device_messages),
        }
