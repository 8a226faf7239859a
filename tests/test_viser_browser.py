"""The viser 3D view in a real browser (headless Debian Chromium), alone and inside the dashboard."""
from __future__ import annotations

import io
import time

import numpy as np
import pytest

from server.viser_view import ViserView
from tests.test_viser_view import FIXTURE_MJCF
from tests.test_web_support import (  # noqa: F401  (browser is a fixture)
    BROWSER_MARKS,
    browser, cartesian_geometry, collect_errors, free_port)

pytestmark = BROWSER_MARKS


@pytest.fixture(scope="module")
def view():
    calls: list = []
    geo = cartesian_geometry(5, 5)
    # Open: this module presses the panel's buttons. Expanding a collapsed panel re-renders the
    # whole view, which takes software WebGL 15-60 s here; the collapsed default is tested alone.
    v = ViserView("127.0.0.1", free_port(), FIXTURE_MJCF, geo, on_pause=lambda: calls.append("pause"),
                  on_resume=lambda: calls.append("resume"), on_goto=calls.append, collapsed=False)
    v.calls = calls
    n = len(geo["states"])
    v.update_pose([0.4, -0.2], tilt=[0.0, 0.0])
    v.update_maps(np.linspace(0, 5, n), np.linspace(1, 0, n), 3, 8)
    v.update_status({"mode": "learning", "iteration": 42, "state": 3, "goal": 8})
    yield v
    v.close()


def test_viser_panel_starts_collapsed_so_the_view_is_not_hidden(browser):
    v = ViserView("127.0.0.1", free_port(), FIXTURE_MJCF, cartesian_geometry(3, 3))
    page = browser.new_page(viewport={"width": 1000, "height": 700})
    errors = collect_errors(page)
    try:
        page.goto(v.url)
        page.wait_for_selector("canvas", timeout=20000)
        # the title bar's expand control is there, the panel's contents are not rendered
        page.locator('[aria-label="Expand panel"]').first.wait_for(timeout=20000)
        assert page.get_by_role("button", name="Pause").count() == 0
        assert page.locator('[aria-label="Minimize panel"]').count() == 0
        assert errors == []
    finally:
        page.close()
        v.close()


def test_viser_page_renders_and_its_buttons_call_back(browser, view):
    from PIL import Image

    page = browser.new_page(viewport={"width": 1000, "height": 700})
    errors = collect_errors(page)
    try:
        page.goto(view.url)
        page.wait_for_selector("canvas", timeout=20000)
        page.get_by_role("button", name="Pause").wait_for(timeout=20000)
        # our status markdown arrived (the visible one: the collapsed Replay folder has the word too)
        page.locator("text=iteration >> visible=true").first.wait_for(timeout=20000)
        # viser fades its canvas in (its opacity from 0.05 to 1, frame by frame): at software
        # WebGL's few frames a second on a loaded machine that takes up to ~30 s, and a
        # picture taken before shows a dim scene with too few robot and tile pixels.
        page.wait_for_function("getComputedStyle(document.querySelector('canvas')).opacity === '1'", timeout=60000)
        time.sleep(0.5)
        px = np.asarray(Image.open(io.BytesIO(page.screenshot(timeout=90000))).convert("RGB")).reshape(-1, 3).astype(int)
        # The fixture's chest is the only red thing (0.8, 0.2, 0.2): its pixels mean the robot
        # was drawn, not just viser's page and floor.
        red = np.sum((px[:, 0] > 110) & (px[:, 1] < 70) & (px[:, 2] < 70))
        assert red > 200, f"the robot is not drawn ({red} red pixels)"
        tiles = np.sum((px[:, 2] > 100) & (px[:, 0] < 60))  # blue-green mass ramp tiles
        assert tiles > 200, f"the map tiles are not drawn ({tiles} pixels)"
        # A trusted click waits on software WebGL's frames (tens of seconds under load); the
        # buttons' own click events go through the same React handlers and websocket.
        page.get_by_role("button", name="Pause").dispatch_event("click")
        page.get_by_role("button", name="Go to posture").dispatch_event("click")
        end = time.monotonic() + 5
        while len(view.calls) < 2 and time.monotonic() < end:
            time.sleep(0.05)
        assert view.calls[:2] == ["pause", {"posture": "back"}]
        assert errors == []
    finally:
        page.close()
