"""A full disk and the data directory's permissions.

The full disk is real: a 2 MiB tmpfs mounted for the test and filled up while the daemon
learns. Mounting needs root; without it the disk is faked by making the store's writes raise
ENOSPC and "database or disk is full" (``Disk.fill``), and start-up cases that need a real
filesystem are skipped.
"""
from __future__ import annotations

import contextlib
import errno
import gc
import logging
import os
import sqlite3
import stat
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from server import persistence
from server.persistence import ESTOP_NAME, ESTOP_READY, Store, load_or_create_token
from tests.fakes import FakeRobot, auth, daemon
from tests.test_server_api import status, wait_for

H = auth("t" * 32)


class Disk:
    """A small filesystem at ``path`` that can be filled up and freed again."""

    def __init__(self, path: Path, real: bool, monkeypatch: pytest.MonkeyPatch) -> None:
        self.path, self.real, self._mp = path, real, monkeypatch
        self._filler: Path | None = None

    def fill(self) -> None:
        if self.real:
            self._filler = fill(self.path)
            return

        def no_space(*a: Any, **kw: Any) -> None:
            raise OSError(errno.ENOSPC, "No space left on device")

        def db_full(*a: Any, **kw: Any) -> None:
            raise sqlite3.OperationalError("database or disk is full")
        self._mp.setattr(persistence, "atomic_write", no_space)
        self._mp.setattr(persistence.RunLog, "append", db_full)
        self._mp.setattr(persistence.RunLog, "event", db_full)

    def free(self) -> None:
        if self._filler is not None:
            self._filler.unlink()
        self._mp.undo()


@pytest.fixture
def small_disk(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[Disk]:
    """A real 2 MiB filesystem (tmpfs), unmounted afterwards; a faked one without root."""
    mnt = tmp_path / "disk"
    mnt.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=2m,mode=0755", "tmpfs", str(mnt)],
                       capture_output=True, text=True)
    try:
        yield Disk(mnt, r.returncode == 0, monkeypatch)
    finally:
        if r.returncode == 0:
            subprocess.run(["umount", "-l", str(mnt)], check=False)


def fill(disk: Path) -> Path:
    """Write a filler file until the filesystem is full; returns it (delete it to free space).

    A daemon writing to the same filesystem may free a little space meanwhile (a checkpoint's
    temporary file removed after its failed write), so the filling is repeated until one more
    byte does not fit."""
    filler = disk / "filler"
    fd = os.open(filler, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o600)
    try:
        for _ in range(50):
            for size in (1 << 16, 4096, 1):
                with contextlib.suppress(OSError):
                    while True:
                        os.write(fd, b"\0" * size)
            try:
                os.write(fd, b"\0")
            except OSError as exc:
                assert exc.errno == errno.ENOSPC
                return filler
    finally:
        os.close(fd)
    raise AssertionError(f"{disk} did not stay full")


