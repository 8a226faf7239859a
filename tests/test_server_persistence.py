"""Checkpoint files, the SQLite log, the recovery rule, the token file, settings and sd_notify."""
from __future__ import annotations

import os
import socket
import stat
import time
from pathlib import Path

import numpy as np
import pytest

from hardware.errors import BadConfigError
from server import sdnotify
from server.persistence import (
    CHECKPOINT_FORMAT,
    CheckpointMismatchError,
    IterationRow,
    Store,
    atomic_write,
    encode_checkpoint,
    load_or_create_token,
    read_checkpoint,
)
from server.settings import Settings, default_data_dir, load_settings

ROBOT = {"kind": "sim", "name": "sim:bioloid", "dim_x": 18}
EXPECTED = {"grid": "5x5", "robot": ROBOT}


def header(iteration: int, **over) -> dict:
    h = {"format": CHECKPOINT_FORMAT, "iteration": iteration, "grid": "5x5", "robot": dict(ROBOT),
         "agent": {"iteration": iteration}}
    h.update(over)
    return h


def row(i: int) -> IterationRow:
    return IterationRow(iteration=i, time=time.time(), s_i=1, s_g=2, s_f=2, success=True,
                        x_try=[0.0] * 3, x_reached=[0.1] * 3, g=[0.0, -1.0], reward_s=0.1,
                        reward_sa=0.2, reward=0.3, mode="learn", metrics={"iteration": i})


def test_checkpoint_round_trip_keeps_previous(tmp_path: Path) -> None:
    store = Store(tmp_path)
    a = {"som.x": np.arange(6.0).reshape(2, 3), "visits": np.array([1, 2], dtype=np.int64)}
    store.commit(row(1), header(1), a)
    store.commit(row(2), header(2), {**a, "som.x": a["som.x"] + 1})
    h, arrays = read_checkpoint(store.checkpoint_path)
    assert h["iteration"] == 2 and np.array_equal(arrays["som.x"], a["som.x"] + 1)
    assert arrays["visits"].dtype == np.int64
    prev, _ = read_checkpoint(tmp_path / "brain.npz.prev")
    assert prev["iteration"] == 1
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]
    assert store.log.count() == 2 and store.log.integrity_ok()


def test_damaged_checkpoint_falls_back_to_prev(tmp_path: Path) -> None:
    store = Store(tmp_path)
    store.commit(row(1), header(1), {"a": np.zeros(2)})
    store.commit(row(2), header(2), {"a": np.ones(2)})
    store.checkpoint_path.write_bytes(b"PK\x03\x04 torn")
    found = store.latest_checkpoint()
    assert found is not None and found[0]["iteration"] == 1 and found[2].name == "brain.npz.prev"
    # rows 2 (one ahead of the good checkpoint) is in flight by the rule and may be dropped
    res = store.open_run(EXPECTED)
    assert res.header["iteration"] == 1 and store.log.last_iteration() == 1


def test_recovery_drops_the_row_in_flight(tmp_path: Path) -> None:
    store = Store(tmp_path)
    store.commit(row(1), header(1), {"a": np.zeros(2)})
    store.log.append(row(2))  # killed after the row, before its checkpoint
    store.close()
    res = Store(tmp_path).open_run(EXPECTED)
    assert res.header["iteration"] == 1 and res.dropped_rows == 1


def test_recovery_refuses_to_delete_more_than_one_row(tmp_path: Path) -> None:
    store = Store(tmp_path)
    store.commit(row(1), header(1), {"a": np.zeros(2)})
    for i in (2, 3, 4):
        store.log.append(row(i))
    with pytest.raises(BadConfigError, match="refusing to delete 3 rows"):
        store.open_run(EXPECTED)
    assert store.log.last_iteration() == 4


def test_a_failed_checkpoint_takes_its_row_back_so_a_restart_resumes(tmp_path: Path, monkeypatch) -> None:
    """A full disk that takes the row but not the checkpoint, twice (the daemon retries by
    itself): the rows are taken back, and the restarted store resumes from the checkpoint on
    disk instead of refusing to drop two rows. If the disk refuses the DELETE too, the row goes
    before the next one is added."""
    import server.persistence as persistence

    store = Store(tmp_path)
    store.commit(row(1), header(1), {"a": np.zeros(2)})
    real = persistence.atomic_write

    def full(*a, **k):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(persistence, "atomic_write", full)
    for i in (2, 3):
        with pytest.raises(OSError):
            store.commit(row(i), header(i), {"a": np.ones(2)})
        assert store.log.last_iteration() == 1 and store.storage_error
    # the DELETE refused as well: the row stays until the next commit takes it back first
    delete = store.log.delete_after

    def no_delete(after):
        raise persistence.sqlite3.OperationalError("database or disk is full")

    monkeypatch.setattr(store.log, "delete_after", no_delete)
    with pytest.raises(OSError):
        store.commit(row(4), header(4), {"a": np.ones(2)})
    assert store.log.last_iteration() == 4
    monkeypatch.setattr(store.log, "delete_after", delete)
    monkeypatch.setattr(persistence, "atomic_write", real)
    store.commit(row(5), header(5), {"a": np.full(2, 5.0)})  # space again
    assert [r["iteration"] for r in store.log.metrics_since(0, 10)] == [1, 5]
    store.close()
    res = Store(tmp_path).open_run(EXPECTED)
    assert res.header["iteration"] == 5 and res.dropped_rows == 0


