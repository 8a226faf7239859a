"""The dashboard in a real browser (headless Debian Chromium) against a fake daemon.

The fake daemon (tests/test_web_support.py) speaks the documented protocol over a real
uvicorn, so these tests exercise the page's REST, websocket, auth and drawing code for real.
"""
from __future__ import annotations

import time

import pytest

from tests.test_web_support import (  # noqa: F401  (browser is a fixture)
    BROWSER_MARKS,
    FakeDaemon,
    UvicornThread,
    browser,
    page,
    wait_until,
    cartesian_geometry,
    spherical_geometry,
)
from tests.test_web_support import open_live as support_open_live
from tests.test_web_support import sample_skills

pytestmark = BROWSER_MARKS

TOKEN = "s3cret"
# Two corners unreachable, so the hatching code is exercised too.
CART = cartesian_geometry(5, 5, unreachable=((1, 1), (5, 5)))


def serve(geometry, **kw):
    d = FakeDaemon(geometry, token=TOKEN, **kw)
    srv = UvicornThread(d.app).start()
    d.url = srv.url
    d.server = srv
    return d


@pytest.fixture
def daemon():
    d = serve(CART, period=0.1)
    yield d
    d.server.stop()


def open_live(page, daemon, token=TOKEN, min_iteration=1):
    support_open_live(page, daemon.url, token, min_iteration)


def iteration(page) -> int:
    return int(page.locator("#iteration").inner_text())


def posts(daemon, path):
    return [p for p in daemon.posts if p["path"] == path]


def cell_pixels(page, key):
    """RGB 8 px inside the top-left corner of every cell: away from labels, cursors and trail."""
    return page.evaluate(
        """key => {
            const S = window.curiosom.state;
            const c = document.querySelector(`.map[data-key="${key}"] .layer canvas`);
            const r = c.getBoundingClientRect();
            const ctx = c.getContext('2d');
            const dpr = c.width / r.width;
            return S.geometry.states.map(s => {
                const x0 = Math.min(...s.polygon.map(p => p[0])), y1 = Math.max(...s.polygon.map(p => p[1]));
                const [px, py] = window.curiosom.project(key, 0, x0, y1);
                const d = ctx.getImageData(Math.round((px - r.left + 8) * dpr), Math.round((py - r.top + 8) * dpr), 1, 1).data;
                return [d[0], d[1], d[2]];
            });
        }""", key)


def test_page_loads_clean_and_takes_the_token_from_the_link(page, daemon):
    open_live(page, daemon, min_iteration=2)
    assert page.errors == []
    assert "token" not in page.url  # stripped from the address bar
    assert page.evaluate("sessionStorage.getItem('curiosom.token')") == TOKEN
    assert daemon.ws_tokens and daemon.ws_tokens[-1] == TOKEN  # and passed to the websocket
    assert page.locator("#mode").inner_text().lower() == "learning"
    assert page.locator("#map-mass .layer canvas").count() == 1
    assert page.locator("#map-vs .layer canvas").count() == 1
    assert "23 states" in page.locator("#grid-desc").inner_text()
    # Unreachable corner (1, 1) is hatched grey, not coloured as a state.
    x, y = page.evaluate("window.curiosom.project('mass', 0, -0.9, -0.9)")
    rgb = page.evaluate(
        """([x, y]) => { const c = document.querySelector('#map-mass .layer canvas');
             const r = c.getBoundingClientRect(); const k = c.width / r.width;
             const d = c.getContext('2d').getImageData(Math.round((x - r.left) * k), Math.round((y - r.top) * k), 1, 1).data;
             return [d[0], d[1], d[2]]; }""", [x, y])
    assert max(rgb) - min(rgb) < 20, f"unreachable cell should be grey, got {rgb}"
    # The live cursor's projection agrees with the 3D view's (and so with the brain's).
    from server.viser_view import tilt_plane_point
    for tilt in ([0.3, -0.5, 0.81], [-0.6, 0.1, -0.79], [0.2, 0.4]):
        for proj in ("tilt", "azimuthal"):
            js = page.evaluate("([g, t]) => window.curiosom.tiltPoint(g, t)", [{"projection": proj}, tilt])
            assert js == pytest.approx(list(tilt_plane_point({"projection": proj}, tilt)), abs=1e-9)


