"""A byte-level emulator of AX-12A servos on a Dynamixel Protocol 1.0 bus, on a pty.

Written from the protocol description (packet = FF FF id length instruction params checksum,
checksum = ~(id + length + instruction + params) & 0xFF; status = FF FF id length error params
checksum), not from any other project's code. The host talks to it with the real
dynamixel-sdk ``PortHandler`` opening ``emulator.port``.

Behaviour: PING, READ, WRITE and SYNC_WRITE; REG_WRITE/ACTION/RESET answer with the
instruction error bit. Present position moves toward the goal at the moving speed while torque
is on; writes outside the angle limits set the angle-limit bit; temperatures above the
temperature limit set the overheating bit and, with the alarm-shutdown mask, turn torque off.
Fault injection: drop, delay or corrupt replies (the next n, or a random fraction of all),
force error bits or temperatures, remove servos, change model numbers, move limbs "by hand".
"""
from __future__ import annotations

import logging
import random
import time
from dataclasses import dataclass, field

from hardware.emulators.pty import PtyDevice

log = logging.getLogger(__name__)

BROADCAST = 0xFE
PING, READ, WRITE, REG_WRITE, ACTION, RESET, SYNC_WRITE = 1, 2, 3, 4, 5, 6, 0x83
ERR_VOLTAGE, ERR_ANGLE, ERR_OVERHEAT, ERR_RANGE, ERR_CHECKSUM, ERR_OVERLOAD, ERR_INSTRUCTION = (
    0x01, 0x02, 0x04, 0x08, 0x10, 0x20, 0x40)

TABLE_SIZE = 50
READ_ONLY = set(range(0, 3)) | set(range(36, 44)) | {45, 46}  # model, firmware, present_*, moving
TICKS_PER_S_PER_UNIT = 0.111 * 1023 / 300 * 360 / 60  # 0.111 rpm per moving-speed unit


def checksum(body: bytes | list[int]) -> int:
    return (~sum(body)) & 0xFF


@dataclass
class Servo:
    """One emulated AX-12A: its control table and continuous position."""

    id: int
    model: int = 12
    table: bytearray = field(default_factory=lambda: bytearray(TABLE_SIZE))
    pos: float = 512.0
    forced_error: int = 0  # OR'ed into every status packet
    present: bool = True  # False: never answers (unplugged from the daisy chain)

    def __post_init__(self) -> None:
        t = self.table
        t[0:2] = self.model.to_bytes(2, "little")
        t[2] = 24  # firmware
        t[3] = self.id
        t[4] = 1  # 1 Mbps
        t[5] = 250  # return delay, 2 us units (factory 0.5 ms)
        t[6:8] = (0).to_bytes(2, "little")  # cw angle limit
        t[8:10] = (1023).to_bytes(2, "little")  # ccw angle limit
        t[11] = 70  # temperature limit
        t[12], t[13] = 60, 140  # voltage limits, 0.1 V
        t[14:16] = (1023).to_bytes(2, "little")  # max torque
        t[16] = 2  # status return level: answer everything
        t[17], t[18] = 36, 36  # alarm LED / shutdown: overheating | overload
        t[26], t[27], t[28], t[29] = 1, 1, 32, 32
        t[34:36] = (1023).to_bytes(2, "little")  # torque limit := max torque at power-on
        t[42] = 120  # 12.0 V
        t[43] = 30  # deg C
        t[48:50] = (32).to_bytes(2, "little")
        self.set_position(self.pos)
        t[30:32] = int(self.pos).to_bytes(2, "little")

    def word(self, addr: int) -> int:
        return int.from_bytes(self.table[addr:addr + 2], "little")

    def set_position(self, ticks: float) -> None:
        self.pos = max(0.0, min(1023.0, float(ticks)))
        self.table[36:38] = int(round(self.pos)).to_bytes(2, "little")

    @property
    def torque(self) -> bool:
        return bool(self.table[24])

    @property
    def temperature(self) -> int:
        return self.table[43]

    def status_error(self) -> int:
        e = self.forced_error
        if self.temperature > self.table[11]:
            e |= ERR_OVERHEAT
        return e


@dataclass
class WriteRecord:
    """One write as the emulator saw it."""

    t: float
    instruction: str  # "write" or "sync_write"
    id: int
    address: int
    data: bytes


