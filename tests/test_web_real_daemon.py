"""The dashboard against the real daemon (``create_app`` over the fast simulated Bioloid).

The fake-daemon tests (test_web_dashboard.py) cover what the real one cannot be made to do on
demand (drop every socket, refuse reconnects); these check that the page and the daemon agree.
"""
from __future__ import annotations

import time

import pytest
from playwright.sync_api import TimeoutError as PlaywrightTimeout

from tests.test_web_support import (  # noqa: F401  (browser is a fixture)
    BROWSER_MARKS,
    REAL_TOKEN,
    RealDaemon,
    browser,
    open_live,
    page,
    wait_until,
)

pytestmark = BROWSER_MARKS


@pytest.fixture
def real(tmp_path):
    d = RealDaemon(tmp_path)
    yield d
    d.stop()


def test_real_daemon_drives_maps_and_charts(page, real):
    open_live(page, real.url, REAL_TOKEN, min_iteration=3)
    assert page.locator("#map-mass .layer canvas").count() == 1
    fig = page.locator("#map-vs")
    it0 = int(fig.get_attribute("data-iteration"))
    page.wait_for_function(
        "n => Number(document.querySelector('#map-vs').dataset.iteration) >= n", arg=it0 + 5, timeout=15000)
    # The charts are filled from /api/metrics and the socket without a gap. The daemon commits
    # its log in batches, so under load the page's catch-up may still be retrying here (it looks
    # again every second): wait for it rather than read the chart at one instant.
    chart = "() => { const d = document.querySelector('#chart-kl').dataset; return [+d.first, +d.last, +d.points]; }"
    try:
        page.wait_for_function(
            f"() => {{ const [f, l, n] = ({chart})(); return f === 1 && n === l - f + 1; }}", timeout=15000)
    except PlaywrightTimeout:
        pass  # the assertion below says what the chart held
    first, last, points = page.evaluate(chart)
    assert first == 1 and points == last - first + 1, (first, last, points)
    assert page.locator("#st-learner").inner_text() == "thesis"  # /api/config's learner, nothing changed
    # The skills table is the daemon's /api/skills: five rows of the thesis's table, its percentages.
    page.wait_for_function("document.querySelectorAll('#skills tbody tr').length === 5", timeout=8000)
    shown = page.locator("#skills tbody tr[data-test='back->right'] td:nth-child(2)").inner_text().strip()
    assert shown.endswith("%") and 0 <= int(shown[:-1]) <= 100
    # Hovering shows the daemon's own numbers for that state.
    x, y = page.evaluate("window.curiosom.project('mass', 0, 0.0, 0.0)")
    page.mouse.move(x, y)
    tip = page.locator("#tooltip").inner_text()
    assert "state 12" in tip and "p(fail)" in tip
    # The simulator's speed is set from the status strip and read back from its health.
    page.wait_for_selector("#speed-set:not([hidden])", timeout=5000)
    page.select_option("#speed-set", "5")
    assert wait_until(lambda: real.runtime.robot.paced and real.runtime.robot.t_scale == 5.0)
    page.wait_for_function("document.querySelector('#st-speed').textContent.startsWith('×')", timeout=5000)
    page.select_option("#speed-set", "fast")
    assert wait_until(lambda: not real.runtime.robot.paced)
    assert page.errors == []


def test_real_daemon_pause_goto_and_resume(page, real):
    open_live(page, real.url, REAL_TOKEN, min_iteration=2)
    page.click("#btn-pause")
    page.wait_for_function("document.body.dataset.mode === 'paused'", timeout=5000)
    time.sleep(0.3)  # an iteration in flight may still land
    n = int(page.locator("#iteration").inner_text())
    time.sleep(0.8)
    assert int(page.locator("#iteration").inner_text()) == n == real.runtime.iteration
    assert real.runtime.mode == "paused"
    # Click the centre cell: the daemon starts a go-to to it and the page says so.
    x, y = page.evaluate("window.curiosom.project('mass', 0, 0.0, 0.0)")
    page.mouse.click(x, y)
    # Early in a run the brain may know no way there yet: the page asks first, go anyway.
    page.wait_for_selector("#confirm[open], #goto-info:not([hidden])", timeout=5000)
    if page.locator("#confirm[open]").count():
        page.click("#confirm-ok")
    page.wait_for_selector("#goto-info:not([hidden])", timeout=5000)
    assert "state 12" in page.locator("#goto-info").inner_text()
    info = real.runtime.status()["goto"]
    assert info is not None and info["target"] == 12
    # In fast mode the go-to may already have ended (then the daemon pauses there); either
    # way cancel/resume brings learning back.
    if page.evaluate("document.body.dataset.mode") == "goto":
        page.click("#btn-cancel-goto")  # may race the go-to's end: a 409 then, harmless
        page.wait_for_function("document.body.dataset.mode !== 'goto'", timeout=10000)
    if page.evaluate("document.body.dataset.mode") == "paused":
        page.click("#btn-resume")
    page.wait_for_function("document.body.dataset.mode === 'learning'", timeout=10000)
    assert [e for e in page.errors if "409" not in e] == []