def test_heatmaps_follow_the_iterations(page, daemon):
    open_live(page, daemon)
    fig = page.locator("#map-vs")
    it0 = int(fig.get_attribute("data-iteration"))
    before_vs, before_mass = cell_pixels(page, "v_s"), cell_pixels(page, "mass")
    page.wait_for_function(
        "n => Number(document.querySelector('#map-vs').dataset.iteration) >= n", arg=it0 + 4, timeout=5000)
    after_vs, after_mass = cell_pixels(page, "v_s"), cell_pixels(page, "mass")
    assert after_vs != before_vs
    assert after_mass != before_mass
    # The charts grew with them.
    assert int(page.locator("#chart-kl").get_attribute("data-points")) >= 4
    assert page.errors == []


def test_clicking_a_cell_starts_a_goto(page, daemon):
    open_live(page, daemon)
    centre = next(s["index"] for s in CART["states"] if s["k"][:2] == [3, 3])
    # Targets the preview calls unlikely but possible (so no confirmation dialog), and go-tos
    # that never arrive, so they keep running however slowly the browser clicks.
    daemon.p_reach = {centre: 0.01, daemon._posture_state("sitting"): 0.01}
    daemon.goto_step_success = 0.0
    daemon.goto_max_steps = 100000
    x, y = page.evaluate("window.curiosom.project('mass', 0, 0.0, 0.0)")
    page.mouse.move(x, y)
    assert f"state {centre}" in page.locator("#tooltip").inner_text()
    page.mouse.click(x, y)
    assert wait_until(lambda: posts(daemon, "/api/goto"))
    p = posts(daemon, "/api/goto")[-1]
    assert p["body"] == {"state": centre}
    assert p["auth"] == f"Bearer {TOKEN}"
    # The mode comes back by the POST's answer and the socket; a loaded CI machine has taken
    # more than 5 s to show it (make test under .ci/run), so the wait is longer than elsewhere.
    page.wait_for_function("document.body.dataset.mode === 'goto'", timeout=15000)
    assert f"state {centre}" in page.locator("#goto-info").inner_text()
    assert page.locator("#btn-cancel-goto").is_visible()
    # A named posture goes the same way.
    page.select_option("#posture", "sitting")
    page.click("#btn-goto")
    assert wait_until(lambda: posts(daemon, "/api/goto")[-1]["body"] == {"posture": "sitting"})
    page.click("#btn-cancel-goto")
    assert wait_until(lambda: posts(daemon, "/api/goto")[-1]["body"] == {"cancel": True})
    page.wait_for_function("document.body.dataset.mode === 'learning'", timeout=15000)
    assert page.errors == []


def test_a_recorded_route_starts_a_hopeless_looking_go_to_without_asking(page, daemon):
    """With G6 the preview's ``hops`` (a recorded route) is followed first, so a p(reach) of 0 on
    P_SA asks nothing; without hops the same target asks (test_web_defects)."""
    open_live(page, daemon)
    target = next(s["index"] for s in CART["states"] if s["k"][:2] == [4, 2])
    daemon.p_reach = {target: 0.0}
    daemon.hops = {target: [target]}
    daemon.goto_step_success = 0.0
    daemon.goto_max_steps = 100000
    x, y = page.evaluate("i => { const s = window.curiosom.state.geometry.byIndex.get(i);"
                         " return window.curiosom.project('mass', 0, s.point[0], s.point[1]); }", target)
    page.mouse.click(x, y)
    assert wait_until(lambda: posts(daemon, "/api/goto"))
    assert posts(daemon, "/api/goto")[-1]["body"] == {"state": target}
    assert page.locator("#confirm[open]").count() == 0
    assert page.errors == []


