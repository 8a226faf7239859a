"""The dashboard defects of issue 11, each in a real browser against the fake daemon.

Every test here failed on the page before its fix (see the commit messages): a refused token
that locks the tab, a dead daemon that looks alive, a 3D view that does not come back, a
layout that jumps under the cursor, a space bar that repeats the last button, a clipped
histogram, unclear go-to outcomes and a page too wide for a phone.
"""
from __future__ import annotations

import asyncio
import time

import pytest

from tests.test_web_support import (  # noqa: F401  (browser is a fixture)
    BROWSER_MARKS,
    FakeDaemon,
    UvicornThread,
    browser,
    cartesian_geometry,
    new_page,
    open_live,
    sample_skills,
    wait_until,
)

pytestmark = BROWSER_MARKS

TOKEN = "k" * 32  # as long as a real one: typing it takes a human a few seconds
CART = cartesian_geometry(5, 5, unreachable=((1, 1), (5, 5)))


def serve(geometry=CART, **kw) -> FakeDaemon:
    d = FakeDaemon(geometry, token=TOKEN, **kw)
    d.server = UvicornThread(d.app).start()
    d.url = d.server.url
    return d


def restart(d: FakeDaemon) -> None:
    """The daemon process comes back on the same port (its state kept, like a resume)."""
    d.boot = f"boot-{int(d.boot.split('-')[1]) + 1}"  # a new process
    d.server = UvicornThread(d.app, port=d.server.port).start()


@pytest.fixture
def daemon():
    d = serve(period=0.1)
    yield d
    d.server.stop()


@pytest.fixture
def desk(browser):
    """A 1280x800 page, the size the issue was found at."""
    with new_page(browser, 1280, 800) as pg:
        yield pg


def posts(d, path):
    return [p for p in d.posts if p["path"] == path]


def box(page, sel):
    return page.locator(sel).first.bounding_box()


# ----------------------------------------------------------------------------- 1
def test_a_refused_token_never_locks_the_tab(desk, daemon):
    desk.goto(daemon.url + "/?token=" + "w" * 32)
    # Refused by the stream: not kept, and the page goes on read-only.
    desk.wait_for_function("document.body.dataset.conn === 'live'", timeout=8000)
    n = int(desk.evaluate("document.body.dataset.iteration || 0"))
    desk.wait_for_function("n => Number(document.body.dataset.iteration) > n + 2", arg=n, timeout=5000)
    assert desk.evaluate("sessionStorage.getItem('curiosom.token')") is None
    assert desk.locator("#mode").inner_text().lower() == "learning"  # read-only, still useful
    if not desk.locator("#login[open]").count():
        desk.click("#btn-checkpoint")  # the first command asks for the token
    desk.wait_for_selector("#login[open]", timeout=5000)
    sockets = len(daemon.ws_tokens)
    # A person typing: about 16 characters a second, while the stream would have retried.
    desk.locator("#token-input").press_sequentially(TOKEN, delay=60)
    assert desk.locator("#token-input").input_value() == TOKEN
    assert len(daemon.ws_tokens) == sockets, "the page kept reconnecting while the dialog was open"
    desk.click("#login-ok")
    desk.wait_for_selector(".toast.ok >> text=checkpoint-", timeout=5000)
    assert desk.evaluate("sessionStorage.getItem('curiosom.token')") == TOKEN
    assert wait_until(lambda: daemon.ws_tokens[-1] == TOKEN)
    # A reload keeps the good token and is not asked again.
    desk.reload()
    desk.wait_for_function("document.body.dataset.conn === 'live'", timeout=8000)
    assert not desk.locator("#login[open]").count()


