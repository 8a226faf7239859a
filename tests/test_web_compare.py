"""Comparing the live run with a `curiosom experiment` output (curiosom run --compare DIR).

A real tiny experiment (real MuJoCo cells), the real app and routes of server/api_history.py,
lab/report.py's results.json curves, the real CLI's bad-input path, and the page in Chromium.
"""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from lab.experiment import load_spec, run_experiment
from lab.report import write_report
from server.cli import main as cli_main
from tests.fakes import daemon
from tests.test_web_support import (  # noqa: F401  (browser is a fixture)
    BROWSER_MARKS,
    REAL_TOKEN,
    RealDaemon,
    browser,
    new_page,
    open_live,
)

SPEC = """
name = "tinycmp"
title = "a tiny comparison"
section = "4.3"
seeds = "0-1"
trials = 1
trials_intermediate = 1
eval_max_steps = 1

[[setting]]
name = "a"
grid = "5x5"
iterations = 9
eval_at = [9]
"""


@pytest.fixture(scope="module")
def experiment(tmp_path_factory: pytest.TempPathFactory) -> Path:
    tmp = tmp_path_factory.mktemp("cmp")
    (tmp / "tiny.toml").write_text(SPEC)
    out = tmp / "out"
    res = run_experiment(load_spec(str(tmp / "tiny.toml")), out, progress=False, jobs=1)
    assert res["failed"] == []
    write_report([out])
    return out


def _cells(d: Path) -> list[dict]:
    return [json.loads((d / f"cells/a/seed-{s}/cell.json").read_text()) for s in (0, 1)]


def test_curves_are_the_seeds_mean_and_extremes(experiment: Path, tmp_path: Path) -> None:
    cells = _cells(experiment)
    with daemon(tmp_path / "d", compare=[experiment]) as (client, _):
        listed = client.get("/api/experiments").json()["experiments"]
        assert listed == [{"id": 0, "dir": str(experiment), "name": "tinycmp", "title": "a tiny comparison",
                           "section": "4.3", "settings": [{"name": "a", "iterations": 9, "seeds": 2}]}]
        page1 = client.get("/api/experiments/0/curves", params={"setting": "a", "limit": 4}).json()
        assert page1["seeds"] == 2 and page1["seed_list"] == [0, 1] and page1["next"] == 4
        rest = client.get("/api/experiments/0/curves", params={"setting": "a", "since": 4}).json()
        assert rest["next"] is None
        rows = page1["curves"] + rest["curves"]
        assert [r["iteration"] for r in rows] == list(range(1, 10))
        for i, r in enumerate(rows):
            vs = [c["curve"]["visited_states"][i] for c in cells]
            pf = [c["curve"]["mean_p_fail"][i] for c in cells]
            sa = [c["curve"]["visited_sa"][i] for c in cells]
            assert r["visited_states"] == pytest.approx(sum(vs) / 2)
            assert (r["unvisited_states_lo"], r["unvisited_states_hi"]) == (25 - max(vs), 25 - min(vs))
            assert r["unvisited_sa"] == pytest.approx(cells[0]["n_sa"] - sum(sa) / 2)
            assert (r["mean_p_fail_lo"], r["mean_p_fail_hi"]) == (pytest.approx(min(pf)), pytest.approx(max(pf)))
        assert client.get("/api/experiments/1/curves", params={"setting": "a"}).status_code == 404
        assert client.get("/api/experiments/0/curves", params={"setting": "nosuch"}).status_code == 404
        assert client.get("/api/experiments/0/curves").status_code == 422


def test_results_json_carries_the_curves_for_a_copy_without_cells(experiment: Path, tmp_path: Path) -> None:
    data = json.loads((experiment / "results.json").read_text())
    assert data["curves"]["a"]["seeds"] == 2 and data["curves"]["a"]["iteration"] == list(range(1, 10))
    # A report directory as committed under docs/experiments/: results.json and report.md only.
    bare = tmp_path / "bare"
    bare.mkdir()
    for f in ("results.json", "report.md"):
        shutil.copy(experiment / f, bare / f)
    with daemon(tmp_path / "d1", compare=[experiment]) as (client, _):
        full = client.get("/api/experiments/0/curves", params={"setting": "a"}).json()["curves"]
    with daemon(tmp_path / "d2", compare=[bare]) as (client, _):
        assert client.get("/api/experiments").json()["experiments"][0]["settings"][0]["seeds"] == 2
        got = client.get("/api/experiments/0/curves", params={"setting": "a"}).json()["curves"]
    assert got == full


