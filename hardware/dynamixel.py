"""The AX-12A servo bus: Dynamixel Protocol 1.0 through the ROBOTIS dynamixel-sdk.

Three layers, as in the design notes: the SDK surface is described by two small Protocols
(``PortLike``, ``PacketHandlerLike``) and passed in; this module maps register names to
addresses (``AX12A``) and converts raw values in one place; ``hardware.real_robot`` speaks in
postures.

Threading: the SDK busy-waits on the serial port and keeps a plain ``is_using`` flag, so it is
neither thread-safe nor friendly to an event loop. Every SDK call therefore runs on one
dedicated worker thread (a single-worker executor) behind one lock; the async methods await it.

AX-12A on Protocol 1.0 has no Sync Read or Bulk Read (Bulk Read is an MX-series feature), so
state is read servo by servo, one READ of the contiguous block 36..43 each; goals go out as one
Sync Write of goal position + moving speed (addresses 30..33) for all servos.
"""
from __future__ import annotations

import asyncio
import logging
import os
import termios
import threading
import time
from collections import Counter
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, TypeVar

import numpy as np

from hardware.errors import CommunicationError, DeviceNotConnectedError
from hardware.interlock import MotionInhibitedError, MotionPermit

log = logging.getLogger(__name__)

T = TypeVar("T")

# -- the SDK surface we use ---------------------------------------------------------------


class PortLike(Protocol):
    """What we use of ``dynamixel_sdk.PortHandler``."""

    is_using: bool
    is_open: bool

    def openPort(self) -> bool: ...
    def closePort(self) -> None: ...
    def setBaudRate(self, baudrate: int) -> bool: ...
    def getPortName(self) -> str: ...


class PacketHandlerLike(Protocol):
    """What we use of ``dynamixel_sdk.Protocol1PacketHandler``."""

    def ping(self, port: PortLike, dxl_id: int) -> tuple[int, int, int]: ...
    def readTxRx(self, port: PortLike, dxl_id: int, address: int, length: int) -> tuple[list[int], int, int]: ...
    def writeTxRx(self, port: PortLike, dxl_id: int, address: int, length: int, data: list[int]) -> tuple[int, int]: ...
    def syncWriteTxOnly(self, port: PortLike, start_address: int, data_length: int,
                        param: list[int], param_length: int) -> int: ...


# Communication results of the SDK (dynamixel_sdk.robotis_def), named for our counters.
COMM_SUCCESS = 0
COMM_RX_CORRUPT = -3002
COMM_NAMES = {
    -1000: "port_busy",
    -1001: "tx_fail",
    -1002: "rx_fail",
    -2000: "tx_error",
    -3000: "rx_waiting",
    -3001: "timeout",
    -3002: "corrupt",  # bad checksum or truncated status packet
    -9000: "not_available",
}

# -- the AX-12A control table --------------------------------------------------------------


@dataclass(frozen=True)
class Register:
    address: int
    size: int  # bytes, little endian
    eeprom: bool = False  # survives power-off; writes wear the EEPROM, so only when needed


AX12A_MODEL = 12
AX12A: dict[str, Register] = {
    "model_number": Register(0, 2, True),
    "firmware": Register(2, 1, True),
    "id": Register(3, 1, True),
    "baud_rate": Register(4, 1, True),
    "return_delay_time": Register(5, 1, True),  # 2 us per unit; factory 250 = 0.5 ms
    "cw_angle_limit": Register(6, 2, True),
    "ccw_angle_limit": Register(8, 2, True),
    "temperature_limit": Register(11, 1, True),
    "min_voltage_limit": Register(12, 1, True),
    "max_voltage_limit": Register(13, 1, True),
    "max_torque": Register(14, 2, True),
    "status_return_level": Register(16, 1, True),
    "alarm_led": Register(17, 1, True),
    "alarm_shutdown": Register(18, 1, True),
    "torque_enable": Register(24, 1),
    "led": Register(25, 1),
    "cw_compliance_margin": Register(26, 1),
    "ccw_compliance_margin": Register(27, 1),
    "cw_compliance_slope": Register(28, 1),
    "ccw_compliance_slope": Register(29, 1),
    "goal_position": Register(30, 2),
    "moving_speed": Register(32, 2),
    "torque_limit": Register(34, 2),
    "present_position": Register(36, 2),
    "present_speed": Register(38, 2),
    "present_load": Register(40, 2),
    "present_voltage": Register(42, 1),  # 0.1 V per unit
    "present_temperature": Register(43, 1),  # deg C
    "registered": Register(44, 1),
    "moving": Register(46, 1),
    "lock": Register(47, 1),
    "punch": Register(48, 2),
}
# Blocks read in one exchange each.
EEPROM_BLOCK = (2, 17)  # firmware .. alarm_shutdown
STATE_BLOCK = (36, 8)  # present position .. present temperature