# ----------------------------------------------------------------------------- 2, 3
def test_a_dead_daemon_looks_offline_and_the_page_and_3d_view_come_back(desk, daemon):
    daemon.viser_url = daemon.url + "/viser-stub"
    open_live(desk, daemon.url, TOKEN, 2)
    assert wait_until(lambda: daemon.viser_loads == 1)
    # A socket dropped by the same daemon process (it fell behind, say), even for 2 s, keeps
    # the 3D view: only a new process (a new boot id in hello) rebuilds it.
    it_before = daemon.iteration
    daemon.call(daemon.drop_clients(2.0))
    desk.wait_for_function("n => Number(document.body.dataset.iteration) > n", arg=it_before, timeout=15000)
    time.sleep(1.0)
    assert daemon.viser_loads == 1, "the 3D view was rebuilt though the daemon never restarted"
    daemon.server.stop()
    desk.wait_for_function("document.body.dataset.conn === 'offline'", timeout=8000)
    assert desk.locator("#mode").inner_text().lower() == "offline"
    badge = desk.evaluate("getComputedStyle(document.querySelector('#mode')).color")
    assert badge not in ("rgb(62, 207, 142)",), "the badge is still green"
    assert desk.locator("#offline-banner").is_visible()
    for b in ("#btn-pause", "#btn-stop", "#btn-goto", "#btn-checkpoint"):
        assert desk.locator(b).is_disabled(), b
    it_before = daemon.iteration
    restart(daemon)
    desk.wait_for_function("document.body.dataset.conn === 'live'", timeout=15000)
    desk.wait_for_function("n => Number(document.body.dataset.iteration) > n", arg=it_before, timeout=5000)
    assert not desk.locator("#offline-banner").is_visible()
    assert desk.locator("#mode").inner_text().lower() == "learning"
    assert not desk.locator("#btn-stop").is_disabled()
    # 3: the embedded 3D view was loaded again once the daemon was back.
    assert wait_until(lambda: daemon.viser_loads >= 2, timeout=5)


# ----------------------------------------------------------------------------- 4, 7
def test_goto_and_estop_never_move_the_maps_and_goto_outcomes_are_clear(desk, daemon):
    open_live(desk, daemon.url, TOKEN, 2)
    top = box(desk, "#map-mass .layer canvas")["y"]
    hopeless = next(s["index"] for s in CART["states"] if s["k"][:2] == [4, 2])
    sure = next(s["index"] for s in CART["states"] if s["k"][:2] == [2, 4])
    daemon.p_reach = {hopeless: 0.0, sure: 1.0}
    daemon.goto_max_steps = 3
    x, y = desk.evaluate("i => { const s = window.curiosom.state.geometry.byIndex.get(i);"
                         " return window.curiosom.project('mass', 0, s.point[0], s.point[1]); }", hopeless)
    desk.mouse.click(x, y)
    # 7: a go-to nobody expects to arrive asks first; cancelling sends nothing.
    desk.wait_for_selector("#confirm[open]", timeout=5000)
    assert "0%" in desk.locator("#confirm").inner_text()
    desk.click("#confirm-cancel")
    time.sleep(0.3)
    assert not posts(daemon, "/api/goto")
    desk.mouse.click(x, y)
    desk.wait_for_selector("#confirm[open]", timeout=5000)
    desk.click("#confirm-ok")
    assert wait_until(lambda: posts(daemon, "/api/goto"))
    desk.wait_for_selector("#goto-info:not([hidden])", timeout=5000)
    assert abs(box(desk, "#map-mass .layer canvas")["y"] - top) < 1  # 4
    # The step limit ends it: marked as failed, in its own colour, and the pause is explained.
    desk.wait_for_function("document.querySelector('#goto-info').dataset.outcome === 'failed'", timeout=5000)
    info = desk.locator("#goto-info").inner_text()
    assert "✗" in info and "step limit" in info
    assert "paused after go-to: resume to keep learning" in info.lower()
    failed = desk.evaluate("getComputedStyle(document.querySelector('#goto-info')).color")
    # The stale aim arrow is gone: the page no longer shows an aimed-at goal.
    assert desk.locator("#cur-goal").inner_text() == "—"
    assert desk.evaluate("window.curiosom.state.aimShown") is False
    assert abs(box(desk, "#map-mass .layer canvas")["y"] - top) < 1
    # A sure one is started without asking and ends reached, in another colour.
    desk.click("#btn-resume")
    desk.wait_for_function("document.body.dataset.mode === 'learning'", timeout=5000)
    x, y = desk.evaluate("i => { const s = window.curiosom.state.geometry.byIndex.get(i);"
                         " return window.curiosom.project('mass', 0, s.point[0], s.point[1]); }", sure)
    desk.mouse.click(x, y)
    desk.wait_for_function("document.querySelector('#goto-info').dataset.outcome === 'reached'", timeout=5000)
    assert "✓" in desk.locator("#goto-info").inner_text()
    assert desk.evaluate("getComputedStyle(document.querySelector('#goto-info')).color") != failed
    # 4: the E-stop banner does not push the maps down either.
    desk.click("#btn-stop")
    desk.wait_for_function("document.body.dataset.mode === 'stopped'", timeout=5000)
    assert desk.locator("#fault-banner").is_visible()
    assert abs(box(desk, "#map-mass .layer canvas")["y"] - top) < 1
    assert desk.errors == []