def test_recent_attempts_are_filled_from_the_log_after_a_reload(page, real):
    """Paused, no iteration comes over the socket: a reloaded page still lists the last attempts,
    newest first, as the run's log holds them."""
    open_live(page, real.url, REAL_TOKEN, min_iteration=4)
    page.click("#btn-pause")
    page.wait_for_function("document.body.dataset.mode === 'paused'", timeout=5000)
    assert wait_until(lambda: real.runtime.status()["phase"] == "idle", timeout=10)
    n = real.runtime.iteration
    page.reload()
    page.wait_for_function("document.body.dataset.conn === 'live'", timeout=15000)
    page.wait_for_function("n => document.querySelectorAll('#events li').length >= n", arg=min(n, 4), timeout=10000)
    its = [int(v) for v in page.eval_on_selector_all("#events li", "els => els.map(e => e.dataset.it)")]
    assert its[0] == n and its == sorted(its, reverse=True) and len(its) == min(n, 80)
    first = page.locator("#events li").first.inner_text()
    assert "→" in first and ("learn" in first or "goto" in first)
    assert page.errors == []


def test_real_daemon_asks_for_the_token(page, real):
    open_live(page, real.url, token=None)
    page.click("#btn-checkpoint")
    page.wait_for_selector("#login[open]", timeout=5000)
    page.fill("#token-input", REAL_TOKEN)
    page.click("#login-ok")
    page.wait_for_selector(".toast.ok >> text=Checkpoint", timeout=10000)
    assert list((real.settings.data_dir).rglob("*.npz")) or list((real.settings.data_dir).rglob("*checkpoint*"))
    assert [e for e in page.errors if "401" not in e] == []


def test_another_sites_page_cannot_make_the_daemon_work(page, real):
    """A page served from another origin (localhost on another port: another site to Chromium)
    sends what any page can send without CORS: a no-cors fetch of the skills, an <img> of the
    whole-run export, a no-cors POST of a go-to. Chromium marks them with Sec-Fetch-Site and
    the daemon runs none of them; the dashboard's own page still gets its answers."""
    from fastapi import FastAPI
    from fastapi.responses import HTMLResponse

    from tests.test_web_support import UvicornThread

    calls = []
    runtime = real.runtime
    believed = runtime.believed_skills
    runtime.believed_skills = lambda: calls.append(1) or believed()  # type: ignore[method-assign]
    foreign = FastAPI()
    foreign.get("/")(lambda: HTMLResponse("<!doctype html><title>elsewhere</title>"))
    other = UvicornThread(foreign).start()
    try:
        page.goto(other.url.replace("127.0.0.1", "localhost") + "/")
        page.evaluate("""async (t) => {
            await fetch(t + '/api/skills', {mode: 'no-cors'});
            await fetch(t + '/api/goto', {mode: 'no-cors', method: 'POST', body: '{"posture": "belly"}'});
            await new Promise(r => { const i = new Image(); i.onerror = i.onload = r; i.src = t + '/api/export/metrics'; });
        }""", real.url)
        time.sleep(0.3)
        assert calls == [] and runtime.mode != "goto"
        open_live(page, real.url, REAL_TOKEN, min_iteration=2)  # the daemon's own page: served
        page.wait_for_function("document.querySelectorAll('#skills tbody tr').length === 5", timeout=8000)
        assert calls, "the dashboard's own poll of /api/skills was refused"
    finally:
        other.stop()
        del runtime.believed_skills