# Status packet error byte, Protocol 1.0.
ERROR_BITS: dict[int, str] = {
    0x01: "input_voltage",
    0x02: "angle_limit",
    0x04: "overheating",
    0x08: "range",
    0x10: "checksum",  # the servo received a corrupted instruction
    0x20: "overload",
    0x40: "instruction",
}


def decode_error(byte: int) -> list[str]:
    """Names of the bits set in a status error byte."""
    return [name for bit, name in ERROR_BITS.items() if byte & bit]


def _le(data: Sequence[int], offset: int, size: int) -> int:
    return int.from_bytes(bytes(data[offset:offset + size]), "little")


def _signed10(v: int) -> int:
    """Speed and load: bits 0-9 magnitude, bit 10 direction (set = clockwise)."""
    return -(v & 0x3FF) if v & 0x400 else (v & 0x3FF)


@dataclass
class BusState:
    """One reading of every servo, in the configured order."""

    positions: np.ndarray  # ticks
    speeds: np.ndarray  # signed units of ~0.111 rpm
    loads: np.ndarray  # signed, fraction of max torque in [-1, 1]
    voltages: np.ndarray  # V
    temperatures: np.ndarray  # deg C
    errors: dict[int, int]  # latest status error byte per id
    t: float


@dataclass
class ServoHealth:
    """Per-servo counters and the latest readings, for /api/status."""

    id: int
    name: str
    model: int | None = None
    firmware: int | None = None
    temperature_limit: int | None = None
    alarm_shutdown: int | None = None
    temperature: float | None = None
    voltage: float | None = None
    load: float | None = None
    last_error: int = 0
    comm: Counter[str] = field(default_factory=Counter)  # failed exchanges by kind
    errors: Counter[str] = field(default_factory=Counter)  # status error bits by name

    def as_dict(self) -> dict[str, Any]:
        return {
            "id": self.id, "name": self.name, "model": self.model, "firmware": self.firmware,
            "temperature": self.temperature, "voltage": self.voltage, "load": self.load,
            "temperature_limit": self.temperature_limit, "alarm_shutdown": self.alarm_shutdown,
            "last_error": decode_error(self.last_error),
            "comm_errors": dict(self.comm), "status_errors": dict(self.errors),
        }


class ServoCheckError(CommunicationError):
    """The start-up check found missing servos or servos of the wrong kind (one message)."""

    def __init__(self, problems: dict[int, str], port: str) -> None:
        self.problems = problems
        listed = "; ".join(f"id {i}: {p}" for i, p in sorted(problems.items()))
        super().__init__(f"refusing to start: {len(problems)} servo(s) on {port} failed the check: {listed}")


class _PortLost(Exception):
    """Raised on the worker thread when the serial device itself fails (unplugged)."""


class _BadReply(Exception):
    """The SDK choked on a reply that passed its checks (e.g. a late status packet of an
    earlier exchange taken as this one's answer, too short to index): a corrupt exchange."""


# Exceptions that mean the device went away: pyserial wraps most in SerialException (an
# OSError subclass in pyserial >= 3); tcflush in clearPort() raises termios.error.
_PORT_EXC: tuple[type[BaseException], ...] = (OSError, termios.error)
try:  # pyserial is a dependency of dynamixel-sdk; keep the import soft for type checkers.
    import serial

    _PORT_EXC = (*_PORT_EXC, serial.SerialException)
except ImportError:  # pragma: no cover
    pass

try:
    from dynamixel_sdk import PortHandler as _SdkPortHandler