def test_a_running_go_to_shows_its_plan_on_both_maps(page, daemon):
    open_live(page, daemon)
    a, b = (next(s["index"] for s in CART["states"] if s["k"][:2] == k) for k in ([1, 3], [2, 3]))
    # a target the body is not in (the fake's failed go-to attempts never land on it)
    target = next(s["index"] for s in CART["states"] if s["k"][:2] in ([3, 3], [4, 4]) and s["index"] != daemon.state)
    daemon.p_reach = {target: 0.3}
    daemon.goto_step_success = 0.0
    daemon.goto_max_steps = 100000
    daemon.goto_route = [[a, b, 0.6], [b, target, 0.25]]
    page.evaluate(f"fetch('api/goto', {{method: 'POST', headers: {{'Content-Type': 'application/json', "
                  f"Authorization: 'Bearer {TOKEN}'}}, body: JSON.stringify({{state: {target}}})}})")
    page.wait_for_function("document.body.dataset.mode === 'goto'", timeout=15000)
    want = f"{a}>{b} {b}>{target}"
    for key in ("mass", "v_s"):
        page.wait_for_function(f"document.querySelector('figure[data-key={key}]').dataset.route === '{want}'",
                               timeout=10000)
    assert f"plan {a} → {b} (60%) → {target} (25%)" in page.locator("#goto-info").inner_text()
    # G6: a route over recorded moves is named in the top bar in place of the P_SA plan
    daemon.goto["hops"] = [b, target]
    page.wait_for_function("document.querySelector('#goto-info').textContent.includes('recorded hops')", timeout=10000)
    info = page.locator("#goto-info").inner_text()
    assert f"→ {b} → {target}" in info and "plan " not in info
    daemon.goto["hops"] = [target]  # one recorded hop: unlike the P_SA plan, whatever the state
    for key in ("mass", "v_s"):  # the maps draw the hops instead, from the state the map shows
        page.wait_for_function(f"""() => {{ const f = document.querySelector('figure[data-key={key}]');
            const here = f.querySelector('canvas[data-state]').dataset.state;
            return here !== '' && f.dataset.route === `${{here}}>{target}`; }}""", timeout=10000)
    daemon.goto["hops"] = []
    page.wait_for_function("document.querySelector('#goto-info').textContent.includes('plan ')", timeout=10000)
    # once the go-to is over there is no plan to draw
    daemon.goto["done"] = True
    page.wait_for_function("document.querySelector('figure[data-key=mass]').dataset.route === ''", timeout=10000)
    assert page.errors == []


def test_pause_stops_the_counter_and_resume_restarts_it(page, daemon):
    open_live(page, daemon, min_iteration=2)
    page.click("#btn-pause")
    page.wait_for_function("document.body.dataset.mode === 'paused'", timeout=5000)
    assert posts(daemon, "/api/pause")[-1]["auth"] == f"Bearer {TOKEN}"
    n = iteration(page)
    time.sleep(0.8)  # eight iteration periods
    assert iteration(page) == n == daemon.iteration
    assert page.locator("#btn-pause").is_disabled()
    page.keyboard.press("Space")  # space toggles: resumes
    page.wait_for_function("n => Number(document.body.dataset.iteration) > n", arg=n, timeout=5000)
    assert posts(daemon, "/api/resume")
    page.click("#btn-stop")
    page.wait_for_function("document.body.dataset.mode === 'stopped'", timeout=5000)
    assert page.locator("#fault-banner").is_visible()
    # The space bar never leaves an E-stop.
    page.evaluate("document.activeElement && document.activeElement.blur()")
    resumes = len(posts(daemon, "/api/resume"))
    page.keyboard.press("Space")
    page.wait_for_selector(".toast >> text=use the Resume button", timeout=5000)
    assert len(posts(daemon, "/api/resume")) == resumes and daemon.mode == "stopped"
    page.click("#btn-checkpoint")
    page.wait_for_selector(".toast.ok >> text=checkpoint-", timeout=5000)
    assert page.errors == []


def test_a_401_brings_up_the_login_form(page, daemon):
    open_live(page, daemon, token=None)
    assert daemon.ws_tokens[-1] is None
    page.click("#btn-checkpoint")
    page.wait_for_selector("#login[open]", timeout=5000)
    page.fill("#token-input", "wrong")
    page.click("#login-ok")
    page.wait_for_selector("#login-error:not([hidden])", timeout=5000)
    assert "refused" in page.locator("#login-error").inner_text()
    page.fill("#token-input", TOKEN)
    page.click("#login-ok")
    page.wait_for_selector(".toast.ok >> text=checkpoint-", timeout=5000)
    auths = [p["auth"] for p in posts(daemon, "/api/checkpoint")]
    assert auths == [None, "Bearer wrong", f"Bearer {TOKEN}"]
    assert page.evaluate("sessionStorage.getItem('curiosom.token')") == TOKEN
    assert wait_until(lambda: daemon.ws_tokens[-1] == TOKEN)  # the socket reconnected with it
    # 401s logged by the browser for the first two tries are expected; nothing else.
    assert [e for e in page.errors if "401" not in e] == []


