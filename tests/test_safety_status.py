"""Status and health say what is happening: "connecting" during a reconnect, never "learning";
health is ok only while learning, and says why not otherwise."""
from __future__ import annotations

import asyncio
import threading
import time

from hardware.errors import CommunicationError
from hardware.thermal import RestRequired, ThermalDecision
from tests.fakes import FakeRobot, auth, daemon
from tests.test_server_api import status, wait_for

H = auth("t" * 32)


class SlowConnectRobot(FakeRobot):
    """A robot whose connect takes a while (a slow bus being checked)."""

    connect_s = 0.0

    async def connect(self) -> None:
        await asyncio.sleep(self.connect_s)
        await super().connect()


def test_status_shows_connecting_never_learning_during_a_reconnect(tmp_path) -> None:
    robot = SlowConnectRobot()
    with daemon(tmp_path, robot=robot, grid="3x3", fault_retries=0) as (client, runtime):
        wait_for(lambda: status(client)["iteration"] >= 2, what="iterations")
        robot.fail_next_move = CommunicationError("port lost")
        wait_for(lambda: status(client)["mode"] == "fault", what="fault")
        robot.connect_s = 0.6
        published: list[tuple[str, bool]] = []  # every mode change, and whether connected then
        real_publish = runtime.hub.publish

        def publish(msg):
            if msg.get("type") == "status":
                published.append((msg["mode"], robot.connected))
            return real_publish(msg)

        runtime.hub.publish = publish
        seen: list[tuple[str, str]] = []
        done = threading.Event()

        def resume() -> None:
            try:
                assert client.post("/api/resume", headers=H).json()["mode"] == "learning"
            finally:
                done.set()

        t = threading.Thread(target=resume)
        t.start()
        while not done.is_set():
            st = status(client)
            seen.append((st["mode"], st["phase"]))
            time.sleep(0.02)
        t.join()
        assert ("learning", False) not in published, published
        assert published[-1] == ("learning", True), published
        assert ("connecting", "connect") in seen, seen  # what a client polling status saw
        h = client.get("/api/health").json()
        assert h["mode"] == "learning" and h["ok"] and h["reason"] is None


def test_health_is_not_ok_in_fault_stopped_or_resting(tmp_path) -> None:
    robot = FakeRobot()
    with daemon(tmp_path, robot=robot, grid="3x3", fault_retries=0) as (client, runtime):
        wait_for(lambda: status(client)["iteration"] >= 2, what="iterations")
        assert client.get("/api/health").json()["ok"] is True
        robot.fail_next_move = CommunicationError("port lost")
        wait_for(lambda: status(client)["mode"] == "fault", what="fault")
        h = client.get("/api/health").json()
        # not ok, says why; the watchdog still gets its ping (a restart would not help)
        assert (h["ok"], h["mode"], h["watchdog"]) == (False, "fault", True)
        assert h["reason"].startswith("fault:") and "port lost" in h["reason"]
        client.post("/api/resume", headers=H)
        decision = ThermalDecision("cooldown", "servo 3: 72 C", resume_at=time.monotonic() + 0.5)
        robot.rest_error = RestRequired(decision)
        robot.rest_moves = 1
        wait_for(lambda: status(client)["mode"] == "resting", what="resting")
        h = client.get("/api/health").json()
        assert (h["ok"], h["mode"], h["reason"], h["watchdog"]) == (False, "resting", "resting", True)
        client.post("/api/stop", headers=H)
        h = client.get("/api/health").json()
        assert (h["ok"], h["mode"], h["reason"]) == (False, "stopped", "stopped")
