"""The 3D view started by the real daemon (server/view_bridge.py over the fast simulated Bioloid)."""
from __future__ import annotations

import time

import numpy as np
import pytest

from tests.test_web_support import (  # noqa: F401  (browser is a fixture)
    needs_chromium,
    REAL_TOKEN,
    RealDaemon,
    browser,
    collect_errors,
    wait_until,
)


@pytest.fixture(scope="module")
def real(tmp_path_factory):
    # One daemon for the module: starting the sim, the app and viser is the slow part.
    d = RealDaemon(tmp_path_factory.mktemp("daemon"), viser=True)
    yield d
    d.stop()


def test_runtime_feeds_the_view_and_the_gui_commands_the_runtime(real):
    bridge = real.view
    assert bridge is not None and bridge.view is not None, "the daemon did not start the 3D view"
    view = bridge.view
    rt = real.runtime
    assert rt.viser_url == view.url
    assert wait_until(lambda: view.maps_pushed is not None and view.frames > 5)
    assert view.errors == 0
    assert len(view._tiles) == rt.agent.space.n
    # Pause from the 3D view's GUI path (the callbacks the daemon handed to the view).
    view._call("pause")
    assert wait_until(lambda: rt.mode == "paused")
    time.sleep(0.5)
    # Paused, the body is still: the view draws the simulator's joint angles, and turns the
    # body so that its accelerometer reads what the simulated one reads.
    sim = rt.robot
    drawn = view._robot
    assert wait_until(lambda: np.allclose(drawn.data.qpos[drawn.joint_qadr], sim.data.qpos[sim.body.joint_qpos], atol=1e-6), 3)
    true_up = sim.data.site_xmat[sim.body.site_id].reshape(3, 3).T @ np.array([0.0, 0.0, 1.0])
    assert np.linalg.norm(drawn.tilt()[:2] - true_up[:2]) < 0.1
    view._call("goto", {"posture": "back"})
    assert wait_until(lambda: rt.status()["goto"] is not None)
    view._call("goto", {"state": 10 ** 6})  # refused by the runtime, logged, no crash
    view._call("resume")
    assert view.errors == 0


@pytest.mark.browser
@needs_chromium
def test_dashboard_shows_the_real_3d_view_and_its_pause_button_works(browser, real):
    # Software WebGL (SwiftShader, no GPU here) draws the view at 2-4 frames per second, and a
    # trusted mouse click waits on the frame's rendering: 27 s once on a quiet machine, past
    # any sane timeout on a loaded CI. The button's own click event, dispatched in the frame,
    # goes through the same React handler, websocket and /view/ proxy to the runtime.
    # The panel starts collapsed (tests/test_viser_browser.py); opened before the page loads,
    # it is drawn open at once instead of re-rendering the whole view on a click.
    real.view.view.server.gui.main_panel.expand()
    page = browser.new_page(viewport={"width": 1000, "height": 700})
    errors = collect_errors(page)
    try:
        page.goto(real.url + f"/?token={REAL_TOKEN}")
        frame = page.frame_locator("#viser-frame")
        frame.locator("canvas").first.wait_for(timeout=20000)
        pause = frame.get_by_role("button", name="Pause")
        pause.wait_for(timeout=20000)
        pause.dispatch_event("click")
        assert wait_until(lambda: real.runtime.mode == "paused")
        page.wait_for_function("document.body.dataset.mode === 'paused'", timeout=10000)
        assert errors == []
    finally:
        page.close()