def test_reconnect_catches_up_from_metrics(page, daemon):
    daemon.metrics_limit = 3  # so the catch-up has to page through the gap
    open_live(page, daemon, min_iteration=3)
    daemon.metric_queries.clear()
    import asyncio

    asyncio.run_coroutine_threadsafe(daemon.drop_clients(1.0), daemon.loop)
    page.wait_for_function("document.body.dataset.conn === 'offline'", timeout=8000)
    gone_at = daemon.iteration
    page.wait_for_function("document.body.dataset.conn === 'live'", timeout=10000)
    page.wait_for_function(
        "n => Number(document.querySelector('#chart-kl').dataset.last) >= n", arg=gone_at + 5, timeout=10000)
    # The catch-up pages through the gap (3 rows per answer) while the socket already delivers
    # newer rows: give it time, on a loaded machine it takes a few round trips.
    contiguous = ("() => { const d = document.querySelector('#chart-kl').dataset;"
                  " return +d.points === +d.last - +d.first + 1; }")
    try:
        page.wait_for_function(contiguous, timeout=10000)
    except Exception:
        pass
    assert sum(s >= 1 for s in daemon.metric_queries) >= 3, daemon.metric_queries  # paged
    # One read of all three: a redraw may land between separate reads.
    first, last, points = page.evaluate(
        "() => { const d = document.querySelector('#chart-kl').dataset; return [+d.first, +d.last, +d.points]; }")
    assert points == last - first + 1, "a gap was left in the charts after the reconnect"
    # Only the failed reconnection attempts may have been logged.
    assert [e for e in page.errors if "WebSocket" not in e] == []


def test_charts_start_at_iteration_1_when_the_log_lags_behind_the_socket(page, daemon):
    # The daemon's log commits in batches, and a loaded machine delays that: at the hello the
    # log may hold nothing yet while the socket already streams. Then one answer is an error.
    # The page once drew its charts from the first live row on and never filled the start.
    assert wait_until(lambda: daemon.iteration >= 5)
    # counted, not timed: a page that loads slowly must still meet the error and the empty log
    daemon.metrics_fail = 1
    daemon.metrics_empty = 1
    open_live(page, daemon, min_iteration=1)
    page.wait_for_function("Number(document.querySelector('#chart-kl').dataset.first) === 1", timeout=15000)
    first, last, points = page.evaluate(
        "() => { const d = document.querySelector('#chart-kl').dataset; return [+d.first, +d.last, +d.points]; }")
    assert first == 1 and points == last - first + 1
    assert len(daemon.metric_queries) >= 3  # the 503, the empty answer, then the rows


@pytest.mark.parametrize("geometry,layers", [(spherical_geometry(13, 3), 1), (cartesian_geometry(5, 5, 3), 3)],
                         ids=["spherical-13x3", "cartesian-5x5x3"])
def test_other_grids_draw_in_their_own_geometry(browser, page, geometry, layers):
    d = serve(geometry, period=0.1)
    try:
        open_live(page, d)
        assert page.locator("#map-mass .layer canvas").count() == layers
        assert page.locator("#map-vs .layer canvas").count() == layers
        last = geometry["states"][-1]
        layer = last["layer"]
        # Hover the last state at the page's own interior point (ring sectors may be concave).
        x, y = page.evaluate(
            """([i, l]) => { const s = window.curiosom.state.geometry.byIndex.get(i);
                return window.curiosom.project('v_s', l, s.point[0], s.point[1]); }""", [last["index"], layer])
        page.mouse.move(x, y)
        tip = page.locator("#tooltip").inner_text()
        assert f"state {last['index']}" in tip and "p(fail)" in tip and "mass" in tip
        assert page.errors == []
    finally:
        d.server.stop()