except ImportError:  # pragma: no cover - the SDK is a dependency
    _SdkPortHandler = object  # type: ignore[assignment,misc]


class GentlePortHandler(_SdkPortHandler):  # type: ignore[misc,valid-type]
    """The SDK's PortHandler with two changes that matter in a daemon.

    - Reads wait on the device for up to ``read_wait_s`` instead of returning at once: the
      SDK polls ``readPort`` in a tight loop while waiting for a status packet, which would
      hold the GIL and a core for the whole reply time, starving the event loop.
    - The reply timeout is configurable: the SDK assumes the FTDI default 16 ms latency
      (timeout 34 ms); at latency 1 ms a missing servo can be detected much sooner, and on a
      loaded machine (or a pty emulator) a longer timeout avoids false "no answer"s.
    """

    def __init__(self, port_name: str, reply_timeout_ms: float = 34.0, read_wait_s: float = 0.0005) -> None:
        super().__init__(port_name)
        self.reply_timeout_ms = reply_timeout_ms
        self.read_wait_s = read_wait_s

    def setupPort(self, cflag_baud: int) -> bool:
        ok = bool(super().setupPort(cflag_baud))
        if ok and self.ser is not None:
            self.ser.timeout = self.read_wait_s  # select() with a timeout releases the GIL
        return ok

    def setPacketTimeout(self, packet_length: int) -> None:
        self.packet_start_time = self.getCurrentTime()
        self.packet_timeout = self.tx_time_per_byte * packet_length + self.reply_timeout_ms


UDEV_RULE = ('ACTION=="add", SUBSYSTEM=="usb-serial", DRIVER=="ftdi_sio", '
             'ATTR{latency_timer}="1"')


def check_latency_timer(port: str, sysfs_root: str | Path = "/sys/bus/usb-serial/devices") -> int | None:
    """Read the FTDI latency timer of ``port``; warn when it is above 1 ms.

    The USB2Dynamixel is an FTDI chip whose driver holds received bytes for up to 16 ms by
    default; with 18 servos read one by one that is ~0.3 s per observation. Returns the value
    in ms, or None when the port is not a USB serial device (e.g. a pseudo-terminal).
    """
    dev = os.path.basename(os.path.realpath(port))
    path = Path(sysfs_root) / dev / "latency_timer"
    try:
        value = int(path.read_text().strip())
    except (OSError, ValueError):
        log.debug("no latency timer for %s at %s", port, path)
        return None
    if value > 1:
        log.warning(
            "%s: FTDI latency timer is %d ms (want 1). Every status packet waits that long. "
            "Fix now: echo 1 | sudo tee %s ; fix for good: put this line in "
            "/etc/udev/rules.d/99-dynamixel-latency.rules and re-plug: %s",
            port, value, path, UDEV_RULE)
    return value