@pytest.mark.parametrize("make,needle", [
    (lambda t: t / "missing", "no such directory"),
    (lambda t: t, "not a `curiosom experiment` output"),
    (lambda t: (t / "results.json").write_text('{"specs": []}') and t, "not a `curiosom experiment` output"),
    (lambda t: (t / "experiment.json").write_text('{"name": "e", "settings": [{"name": "a"}]}') and t, "has no curves yet"),
])
def test_a_dir_that_is_no_experiment_is_one_line_exit_2_and_starts_nothing(tmp_path, capsys, make, needle) -> None:
    src = tmp_path / "src"
    src.mkdir()
    bad = make(src)
    data = tmp_path / "data"
    assert cli_main(["run", "--data-dir", str(data), "--port", "0", "--no-viser", "--compare", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0] and str(bad) in err[0], err
    assert not data.exists()


# ----------------------------------------------------------------------------- the page
@BROWSER_MARKS[0]
@BROWSER_MARKS[1]
def test_the_page_overlays_an_experiment_setting(browser, experiment: Path, tmp_path: Path) -> None:
    d = RealDaemon(tmp_path / "live", compare=[experiment])
    try:
        with new_page(browser, 1280, 800) as pg:
            open_live(pg, d.url, REAL_TOKEN, 12)  # past the experiment's 9 iterations: all of it is drawn
            pg.wait_for_selector("#compare-pick:not([hidden]) option[value='0/a']", state="attached", timeout=8000)
            assert "tinycmp · a · 2 seeds" in pg.locator("#compare-exp").inner_text()
            pg.select_option("#compare-exp", "0/a")
            pg.wait_for_function("window.curiosom.state.compare && window.curiosom.state.compare.rows.length === 9",
                                 timeout=8000)
            # Mean and both extremes on the three charts with those curves, none on the KL chart.
            pg.wait_for_function("window.curiosom.charts[2].u.series.some(s => s.label.includes('tinycmp a, mean'))",
                                 timeout=5000)
            labels = pg.evaluate("window.curiosom.charts.map(c => c.u.series.map(s => s.label))")
            for chart, name in zip(labels[:3], ("unvisited states", "unvisited state-actions", "mean p(fail)")):
                assert f"{name} · tinycmp a, mean (band: smallest to largest seed)" in chart
                assert "tinycmp a, smallest seed" in chart
                assert "tinycmp a, largest seed" in chart
            assert not any("tinycmp" in s for s in labels[3])
            assert pg.evaluate("window.curiosom.charts[0].u.bands.length") == 1
            # the drawn data are the route's numbers: the mean's column holds them at iteration 9
            it9 = pg.evaluate("""(() => { const u = window.curiosom.charts[0].u;
                const i = u.series.findIndex(s => s.label.includes('tinycmp a, mean'));
                const j = u.data[0].indexOf(9); return u.data[i][j]; })()""")
            # the band's edges are drawn but kept out of the legend
            hidden = pg.evaluate("""[...document.querySelectorAll('#chart-unvisited-s .u-legend .u-series')]
                .filter(r => r.style.display === 'none').map(r => r.textContent)""")
            assert len(hidden) == 2 and all("seed" in h for h in hidden)
            cells = _cells(experiment)
            assert it9 == pytest.approx(25 - sum(c["curve"]["visited_states"][8] for c in cells) / 2)
            pg.select_option("#compare-exp", "")
            pg.wait_for_function("!window.curiosom.charts[0].u.series.some(s => s.label.includes('tinycmp'))",
                                 timeout=5000)
            # (the simulator's robot card: no thermal model, so no rest is due)
            pg.wait_for_function("document.querySelector('#robot-info').textContent.includes('no rest due')", timeout=8000)
            assert pg.errors == []
    finally:
        d.stop()
