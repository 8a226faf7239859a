"""``curiosom report --decisions``: every decision rule of published results, judged or checked."""
from __future__ import annotations

import json
from pathlib import Path

import pytest

from lab.ledger import ledger_markdown, rows_of
from server.cli import main

DOCS = Path(__file__).resolve().parent.parent / "docs" / "experiments"
KEEP_MASS = [DOCS / n for n in ("learner-keep-mass", "learner-keep-mass-100-109", "learner-keep-mass-200-209")]


def test_rules_are_judged_where_the_run_holds_their_seeds_and_checked_elsewhere():
    choose, confirm, unseen = (rows_of(p) for p in KEEP_MASS)
    # each run makes one row per comparison: the rule it can judge, or a check on its own seeds
    assert [(r["kind"], r["outcome"]) for r in choose] == [("judged", "met")]
    assert choose[0]["p"] == pytest.approx(0.036, abs=0.001) and choose[0]["seeds"] == list(range(10))
    assert [(r["kind"], r["outcome"]) for r in confirm] == [("judged", "not met")]
    assert confirm[0]["mean"] == pytest.approx([0.417, 0.52], abs=0.001)
    # 200-209 holds neither rule's seeds: the comparison is checked there, with the later rule's p
    assert [(r["kind"], r["outcome"], r["p_rule"]) for r in unseen] == [("checked", "not above at the rule's p", 0.05)]
    assert unseen[0]["seeds"] == list(range(200, 210))
    # the check is the run's own comparison of the same settings, oriented as the rule names them
    res = json.loads((KEEP_MASS[2] / "results.json").read_text())
    comp = next(c for c in res["comparisons"] if {c["a"], c["b"]} == {"keep-mass-10", "thesis-10"})
    assert unseen[0]["p"] == comp["p"] and sorted(unseen[0]["mean"]) == sorted(comp["mean"])
    assert unseen[0]["mean"][0] == pytest.approx(0.447, abs=0.005)  # keep-mass-10 first


def test_ledger_counts_the_rules_and_writes_one_row_each(tmp_path, capsys):
    text = ledger_markdown(KEEP_MASS)
    assert "- Rules on the choosing seeds 0–9: met 1 of 1." in text
    assert "- Rules on other seeds (100–109): met 0 of 1." in text
    assert "those judged again on other seeds: met there 0 of 1." in text
    assert "above at the rule's p 0 of 1." in text
    assert text.count("\n| learner-keep-mass |") == 3  # one row per run, each starting with the experiment
    out = tmp_path / "decisions.md"
    assert main(["report", "--decisions", str(out), *map(str, KEEP_MASS)]) == 0
    assert out.read_text() == text and capsys.readouterr().out.strip() == str(out)


def test_a_directory_without_results_is_one_line_and_writes_nothing(tmp_path, capsys):
    out = tmp_path / "decisions.md"
    assert main(["report", "--decisions", str(out), str(KEEP_MASS[0]), str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert f"{tmp_path}: no results.json" in err and err.count("\n") == 1
    (tmp_path / "results.json").write_text("{not json")
    assert main(["report", "--decisions", str(out), str(tmp_path)]) == 2
    assert "cannot read it as results" in capsys.readouterr().err
    assert not out.exists()
    assert main(["report", "--decisions", str(out), "--pool", str(KEEP_MASS[0])]) == 2
    assert "--decisions reads results.json files and writes one table" in capsys.readouterr().err
    assert not out.exists()


def test_a_confirmation_in_an_experiment_of_its_own_counts_as_judged_again(tmp_path):
    adapt = [DOCS / n for n in ("learner-goto-adapt", "learner-goto-adapt-100-109")]
    confirm30 = DOCS / "learner-confirm-30"
    text = ledger_markdown([*adapt, confirm30])
    # G1 + G3 met on 0-9, missed on 100-109 (same experiment), met on 300-329 (learner-confirm-30,
    # whose widen-adapt-10 and thesis-10 are defined as learner-goto-adapt's)
    assert "- Rules on other seeds (100–109, 300–329): met 1 of 2." in text
    assert "those judged again on other seeds: met there 1 of 2." in text
    # a setting of the same name defined otherwise is another comparison
    res = json.loads((confirm30 / "results.json").read_text())
    for spec in res["specs"]:
        for st in spec["settings"]:
            if st["name"] == "thesis":
                st["iterations"] = 1500
    other = tmp_path / "other"
    other.mkdir()
    (other / "results.json").write_text(json.dumps(res))
    assert "met there 0 of 1." in ledger_markdown([*adapt, other])


def test_a_run_pooled_over_a_rules_seeds_and_others_is_neither_judged_nor_a_check():
    """learner-grid-13x3s' report over all its 40 seeds holds 100-109 and 600-629, the seeds its
    rules name, and more: it judges none of them (each is judged on its own seed set) and is no
    check on seeds nobody chose on either, so it adds no row; its seed sets' reports do."""
    assert rows_of(DOCS / "learner-grid-13x3s") == []
    confirm = rows_of(DOCS / "learner-grid-13x3s-100-109")
    assert [(r["kind"], r["a"], r["b"], r["outcome"]) for r in confirm] == [
        ("judged", "ext-13x3s", "ext-5x5", "met"), ("checked", "ext-13x3s", "RA-13x3s", "above at the rule's p")]
    unseen = rows_of(DOCS / "learner-grid-13x3s-600-629")
    assert [(r["kind"], r["outcome"]) for r in unseen] == [("judged", "not met"), ("judged", "not met")]
