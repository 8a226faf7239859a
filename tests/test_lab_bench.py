"""``curiosom bench brain`` runs the learner it is asked for (not timed: speed targets live in
the README's benchmark tables)."""
from __future__ import annotations

import json

import pytest

from lab.bench import ALL_OPTIONS, bench_brain_case
from server.cli import main


def _bench(capsys: pytest.CaptureFixture[str], *flags: str) -> dict:
    assert main(["bench", "brain", "--json", "--seconds", "0.05", *flags]) == 0
    return json.loads(capsys.readouterr().out)


def test_bench_brain_runs_the_extended_preset_on_the_small_grids(capsys):
    from brain.learner import PRESETS

    out = _bench(capsys, "--learner", "extended")
    assert out["learner"] == "extended" and out["options"] == PRESETS["extended"] and out["options"]["goto_adapt"]
    assert [c["grid"] for c in out["cases"]] == ["5x5", "13x3s", "5x5x3", "7x7"]  # N <= 100
    for c in out["cases"]:
        assert c["learner"] == "extended" and c["chooser"] == "ac"
        assert c["steps"] >= 20 and 0 < c["ms_median"] <= c["ms_p95"] and c["sweeps_mean"] >= 1


def test_bench_brain_defaults_to_the_thesis_learner_on_every_grid(capsys):
    out = _bench(capsys)
    assert out["learner"] == "thesis" and out["options"] == {}
    assert {c["learner"] for c in out["cases"]} == {"thesis"}
    assert "100x100" in [c["grid"] for c in out["cases"]]


def test_bench_brain_with_every_option_is_a_custom_learner():
    row = bench_brain_case("5x5", 1, seconds=0.05, options=ALL_OPTIONS)
    assert row["learner"] == "custom" and row["chooser"] == "conn" and row["n"] == 25


def test_bench_brain_refuses_two_option_sets(capsys):
    assert main(["bench", "brain", "--all-options", "--learner", "extended"]) == 2
    err = capsys.readouterr().err
    assert "--all-options and --learner" in err and err.count("\n") == 1
