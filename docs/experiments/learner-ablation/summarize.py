"""Summarise learner cells (one `curiosom train` + `curiosom evaluate --json` per setting and seed).

usage: python summarize.py RUNS_DIR BASELINE SETTING [SETTING ...] > report.md
RUNS_DIR/SETTING/sSEED/ holds a run directory with metrics.jsonl, config.json and eval.json.
Comparisons with BASELINE: an exact two-sided permutation test of the difference of the seed
means (Monte Carlo with 200,000 fixed-seed draws when there are more arrangements).
"""
from __future__ import annotations

import itertools
import json
import math
import sys
from pathlib import Path

import numpy as np

DIRS = ["back->right", "right->back", "back->left", "left->back", "back->belly", "belly->back",
        "roll cw", "roll ccw", "back->sitting"]
TASKS = [("back<->right", "back->right", "right->back"), ("back<->left", "back->left", "left->back"),
         ("back<->belly", "back->belly", "belly->back")]


def cell(d: Path) -> dict | None:
    ev = d / "eval.json"
    if not ev.is_file():
        return None
    e = json.loads(ev.read_text())
    rows = [json.loads(line) for line in (d / "metrics.jsonl").read_text().splitlines()]
    by = {r["iteration"]: r for r in rows}
    rates = {k: e["directions"][k]["rate"] for k in DIRS}
    moves = [e["directions"][k]["mean_moves"] for k in DIRS if e["directions"][k]["mean_moves"] is not None]
    settles = sum(1 for a, b in zip(rows, rows[1:]) if b.get("prev_state") is None and a.get("success"))
    return {"seed": int(d.name[1:]), "goto": float(np.mean(list(rates.values()))), "rates": rates,
            "s100": by.get(100, {}).get("visited_states"), "s1000": by.get(1000, {}).get("visited_states"),
            "s2000": rows[-1]["visited_states"], "t_sim": rows[-1]["t_sim"], "iterations": rows[-1]["iteration"],
            "settles": settles, "moves": float(np.mean(moves)) if moves else float("nan"),
            "trials": e["trials"], "table": e["table"]}


def perm_p(a: list[float], b: list[float], draws: int = 200_000) -> float:
    x = np.array(a + b, dtype=float)
    n = len(a)
    obs = abs(np.mean(a) - np.mean(b))
    total = x.sum()
    if math.comb(len(x), n) <= draws:
        combos = np.array(list(itertools.combinations(range(len(x)), n)))
        sa = x[combos].sum(axis=1)
    else:
        rng = np.random.default_rng(0)
        sa = np.array([x[rng.permutation(len(x))[:n]].sum() for _ in range(draws)])
    diff = np.abs(sa / n - (total - sa) / (len(x) - n))
    return float(np.mean(diff >= obs - 1e-12))


def thesis_cell(rates: dict[str, float]) -> dict[str, str]:
    out = {}
    for name, ab, ba in TASKS:
        a, b = rates[ab] >= 0.5, rates[ba] >= 0.5
        out[name] = "yes" if a and b else "->" if a else "<-" if b else "-"
    cw, ccw = rates["roll cw"] >= 0.5, rates["roll ccw"] >= 0.5
    out["roll"] = "yes" if cw and ccw else "cw" if cw else "ccw" if ccw else "-"
    out["sitting"] = "yes" if rates["back->sitting"] >= 0.5 else "-"
    return out


def main(argv: list[str]) -> None:
    root, base, settings = Path(argv[0]), argv[1], argv[1:]
    cells = {s: sorted(filter(None, (cell(d) for d in (root / s).glob("s*") if d.is_dir())), key=lambda c: c["seed"])
             for s in settings}
    print("| setting | seeds | mean go-to (9 directions) | p vs " + base + " | states @100 | @1000 | "
          "seeds >= 23 @1000 | @2000 | settle moves | robot s | mean moves per go-to |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for s in settings:
        cs = cells[s]
        if not cs:
            print(f"| {s} | 0 | | | | | | | | | |")
            continue
        g = [c["goto"] for c in cs]
        p = "" if s == base else f"{perm_p(g, [c['goto'] for c in cells[base]]):.3f}" if cells[base] else ""

        def ms(key: str) -> str:
            v = [c[key] for c in cs if c[key] is not None]
            return f"{np.mean(v):.1f} ± {np.std(v, ddof=1) if len(v) > 1 else 0:.1f}" if v else ""
        n23 = sum(1 for c in cs if (c["s1000"] or 0) >= 23)
        print(f"| {s} | {len(cs)} ({','.join(str(c['seed']) for c in cs)}) | {np.mean(g):.3f} ± "
              f"{np.std(g, ddof=1) if len(g) > 1 else 0:.3f} | {p} | {ms('s100')} | {ms('s1000')} | {n23}/{len(cs)} | "
              f"{ms('s2000')} | {ms('settles')} | {np.mean([c['t_sim'] for c in cs]):.0f} | {ms('moves')} |")
    print()
    print("Per direction (mean success rate over seeds; thesis notation from the means at 0.5):")
    print()
    print("| setting | " + " | ".join(DIRS) + " | back↔right | back↔left | back↔belly | roll | sitting |")
    print("|---|" + "---|" * (len(DIRS) + 5))
    for s in settings:
        cs = cells[s]
        if not cs:
            continue
        mean = {k: float(np.mean([c["rates"][k] for c in cs])) for k in DIRS}
        t = thesis_cell(mean)
        print(f"| {s} | " + " | ".join(f"{mean[k]:.2f}" for k in DIRS) + " | " + " | ".join(t.values()) + " |")
    print()
    print("Per seed mean go-to:")
    print()
    for s in settings:
        print(f"- {s}: " + ", ".join(f"s{c['seed']} {c['goto']:.2f}" for c in cells[s]))


if __name__ == "__main__":
    main(sys.argv[1:])
