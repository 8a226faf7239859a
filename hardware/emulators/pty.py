"""A pseudo-terminal "device" that can be unplugged and plugged back in.

The device side is the pty master, driven by a thread; the host side opens a stable symlink
(like a udev ``/dev/serial/by-id/...`` link) that points at the current pty slave. Unplugging
closes the master, which makes the host's reads and writes fail with EIO and removes the slave
path; plugging in creates a fresh pty and repoints the link.
"""
from __future__ import annotations

import logging
import os
import select
import tempfile
import threading
import time
import tty
from collections.abc import Callable

log = logging.getLogger(__name__)


class PtyDevice:
    """Base for emulators: owns the pty, the link and the thread; subclasses implement ``step``."""

    poll_s = 0.002  # thread wake-up period when idle; small enough for sub-ms-ish replies

    def __init__(self, link_path: str | None = None, name: str = "emu") -> None:
        if link_path is None:
            self._tmpdir: str | None = tempfile.mkdtemp(prefix=f"curiosom-{name}-")
            link_path = os.path.join(self._tmpdir, name)
        else:
            self._tmpdir = None
        self.port = link_path  # what the host opens
        self.name = name
        self.lock = threading.RLock()
        self._master: int | None = None
        self.slave_name: str | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self.host_open = False  # whether the host side currently has the slave open
        self.plugged = False

    # -- pty lifetime -------------------------------------------------------------------------
    def _plug(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)  # no echo, no line editing, 8-bit clean, before anyone opens it
        self.slave_name = os.ttyname(slave)
        # Close our slave so the master sees POLLHUP until the host opens it: that is how we
        # notice "port opened" (which resets an Arduino).
        os.close(slave)
        tmp = self.port + ".tmp"
        if os.path.lexists(tmp):
            os.unlink(tmp)
        os.symlink(self.slave_name, tmp)
        os.replace(tmp, self.port)
        with self.lock:
            self._master = master
            self.plugged = True
            self.host_open = False

    def unplug(self) -> None:
        """Pull the USB cable: the host's open port starts failing, the path disappears."""
        with self.lock:
            if self._master is not None:
                os.close(self._master)
                self._master = None
            self.plugged = False
            self.host_open = False
            if os.path.lexists(self.port):
                os.unlink(self.port)
        self.on_unplug()

    def replug(self) -> None:
        """Plug the cable back in (a new pty behind the same link)."""
        with self.lock:
            if self.plugged:
                return
            self._plug()

    def start(self) -> "PtyDevice":
        self._plug()
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name=f"{self.name}-emulator", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2)
            self._thread = None
        self.unplug()
        if self._tmpdir is not None:
            try:
                os.rmdir(self._tmpdir)
            except OSError:
                pass

    def __enter__(self) -> "PtyDevice":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def wait_until(self, predicate: Callable[[], bool], timeout: float = 1.0) -> bool:
        """Poll ``predicate`` (under the lock) until true; for packets that get no reply."""
        end = time.monotonic() + timeout
        while True:
            with self.lock:
                if predicate():
                    return True
            if time.monotonic() > end:
                return False
            time.sleep(0.002)

    # -- I/O helpers for subclasses -------------------------------------------------------------
    def write(self, data: bytes) -> None:
        with self.lock:
            if self._master is None or not self.host_open:
                return
            try:
                os.write(self._master, data)
            except OSError as exc:  # host closed in the meantime
                log.debug("%s: write failed: %s", self.name, exc)

    def _run(self) -> None:
        while not self._stop.is_set():
            with self.lock:
                master = self._master
            if master is None:
                self._stop.wait(self.poll_s)
                self.step(b"")
                continue
            p = select.poll()
            p.register(master, select.POLLIN)
            try:
                events = p.poll(self.poll_s * 1000)
            except (OSError, ValueError):
                continue
            data = b""
            hup = any(ev & select.POLLHUP for _, ev in events)
            opened_now = False
            with self.lock:
                if master != self._master:
                    continue
                if hup:
                    if self.host_open:
                        self.host_open = False
                        self.on_host_close()
                    self._stop.wait(self.poll_s)  # nobody listening: don't spin
                elif not self.host_open:
                    self.host_open = True
                    opened_now = True
                if not hup and any(ev & select.POLLIN for _, ev in events):
                    try:
                        data = os.read(master, 4096)
                    except OSError:
                        data = b""
            if opened_now:
                self.on_host_open()
            self.step(data)

    # -- hooks --------------------------------------------------------------------------------
    def step(self, data: bytes) -> None:
        """Called every poll period with whatever the host sent (maybe nothing)."""

    def on_host_open(self) -> None:
        """The host opened the port."""

    def on_host_close(self) -> None:
        """The host closed the port."""

    def on_unplug(self) -> None:
        """The device was unplugged."""