def test_a_gap_left_by_a_taken_back_row_is_not_counted_as_rows(tmp_path: Path, monkeypatch) -> None:
    """Row 2's checkpoint and its take-back both fail; row 3's commit takes row 2 back, adds row
    3, and fails the same way. The log holds rows 1 and 3 with the checkpoint at 1: one row in
    flight, which a restart drops (tests/test_safety_storage.py once found this refused as "2 rows")."""
    import server.persistence as persistence

    store = Store(tmp_path)
    store.commit(row(1), header(1), {"a": np.zeros(2)})

    def full(*a, **k):
        raise OSError(28, "No space left on device")

    delete = store.log.delete_after
    calls = {"n": 0}

    def delete_refused_after_the_first(after):
        calls["n"] += 1
        if calls["n"] == 2:  # row 3's commit taking row 2 back works; the others fail
            return delete(after)
        raise persistence.sqlite3.OperationalError("database or disk is full")

    monkeypatch.setattr(persistence, "atomic_write", full)
    monkeypatch.setattr(store.log, "delete_after", delete_refused_after_the_first)
    for i in (2, 3):
        with pytest.raises(OSError):
            store.commit(row(i), header(i), {"a": np.ones(2)})
    assert [r["iteration"] for r in store.log.metrics_since(0, 10)] == [1, 3]
    store.close()  # its take-back on close is refused too
    res = Store(tmp_path).open_run(EXPECTED)
    assert res.header["iteration"] == 1 and res.dropped_rows == 1


def test_close_takes_back_a_row_the_disk_refused_to_delete(tmp_path: Path, monkeypatch) -> None:
    import server.persistence as persistence

    store = Store(tmp_path)
    store.commit(row(1), header(1), {"a": np.zeros(2)})
    monkeypatch.setattr(persistence, "atomic_write", lambda *a, **k: (_ for _ in ()).throw(OSError(28, "full")))
    delete = store.log.delete_after
    monkeypatch.setattr(store.log, "delete_after", lambda after: (_ for _ in ()).throw(
        persistence.sqlite3.OperationalError("database or disk is full")))
    with pytest.raises(OSError):
        store.commit(row(2), header(2), {"a": np.ones(2)})
    assert store.log.last_iteration() == 2
    monkeypatch.setattr(store.log, "delete_after", delete)  # space again, then the daemon stops
    store.close()
    assert Store(tmp_path).log.last_iteration() == 1


def test_log_without_checkpoint_is_refused(tmp_path: Path) -> None:
    store = Store(tmp_path)
    for i in (1, 2, 3):
        store.log.append(row(i))
    with pytest.raises(BadConfigError, match="no checkpoint"):
        store.open_run(EXPECTED)


@pytest.mark.parametrize("over,match", [
    ({"format": 99}, "format 99"),
    ({"grid": "7x7"}, "grid '7x7'"),
    ({"robot": {**ROBOT, "kind": "dynamixel", "name": "bioloid"}}, "learned on robot dynamixel"),
    ({"robot": {**ROBOT, "dim_x": 16}}, "16 servos"),
])
def test_mismatching_checkpoint_is_refused(tmp_path: Path, over: dict, match: str) -> None:
    store = Store(tmp_path)
    store.commit(None, header(3, **over), {"a": np.zeros(2)})
    with pytest.raises(CheckpointMismatchError, match=match):
        store.open_run(EXPECTED)


def test_fresh_and_brain_archive_the_old_run(tmp_path: Path) -> None:
    store = Store(tmp_path)
    store.commit(row(1), header(1), {"a": np.zeros(2)})
    pre = tmp_path / "pretrained.npz"
    pre.write_bytes(encode_checkpoint(header(500, robot={**ROBOT, "kind": "dynamixel"}), {"a": np.ones(2)}))
    res = store.open_run(EXPECTED, brain=pre)  # another robot kind is fine for a pre-trained brain
    assert res.header["iteration"] == 500
    archived = list((tmp_path / "archive").iterdir())
    assert len(archived) == 1 and (archived[0] / "brain.npz").exists() and (archived[0] / "runs.sqlite").exists()
    res = Store(tmp_path).open_run(EXPECTED, fresh=True)
    assert res.header is None


