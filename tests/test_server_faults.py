"""Faults the simulation cannot produce, injected through the hand-written FakeRobot."""
from __future__ import annotations

import asyncio
import sqlite3
import time

from hardware.errors import CommunicationError, ServoFaultError
from hardware.thermal import RestRequired, ThermalDecision
from tests.fakes import FakeRobot, auth, daemon
from tests.test_server_api import status, wait_for

H = auth("t" * 32)


def test_bus_fault_turns_torque_off_and_resume_reconnects(tmp_path) -> None:
    robot = FakeRobot()
    with daemon(tmp_path, robot=robot, grid="3x3", fault_retries=0) as (client, runtime):
        wait_for(lambda: status(client)["iteration"] >= 3, what="iterations")
        robot.fail_next_move = CommunicationError("port /dev/ttyUSB0 lost")
        st = wait_for(lambda: (s := status(client))["mode"] == "fault" and s, what="fault")
        assert "port /dev/ttyUSB0 lost" in st["fault"]
        assert robot.calls[-1] == "torque_off" and not robot.torque
        it = st["iteration"]
        assert client.post("/api/pause", headers=H).status_code == 409
        time.sleep(0.2)
        assert status(client)["iteration"] == it  # nothing moves in fault
        n_connect = robot.calls.count("connect")
        assert client.post("/api/resume", headers=H).json()["mode"] == "learning"
        assert robot.calls.count("connect") == n_connect + 1  # devices opened again
        wait_for(lambda: status(client)["iteration"] > it + 2, what="learning after the fault")
        # the attempt planned before the fault was not learned: first row after it has no s_i
        db = sqlite3.connect(runtime.store.db_path)
        first_after = db.execute("SELECT s_i, s_g FROM iterations WHERE iteration=?", (it + 1,)).fetchone()
        assert first_after == (None, None)


def test_bus_fault_is_resumed_automatically_a_few_times(tmp_path) -> None:
    robot = FakeRobot()
    with daemon(tmp_path, robot=robot, grid="3x3", fault_retries=2, fault_retry_s=0.3) as (client, runtime):
        wait_for(lambda: status(client)["iteration"] >= 2, what="iterations")
        robot.fail_next_move = CommunicationError("read state failed after 3 attempts: timeout")
        wait_for(lambda: status(client)["mode"] == "fault", what="fault")
        it = status(client)["iteration"]
        wait_for(lambda: (s := status(client))["mode"] == "learning" and s["iteration"] > it, what="auto resume")
        # a servo error is a matter for a person: no automatic resume
        robot.fail_next_move = ServoFaultError("servo 3: overload bit")
        wait_for(lambda: status(client)["mode"] == "fault", what="servo fault")
        time.sleep(0.3)
        assert status(client)["mode"] == "fault" and "overload" in status(client)["fault"]
        client.post("/api/resume", headers=H)
        # an E-stop while a bus retry is pending wins
        robot.fail_next_move = CommunicationError("timeout")
        wait_for(lambda: status(client)["mode"] == "fault", what="fault")
        client.post("/api/stop", headers=H)  # well within the 0.3 s before the retry
        time.sleep(0.6)
        assert status(client)["mode"] == "stopped"


def test_thermal_rest_shows_resting_then_carries_on(tmp_path) -> None:
    robot = FakeRobot()
    decision = ThermalDecision("cooldown", "servo 3: 72 C >= 60 C", resume_at=time.monotonic())
    with daemon(tmp_path, robot=robot, grid="3x3") as (client, runtime):
        wait_for(lambda: status(client)["iteration"] >= 2, what="iterations")
        robot.rest_error = RestRequired(decision)
        robot.rest_moves = 2
        wait_for(lambda: status(client)["mode"] == "resting", what="resting")
        # the dashboard cannot force the servos back to work while they cool down
        assert client.post("/api/resume", headers=H).status_code == 409
        assert client.post("/api/goto", headers=H, json={"state": 1}).status_code == 409
        it = status(client)["iteration"]
        wait_for(lambda: status(client)["mode"] == "learning", timeout=10, what="end of rest")
        wait_for(lambda: status(client)["iteration"] > it, what="iterations after rest")
        db = sqlite3.connect(runtime.store.db_path)
        events = [d for (d,) in db.execute("SELECT detail FROM events WHERE kind='rest'")]
        assert events == ["cooldown: servo 3: 72 C >= 60 C"]


