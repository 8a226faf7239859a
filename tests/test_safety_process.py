"""Issue 10's E-stop scenario on the real process: `curiosom run --robot dynamixel`, real HTTP.

The daemon starts with the servo bus absent (fault, no automatic retry). The bus appears with
slow replies (10 ms each), so the reconnect of a resume takes seconds; an E-stop 0.5 s into
it must hold: no torque-on or goal write reaches the bus, the daemon stays stopped with the
marker on disk, until a person resumes after the stop.
"""
from __future__ import annotations

import threading
import time
from pathlib import Path

import httpx
import pytest

from tests.emulators import emulated_robot
from tests.test_safety_estop import motion_writes, torques
from tests.test_server_process import Daemon

pytestmark = pytest.mark.slow


def test_stop_while_a_resume_connects_a_slow_bus_holds(tmp_path: Path) -> None:
    data = tmp_path / "data"
    with emulated_robot(tmp_path / "rig") as rig:
        bus = rig.servos
        bus.unplug()  # no servo bus when the daemon starts
        settings = tmp_path / "curiosom.toml"
        settings.write_text(f'robot = "dynamixel"\nfault_retries = 0\n'
                            f'[robot_options]\nconfig = "{rig.config_path}"\n')
        d = Daemon(data, "--config", str(settings))
        try:
            d.wait_url()
            d.status_until(lambda s: s["mode"] == "fault", "fault without a bus")
            bus.replug()
            for i in bus.servos:
                bus.delay_replies(i, 0.010)
            head = {"Authorization": f"Bearer {d.token}"}
            answers: list[httpx.Response] = []

            def resume() -> None:
                with httpx.Client(base_url=d.url, timeout=30) as http:
                    answers.append(http.post("/api/resume", headers=head))

            t = threading.Thread(target=resume)
            t.start()
            d.status_until(lambda s: s["mode"] != "fault", "the resume connecting", timeout=5)
            time.sleep(0.5)
            with bus.lock:
                n = len(bus.writes)
            assert not any(w.address == 24 for w in bus.writes), "the connect is still checking servos"
            with httpx.Client(base_url=d.url, timeout=10) as http:
                r = http.post("/api/stop", headers=head)
            assert r.status_code == 200 and r.json()["mode"] == "stopped"
            t.join(30)
            assert answers and answers[0].status_code == 409, answers  # the stop overtook it
            assert "E-stop" in answers[0].json()["detail"]
            st = d.status_until(lambda s: s["robot"]["connected"], "the connect finishing", timeout=15)
            time.sleep(0.5)
            assert motion_writes(bus, n) == [], "torque-on or goal writes after the E-stop"
            assert st["mode"] == "stopped" and (data / "estop").exists()
            assert torques(bus) == [0] * len(bus.servos)
            # A person resumes after the stop: now it moves.
            with bus.lock:
                n = len(bus.writes)
            with httpx.Client(base_url=d.url, timeout=30) as http:
                assert http.post("/api/resume", headers=head).json()["mode"] == "learning"
            d.status_until(lambda s: s["phase"] == "move", "moving again", timeout=15)
            assert motion_writes(bus, n) and not (data / "estop").exists()
            rc, _ = d.sigterm()
            assert rc == 0, d.stderr()
        finally:
            d.kill()