def test_full_disk_never_blocks_stop_resume_or_the_recovery(small_disk: Disk, caplog) -> None:
    data = small_disk.path / "data"
    caplog.set_level(logging.ERROR, logger="asyncio")
    robot = FakeRobot()
    with daemon(data, robot=robot, grid="3x3", fault_retries=1, fault_retry_s=0.2) as (client, runtime):
        wait_for(lambda: status(client)["iteration"] >= 3, what="iterations")
        small_disk.fill()
        st = wait_for(lambda: (s := status(client))["mode"] == "fault" and s, what="disk-full fault")
        assert "No space left" in st["fault"] or "disk is full" in st["fault"], st["fault"]
        assert st["storage"]["ok"] is False and st["storage"]["error"]
        h = client.get("/api/health").json()
        assert h["ok"] is False and "storage" in h["reason"] and h["storage"]["ok"] is False
        time.sleep(0.6)  # the automatic recovery runs (and fails again) on the full disk
        r = client.post("/api/checkpoint", headers=H)
        assert r.status_code == 409 and "checkpoint not written" in r.json()["detail"]
        # resume: every state change completes; never "learning" without a loop
        r = client.post("/api/resume", headers=H)
        assert r.status_code in (200, 409), r.text
        if status(client)["mode"] == "learning":
            assert not runtime._tasks["loop"].done()
        wait_for(lambda: status(client)["mode"] == "fault", what="faulting again on the full disk")
        # the E-stop: 200, torque off, and the marker is on disk although nothing fits there
        r = client.post("/api/stop", headers=H)
        assert r.status_code == 200 and r.json()["mode"] == "stopped"
        assert not robot.torque and (data / ESTOP_NAME).exists()
        # and resume + stop once more on the full disk (the marker goes and comes back)
        r = client.post("/api/resume", headers=H)
        assert r.status_code == 200 and not (data / ESTOP_NAME).exists()
        if status(client)["mode"] == "learning":
            assert not runtime._tasks["loop"].done()
        assert client.post("/api/stop", headers=H).status_code == 200
        assert (data / ESTOP_NAME).exists()
    gc.collect()
    never = [r.getMessage() for r in caplog.records if "never retrieved" in r.getMessage()]
    assert never == []
    # Space is freed; the restarted daemon (systemd would) comes up stopped.
    small_disk.free()
    robot = FakeRobot()
    with daemon(data, robot=robot, grid="3x3") as (client, runtime):
        st = status(client)
        assert st["mode"] == "stopped" and st["storage"]["ok"] is True
        time.sleep(0.2)
        assert "move" not in robot.calls and not robot.torque


def mode_of(p: Path) -> int:
    return stat.S_IMODE(os.lstat(p).st_mode)


def test_data_dir_is_private_even_if_it_existed(tmp_path: Path) -> None:
    data = tmp_path / "data"
    data.mkdir(mode=0o755)
    os.chmod(data, 0o755)
    (data / "notes.txt").write_text("left here by hand")
    os.chmod(data / "notes.txt", 0o644)
    old = os.umask(0o022)
    try:
        load_or_create_token(data)
        with daemon(data, robot=FakeRobot(), grid="3x3") as (client, runtime):
            wait_for(lambda: status(client)["iteration"] >= 2, what="iterations")
            client.post("/api/checkpoint", headers=H)
            runtime.store.write_config({"what": "config"})
            assert client.post("/api/stop", headers=H).status_code == 200
            names = {p.name for p in data.iterdir()}
            for want in ("brain.npz", "brain.npz.prev", "runs.sqlite", "runs.sqlite-wal",
                         "runs.sqlite-shm", "config.json", "token", ESTOP_NAME):
                assert want in names, names
            assert mode_of(data) == 0o700
            bad = {p.name: oct(mode_of(p)) for p in data.iterdir() if mode_of(p) != 0o600}
            assert bad == {}
    finally:
        os.umask(old)
    # and a new directory
    Store(tmp_path / "new")
    assert mode_of(tmp_path / "new") == 0o700


def test_estop_marker_needs_no_free_space(small_disk: Disk) -> None:
    if not small_disk.real:
        pytest.skip("needs a real small filesystem (mount is not allowed here)")
    store = Store(small_disk.path / "data")
    assert (store.dir / ESTOP_READY).is_file() and not store.estop_engaged  # written in advance
    small_disk.fill()
    for _ in range(3):  # engage and release on the full disk, again and again
        assert store.set_estop(True, "E-stop") and store.estop_engaged
        assert "E-stop engaged" in (store.dir / ESTOP_NAME).read_text()
        assert store.set_estop(False) and not store.estop_engaged
        assert (store.dir / ESTOP_READY).is_file()  # its disk block kept for the next one
    (store.dir / ESTOP_READY).unlink()  # none prepared (the disk was full at start-up)
    assert store.set_estop(True) and store.estop_engaged
    assert Store(store.dir).estop_engaged  # as a restarted daemon sees it
    assert store.storage_error is None