class DynamixelBus:
    """AX-12A servos on one Protocol 1.0 bus.

    ``port`` and ``packet_handler`` are dynamixel-sdk objects (or anything with the same
    surface); ``ids``/``names`` fix the order of every array this class returns.
    """

    def __init__(self, port: PortLike, packet_handler: PacketHandlerLike, ids: Sequence[int],
                 names: Sequence[str] | None = None, *, baudrate: int = 1_000_000, retries: int = 2,
                 moving_speed: int = 200, torque_limit: int = 800, compliance_margin: int = 1,
                 compliance_slope: int = 32, punch: int = 32, temperature_limit_c: float | None = None,
                 reconnect_min_s: float = 0.2, reconnect_max_s: float = 5.0,
                 read_resync_s: float = 0.02, sysfs_root: str | Path = "/sys/bus/usb-serial/devices",
                 clock: Callable[[], float] = time.monotonic) -> None:
        if len(set(ids)) != len(ids):
            raise ValueError(f"servo ids repeat: {list(ids)}")
        self.port = port
        self.ph = packet_handler
        self.ids = list(ids)
        self.names = list(names) if names is not None else [f"servo{i}" for i in ids]
        self.baudrate = baudrate
        self.retries = retries
        self.moving_speed = moving_speed
        self.torque_limit = torque_limit
        self.compliance = (compliance_margin, compliance_slope)
        self.punch = punch
        self.temperature_limit_c = temperature_limit_c
        self.reconnect_min_s = reconnect_min_s
        self.reconnect_max_s = reconnect_max_s
        # After a servo read fails every attempt: pause this long, then try it once more
        # before raising (0: raise at once, as before).
        self.read_resync_s = read_resync_s
        self.sysfs_root = sysfs_root
        self.clock = clock
        self.servos = {i: ServoHealth(i, n) for i, n in zip(self.ids, self.names)}
        self.latency_timer_ms: int | None = None
        self._lock = threading.Lock()
        self._executor: ThreadPoolExecutor | None = None
        self._connected = False
        self._lost = False
        self._lost_reason = ""
        self._torque_wanted = False
        self._reconnect_task: asyncio.Task[None] | None = None
        self._reconnect_event: asyncio.Event | None = None
        self.reconnects = 0
        self.reconnect_attempts = 0
        self.sync_writes = 0
        self.partial_polls = 0  # live polls cut short by their deadline
        self.read_recoveries = 0  # servo reads that failed every attempt, then succeeded on a resync
        self.last_positions: np.ndarray | None = None  # for non-blocking live views
        self.motion_permit: MotionPermit | None = None  # the daemon's E-stop interlock

    def _permit(self, what: str) -> None:
        """Right before a torque-on or goal write: refuse it while the E-stop is engaged."""
        if self.motion_permit is not None:
            self.motion_permit.check(what)

    # -- running SDK calls on the worker ---------------------------------------------------
    async def _run(self, fn: Callable[[], T]) -> T:
        """Run ``fn`` on the bus thread; a lost port turns into fault mode + CommunicationError."""
        if self._executor is None or not self._connected:
            raise DeviceNotConnectedError("servo bus is not connected")
        if self._lost:
            raise CommunicationError(f"servo bus lost ({self._lost_reason}); reconnecting")
        loop = asyncio.get_running_loop()
        try:
            return await loop.run_in_executor(self._executor, fn)
        except _PortLost as exc:
            self._on_port_lost(str(exc))
            raise CommunicationError(f"servo bus lost: {exc}") from None

    def _sdk(self, fn: Callable[..., T], *args: Any) -> T:
        """One SDK call under the lock. Only ever called on the worker thread."""
        with self._lock:
            try:
                return fn(*args)
            except _PORT_EXC as exc:
                # The SDK sets port.is_using before I/O and never clears it on an exception,
                # which would make every later call fail with "port busy".
                self.port.is_using = False
                raise _PortLost(f"{type(exc).__name__}: {exc}") from exc
            except (IndexError, TypeError) as exc:
                self.port.is_using = False
                raise _BadReply(f"{type(exc).__name__}: {exc}") from exc

    def _record_status(self, dxl_id: int, error: int) -> None:
        s = self.servos[dxl_id]
        if error != s.last_error and error:
            log.warning("servo %d (%s) status error: %s", dxl_id, s.name, ", ".join(decode_error(error)))
        s.last_error = error
        for bit, name in ERROR_BITS.items():
            if error & bit:
                s.errors[name] += 1

    def _exchange(self, dxl_id: int, what: str, fn: Callable[[], tuple[Any, int, int]],
                  valid: Callable[[Any], bool] = lambda _: True, attempts: int | None = None) -> Any:
        """Retry an exchange up to ``retries`` extra times; returns fn's first element.

        A late reply to an earlier attempt can be taken for this one's answer (it has the
        right id), so the data is also checked with ``valid`` and a mismatch is retried.
        """
        attempts = self.retries + 1 if attempts is None else attempts
        last = ""
        for _ in range(attempts):
            try:
                data, result, error = fn()
            except _BadReply:
                data, result, error = None, COMM_RX_CORRUPT, 0
            if result == COMM_SUCCESS and not valid(data):
                result = COMM_RX_CORRUPT
            if result == COMM_SUCCESS:
                self._record_status(dxl_id, error)
                if error & 0x10:  # the servo saw a corrupted instruction: it did not act on it
                    last = "servo reported checksum error"
                    continue
                return data
            kind = COMM_NAMES.get(result, f"comm_{result}")
            self.servos[dxl_id].comm[kind] += 1
            last = kind
        raise CommunicationError(
            f"servo {dxl_id} ({self.servos[dxl_id].name}): {what} failed after {attempts} attempts: {last}")

    def _read(self, dxl_id: int, address: int, length: int, what: str) -> list[int]:
        def once() -> tuple[list[int], int, int]:
            return self._sdk(self.ph.readTxRx, self.port, dxl_id, address, length)

        def valid(d: Any) -> bool:
            return len(d) == length
        try:
            data: list[int] = self._exchange(dxl_id, what, once, valid)
            return data
        except CommunicationError as exc:
            if not self.read_resync_s:
                raise
            first = exc
        # Every attempt failed. A burst of noise or a servo busy for a moment looks the same
        # as a lost bus from here, but costs one read, not a fault and a reconnect: let the
        # line go quiet (late bytes land and are flushed before the next packet), try again.
        time.sleep(self.read_resync_s)
        try:
            data = self._exchange(dxl_id, what, once, valid, attempts=1)
        except CommunicationError:
            raise CommunicationError(f"{first}; and once more after a {self.read_resync_s * 1e3:.0f} ms "
                                     "pause") from None
        self.read_recoveries += 1
        log.info("servo %d (%s): %s recovered after a pause (%s)", dxl_id, self.servos[dxl_id].name,
                 what, first)
        return data

    def _write(self, dxl_id: int, register: str, value: int) -> None:
        reg = AX12A[register]
        data = list(int(value).to_bytes(reg.size, "little"))

        def once() -> tuple[None, int, int]:
            result, error = self._sdk(self.ph.writeTxRx, self.port, dxl_id, reg.address, reg.size, data)
            return None, result, error
        self._exchange(dxl_id, f"write {register}={value}", once)

    def _sync_write(self, register: str, size: int, values: dict[int, list[int]]) -> None:
        """One broadcast Sync Write; servos do not answer, so only a failed send is retried."""
        param: list[int] = []
        for dxl_id, data in values.items():
            param.append(dxl_id)
            param.extend(data)
        start = AX12A[register].address
        for _ in range(self.retries + 1):
            result = self._sdk(self.ph.syncWriteTxOnly, self.port, start, size, param, len(param))
            if result == COMM_SUCCESS:
                self.sync_writes += 1
                return
        raise CommunicationError(f"sync write of {register} failed: {COMM_NAMES.get(result, result)}")

    # -- start-up -------------------------------------------------------------------------
    def _open_sync(self) -> None:
        try:
            with self._lock:
                if getattr(self.port, "is_open", False):
                    self.port.closePort()
                # setBaudRate opens the port too; False means the SDK does not know that rate.
                ok = self.port.setBaudRate(self.baudrate)
        except _PORT_EXC as exc:
            raise CommunicationError(f"cannot open servo port {self.port.getPortName()}: {exc}") from None
        if not ok:
            raise CommunicationError(
                f"cannot set {self.baudrate} bps on {self.port.getPortName()} (the SDK only knows "
                "standard rates; AX-12A at factory settings uses 1000000)")
        self.port.is_using = False

    def _close_port_sync(self) -> None:
        with self._lock:
            try:
                if getattr(self.port, "is_open", False):
                    self.port.closePort()
            except _PORT_EXC as exc:
                log.debug("closing servo port: %s", exc)
            self.port.is_using = False

    def _check_sync(self) -> None:
        """Ping every id, check model and mode, read the EEPROM block; one error for all."""
        problems: dict[int, str] = {}
        for dxl_id in self.ids:
            name = self.servos[dxl_id].name

            def ping() -> tuple[int, int, int]:
                return self._sdk(self.ph.ping, self.port, dxl_id)
            try:
                model = self._exchange(dxl_id, "ping", ping)
            except CommunicationError:
                problems[dxl_id] = f"{name}: no answer"
                continue
            self.servos[dxl_id].model = model
            if model != AX12A_MODEL:
                problems[dxl_id] = f"{name}: model number {model}, expected AX-12A ({AX12A_MODEL})"
                continue
            try:
                ee = self._read(dxl_id, *EEPROM_BLOCK, what="read EEPROM")
            except CommunicationError as exc:
                problems[dxl_id] = f"{name}: {exc}"
                continue
            base = EEPROM_BLOCK[0]

            def reg(n: str) -> int:
                r = AX12A[n]
                return _le(ee, r.address - base, r.size)
            s = self.servos[dxl_id]
            s.firmware = reg("firmware")
            s.temperature_limit = reg("temperature_limit")
            s.alarm_shutdown = reg("alarm_shutdown")
            cw, ccw = reg("cw_angle_limit"), reg("ccw_angle_limit")
            if cw == 0 and ccw == 0:
                problems[dxl_id] = f"{name}: in wheel mode (both angle limits 0)"
                continue
            if reg("status_return_level") == 0:
                problems[dxl_id] = f"{name}: status return level 0 (servo never answers reads)"
                continue
            if reg("return_delay_time") != 0:
                # pypot's lesson: the factory 0.5 ms delay causes timeouts; 0 cures them.
                log.info("servo %d (%s): return delay %d -> 0", dxl_id, name, reg("return_delay_time"))
                self._write(dxl_id, "return_delay_time", 0)
            if not s.alarm_shutdown & 0x04:
                log.warning("servo %d (%s): alarm shutdown mask 0x%02x lacks overheating; the servo "
                            "will not cut torque by itself when hot", dxl_id, name, s.alarm_shutdown)
            if self.temperature_limit_c is not None and self.temperature_limit_c >= s.temperature_limit:
                log.warning("servo %d (%s): configured rest threshold %.0f C is not below the servo's "
                            "own limit %d C", dxl_id, name, self.temperature_limit_c, s.temperature_limit)
            log.debug("servo %d (%s): fw %d, limits %d..%d, temp limit %d C, alarm shutdown 0x%02x",
                      dxl_id, name, s.firmware, cw, ccw, s.temperature_limit, s.alarm_shutdown)
        if problems:
            raise ServoCheckError(problems, self.port.getPortName())

    def _configure_sync(self) -> None:
        """RAM registers, lost at every power cycle: compliance, punch, torque limit."""
        margin, slope = self.compliance
        for dxl_id in self.ids:
            self._write(dxl_id, "cw_compliance_margin", margin)
            self._write(dxl_id, "ccw_compliance_margin", margin)
            self._write(dxl_id, "cw_compliance_slope", slope)
            self._write(dxl_id, "ccw_compliance_slope", slope)
            self._write(dxl_id, "punch", self.punch)
            self._write(dxl_id, "torque_limit", self.torque_limit)

    def _torque_on_sync(self) -> None:
        # goal := present first, or each servo would jump to whatever goal it last held.
        pos = self._read_positions_sync()
        self._write_goal_sync(pos, self.moving_speed)
        for dxl_id in self.ids:
            self._permit("torque on")
            self._write(dxl_id, "torque_enable", 1)

    def _start_sync(self, torque: bool) -> None:
        self._open_sync()
        try:
            self._check_sync()
            self._configure_sync()
            if torque:
                try:
                    self._torque_on_sync()
                except MotionInhibitedError:
                    # An E-stop landed during the connect: stay connected, torque off, so the
                    # daemon can still turn off any servo that kept torque from before.
                    log.warning("servo bus connected with torque off: the E-stop is engaged")
        except BaseException:
            self._close_port_sync()
            raise

    async def connect(self, torque: bool = True) -> None:
        """Open the port, check every servo, configure them and (optionally) turn torque on.

        Raises ``ServoCheckError`` (one message listing every bad id) when servos are missing
        or of the wrong model, ``CommunicationError`` when the port cannot be opened.
        """
        if self._executor is None:
            self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="dxl-bus")
        self.latency_timer_ms = check_latency_timer(self.port.getPortName(), self.sysfs_root)
        loop = asyncio.get_running_loop()
        try:
            await loop.run_in_executor(self._executor, self._start_sync, torque)
        except _PortLost as exc:
            raise CommunicationError(f"servo bus: {exc}") from None
        self._connected = True
        self._lost = False
        self._torque_wanted = torque
        log.info("servo bus on %s: %d AX-12A servos ready (torque %s)",
                 self.port.getPortName(), len(self.ids), "on" if torque else "off")

    async def close(self) -> None:
        """Torque off everywhere (best effort), stop reconnecting, release the port and thread."""
        if self._reconnect_task is not None:
            self._reconnect_task.cancel()
            try:
                await self._reconnect_task
            except (asyncio.CancelledError, Exception):
                pass
            self._reconnect_task = None
        if self._connected and not self._lost:
            await self.torque_off()
        if self._executor is not None:
            await asyncio.get_running_loop().run_in_executor(self._executor, self._close_port_sync)
            self._executor.shutdown(wait=True)
            self._executor = None
        self._connected = False

    # -- lost port and reconnect ------------------------------------------------------------
    @property
    def connected(self) -> bool:
        return self._connected and not self._lost

    @property
    def lost(self) -> bool:
        return self._lost

    def _on_port_lost(self, reason: str) -> None:
        if self._lost:
            return
        log.error("servo bus lost: %s; entering fault mode and reconnecting", reason)
        self._lost = True
        self._lost_reason = reason
        self._reconnect_event = asyncio.Event()
        self._reconnect_task = asyncio.get_running_loop().create_task(
            self._reconnect_loop(), name="dxl-reconnect")

    async def _reconnect_loop(self) -> None:
        delay = self.reconnect_min_s
        assert self._executor is not None
        loop = asyncio.get_running_loop()
        await loop.run_in_executor(self._executor, self._close_port_sync)
        while True:
            await asyncio.sleep(delay)  # back-off first: no busy loop while unplugged
            self.reconnect_attempts += 1
            try:
                await loop.run_in_executor(self._executor, self._start_sync, self._torque_wanted)
            except (CommunicationError, _PortLost) as exc:
                log.info("servo bus reconnect failed (next in %.1f s): %s",
                         min(delay * 2, self.reconnect_max_s), exc)
                delay = min(delay * 2, self.reconnect_max_s)
                continue
            self._lost = False
            self._lost_reason = ""
            self.reconnects += 1
            log.warning("servo bus back on %s after %d attempts", self.port.getPortName(),
                        self.reconnect_attempts)
            if self._reconnect_event is not None:
                self._reconnect_event.set()
            self._reconnect_task = None
            return

    async def wait_connected(self, timeout: float | None = None) -> bool:
        """Wait until a lost bus is back; True when connected."""
        if not self._lost:
            return self._connected
        assert self._reconnect_event is not None
        try:
            await asyncio.wait_for(self._reconnect_event.wait(), timeout)
        except asyncio.TimeoutError:
            return False
        return self.connected

    # -- reading --------------------------------------------------------------------------
    def _read_positions_sync(self, deadline: float | None = None) -> np.ndarray:
        """Every servo's present position; with a ``deadline`` (bus clock), servos not started
        by then keep their last known position (for live polls that must end in time)."""
        reg = AX12A["present_position"]
        pos = (np.zeros(len(self.ids), dtype=int) if self.last_positions is None
               else self.last_positions.copy())
        for k, i in enumerate(self.ids):
            if deadline is not None and self.clock() >= deadline and self.last_positions is not None:
                self.partial_polls += 1
                break
            pos[k] = _le(self._read(i, reg.address, reg.size, "read present_position"), 0, 2)
        self.last_positions = pos
        return pos

    def _read_state_sync(self) -> BusState:
        n = len(self.ids)
        pos, spd, load, volt, temp = (np.zeros(n, dtype=int), np.zeros(n, dtype=int),
                                      np.zeros(n), np.zeros(n), np.zeros(n))
        for k, dxl_id in enumerate(self.ids):
            d = self._read(dxl_id, *STATE_BLOCK, what="read state")
            pos[k] = _le(d, 0, 2)
            spd[k] = _signed10(_le(d, 2, 2))
            load[k] = _signed10(_le(d, 4, 2)) / 1023.0
            volt[k] = d[6] / 10.0
            temp[k] = float(d[7])
            s = self.servos[dxl_id]
            # Plain floats: health() goes straight into JSON.
            s.temperature, s.voltage, s.load = float(temp[k]), float(volt[k]), float(load[k])
        self.last_positions = pos
        return BusState(pos, spd, load, volt, temp, self.error_bytes(), self.clock())

    async def read_positions(self, deadline: float | None = None) -> np.ndarray:
        """Present position of every servo, ticks, in configured order.

        ``deadline`` (on this bus's clock) makes it a live poll: no servo is started after it
        (once every position is known), so a poll ends at most one exchange past it.
        """
        return await self._run(lambda: self._read_positions_sync(deadline))

    async def read_state(self) -> BusState:
        """Present position, speed, load, voltage and temperature of every servo."""
        return await self._run(self._read_state_sync)

    def error_bytes(self) -> dict[int, int]:
        """Latest status error byte per id."""
        return {i: s.last_error for i, s in self.servos.items()}

    # -- writing --------------------------------------------------------------------------
    def _write_goal_sync(self, ticks: np.ndarray, speed: int | np.ndarray) -> None:
        ticks = np.asarray(ticks, dtype=int)
        speeds = np.broadcast_to(np.asarray(speed, dtype=int), ticks.shape)
        if ticks.shape != (len(self.ids),):
            raise ValueError(f"need {len(self.ids)} goal positions, got shape {ticks.shape}")
        if np.any((ticks < 0) | (ticks > 1023)) or np.any((speeds < 0) | (speeds > 1023)):
            raise ValueError("goal positions and speeds must lie in 0..1023")
        self._permit("goal position write")
        values = {i: [int(g) & 0xFF, int(g) >> 8, int(v) & 0xFF, int(v) >> 8]
                  for i, g, v in zip(self.ids, ticks, speeds)}
        self._sync_write("goal_position", 4, values)

    async def write_goal(self, ticks: np.ndarray, speed: int | np.ndarray | None = None) -> None:
        """Goal position and moving speed of every servo in ONE Sync Write (addresses 30..33)."""
        sp = self.moving_speed if speed is None else speed
        await self._run(lambda: self._write_goal_sync(ticks, sp))
        self._torque_wanted = True  # a goal position switches an AX-12A's torque on

    async def hold(self) -> np.ndarray:
        """goal := present on every servo; returns the positions held."""
        def run() -> np.ndarray:
            pos = self._read_positions_sync()
            self._write_goal_sync(pos, self.moving_speed)
            return pos
        return await self._run(run)

    async def torque_on(self) -> None:
        """Torque on everywhere, holding the present posture."""
        await self._run(self._torque_on_sync)
        self._torque_wanted = True

    def _torque_off_sync(self) -> dict[int, str]:
        failed: dict[int, str] = {}
        # A broadcast first reaches every servo that can hear at all, in one packet...
        try:
            self._sync_write("torque_enable", 1, {i: [0] for i in self.ids})
        except CommunicationError as exc:
            log.warning("torque off broadcast: %s", exc)
        # ... then each servo individually, with confirmation; one failure stops nothing.
        for dxl_id in self.ids:
            try:
                self._write(dxl_id, "torque_enable", 0)
            except CommunicationError as exc:
                failed[dxl_id] = str(exc)
            except _PortLost as exc:
                failed.update({i: f"port lost: {exc}" for i in self.ids if i not in failed})
                raise
        return failed

    async def torque_off(self) -> dict[int, str]:
        """Torque off on every servo; never raises. Returns {id: problem} for unconfirmed ones."""
        self._torque_wanted = False
        if not self.connected:
            log.error("torque off: servo bus not connected; servos keep their last state")
            return {i: "bus not connected" for i in self.ids}
        try:
            failed = await self._run(self._torque_off_sync)
        except CommunicationError as exc:
            log.error("torque off: %s", exc)
            return {i: str(exc) for i in self.ids}
        if failed:
            log.error("torque off not confirmed by %d servo(s): %s", len(failed), failed)
        return failed

    # -- health ----------------------------------------------------------------------------
    def health(self) -> dict[str, Any]:
        return {
            "port": self.port.getPortName(),
            "connected": self.connected,
            "lost": self._lost,
            "lost_reason": self._lost_reason,
            "reconnects": self.reconnects,
            "reconnect_attempts": self.reconnect_attempts,
            "latency_timer_ms": self.latency_timer_ms,
            "sync_writes": self.sync_writes,
            "partial_polls": self.partial_polls,
            "read_recoveries": self.read_recoveries,
            "servos": [s.as_dict() for s in self.servos.values()],
        }