# ----------------------------------------------------------------------------- 5
def test_space_only_toggles_pause_and_never_repeats_a_button(desk, daemon):
    open_live(desk, daemon.url, TOKEN, 2)
    desk.click("#btn-checkpoint")
    desk.wait_for_selector(".toast.ok >> text=checkpoint-", timeout=5000)
    desk.keyboard.press("Space")  # focus is still on the Checkpoint button
    desk.wait_for_function("document.body.dataset.mode === 'paused'", timeout=5000)
    assert len(posts(daemon, "/api/checkpoint")) == 1
    desk.keyboard.press("Space")
    desk.wait_for_function("document.body.dataset.mode === 'learning'", timeout=5000)
    desk.click("#btn-stop")
    desk.wait_for_function("document.body.dataset.mode === 'stopped'", timeout=5000)
    desk.keyboard.press("Space")
    desk.wait_for_selector(".toast >> text=use the Resume button", timeout=5000)
    time.sleep(0.3)
    assert len(posts(daemon, "/api/stop")) == 1, "Space sent the E-stop again"
    assert not posts(daemon, "/api/goto")


# ----------------------------------------------------------------------------- 6
def test_histogram_axis_has_headroom(desk):
    # No state visited (no iteration at all): p(fail) = 1 everywhere, all 23 in the last bin.
    daemon = serve(period=1000)
    desk.goto(daemon.url + "/")
    desk.wait_for_function("document.querySelector('#chart-hist').dataset.bins", timeout=8000)
    assert desk.evaluate("document.querySelector('#chart-hist').dataset.bins").split(",")[-1] == "23"
    # Nothing is drawn in the canvas's top rows: the tallest bar stays under the axis's top.
    top_rows = desk.evaluate(
        """() => { const c = document.querySelector('#chart-hist'); const g = c.getContext('2d');
           const d = g.getImageData(0, 0, c.width, Math.max(2, Math.round(c.height * 0.04))).data;
           let n = 0; for (let i = 0; i < d.length; i += 4) if (d[i + 2] > 200 && d[i] < 120) n++; return n; }""")
    assert top_rows == 0, "the tallest bar runs off the top of the chart"
    ticks = [float(t) for t in desk.evaluate("document.querySelector('#chart-hist').dataset.yticks").split(",")]
    daemon.server.stop()
    assert ticks[-1] >= 23


# ----------------------------------------------------------------------------- 8
def test_phone_width_has_no_sideways_scroll(browser, daemon):
    daemon.skills = sample_skills()  # the skills table with its bars, its widest state
    with new_page(browser, 390, 844, is_mobile=True, has_touch=True) as pg:
        open_live(pg, daemon.url, TOKEN, 2)
        pg.wait_for_function("document.querySelectorAll('#skills tbody .bar').length === 9", timeout=8000)
        width = pg.evaluate("document.documentElement.scrollWidth")
        assert width <= 390, f"the page is {width} px wide"
        maps = [box(pg, f"#map-{k} .layer canvas") for k in ("mass", "vs")]
        assert all(m["width"] >= 300 for m in maps), maps  # stacked, full width
        assert maps[1]["y"] >= maps[0]["y"] + maps[0]["height"]
        # The colour-bar labels are on one line each.
        for lab in pg.locator(".scale span").all():
            b = lab.bounding_box()
            assert b["height"] < 20, lab.inner_text()
