"""The robot card's time to the next forced rest: the thermal guard's forecast (pure), through
/api/status on the real DynamixelRobot over the emulated AX-12A bus and Arduino (pseudo-
terminals), and on the page in Chromium."""
from __future__ import annotations

import time
from pathlib import Path

import pytest

from hardware.thermal import ThermalGuard
from tests.emulators import emulated_robot
from tests.test_web_support import (  # noqa: F401  (browser is a fixture)
    BROWSER_MARKS,
    REAL_TOKEN,
    RealDaemon,
    browser,
    new_page,
)


def test_forecast_is_the_schedule_or_the_warming_whichever_comes_first() -> None:
    g = ThermalGuard(temperature_limit_c=60, rest_every=10, rest_seconds=5)
    assert g.as_dict()["next_rest_why"] is None  # no reading yet: nothing known
    for i in range(5):  # 2 s an iteration, steady 40 C
        g.decide({1: 40.0, 2: 35.0}, {}, now=2.0 * i, iteration=i)
    d = g.as_dict()
    assert (d["next_rest_why"], d["next_rest_in_iterations"]) == ("schedule", 6)
    assert d["next_rest_in_s"] == pytest.approx(12.0)
    # The hottest servo starts warming slowly (0.5 C/s, 17 C below the limit): the schedule's
    # 3 iterations (6 s) still come first.
    for i in range(5, 8):
        g.decide({1: 40.0 + 0.5 * 2 * (i - 4), 2: 35.0}, {}, now=2.0 * i, iteration=i)
    d = g.as_dict()
    assert d["next_rest_why"] == "schedule" and d["next_rest_in_iterations"] == 3
    # Warming faster: the limit comes before the schedule.
    g2 = ThermalGuard(temperature_limit_c=60, rest_every=None)
    for i in range(6):
        g2.decide({1: 50.0 + 1.0 * i}, {}, now=float(i), iteration=i)  # 1 C/s, 55 C now
    d = g2.as_dict()
    assert d["next_rest_why"] == "temperature" and d["next_rest_in_s"] == pytest.approx(5.0)
    assert d["next_rest_in_iterations"] is None
    # Not warming and no schedule: no rest due. Resting: no forecast (resume_at says when).
    g3 = ThermalGuard(rest_every=0)
    for i in range(4):
        g3.decide({1: 45.0}, {}, now=float(i), iteration=i)
    assert g3.as_dict()["next_rest_why"] is None and g3.as_dict()["next_rest_in_s"] is None
    g.decide({1: 70.0}, {}, now=20.0, iteration=8)
    assert g.as_dict()["action"] == "cooldown" and g.as_dict()["next_rest_why"] is None


@pytest.mark.slow
@BROWSER_MARKS[0]
@BROWSER_MARKS[1]
def test_status_and_card_show_the_next_rest_on_emulated_hardware(browser, tmp_path: Path) -> None:
    over = {"thermal": {"rest_every": 400, "rest_seconds": 600}}
    with emulated_robot(tmp_path / "rig", overrides=over) as rig:
        d = RealDaemon(tmp_path / "data", grid="3x3", robot="dynamixel", fast=False,
                       robot_options={"config": str(rig.config_path)}, t_move=0.1, t_rest=0.1,
                       fault_retry_s=0.3, fault_retries=5)
        try:
            import httpx  # noqa: PLC0415

            def thermal() -> dict:
                return httpx.get(d.url + "/api/status").json()["robot"]["health"]["thermal"]

            def until(pred, what: str, timeout: float = 20.0) -> dict:
                end = time.monotonic() + timeout
                while time.monotonic() < end:
                    if pred(th := thermal()):
                        return th
                    time.sleep(0.1)
                raise AssertionError(f"timed out waiting for {what}: {th}")

            th = until(lambda t: t["next_rest_in_s"] is not None, "a scheduled forecast")
            assert th["next_rest_why"] == "schedule" and 0 < th["next_rest_in_iterations"] <= 400
            pace = th["next_rest_in_s"] / th["next_rest_in_iterations"]
            assert 0.1 < pace < 5, pace  # seconds an iteration: t_move + t_rest + the bus
            with new_page(browser, 1280, 800) as pg:
                pg.goto(d.url + f"/?token={REAL_TOKEN}")
                pg.wait_for_function("document.querySelector('#robot-info').textContent.includes('next rest')",
                                     timeout=15000)
                assert "(scheduled, " in pg.locator("#robot-info").inner_text()
                # One servo warms 1 C every 0.4 s (2.5 C/s): the limit of 60 C is seconds away.
                for c in range(40, 56):
                    rig.servos.set_temperature(5, c)
                    time.sleep(0.4)
                th = until(lambda t: t["next_rest_why"] == "temperature", "a warming forecast", 10)
                assert 0 <= th["next_rest_in_s"] < 20, th
                pg.wait_for_function("document.querySelector('#robot-info').textContent.includes('hottest servo reaches 60')",
                                     timeout=8000)
                assert pg.errors == []
        finally:
            d.stop()
