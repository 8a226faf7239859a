"""The dashboard's researcher features (issue 11) in a real browser against the fake daemon:
status strip, charts (uPlot: log scale, zoom, markers, overlay), downloads, event log, robot
card and help. One page for all of them, to keep the browser tests short."""
from __future__ import annotations

import csv
import io
import time

from tests.test_web_support import (  # noqa: F401  (browser is a fixture)
    BROWSER_MARKS,
    FakeDaemon,
    UvicornThread,
    browser,
    cartesian_geometry,
    new_page,
    open_live,
    wait_until,
)

pytestmark = BROWSER_MARKS

TOKEN = "f" * 32


def test_strip_charts_downloads_event_log_and_card(browser, tmp_path):
    d = FakeDaemon(cartesian_geometry(5, 5), token=TOKEN, period=0.05)
    d.archived["20261201-101010"] = [{"iteration": i, "unvisited_states": max(0, 25 - i), "unvisited_sa": 100 - i,
                                      "mean_p_fail": 0.5, "reward_s": 1.0 / i, "reward_sa": 0.5 / i}
                                     for i in range(1, 41)]
    srv = UvicornThread(d.app).start()
    try:
        with new_page(browser, 1280, 800, accept_downloads=True) as pg:
            open_live(pg, srv.url, TOKEN, 10)
            # Status strip: a rate, an elapsed time, a phase slot.
            pg.wait_for_function("document.querySelector('#st-rate').textContent.includes('it/s')", timeout=8000)
            assert pg.locator("#st-elapsed").inner_text() != "—"
            # Charts are uPlot charts with axis titles and legends; KL is on a log scale.
            assert pg.locator("#chart-kl .uplot").count() == 1
            assert pg.locator("#chart-kl").get_attribute("data-scale") == "log"
            labels = pg.evaluate("window.curiosom.charts.map(c => c.u.axes.map(a => a.label))")
            assert labels[3] == ["iteration", "KL reward (nats)"] and all(x[0] == "iteration" for x in labels)
            assert "raw (band)" in pg.locator("#chart-kl .u-legend").inner_text()
            pg.click("#kl-log")
            pg.wait_for_function("document.querySelector('#chart-kl').dataset.scale === 'linear'", timeout=3000)
            # An E-stop and a resume land in the event log and as markers on the charts.
            pg.click("#btn-stop")
            pg.wait_for_function("document.body.dataset.mode === 'stopped'", timeout=5000)
            pg.click("#btn-resume")
            pg.wait_for_selector("#event-log li[data-kind='stop']", timeout=10000)
            # The log may be refreshed between the stop and the resume: wait for the resume too.
            pg.wait_for_selector("#event-log li[data-kind='resume']", timeout=10000)
            assert pg.locator("#event-log li[data-kind='resume']").count() == 1
            assert pg.evaluate("window.curiosom.state.marks.some(m => m.kind === 'stop')")
            # Zoom with the wheel keeps the view while iterations arrive; double-click resets.
            box = pg.locator("#chart-unvisited-s .u-over").bounding_box()
            pg.mouse.move(box["x"] + box["width"] * 0.5, box["y"] + box["height"] / 2)
            pg.mouse.wheel(0, -600)
            zoom = pg.evaluate("window.curiosom.charts[0].zoom")
            assert zoom is not None and zoom[1] - zoom[0] < d.iteration
            time.sleep(0.6)
            assert pg.evaluate("window.curiosom.charts[0].zoom") == zoom
            pg.mouse.dblclick(box["x"] + box["width"] * 0.5, box["y"] + box["height"] / 2)
            assert wait_until(lambda: pg.evaluate("window.curiosom.charts[0].zoom") is None, 3)
            # Downloads: a chart's CSV has its columns and rows; PNG is a PNG.
            with pg.expect_download() as dl:
                pg.locator(".chart[data-chart='unvisited-s'] button", has_text="CSV").click()
            rows = list(csv.reader(io.StringIO(open(dl.value.path()).read())))
            assert rows[0] == ["iteration", "unvisited states"] and len(rows) > 10
            with pg.expect_download() as dl:
                pg.locator(".chart[data-chart='kl'] button", has_text="PNG").click()
            assert open(dl.value.path(), "rb").read(8) == b"\x89PNG\r\n\x1a\n"
            with pg.expect_download() as dl:
                pg.locator(".chart[data-chart='hist'] button", has_text="CSV").click()
            assert open(dl.value.path()).read().startswith("p_fail_from,p_fail_to,now_it")
            # Run history: the archived run is offered and drawn dashed over the live curves.
            pg.wait_for_selector("#overlay-run option[value='20261201-101010']", state="attached", timeout=5000)
            pg.select_option("#overlay-run", "20261201-101010")
            pg.wait_for_function("window.curiosom.state.overlay && window.curiosom.state.overlay.rows.length === 40",
                                 timeout=5000)
            pg.wait_for_function("document.querySelector('#chart-unvisited-s .u-legend').textContent"
                                 ".includes('run 20261201-101010')", timeout=5000)
            # The robot card in words, and the help panel.
            card = pg.locator("#robot-info").inner_text()
            assert "connection" in card and "faults" in card and "values" not in card
            pg.click("#help summary")
            assert "eq 3.9" in pg.locator("#help").inner_text()
            assert pg.errors == []
    finally:
        srv.stop()