class HangingRobot(FakeRobot):
    """A bus whose move never returns (a wedged SDK thread)."""

    async def move(self, x, t_move):
        self.calls.append("move")
        await asyncio.Event().wait()


def test_stuck_loop_withholds_the_watchdog(tmp_path) -> None:
    with daemon(tmp_path, robot=HangingRobot(), grid="3x3") as (client, runtime):
        wait_for(lambda: status(client)["phase"] == "move", what="the hanging move")
        h = client.get("/api/health").json()
        assert h["ok"] and h["watchdog"] and h["reason"] is None and h["mode"] == "learning"
        runtime._progress_at -= 1000  # as if the move had hung for 1000 s
        assert runtime.healthy() is False
        h = client.get("/api/health").json()
        assert not h["ok"] and not h["watchdog"] and "no progress for 10" in h["reason"]
        assert "phase move" in h["reason"]
        client.post("/api/pause", headers=H)  # paused: not expected to progress, not learning
        h = client.get("/api/health").json()
        assert (h["ok"], h["watchdog"], h["reason"]) == (False, True, "paused")
        # E-stop aborts even a move that never returns
        assert client.post("/api/stop", headers=H).json()["mode"] == "stopped"
        assert runtime.robot.calls[-1] == "torque_off"


def test_manual_checkpoints_never_run_ahead_of_the_log(tmp_path, monkeypatch) -> None:
    """The recovery rule needs row n on disk before any checkpoint of iteration n."""
    from server import persistence

    robot = FakeRobot()
    with daemon(tmp_path, robot=robot, grid="3x3", paused=True) as (client, runtime):
        store = runtime.store
        logged: list[int] = [store.log.last_iteration() or 0]
        violations: list[tuple[int, int]] = []
        real_append, real_encode, real_commit = store.log.append, persistence.encode_checkpoint, store.commit

        def append(row):  # the actual order of writes, inside the store's lock
            logged.append(row.iteration)
            real_append(row)

        def encode(header, arrays):
            if header["iteration"] > max(logged):
                violations.append((header["iteration"], max(logged)))
            return real_encode(header, arrays)

        def slow_commit(row, header, arrays):
            if row is not None:
                time.sleep(0.003)  # the loop's writer starts late: a racing checkpoint would win
            real_commit(row, header, arrays)

        monkeypatch.setattr(store.log, "append", append)
        monkeypatch.setattr(persistence, "encode_checkpoint", encode)
        monkeypatch.setattr(store, "commit", slow_commit)
        client.post("/api/resume", headers=H)
        for _ in range(100):
            assert client.post("/api/checkpoint", headers=H).status_code == 200
        assert status(client)["iteration"] > 10
        assert violations == []


def test_estop_outlives_a_restart(tmp_path) -> None:
    with daemon(tmp_path, robot=FakeRobot(), grid="3x3") as (client, _):
        wait_for(lambda: status(client)["iteration"] >= 1, what="an iteration")
        assert client.post("/api/stop", headers=H).json()["mode"] == "stopped"
    robot = FakeRobot()
    with daemon(tmp_path, robot=robot, grid="3x3") as (client, _):  # e.g. systemd restarted it
        st = status(client)
        assert st["mode"] == "stopped"
        assert robot.calls[:2] == ["connect", "torque_off"] and not robot.torque
        time.sleep(0.2)
        assert "move" not in robot.calls
        assert client.post("/api/resume", headers=H).json()["mode"] == "learning"
        wait_for(lambda: "move" in robot.calls, what="moving again")
    with daemon(tmp_path, robot=FakeRobot(), grid="3x3") as (client, _):
        assert status(client)["mode"] == "learning"
