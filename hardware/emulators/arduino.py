"""An emulated Arduino Uno running curiosom_accel.ino, on a pty.

Like the real board it resets when the host opens the port: it stays silent for ``boot_s``
(the bootloader), may emit bootloader noise, prints ``READY curiosom-accel 1``, then streams
``A <x> <y>*HH`` lines at ``rate_hz``. The values come from ``self.mg`` (settable), and faults
can be injected: raw garbage, lines with a wrong checksum, lines split across writes, silence.
The line format is built here independently of ``hardware.accelerometer``.
"""
from __future__ import annotations

import time
from collections.abc import Sequence

from hardware.emulators.pty import PtyDevice

READY_LINE = b"READY curiosom-accel 1 k=5 period_us=10000 timing=edges filter=median emulated\n"


def sample_line(values: Sequence[int], bad_checksum: bool = False) -> bytes:
    payload = ("A " + " ".join(str(int(v)) for v in values)).encode("ascii")
    c = 0
    for b in payload:
        c ^= b
    if bad_checksum:
        c ^= 0xFF
    return payload + b"*" + f"{c:02X}".encode() + b"\n"


class ArduinoAccelEmulator(PtyDevice):
    """The Uno + Memsic 2125 as the host sees them over USB serial."""

    def __init__(self, mg: Sequence[int] = (0, 0), *, rate_hz: float = 100.0, boot_s: float = 0.05,
                 boot_noise: bytes = b"\x00\xf0\x7f", link_path: str | None = None,
                 ready_line: bytes = READY_LINE) -> None:
        super().__init__(link_path, name="accel")
        self.mg = list(mg)
        self.rate_hz = rate_hz
        self.boot_s = boot_s
        self.boot_noise = boot_noise
        self.ready_line = ready_line
        self.silent = False  # True: the sketch hangs (no lines at all)
        self.lines_sent = 0
        self.resets = 0
        self._boot_until: float | None = None
        self._booted = False
        self._next_t = 0.0
        self._inject: list[bytes] = []
        self._bad_checksums = 0
        self._split = 0

    # -- fault injection --------------------------------------------------------------------
    def inject(self, raw: bytes) -> None:
        """Send raw bytes (garbage) before the next line."""
        with self.lock:
            self._inject.append(raw)

    def corrupt_lines(self, n: int) -> None:
        """The next ``n`` sample lines carry a wrong checksum."""
        with self.lock:
            self._bad_checksums += n

    def split_lines(self, n: int) -> None:
        """Send the next ``n`` lines in two writes with a pause between (a partial read)."""
        with self.lock:
            self._split += n

    def set_mg(self, *values: int) -> None:
        with self.lock:
            self.mg = list(values)

    # -- the board ---------------------------------------------------------------------------
    def on_host_open(self) -> None:
        # DTR pulse -> reset -> bootloader -> sketch: the host sees silence, then READY.
        with self.lock:
            self.resets += 1
            self._boot_until = time.monotonic() + self.boot_s
            self._booted = False

    def on_host_close(self) -> None:
        with self.lock:
            self._boot_until = None
            self._booted = False

    def on_unplug(self) -> None:
        self.on_host_close()

    def step(self, data: bytes) -> None:
        now = time.monotonic()
        with self.lock:
            if not self.host_open or self._boot_until is None or now < self._boot_until:
                return
            if not self._booted:
                self._booted = True
                self._next_t = now
                out = [self.boot_noise, self.ready_line]
                self._write_all(out)
                return
            if self.silent or now < self._next_t:
                return
            self._next_t = max(self._next_t + 1.0 / self.rate_hz, now - 0.1)
            out = list(self._inject)
            self._inject.clear()
            bad = self._bad_checksums > 0
            if bad:
                self._bad_checksums -= 1
            line = sample_line(self.mg, bad_checksum=bad)
            split = self._split > 0
            if split:
                self._split -= 1
        if split:
            half = len(line) // 2
            self._write_all(out + [line[:half]])
            time.sleep(0.005)
            self._write_all([line[half:]])
        else:
            self._write_all(out + [line])
        with self.lock:
            self.lines_sent += 1

    def _write_all(self, chunks: list[bytes]) -> None:
        for c in chunks:
            if c:
                self.write(c)