class AX12Emulator(PtyDevice):
    """Several AX-12A servos behind one USB2Dynamixel, on a pty."""

    def __init__(self, ids: list[int] | range = range(1, 19), *, link_path: str | None = None,
                 speed_scale: float = 1.0, start_positions: dict[int, float] | None = None) -> None:
        super().__init__(link_path, name="ax12")
        self.servos: dict[int, Servo] = {}
        for i in ids:
            self.servos[i] = Servo(i, pos=(start_positions or {}).get(i, 512.0))
        self.speed_scale = speed_scale  # >1 makes limbs move faster than real ones
        self.writes: list[WriteRecord] = []
        self.instructions: list[tuple[int, int]] = []  # (instruction, id) of every packet
        self._buf = bytearray()
        self._drop: dict[int | None, int] = {}
        self._corrupt: dict[int | None, int] = {}
        self._delay: dict[int, float] = {}
        self._last_t = time.monotonic()
        self.bad_packets = 0
        self._pending_inst = 0
        self._drop_rate = 0.0
        self._delay_all = 0.0
        self._rng = random.Random(0)
        self.replies_sent = 0
        self.replies_dropped = 0

    # -- fault injection --------------------------------------------------------------------
    def drop_replies(self, dxl_id: int | None = None, n: int = 1) -> None:
        """Swallow the next ``n`` status packets of ``dxl_id`` (None: of any servo)."""
        with self.lock:
            self._drop[dxl_id] = self._drop.get(dxl_id, 0) + n

    def corrupt_replies(self, dxl_id: int | None = None, n: int = 1) -> None:
        """Send the next ``n`` status packets with a wrong checksum."""
        with self.lock:
            self._corrupt[dxl_id] = self._corrupt.get(dxl_id, 0) + n

    def delay_replies(self, dxl_id: int, seconds: float) -> None:
        """Answer ``dxl_id`` late (0 to stop)."""
        with self.lock:
            self._delay[dxl_id] = seconds

    def set_noise(self, drop_rate: float = 0.0, delay_s: float = 0.0, seed: int = 0) -> None:
        """A noisy bus: drop each status packet with probability ``drop_rate`` (seeded) and
        answer every servo ``delay_s`` late; (0, 0) turns it off."""
        if not 0.0 <= drop_rate <= 1.0 or delay_s < 0:
            raise ValueError(f"drop_rate must be in [0, 1] and delay_s >= 0, got {drop_rate}, {delay_s}")
        with self.lock:
            self._drop_rate, self._delay_all = float(drop_rate), float(delay_s)
            self._rng = random.Random(seed)

    def set_error(self, dxl_id: int, bits: int) -> None:
        """Force status error bits (e.g. ERR_OVERLOAD) on every reply of ``dxl_id``."""
        with self.lock:
            self.servos[dxl_id].forced_error = bits
            if bits & ERR_OVERLOAD and self.servos[dxl_id].table[18] & ERR_OVERLOAD:
                self.servos[dxl_id].table[24] = 0  # alarm shutdown cuts torque

    def set_temperature(self, dxl_id: int, celsius: int) -> None:
        with self.lock:
            s = self.servos[dxl_id]
            s.table[43] = celsius
            if s.status_error() & ERR_OVERHEAT and s.table[18] & ERR_OVERHEAT:
                s.table[24] = 0

    def set_present(self, dxl_id: int, ticks: float) -> None:
        """Move a limb by hand (only sticks while torque is off, as on the real servo)."""
        with self.lock:
            self.servos[dxl_id].set_position(ticks)

    def remove(self, dxl_id: int) -> None:
        """Disconnect one servo from the chain."""
        with self.lock:
            self.servos[dxl_id].present = False

    def set_model(self, dxl_id: int, model: int) -> None:
        with self.lock:
            self.servos[dxl_id].table[0:2] = model.to_bytes(2, "little")

    def writes_to(self, address: int, instruction: str | None = None) -> list[WriteRecord]:
        with self.lock:
            return [w for w in self.writes if w.address == address
                    and (instruction is None or w.instruction == instruction)]

    def clear_log(self) -> None:
        with self.lock:
            self.writes.clear()
            self.instructions.clear()

    # -- the bus ---------------------------------------------------------------------------------
    def on_unplug(self) -> None:
        with self.lock:
            self._buf.clear()

    def on_host_open(self) -> None:
        with self.lock:
            self._buf.clear()

    def step(self, data: bytes) -> None:
        self._physics()
        if not data:
            return
        with self.lock:
            self._buf.extend(data)
            packets = self._take_packets()
        for pkt in packets:
            self._handle(pkt)

    def _physics(self) -> None:
        now = time.monotonic()
        with self.lock:
            dt, self._last_t = now - self._last_t, now
            for s in self.servos.values():
                goal = s.word(30)
                if not s.torque:
                    s.table[46] = 0
                    s.table[38:40] = b"\0\0"
                    continue
                speed_units = s.word(32) & 0x3FF or 1023  # 0 means "as fast as possible"
                v = speed_units * TICKS_PER_S_PER_UNIT * self.speed_scale
                err = goal - s.pos
                step = max(-v * dt, min(v * dt, err))
                s.set_position(s.pos + step)
                moving = abs(goal - s.pos) > s.table[26]
                s.table[46] = int(moving)
                spd = int(speed_units if moving else 0)
                s.table[38:40] = (spd | (0x400 if err < 0 and moving else 0)).to_bytes(2, "little")

    def _take_packets(self) -> list[bytes]:
        out = []
        buf = self._buf
        while True:
            start = buf.find(b"\xff\xff")
            if start < 0:
                del buf[:-1 or None]  # keep a trailing 0xFF that may start a header
                return out
            del buf[:start]
            # Skip runs of 0xFF: the id byte is never 0xFF.
            while len(buf) >= 3 and buf[2] == 0xFF:
                del buf[0]
            if len(buf) < 4:
                return out
            length = buf[3]
            total = length + 4
            if length < 2:
                del buf[:2]
                self.bad_packets += 1
                continue
            if len(buf) < total:
                return out
            out.append(bytes(buf[:total]))
            del buf[:total]

    def _reply(self, s: Servo, error: int, params: bytes = b"") -> None:
        with self.lock:
            if s.table[16] == 0 or (s.table[16] == 1 and self._pending_inst != READ and self._pending_inst != PING):
                return  # status return level says: stay quiet
            for key in (s.id, None):
                if self._drop.get(key, 0) > 0:
                    self._drop[key] -= 1
                    self.replies_dropped += 1
                    return
            if self._drop_rate and self._rng.random() < self._drop_rate:
                self.replies_dropped += 1
                return
            body = bytes([s.id, len(params) + 2, error]) + params
            csum = checksum(body)
            for key in (s.id, None):
                if self._corrupt.get(key, 0) > 0:
                    self._corrupt[key] -= 1
                    csum ^= 0x5A
                    break
            delay = self._delay.get(s.id, 0.0) + self._delay_all + s.table[5] * 2e-6
            self.replies_sent += 1
        if delay:
            time.sleep(delay)
        self.write(b"\xff\xff" + body + bytes([csum]))

    def _handle(self, pkt: bytes) -> None:
        dxl_id, length, inst = pkt[2], pkt[3], pkt[4]
        params = pkt[5:-1]
        with self.lock:
            self.instructions.append((inst, dxl_id))
            self._pending_inst = inst
            target = self.servos.get(dxl_id)
            if target is not None and not target.present:
                target = None
        if checksum(pkt[2:-1]) != pkt[-1]:
            self.bad_packets += 1
            if target is not None:
                self._reply(target, target.status_error() | ERR_CHECKSUM)
            return
        if inst == SYNC_WRITE and dxl_id == BROADCAST:
            self._sync_write(params)
            return
        if dxl_id == BROADCAST:
            if inst == WRITE and len(params) >= 2:
                for s in list(self.servos.values()):
                    if s.present:
                        self._write_table(s, params[0], params[1:], "write")
            return
        if target is None:
            return
        s = target
        if inst == PING:
            self._reply(s, s.status_error())
        elif inst == READ and len(params) == 2:
            addr, n = params
            with self.lock:
                if addr + n > TABLE_SIZE:
                    err, data = s.status_error() | ERR_RANGE, b""
                else:
                    err, data = s.status_error(), bytes(s.table[addr:addr + n])
            self._reply(s, err, data)
        elif inst == WRITE and len(params) >= 2:
            err = self._write_table(s, params[0], params[1:], "write")
            self._reply(s, s.status_error() | err)
        else:
            self._reply(s, s.status_error() | ERR_INSTRUCTION)

    def _sync_write(self, params: bytes) -> None:
        if len(params) < 2:
            return
        addr, n = params[0], params[1]
        rest = params[2:]
        for k in range(0, len(rest) - n, n + 1):
            s = self.servos.get(rest[k])
            if s is not None and s.present:
                self._write_table(s, addr, rest[k + 1:k + 1 + n], "sync_write")

    def _write_table(self, s: Servo, addr: int, data: bytes, how: str) -> int:
        """Apply a write like the servo would; returns error bits it causes."""
        with self.lock:
            self.writes.append(WriteRecord(time.monotonic(), how, s.id, addr, bytes(data)))
            if addr + len(data) > TABLE_SIZE or any(a in READ_ONLY for a in range(addr, addr + len(data))):
                return ERR_RANGE
            new = bytearray(s.table)
            new[addr:addr + len(data)] = data
            err = 0
            goal = int.from_bytes(new[30:32], "little")
            if 30 in range(addr, addr + len(data)) or 31 in range(addr, addr + len(data)):
                cw, ccw = s.word(6), s.word(8)
                if goal > 1023 or not (cw <= goal <= ccw) and not (cw == 0 and ccw == 0):
                    return ERR_ANGLE  # the servo refuses the goal
            if int.from_bytes(new[34:36], "little") > 1023 or int.from_bytes(new[32:34], "little") > 1023:
                return ERR_RANGE
            if new[24] > 1:
                return ERR_RANGE
            if 30 in range(addr, addr + len(data)):
                new[24] = 1  # like the real servo: a goal position switches torque on
            s.table[:] = new
            if s.table[24] and s.status_error() & s.table[18] & (ERR_OVERHEAT | ERR_OVERLOAD):
                s.table[24] = 0  # alarm shutdown keeps a hot servo limp
            return err
