"""Every ``[[decision]]`` rule over many published experiment results, in one table.

``curiosom report --decisions FILE DIR...`` reads each DIR's results.json (as ``curiosom report``
wrote it, so a published copy under docs/experiments/ will do) and lists every rule it holds:
judged where the run holds the seeds the rule names, and otherwise the rule's own comparison
on the seeds the run does hold ("checked"), so that a candidate's result on the seeds nobody
chose on stands beside the result it was chosen by. The counts at the top say how often rules
on the choosing seeds were met, and how often that held later.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from server.cli import CliError

RESULTS_NAME = "results.json"
CHOOSING = list(range(10))  # the seeds candidates are chosen on (docs/experiments.md)
# The comparison of a report's "Comparisons" that a rule's measure is (lab.report.MEASURE_WORDS
# names the rule; these are the metric names of results.json's comparisons).
METRIC_PREFIX = {"goto": "mean go-to success at iteration", "states-100": "states visited by iteration 100",
                 "states-1000": "states visited by iteration 1,000"}


def _load(path: Path) -> dict[str, Any]:
    f = path / RESULTS_NAME if path.is_dir() else path
    try:
        data = json.loads(f.read_text())
    except FileNotFoundError:
        raise CliError(f"{path}: no {RESULTS_NAME} (a `curiosom experiment` output or a published report)") from None
    except (OSError, ValueError) as exc:
        raise CliError(f"{f}: cannot read it as results ({exc})") from None
    if not isinstance(data, dict) or "settings" not in data or "comparisons" not in data:
        raise CliError(f"{f}: not a `curiosom report` results.json (no settings and comparisons)")
    return data


def seed_text(seeds: list[int]) -> str:
    from lab.report import seed_ranges

    return seed_ranges(sorted(seeds)) if seeds else "–"


def _comparison(data: dict[str, Any], a: str, b: str, measure: str) -> dict[str, Any] | None:
    """The run's own comparison of a against b on the rule's measure, oriented a, b."""
    prefix = METRIC_PREFIX[measure]
    for c in data.get("comparisons") or []:
        metric = str(c.get("metric", ""))
        if not metric.startswith(prefix) or (measure != "goto" and metric != prefix):
            continue
        if (c.get("a"), c.get("b")) == (a, b):
            return c
        if (c.get("a"), c.get("b")) == (b, a):
            return {**c, "mean": list(reversed(c["mean"])), "a": a, "b": b}
    return None


def _definition(data: dict[str, Any], name: str, depth: int = 0) -> Any:
    """What a setting is, without its name and note: its spec entry, with the setting it
    evaluates or continues replaced by that one's definition. None where the results hold no
    spec of it."""
    for spec in data.get("specs") or []:
        for st in spec.get("settings") or []:
            if st.get("name") != name:
                continue
            d = {k: v for k, v in st.items() if k not in ("name", "note")}
            for ref in ("evaluate", "continue"):
                if isinstance(d.get(ref), str) and depth < 8:
                    d[ref] = _definition(data, d[ref], depth + 1)
            return d
    return None


def rows_of(path: Path) -> list[dict[str, Any]]:
    """One row per comparison the rules of one results.json make: each rule judged on the seeds it
    names; a comparison no rule is judged on here is checked once on the seeds the run holds (with
    the last such rule's p, its latest stage), or left out where the run has no cells of it."""
    data = _load(path)
    cells = data.get("cells") or {}
    where = path.name if path.is_dir() else path.parent.name
    by_comparison: dict[tuple[str, str, str], list[dict[str, Any]]] = {}
    for d in data.get("decisions") or []:
        by_comparison.setdefault((d["a"], d["b"], d["measure"]), []).append(d)
    out = []
    for (a, b, measure), rules in by_comparison.items():
        da, db = _definition(data, a), _definition(data, b)
        same = None if da is None or db is None else json.dumps([da, db, measure], sort_keys=True)
        base = {"where": where, "experiment": data.get("experiment", ""), "a": a, "b": b, "measure": measure,
                "same": same}
        judged = [d for d in rules if d["outcome"] in ("met", "not met")]
        for d in judged:  # another stage's rule on a comparison judged here adds nothing
            out.append({**base, "p_rule": d["p"], "rule_seeds": d["seeds"], "then": d["then"], "kind": "judged",
                        "seeds": d["seeds"], "mean": d["test"]["mean"], "p": d["test"]["p"], "outcome": d["outcome"]})
        if judged:
            continue
        d = rules[-1]  # no rule judged here: check the comparison once, at its latest stage's p
        held = sorted(set((cells.get(a) or {}).get("ok", [])) & set((cells.get(b) or {}).get("ok", [])))
        c = _comparison(data, a, b, measure)
        if c is None or not held:
            continue  # the run holds no cells of this comparison (a candidate that did not go on)
        if set(held) & {int(s) for r in rules for s in r["seeds"]}:
            continue  # a run pooled over a rule's seeds and others judges nothing and checks nothing
        above = c["p"] is not None and c["p"] < d["p"] and c["mean"][0] > c["mean"][1]
        out.append({**base, "p_rule": d["p"], "rule_seeds": d["seeds"], "then": d["then"], "kind": "checked",
                    "seeds": held, "mean": c["mean"], "p": c["p"],
                    "outcome": "above at the rule's p" if above else "not above at the rule's p"})
    return out


def ledger_markdown(paths: list[Path]) -> str:
    from lab.report import MEASURE_WORDS, _md_table, fmt, fmt_p

    rows = [r for p in paths for r in rows_of(p)]
    judged = [r for r in rows if r["kind"] == "judged"]
    first = [r for r in judged if sorted(r["rule_seeds"]) == CHOOSING]
    later = [r for r in judged if r not in first]
    checked = [r for r in rows if r["kind"] == "checked"]
    # the same comparison judged again: in a run of the same experiment, or of another whose two
    # settings are defined alike (a confirmation written as an experiment of its own)
    key = (lambda r: (r["experiment"], r["a"], r["b"], r["measure"]))
    met = [r for r in first if r["outcome"] == "met"]
    passed, passed_same = {key(r) for r in met}, {r["same"] for r in met if r["same"] is not None}
    again = [r for r in later if key(r) in passed or (r["same"] is not None and r["same"] in passed_same)]
    count = (lambda rs, ok: f"{sum(1 for r in rs if r['outcome'] == ok)} of {len(rs)}")
    lines = ["# Decision rules across experiments", "",
             "Generated by `curiosom report --decisions` from the results.json files listed in the last column; "
             "do not edit by hand. Every `[[decision]]` rule was committed before the cells it judges ran "
             "(docs/experiments.md). *Judged*: the run holds the seeds the rule names, and this is the rule's "
             "outcome. *Checked*: the run holds none of the seeds its rules name for that comparison (seeds nobody "
             "chose on, such as 200–209), and this is the comparison there at the latest rule's p, for reading "
             "only. One row per comparison and run: a rule of another stage on a comparison judged in the same "
             "run adds nothing, and a run without cells of a comparison (a candidate that did not go on) none.",
             "",
             f"- Rules on the choosing seeds 0–9: met {count(first, 'met')}.",
             f"- Rules on other seeds ({seed_text(sorted({x for r in later for x in r['rule_seeds']}))}): "
             f"met {count(later, 'met')}.",
             f"- Of the comparisons that met their rule on 0–9, those judged again on other seeds: met there "
             f"{count(again, 'met')}.",
             f"- Checks on seeds a rule does not name: above at the rule's p "
             f"{count(checked, 'above at the rule' + chr(39) + 's p')}.", ""]
    table = []
    for r in rows:
        means = f"{fmt(r['mean'][0])} / {fmt(r['mean'][1])}" if r["mean"] else "–"
        table.append([r["experiment"], f"{r['a']} above {r['b']}, {MEASURE_WORDS[r['measure']]}, p < {r['p_rule']:g}",
                      seed_text(r["rule_seeds"]), r["kind"], seed_text(r["seeds"]), means,
                      fmt_p(r["p"]) if r["p"] is not None else "–", r["outcome"], r["where"]])
    lines += _md_table(["experiment", "rule", "rule's seeds", "row", "seeds here", "mean a / b", "p", "outcome",
                        "results"], table)
    return "\n".join(lines) + "\n"