def test_not_a_checkpoint(tmp_path: Path) -> None:
    p = tmp_path / "x.npz"
    np.savez(p, a=np.zeros(1))
    with pytest.raises(BadConfigError, match="no curiosom header"):
        read_checkpoint(p)
    p.write_text("hello")
    with pytest.raises(BadConfigError, match="not a readable checkpoint"):
        read_checkpoint(p)


def test_atomic_write_leaves_old_file_when_interrupted(tmp_path: Path, monkeypatch) -> None:
    target = tmp_path / "f"
    atomic_write(target, b"old")

    def boom(*a, **k):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(OSError):
        atomic_write(target, b"new")
    assert target.read_bytes() == b"old" and [p.name for p in tmp_path.iterdir()] == ["f"]


def test_token_file_is_0600_and_stable(tmp_path: Path) -> None:
    t1 = load_or_create_token(tmp_path)
    mode = stat.S_IMODE((tmp_path / "token").stat().st_mode)
    assert mode == 0o600 and len(t1) >= 16
    assert load_or_create_token(tmp_path) == t1
    (tmp_path / "token").chmod(0o644)
    assert load_or_create_token(tmp_path) == t1
    assert stat.S_IMODE((tmp_path / "token").stat().st_mode) == 0o600


@pytest.mark.parametrize("host", ["0.0.0.0", "192.168.1.5", "::", "robot.local"])
def test_non_loopback_bind_needs_a_token(host: str, tmp_path: Path) -> None:
    with pytest.raises(BadConfigError, match="refusing to bind"):
        load_settings(None, {"host": host, "data_dir": tmp_path}, env={})
    s = load_settings(None, {"host": host, "data_dir": tmp_path}, env={"CURIOSOM_TOKEN": "x" * 20})
    assert s.token == "x" * 20 and not s.loopback


@pytest.mark.parametrize("host", ["127.0.0.1", "localhost", "::1", "127.0.0.2"])
def test_loopback_bind_needs_no_token(host: str, tmp_path: Path) -> None:
    assert load_settings(None, {"host": host, "data_dir": tmp_path}, env={}).loopback


def test_settings_file_and_flags(tmp_path: Path) -> None:
    cfg = tmp_path / "c.toml"
    cfg.write_text('grid = "7x7"\nport = 9000\nrobot = "sim"\n[agent]\nlam = 0.7\n[robot_options]\ntorque_limit = 1.2\n')
    s = load_settings(cfg, {"port": 9100, "grid": None, "data_dir": tmp_path}, env={})
    assert (s.grid, s.port, s.agent, s.robot_options) == ("7x7", 9100, {"lam": 0.7}, {"torque_limit": 1.2})
    cfg.write_text("portt = 1\n")
    with pytest.raises(BadConfigError, match="portt"):
        load_settings(cfg, {}, env={})
    robot_file = tmp_path / "robot.toml"
    robot_file.write_text('name = "b"\n[[servos]]\nid = 1\n')
    s = load_settings(robot_file, {"data_dir": tmp_path}, env={})
    assert s.robot == "dynamixel" and s.robot_options == {"config": str(robot_file)}


def test_default_data_dir() -> None:
    assert default_data_dir({"STATE_DIRECTORY": "/var/lib/curiosom"}) == Path("/var/lib/curiosom")
    assert default_data_dir({"XDG_DATA_HOME": "/x"}) == Path("/x/curiosom")
    assert default_data_dir({}) == Path.home() / ".local/share/curiosom"


def test_sd_notify_datagrams(tmp_path: Path) -> None:
    path = str(tmp_path / "notify.sock")
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as srv:
        srv.bind(path)
        srv.settimeout(2)
        assert sdnotify.notify("READY=1", env={"NOTIFY_SOCKET": path})
        assert srv.recv(100) == b"READY=1"
    abstract = f"@curiosom-test-{os.getpid()}"
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as srv:
        srv.bind(b"\0" + abstract[1:].encode())
        srv.settimeout(2)
        assert sdnotify.notify("WATCHDOG=1", env={"NOTIFY_SOCKET": abstract})
        assert srv.recv(100) == b"WATCHDOG=1"
    assert not sdnotify.notify("READY=1", env={})
    assert sdnotify.watchdog_interval({"WATCHDOG_USEC": "10000000"}) == 5.0
    assert sdnotify.watchdog_interval({"WATCHDOG_USEC": "10000000", "WATCHDOG_PID": "1"}) is None
    assert sdnotify.watchdog_interval({}) is None


def test_settings_are_frozen_and_strict() -> None:
    with pytest.raises(Exception):
        Settings(port=70000)
    s = Settings()
    with pytest.raises(Exception):
        s.port = 1  # type: ignore[misc]