def test_viser_url_is_embedded_with_a_reachable_host(page):
    d = serve(CART, period=0.5, viser_url="http://0.0.0.0:9")
    try:
        page.goto(d.url + "/")
        page.wait_for_selector("#viser-frame", state="attached", timeout=5000)
        src = page.locator("#viser-frame").get_attribute("src")
        assert src.startswith("http://127.0.0.1:9"), src  # 0.0.0.0 is where it binds, not where to go
        assert page.locator("#viser-link").get_attribute("href") == src
    finally:
        d.server.stop()


def test_a_new_run_starts_the_charts_over(page, daemon):
    import asyncio

    open_live(page, daemon, min_iteration=3)
    with daemon._lock:  # a long old run, so the new one cannot catch up with it during the test
        daemon.iteration = 500
    page.wait_for_function("Number(document.querySelector('#chart-kl').dataset.last) > 501", timeout=10000)
    old_last = daemon.iteration
    with daemon._lock:  # the daemon restarts with --fresh: counting from 0 again
        daemon.iteration = 0
        daemon.metrics.clear()
    asyncio.run_coroutine_threadsafe(daemon.drop_clients(0.2), daemon.loop)
    page.wait_for_selector(".toast >> text=new run", timeout=10000)
    page.wait_for_function("Number(document.querySelector('#chart-kl').dataset.points) >= 2", timeout=10000)
    first, last, points = page.evaluate(
        "() => { const d = document.querySelector('#chart-kl').dataset; return [+d.first, +d.last, +d.points]; }")
    # Had the old run's rows stayed, the charts would still reach its last iteration.
    assert first == 1 and points == last - first + 1 and last < old_last


def test_the_3d_frame_keeps_viser_in_its_desktop_layout(page, daemon):
    # viser turns a page under 576 px into its phone layout, whose control panel opens over the
    # view whatever the daemon asked; the dashboard's 400-600 px box gets a 600 px frame, scaled.
    daemon.viser_url = daemon.url + "/viser-stub"
    page.set_viewport_size({"width": 1280, "height": 800})
    open_live(page, daemon)
    page.wait_for_selector("#viser-frame", state="attached", timeout=5000)

    def measure():
        return page.evaluate("""() => {
            const f = document.querySelector('#viser-frame'), h = document.querySelector('#view3d');
            const fr = f.getBoundingClientRect(), hr = h.getBoundingClientRect();
            return {inner: f.contentWindow.innerWidth, fw: fr.width, fh: fr.height, hw: hr.width, hh: hr.height,
                    scale: f.dataset.scale || null};
        }""")

    page.wait_for_function("document.querySelector('#viser-frame').contentWindow.innerWidth > 0", timeout=5000)
    m = measure()
    assert 400 <= m["hw"] < 600, m  # the desktop layout's box, which this is about
    assert m["inner"] == 600 and m["scale"] is not None, m
    # drawn to fill the box exactly, neither cut off nor growing it
    assert abs(m["fw"] - m["hw"]) < 1.5 and abs(m["fh"] - m["hh"]) < 1.5, m
    # A phone's box is left alone (scaled to fit, the text would be too small to read).
    page.set_viewport_size({"width": 390, "height": 844})
    page.wait_for_function("!document.querySelector('#viser-frame').dataset.scale", timeout=5000)
    m = measure()
    assert m["hw"] < 400 and abs(m["inner"] - m["hw"]) < 1.5, m
    assert page.errors == []


def test_the_head_posture_is_offered_only_on_a_three_axis_body(page, daemon):
    open_live(page, daemon)
    values = page.eval_on_selector_all("#posture option", "os => os.map(o => o.value)")
    assert values == ["back", "belly", "left", "right", "sitting"]
    daemon.robot_config = {"name": "fake", "tilt_axes": 3}
    page.reload()
    open_live(page, daemon)
    page.wait_for_selector("#posture option[value='head']", state="attached", timeout=5000)
    page.select_option("#posture", "head")
    page.click("#btn-goto")
    assert wait_until(lambda: posts(daemon, "/api/goto") and posts(daemon, "/api/goto")[-1]["body"] == {"posture": "head"})
    assert page.errors == []


def test_the_status_strip_says_what_a_custom_learner_changed(page):
    d = serve(CART, period=0.1)
    d.learner = {"learner": "custom", "learner_differs": {"freeze_every": 200, "freeze_for": 50}}
    try:
        open_live(page, d)
        page.wait_for_selector("#st-learner-item:not([hidden])", timeout=5000)
        assert page.locator("#st-learner").inner_text() == "custom: freeze_every 200, freeze_for 50"
        assert "differs from the thesis's learner" in page.locator("#st-learner-item").get_attribute("title")
        assert page.errors == []
    finally:
        d.server.stop()


def test_the_status_strip_names_a_preset_and_only_what_the_run_adds_to_it(page):
    d = serve(CART, period=0.1)
    d.learner = {"learner": "extended", "learner_differs": {"goto_widen": True, "goto_adapt": True, "lam": 0.9},
                 "learner_beyond": {"lam": 0.9}}
    try:
        open_live(page, d)
        page.wait_for_selector("#st-learner-item:not([hidden])", timeout=5000)
        assert page.locator("#st-learner").inner_text() == "extended: lam 0.9"
        title = page.locator("#st-learner-item").get_attribute("title")
        assert title == "differs from the thesis's learner in goto_widen true, goto_adapt true, lam 0.9"
        assert page.errors == []
    finally:
        d.server.stop()


def test_the_skills_panel_marks_the_tests_learning_recorded_a_route_for(page):
    d = serve(CART, period=0.1)
    d.skills = [dict(t, hops=[[14]], recorded=True) if t["name"] == "back->belly"
                else dict(t, hops=[None] * len(t["legs"]), recorded=False) for t in sample_skills()]
    try:
        open_live(page, d)
        page.wait_for_function("document.querySelectorAll('#skills tbody tr').length === 5", timeout=8000)
        marks = page.locator("#skills .rec")
        assert marks.count() == 1
        cell = page.locator("#skills tbody tr[data-test='back->belly'] td:nth-child(2)")
        assert cell.locator(".rec").inner_text() == "recorded" and cell.locator(".p .v").inner_text() == "10%"
        title = cell.locator(".rec").get_attribute("title")
        assert "back → belly: state 14" in title and "0.89" in title
        # the notation is still P_SA's: 10% one way and 55% the other is "←"
        assert page.locator("#skills tbody tr[data-test='back->belly'] td.cell").inner_text() == "←"
        assert page.errors == []
    finally:
        d.server.stop()


def test_the_skills_panel_is_the_thesis_table_of_the_brains_belief(page):
    d = serve(CART, period=0.1)
    d.skills = sample_skills()
    try:
        open_live(page, d)
        page.wait_for_function("document.querySelectorAll('#skills tbody tr').length === 5", timeout=8000)
        rows = page.evaluate("""() => [...document.querySelectorAll('#skills tbody tr')].map(
            tr => [...tr.cells].map(td => td.innerText.trim()))""")
        assert rows == [["back ↔ right side", "90%", "70%", "yes"], ["back ↔ left side", "60%", "20%", "→"],
                        ["back ↔ belly", "10%", "55%", "←"], ["rotate cw ↔ ccw", "58%", "3%", "cw"],
                        ["back → sitting", "5%", "", "–"]]
        roll = page.locator("#skills tbody tr[data-test='roll cw'] td:nth-child(2) .p")
        assert roll.get_attribute("title") == "back → right → belly → left → back: 90% × 80% × 90% × 90%"
        assert "unvisited" in page.locator("#skills tbody tr[data-test='back->sitting'] .p").get_attribute("class")
        assert page.locator("#skills-note").inner_text().startswith("as of iteration ")
        assert page.locator("#skills .rec").count() == 0  # no G6 (no "recorded" in the answer): no mark
        # it follows the brain: a changed belief is shown at the next poll
        d.skills = [dict(t, p=0.95, legs=[0.95]) if t["name"] == "left->back" else t for t in d.skills]
        page.wait_for_function("""() => document.querySelector("#skills tbody tr[data-test='back->left'] td.cell")
            .innerText === 'yes'""", timeout=12000)
        assert page.errors == []
    finally:
        d.server.stop()
