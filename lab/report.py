"""Reports of ``curiosom experiment``: DIR/report.md, its PNGs and DIR/results.json.

Everything is computed from the cells' ``cell.json`` files (``lab.experiment``), so a report can
be rebuilt at any time (``curiosom report DIR``), also from a partly finished experiment.

Statistics (``lab.stats``): means over seeds with 95 % percentile-bootstrap intervals; the
two-sided Mann-Whitney U test (exact for small samples) with Cliff's delta as the effect size.
A direction "works" in the thesis's notation when its mean success over seeds is >= 0.5.
"""
from __future__ import annotations

import json
import math
import tomllib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hardware.sim.truth import POSTURES  # the ground truth's names (lab.evaluate loads the simulator anyway)
from lab.evaluate import ROWS, SYMBOL, table_cells
from lab.stats import (bootstrap_band, bootstrap_ci, cliffs_delta, detectable, effect_words, fisher_exact, mann_whitney,
                       seeds_needed,
                       wilcoxon)

THESIS_ROWS = Path(__file__).resolve().parent / "experiments" / "thesis_rows.toml"
STATE_POINTS = (100, 500, 1000, 2000)
CURVE_POINTS = 250  # iterations per setting kept in results.json "curves" (the dashboard's --compare)
THRESHOLD = 0.5
ALPHA = 0.05
DRIFT_HIGH, DRIFT_LOW = 0.8, 0.5  # issue 12: no direction at >= 0.8 when a run is continued may fall below 0.5
BODY_OPTIONS = ("remove-arm", "model", "tilt-axes", "t-move", "t-rest")  # a continuation with one changes the body
SHORT = {"back<->right": "right", "back<->left": "left", "back<->belly": "belly", "rotate cw<->ccw": "roll",
         "back->sitting": "sit", "back->standing": "stand"}
COLORS = ["tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown", "tab:pink", "tab:gray"]


# ----------------------------------------------------------------------------- loading
@dataclass
class SettingData:
    name: str
    spec: dict[str, Any]
    cells: list[dict[str, Any]] = field(default_factory=list)  # status ok, sorted by seed
    bad: list[dict[str, Any]] = field(default_factory=list)

    @property
    def is_train(self) -> bool:
        return self.spec.get("command", "train") == "train"

    @property
    def seeds(self) -> list[int]:
        return [c["seed"] for c in self.cells]

    def start(self) -> int:
        return int(self.cells[0].get("start_iteration", 0)) if self.cells else 0

    @property
    def evaluates(self) -> str | None:
        """The setting whose brains this one evaluates (it trains nothing), or None."""
        return self.spec.get("evaluate")

    @property
    def prefix(self) -> str:
        """``experiment:`` when several experiments are compared together, else empty."""
        return self.name[:len(self.name) - len(self.spec["name"])]

    @property
    def brains(self) -> str:
        """The setting that trained this setting's brains: two settings with the same are paired by seed.
        Prefixed like ``name``, so settings of two experiments compared together are never paired."""
        return self.prefix + (self.evaluates or self.spec["name"])


def load_experiment(d: Path, prefix: str = "") -> tuple[dict[str, Any], list[SettingData]]:
    from lab.experiment import CELL_NAME, CELLS_DIR, SPEC_NAME
    from lab.train import METRICS_NAME

    spec = json.loads((d / SPEC_NAME).read_text())
    settings = []
    for s in spec["settings"]:
        sd = SettingData(prefix + s["name"], s)
        for p in sorted((d / CELLS_DIR / s["name"]).glob(f"seed-*/{CELL_NAME}"), key=lambda p: int(p.parent.name[5:])):
            res = json.loads(p.read_text())
            if res["seed"] not in spec.get("seeds", []):
                continue
            if "postures" not in res and (p.parent / METRICS_NAME).is_file():
                res["postures"] = posture_time(p.parent / METRICS_NAME)
            if "targets" not in res:
                res["targets"] = eval_targets(res)
            if "failed_moves" not in res or "roll_failures" not in res:
                records = last_records(res, p.parent)  # read once for both summaries
                res.setdefault("failed_moves", failed_moves(records))
                res.setdefault("roll_failures", roll_failures(records))
            left_goal_from_records(res, p.parent)
            (sd.cells if res.get("status") == "ok" else sd.bad).append(res)
        settings.append(sd)
    return spec, settings


def left_goal_from_records(res: dict[str, Any], cell_dir: Path) -> None:
    """A cell evaluated before its summary counted the failures that passed through the goal
    (``lab.evaluate.left_goal``) gets the count from its own eval-P.json records, where kept."""
    from lab.evaluate import left_goal

    for point, ev in (res.get("evals") or {}).items():
        dirs = ev.get("directions") or {}
        if all("failed_left_goal" in d for d in dirs.values()):
            continue
        records = eval_records(cell_dir, point)
        if records is None:
            continue
        for name, d in dirs.items():
            got = [left_goal(r) for r in records if isinstance(r, dict) and r.get("direction") == name]
            if got and len(got) == d.get("trials") and all(v is not None for v in got):
                d["failed_left_goal"] = sum(got)


def eval_records(cell_dir: Path, point: int | str) -> list[Any] | None:
    """A cell's eval-P.json records of evaluation point P, or None where there is no readable
    file (a damaged file says nothing; the report goes on without what it would have given)."""
    path = cell_dir / f"eval-{point}.json"
    if not path.is_file():
        return None
    try:
        records = json.loads(path.read_text())
    except ValueError:
        return None
    return records if isinstance(records, list) else None


def last_point(res: dict[str, Any]) -> int | None:
    """A cell's last evaluation point, or None when it has none."""
    points = [int(k) for k in (res.get("evals") or {})]
    return max(points) if points else None


def posture_time(metrics: Path) -> dict[str, Any] | None:
    """Where a training cell's body spent its iterations, from its metrics.jsonl (the simulator's
    ground-truth posture of each iteration): the share of each posture, of the two most visited
    together, and of the posture changes that went either way between the most frequent pair.
    None without ground truth (a real robot's run)."""
    counts: dict[str, int] = {}
    pairs: dict[tuple[str, str], int] = {}
    states: dict[str, dict[str, int]] = {}  # posture -> brain state (as a JSON key) -> iterations
    last = None
    for line in metrics.read_text().splitlines():
        if not line.strip():
            continue
        row = json.loads(line)
        posture = row.get("posture")
        if posture is None:
            return None
        counts[posture] = counts.get(posture, 0) + 1
        if row.get("state") is not None:
            by = states.setdefault(posture, {})
            by[str(row["state"])] = by.get(str(row["state"]), 0) + 1
        if last is not None and posture != last:
            key = (min(last, posture), max(last, posture))  # either way
            pairs[key] = pairs.get(key, 0) + 1
        last = posture
    n = sum(counts.values())
    if not n:
        return None
    changes = sum(pairs.values())
    top = max(pairs, key=lambda k: pairs[k]) if pairs else None
    return {"iterations": n, "share": {k: v / n for k, v in counts.items()},
            "top2": sum(sorted(counts.values())[-2:]) / n,
            "top_pair": list(top) if top else None, "top_pair_share": pairs[top] / changes if top else None,
            "states": states}


def eval_targets(res: dict[str, Any]) -> dict[str, int] | None:
    """The go-to target state of each named posture, as the cell's last evaluation used it (its
    ``targets``), or None where the cell has no evaluation that kept them."""
    p = last_point(res)
    targets = res["evals"][str(p)].get("targets") if p is not None else None
    return {k: int(v) for k, v in targets.items()} if targets else None


def last_records(res: dict[str, Any], cell_dir: Path) -> list[Any] | None:
    """The eval-P.json records of the cell's last evaluation point, or None (no point, no file)."""
    p = last_point(res)
    return eval_records(cell_dir, p) if p is not None else None


def failed_moves(records: list[Any] | None) -> dict[str, Any] | None:
    """The moves of the failed one-way go-tos (not the rolls) in a cell's last evaluation point's
    records (``last_records``; their ``steps``: start state, goal, posture sent, state landed
    in), counted per (start, goal, posture sent) with how each ended: in its goal, where it
    started, or elsewhere. None for records without steps (evaluated before they were kept)."""
    if records is None:
        return None
    failed = [r for r in records if isinstance(r, dict) and "direction" in r and not r["direction"].startswith("roll")
              and not r.get("success", True)]
    if not failed or any("steps" not in r for r in failed):
        return None
    counts: dict[str, list[int]] = {}
    for r in failed:
        for st, goal, sent, landed in r["steps"]:
            c = counts.setdefault(f"{st}>{goal}>{sent}", [0, 0, 0, 0])
            c[0] += 1
            c[1 if landed == goal else 2 if landed == st else 3] += 1
    return {"failures": len(failed), "moves": sum(c[0] for c in counts.values()), "counts": counts}


def roll_failures(records: list[Any] | None) -> dict[str, Any] | None:
    """The roll trials in a cell's last evaluation point's records (``last_records``): how many
    succeeded, how many sat up on the way (a roll that sits up is no roll, lab.evaluate), how many
    made every leg and sat up in between, and the first leg that failed, with the posture the body
    ended in (``from->to ended posture``). None where there are no roll records."""
    rolls = [r for r in records or [] if isinstance(r, dict) and str(r.get("direction", "")).startswith("roll")
             and "legs" in r]
    if not rolls:
        return None
    first: dict[str, int] = {}
    for r in rolls:
        failed = [leg for leg in r["legs"] if not leg.get("success")]
        if failed:
            key = f"{failed[0]['from']}->{failed[0]['to']} ended {failed[0].get('final_posture')}"
            first[key] = first.get(key, 0) + 1
    return {"trials": len(rolls), "successes": sum(bool(r.get("success")) for r in rolls),
            "sat_up": sum(bool(r.get("sat_up")) for r in rolls),
            "legs_done_sat_up": sum(bool(r.get("sat_up")) and all(leg.get("success") for leg in r["legs"])
                                    for r in rolls),
            "first_failed_leg": first}


def roll_section(settings: list[SettingData], results: dict[str, Any]) -> list[str]:
    """Why the rolls fail, per setting at its last point, summed over seeds (roll_failures)."""
    rows = []
    for sd in settings:
        got = [c["roll_failures"] for c in sd.cells if c.get("roll_failures")]
        if not got:
            continue
        tot = {k: sum(g[k] for g in got) for k in ("trials", "successes", "sat_up", "legs_done_sat_up")}
        first: dict[str, int] = {}
        for g in got:
            for k, v in g["first_failed_leg"].items():
                first[k] = first.get(k, 0) + v
        top = sorted(first.items(), key=lambda kv: (-kv[1], kv[0]))[:3]
        results.setdefault(sd.name, {})["roll_failures"] = {**tot, "seeds": len(got), "first_failed_leg": first}
        n = tot["trials"]
        rows.append([sd.name, str(n), str(tot["successes"]), f"{tot['sat_up']} ({100 * tot['sat_up'] / n:.0f} %)",
                     str(tot["legs_done_sat_up"]), ", ".join(f"{k} {v}" for k, v in top) or "–"])
    if not rows:
        return []
    return ["## Why the rolls fail", "",
            "At the last evaluation point, summed over seeds and trials, the roll tests (back → side → belly → other "
            "side → back, one go-to per leg): a roll fails when a leg fails or when the body sits up on the way "
            "(sitting or standing, by the simulator's ground truth: sitting up is not rolling over). *Every leg, but "
            "sat up*: the four "
            "go-tos reached their postures and the body sat up in between. *First failed leg*: the commonest, with the "
            "posture the body ended that leg in.", "",
            *_md_table(["setting", "roll trials", "succeeded", "sat up on the way", "every leg, but sat up",
                        "first failed leg (commonest three)"], rows), ""]


def failed_moves_section(settings: list[SettingData], results: dict[str, Any]) -> list[str]:
    """Where the failed go-tos spent their moves, per setting, summed over seeds (failed_moves)."""
    rows = []
    for sd in settings:
        got = [c["failed_moves"] for c in sd.cells if c.get("failed_moves")]
        if not got:
            continue
        counts: dict[str, list[int]] = {}
        for g in got:
            for k, v in g["counts"].items():
                acc = counts.setdefault(k, [0, 0, 0, 0])
                for i in range(4):
                    acc[i] += v[i]
        moves = sum(v[0] for v in counts.values())
        top = sorted(counts.items(), key=lambda kv: (-kv[1][0], kv[0]))[:5]
        results.setdefault(sd.name, {})["failed_moves"] = {
            "seeds": len(got), "failures": sum(g["failures"] for g in got), "moves": moves,
            "top": [[*k.split(">"), *v] for k, v in top]}
        for k, (n, made, stayed, other) in top:
            st, goal, sent = k.split(">")
            rows.append([sd.name, f"{st} → {goal}", sent, f"{n} ({100 * n / moves:.0f} %)",
                         f"{100 * made / n:.0f} %", f"{100 * stayed / n:.0f} %", f"{100 * other / n:.0f} %"])
    if not rows:
        return []
    return ["## Why go-to fails: where the failed go-tos spent their moves", "",
            "At the last evaluation point, every move of the failed one-way go-tos (not the rolls), summed over "
            "seeds and trials, by the attempt the plan made (start state → goal) and the posture it sent (`node`: "
            "GetTarget around x_g; `edge`: around L1's x_{s→g}; `settle`: L1's second step); the five commonest per "
            "setting, and how each ended: in its goal, in the state it started from, or elsewhere. "
            "`curiosom evaluate CELL --trace TEST` shows one trial move by move.", "",
            *_md_table(["setting", "attempt", "sent", "moves (of the failures')", "reached its goal", "stayed",
                        "elsewhere"], rows), ""]


GRID_POSTURES = ("back", "right", "left", "belly", "sitting")  # the go-to tests' lying and sitting targets


def grid_section(settings: list[SettingData], results: dict[str, Any]) -> list[str]:
    """Where each named posture lay on the brain's grid during training (ground truth against the
    state the brain concluded), and how much of it was in the go-to's target state."""
    rows, found = [], False
    for sd in (s for s in settings if s.is_train):
        got = [(c["postures"], c["targets"]) for c in sd.cells
               if (c.get("postures") or {}).get("states") and c.get("targets")]
        if not got:
            continue
        out: dict[str, Any] = {}
        for name in GRID_POSTURES:
            per_seed, pooled = [], {}
            for post, targets in got:
                by = post["states"].get(name) or {}
                n = sum(by.values())
                if not n or name not in targets:
                    continue
                per_seed.append(by.get(str(targets[name]), 0) / n)
                for k, v in by.items():
                    pooled[k] = pooled.get(k, 0) + v
            if not per_seed:
                continue
            total = sum(pooled.values())
            common = sorted(pooled.items(), key=lambda kv: -kv[1])[:3]
            targets_used = sorted({t[name] for _, t in got if name in t})
            out[name] = {"seeds": len(per_seed), "in_target": float(np.mean(per_seed)), "targets": targets_used,
                         "commonest": [[int(k), v / total] for k, v in common]}
            found = True
            rows.append([sd.name, name, ", ".join(map(str, targets_used)), str(len(per_seed)),
                         f"{100 * out[name]['in_target']:.0f} %",
                         ", ".join(f"{k} ({100 * v / total:.0f} %)" for k, v in common)])
        if out:
            results.setdefault(sd.name, {})["grid"] = out
    if not found:
        return []
    return ["## Where the postures lie on the grid", "",
            "Every training iteration of a cell by its ground-truth posture and the state the brain "
            "concluded from the sensor (`metrics.jsonl`). *In the target*: of the iterations in the "
            "posture, the share in the state its go-to test aims at (the cell's last evaluation), mean "
            "over seeds. *Commonest states*: pooled over seeds. A posture whose time is spread over "
            "several states can be reached in one and be left again by a go-to heading for another.", "",
            *_md_table(["setting", "posture", "target state", "seeds", "in the target", "commonest states"], rows),
            ""]


def posture_section(settings: list[SettingData], results: dict[str, Any]) -> list[str]:
    """Where learning spent its time, per training setting with ground truth (mean over seeds)."""
    found = []
    for sd in (s for s in settings if s.is_train):
        got = [c["postures"] for c in sd.cells if c.get("postures")]
        if not got:
            continue
        share = {k: float(np.mean([g["share"].get(k, 0.0) for g in got])) for k in POSTURES}
        pair = [g["top_pair_share"] for g in got if g["top_pair_share"] is not None]
        res = {"seeds": len(got), "share": share, "top2": float(np.mean([g["top2"] for g in got])),
               "top_pair_share": float(np.mean(pair)) if pair else None,
               "top2_by_seed": [g["top2"] for g in got]}
        results.setdefault(sd.name, {})["postures"] = res
        found.append((sd.name, res))
    if not found:
        return []
    cols = [k for k in POSTURES if k != "standing" or any(r["share"]["standing"] > 0 for _, r in found)]
    pct = (lambda v: "–" if v is None else f"{100 * v:.0f} %")
    rows = [[name, str(r["seeds"]), *(pct(r["share"][k]) for k in cols), pct(r["top2"]), pct(r["top_pair_share"])]
            for name, r in found]
    tests = []
    (base, b0), rest = found[0], found[1:]
    for name, r in rest:  # each setting's two-most-visited shares against the first setting's, over seeds
        c = compare(r["top2_by_seed"], b0["top2_by_seed"])
        r["top2_vs_first"] = {"against": base, **c}
        tests.append(f"- {name} vs {base}, two most visited: {pct(r['top2'])} vs {pct(b0['top2'])}, "
                     f"{p_is(c['p'])}, δ = {c['cliffs_delta']:.2f} (two-sided Mann–Whitney U over seeds).")
    return ["## Where learning spent its time", "",
            "Every training iteration of a cell by the simulator's ground-truth posture after it "
            "(`metrics.jsonl`), as a share of the cell's iterations, mean over seeds. *Two most visited*: "
            "the cell's two commonest postures together. *Changes within one pair*: of the iterations that "
            "changed posture, the share that went either way between the cell's most frequent pair (such "
            "as belly and left). A learner that practises the whole body scores low on both.", "",
            *_md_table(["setting", "seeds", *cols, "two most visited", "changes within one pair"], rows), "",
            *([*tests, ""] if tests else [])]


def thesis_rows() -> dict[str, Any]:
    return tomllib.loads(THESIS_ROWS.read_text())


def thesis_row(rows: dict[str, Any], experiment: str, setting: str, iteration: int) -> tuple[dict[str, str], str] | None:
    for t in rows.get("table", []):
        pairs = list(zip(t["experiment"], t["setting"]))
        if (experiment, setting) in pairs:
            for r in t["rows"]:
                if r["iteration"] == iteration:
                    return r, t["source"]
    return None


# ----------------------------------------------------------------------------- numbers
def fmt(v: float | None, nd: int = 2) -> str:
    return "–" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.{nd}f}"


def visited_at(cell: dict[str, Any], done: int) -> int | None:
    """Visited states after ``done`` iterations of the cell's own run (None if it is shorter)."""
    curve = cell.get("curve") or {}
    its = curve.get("iteration") or []
    target = int(cell.get("start_iteration", 0)) + done
    if not its or target > its[-1] or target < its[0]:
        return None
    return int(curve["visited_states"][target - its[0]])


def state_points(sd: SettingData) -> list[int]:
    n = int(sd.spec["iterations"])
    pts = [p for p in STATE_POINTS if p <= n]
    if n not in pts and (not pts or n > pts[-1]):
        pts.append(n)
    return pts


def direction_rates(cell: dict[str, Any], point: int) -> dict[str, float | None]:
    ev = (cell.get("evals") or {}).get(str(point))
    if not ev:
        return {}
    return {k: v.get("rate") for k, v in ev["directions"].items()}


def mean_goto(cell: dict[str, Any], point: int) -> float | None:
    rates = [r for r in direction_rates(cell, point).values() if r is not None]
    return float(np.mean(rates)) if rates else None


def goto_table(sd: SettingData, point: int) -> dict[str, Any]:
    """Per direction: mean over seeds, bootstrap 95 % interval, per-seed rates; and the notation."""
    per_seed = [direction_rates(c, point) for c in sd.cells]
    names: list[str] = []
    for d in per_seed:
        names += [n for n in d if n not in names]
    dirs = {}
    for n in names:
        vals = [d.get(n) for d in per_seed]
        ok = [v for v in vals if v is not None]
        lo, hi = bootstrap_ci(ok)
        dirs[n] = {"rate": float(np.mean(ok)) if ok else None, "ci": [lo, hi], "seeds": len(ok), "per_seed": vals}
    trials = sorted({int(c["evals"][str(point)]["trials"]) for c in sd.cells if str(point) in (c.get("evals") or {})})
    return {"directions": dirs, "table": table_cells(dirs, THRESHOLD), "trials": trials}


def compare(a: list[float | None], b: list[float | None]) -> dict[str, Any]:
    mw = mann_whitney(a, b)
    delta = cliffs_delta(a, b)
    return {**_sizes([v for v in a if v is not None], [v for v in b if v is not None]),
            "u": mw["u"], "p": mw["p"], "method": mw["method"], "cliffs_delta": delta, "effect": effect_words(delta),
            "detectable": detectable(a, b), "seeds_needed": seeds_needed(a, b)}


def _sizes(xa: list[float], xb: list[float]) -> dict[str, Any]:
    """n, median and mean of the two samples a comparison tests."""
    return {"n": [len(xa), len(xb)], "median": [float(np.median(xa)) if xa else None, float(np.median(xb)) if xb else None],
            "mean": [float(np.mean(xa)) if xa else None, float(np.mean(xb)) if xb else None]}


def compare_paired(a: SettingData, b: SettingData, pa: int, pb: int) -> dict[str, Any]:
    """Two evaluations of the same brains: seed by seed, with the signed-rank test."""
    by_b = {c["seed"]: c for c in b.cells}
    seeds = [c["seed"] for c in a.cells if c["seed"] in by_b]
    by_a = {c["seed"]: c for c in a.cells}
    xa = [mean_goto(by_a[s], pa) for s in seeds]
    xb = [mean_goto(by_b[s], pb) for s in seeds]
    w = wilcoxon(xa, xb)
    both = [(v, u) for v, u in zip(xa, xb) if v is not None and u is not None]
    return {**_sizes([v for v, _ in both], [u for _, u in both]), "u": w["w"], "p": w["p"], "method": f"paired, {w['method']}", "cliffs_delta": w["r"],
            "effect": effect_words(w["r"]), "detectable": detectable(xa, xb, paired=True),
            "seeds_needed": seeds_needed(xa, xb, paired=True), "paired": True,
            "up": w["up"], "down": w["down"], "zeros": w["zeros"], "seeds": seeds}


def compare_goto(a: SettingData, b: SettingData) -> dict[str, Any]:
    """Mean go-to success at each setting's last point: paired by seed when the two evaluate the
    same brains (only the go-to differs), else unpaired over seeds."""
    pa, pb = a.spec["eval_at"][-1], b.spec["eval_at"][-1]
    if a.brains == b.brains:
        return compare_paired(a, b, pa, pb)
    return compare([mean_goto(c, pa) for c in a.cells], [mean_goto(c, pb) for c in b.cells])


def comparisons(settings: list[SettingData]) -> list[dict[str, Any]]:
    out = []
    train = [s for s in settings if s.is_train and s.cells]
    for i, a in enumerate(train):
        for b in train[i + 1:]:
            pa, pb = a.spec["eval_at"][-1], b.spec["eval_at"][-1]
            if a.brains == b.brains:  # the same brains evaluated two ways: only the go-to differs
                out.append({"a": a.name, "b": b.name, "metric": f"mean go-to success at {_label(a, pa)}, paired by seed"
                            if pa == pb else f"mean go-to success (at {_label(a, pa)} / {_label(b, pb)}), paired by seed",
                            **compare_goto(a, b)})
                continue
            fresh = not a.spec.get("continue") and not b.spec.get("continue")
            # an evaluate-only setting's states are its source's: their rows would repeat the sources'
            if fresh and not a.evaluates and not b.evaluates:
                for p in (100, 1000):
                    va, vb = [visited_at(c, p) for c in a.cells], [visited_at(c, p) for c in b.cells]
                    if any(v is not None for v in va) and any(v is not None for v in vb):
                        out.append({"a": a.name, "b": b.name, "metric": f"states visited by iteration {p:,}",
                                    **compare(va, vb)})
            out.append({"a": a.name, "b": b.name, "metric": f"mean go-to success (at {_label(a, pa)} / {_label(b, pb)})"
                        if _label(a, pa) != _label(b, pb) else f"mean go-to success at {_label(a, pa)}",
                        **compare_goto(a, b)})
    by_cmd: dict[tuple[str, str], list[SettingData]] = {}
    for s in settings:
        if not s.is_train:
            for m in s.spec.get("compare", []):
                by_cmd.setdefault((s.spec["command"], m), []).append(s)
    for (_, m), group in by_cmd.items():
        for i, a in enumerate(group):
            for b in group[i + 1:]:
                va = [c["unit"].get(m) for c in a.cells]
                vb = [c["unit"].get(m) for c in b.cells]
                out.append({"a": a.name, "b": b.name, "metric": m, **compare(va, vb)})
    return out


def _label(sd: SettingData, point: int) -> str:
    start = sd.start()
    return f"iteration {start + point:,}" if not start else f"iteration {start + point:,} ({point:,} after the start)"


def fmt_p(p: float | None) -> str:
    return "–" if p is None else "< 0.001" if p < 0.001 else f"{p:.3f}"


def p_is(p: float | None) -> str:
    """"p = 0.066", or "p < 0.001" for the smallest (no "p = < 0.001")."""
    text = fmt_p(p)
    return f"p {text}" if text.startswith("<") else f"p = {text}"


def smallest_p(n1: int, n2: int) -> float:
    """The smallest two-sided p an exact rank test can give with n1 and n2 seeds."""
    return min(1.0, 2.0 / math.comb(n1 + n2, n1)) if n1 and n2 else 1.0


def verdict(c: dict[str, Any]) -> str:
    if c["p"] is None:
        return "no data"
    if c["p"] >= ALPHA:
        if c.get("paired"):
            floor = min(1.0, 2.0 / 2 ** c["n"][0])
            extra = (f" ({c['a']} higher on {c['up']}, {c['b']} on {c['down']}, {c['zeros']} tied"
                     + (f"; with {c['n'][0]} pairs no outcome could give p below {floor:.2f})" if floor >= ALPHA else ")"))
        else:
            floor = smallest_p(*c["n"])
            extra = (f" (with {c['n'][0]} and {c['n'][1]} seeds no outcome could give p below {floor:.2f})"
                     if floor >= ALPHA else "")
        return f"the seeds do not separate {c['a']} and {c['b']}{extra}"
    hi = c["a"] if (c["cliffs_delta"] or 0) > 0 else c["b"]
    if c.get("paired"):
        return f"{hi} higher ({c['effect']} effect; {max(c['up'], c['down'])} of {c['n'][0]} seeds, {c['zeros']} tied)"
    return f"{hi} higher ({c['effect']} effect)"


# ----------------------------------------------------------------------------- plots
def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_curves(settings: list[SettingData], path: Path) -> bool:
    train = [s for s in settings if s.is_train and s.cells and not s.evaluates]  # evaluate-only: the same curves
    if not train:
        return False
    plt = _plt()
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
    keys = [("visited_states", "visited states"), ("visited_sa", "visited state-actions"),
            ("mean_p_fail", "mean failure probability (eq. 3.9)")]
    for k, sd in enumerate(train):
        color = COLORS[k % len(COLORS)]
        n = min(len(c["curve"]["iteration"]) for c in sd.cells)
        x = np.asarray(sd.cells[0]["curve"]["iteration"][:n])
        step = max(1, n // 600)
        for ax, (key, _) in zip(axes, keys):
            ys = np.asarray([c["curve"][key][:n] for c in sd.cells], dtype=float)[:, ::step]
            xs = x[::step]
            for y in ys:
                ax.plot(xs, y, color=color, lw=0.4, alpha=0.35)
            lo, hi = bootstrap_band(ys, n_boot=1000)
            ax.fill_between(xs, lo, hi, color=color, alpha=0.25, lw=0)
            ax.plot(xs, ys.mean(axis=0), color=color, lw=2, label=f"{sd.name} ({len(sd.cells)} seeds)")
    for ax, (_, title) in zip(axes, keys):
        ax.set_title(title)
        ax.set_xlabel("iteration")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, loc="lower right")
    fig.suptitle("mean over seeds with its 95% bootstrap band; thin lines: single seeds", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return True


def plot_p_fail(settings: list[SettingData], path: Path) -> bool:
    """Thesis Figure 5.5: the distribution of failure probabilities at the evaluation points."""
    train = [s for s in settings if s.is_train and s.cells and not s.evaluates]
    if not train:
        return False
    plt = _plt()
    cols = max(len(s.spec["eval_at"]) for s in train)
    fig, axes = plt.subplots(len(train), cols, figsize=(3.0 * cols, 2.3 * len(train)), squeeze=False, sharey=True)
    centres = np.arange(10) / 10 + 0.05
    for r, sd in enumerate(train):
        for c in range(cols):
            ax = axes[r][c]
            if c >= len(sd.spec["eval_at"]):
                ax.axis("off")
                continue
            p = sd.spec["eval_at"][c]
            hs = [np.asarray(cell["p_fail_hist"][str(p)], dtype=float) for cell in sd.cells
                  if str(p) in (cell.get("p_fail_hist") or {})]
            if not hs:
                continue
            share = np.asarray([h / h.sum() for h in hs])
            ax.bar(centres, share.mean(axis=0), width=0.09, color=COLORS[r % len(COLORS)],
                   yerr=share.std(axis=0), error_kw={"lw": 0.6})
            ax.set_title(f"{sd.name}\n{_label(sd, p)}", fontsize=8)
            ax.set_xlim(0, 1)
            if r == len(train) - 1:
                ax.set_xlabel("failure probability")
        axes[r][0].set_ylabel("share of states")
    fig.suptitle("Figure 5.5 over seeds: mean share of states per failure-probability bin (bars: sd over seeds)",
                 fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=75)
    plt.close(fig)
    return True


def plot_goto_over_run(found: list[tuple[SettingData, SettingData, dict[str, Any]]], path: Path) -> bool:
    """Mean go-to success over seeds at every evaluation point of a source and its continuation,
    on the iteration axis of the whole run (95 % bootstrap interval; thin lines: single seeds)."""
    if not found:
        return False
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7.5, 3.8))
    for k, (src_sd, sd, _) in enumerate(found):
        color = COLORS[k % len(COLORS)]
        pts = [(src_sd, p, src_sd.start() + p) for p in src_sd.spec["eval_at"]]
        pts += [(sd, p, sd.start() + p) for p in sd.spec["eval_at"]]
        seeds = sorted({c["seed"] for c in src_sd.cells} & {c["seed"] for c in sd.cells})
        by = {(s.name, c["seed"]): c for s in (src_sd, sd) for c in s.cells}
        ys = np.asarray([[v if (v := mean_goto(by[(s.name, seed)], p)) is not None else np.nan
                          for s, p, _ in pts] for seed in seeds], dtype=float)
        if not ys.size:
            continue
        xs = [x for _, _, x in pts]
        for y in ys:
            ax.plot(xs, y, color=color, lw=0.5, alpha=0.35)
        mean = np.array([np.nanmean(col) if np.isfinite(col).any() else np.nan for col in ys.T])
        cis = [bootstrap_ci([v for v in col if np.isfinite(v)]) for col in ys.T]
        ax.fill_between(xs, [c[0] for c in cis], [c[1] for c in cis], color=color, alpha=0.2, lw=0)
        ax.plot(xs, mean, "o-", color=color, lw=2,
                label=f"{src_sd.name} → {sd.name} ({len(seeds)} seed{'' if len(seeds) == 1 else 's'})")
    _save_rate_plot(plt, fig, ax, path, "iteration of the whole run", "mean go-to success (9 tests)")
    return True


def _save_rate_plot(plt: Any, fig: Any, ax: Any, path: Path, xlabel: str, ylabel: str) -> None:
    """A go-to success plot's common finish: the 0.5 line, labels, [0, 1], grid, legend, PNG."""
    ax.axhline(THRESHOLD, color="k", lw=0.6, ls=":")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def plot_regain(sd: SettingData, path: Path) -> bool:
    if not sd.cells or not sd.spec.get("regain"):
        return False
    plt = _plt()
    pts = sd.spec["eval_at"]
    fig, ax = plt.subplots(figsize=(6, 3.6))
    for k, d in enumerate(sd.spec["regain"]):
        ys = np.asarray([[direction_rates(c, p).get(d) if direction_rates(c, p).get(d) is not None else np.nan
                          for p in pts] for c in sd.cells], dtype=float)
        counts = np.sum(~np.isnan(ys), axis=0)
        m = np.where(counts > 0, np.nansum(ys, axis=0) / np.maximum(counts, 1), np.nan)  # no trials: no point
        ax.plot(pts, m, "o-", color=COLORS[k % len(COLORS)], label=d)
    ax.set_xscale("symlog", linthresh=50)
    ax.set_xticks(pts)
    ax.set_xticklabels([str(p) for p in pts])
    _save_rate_plot(plt, fig, ax, path, "iterations after the arm was removed", "mean go-to success over seeds")
    return True


# ----------------------------------------------------------------------------- markdown
def _md_table(head: list[str], rows: list[list[str]]) -> list[str]:
    return ["| " + " | ".join(head) + " |", "|" + "---|" * len(head), *("| " + " | ".join(r) + " |" for r in rows)]


def provenance(spec: dict[str, Any], settings: list[SettingData]) -> list[str]:
    runs = spec.get("runs", [])
    lines = ["## Provenance", ""]
    rows = []
    for i, r in enumerate(runs):
        cmd = " ".join(r.get("command") or []) or "(called from Python)"
        rows.append([str(i + 1), f"`{cmd}`", f"{r.get('commit') or '?'}", f"{r.get('body_commit') or '?'}",
                     f"{r.get('backend')} × {r.get('jobs')}", str(r.get("cells_to_run", "?")),
                     str(r.get("cells_reused", 0)), fmt(r.get("wall_s", float("nan")) / 60, 1) if "wall_s" in r else "unfinished"])
    lines += _md_table(["run", "command", "commit", "hardware/sim commit", "backend × jobs", "cells to run",
                        "of them reused", "wall time (min)"], rows)
    machines = sorted({r.get("machine", "?") for r in runs})
    wall = sum(r.get("wall_s", 0.0) for r in runs)
    ok = sum(len(s.cells) for s in settings)
    bad = sum(len(s.bad) for s in settings)
    lines += ["", f"Machine: {'; '.join(machines)}. Total wall time {wall / 60:.1f} min. "
              f"Cells: {ok} finished, {bad} failed or skipped.", ""]
    return lines


def eval_design(settings: list[SettingData]) -> list[str]:
    rows = []
    for sd in settings:
        if not sd.is_train:
            continue
        pts = sd.spec["eval_at"]
        tr = ", ".join(f"{p}: {sd.spec['trials'] if p == pts[-1] else min(sd.spec['trials'], sd.spec['trials_intermediate'])}"
                       for p in pts)
        trained = (f"none: {sd.evaluates}'s brains" if sd.evaluates else f"{sd.spec['iterations']:,}"
                   + (f" (continues {sd.spec['continue']})" if sd.spec.get("continue") else ""))
        rows.append([sd.name, trained, tr, str(sd.spec.get("eval_max_steps") or "the brain's (30)"),
                     ", ".join(sd.spec.get("eval_goto", [])) or "the brain's", sd.spec.get("note", "")])
    if not rows:
        return []
    return ["## Settings and evaluation design", "",
            "Go-to trials per test and seed at each evaluation point (iterations of the setting's own run). "
            "The brain is frozen and every trial starts from a reset body on its back (docs/training.md); "
            "fewer trials at the earlier points, so their intervals are wider. A setting that trains none "
            "evaluates another setting's brains (the same checkpoints and trial seeds), with the go-to settings "
            "named (`curiosom evaluate --goto-NAME`).", "",
            *_md_table(["setting", "iterations", "trials at point", "go-to step limit", "go-to", "note"], rows), ""]


def timing(settings: list[SettingData]) -> list[str]:
    rows = []
    for sd in settings:
        if not sd.cells:
            continue
        t = [c.get("times", {}) for c in sd.cells]
        cell_s = np.mean([x.get("cell_s", 0.0) for x in t])
        tr = np.mean([x.get("train_s", 0.0) for x in t])
        ev = np.mean([x.get("eval_s", 0.0) for x in t])
        mj = np.sum([x.get("mj_step_s", 0.0) for x in t]) / max(1e-9, np.sum([x.get("cell_s", 0.0) for x in t]))
        moves = np.mean([sum(e.get("moves", 0) for e in (c.get("evals") or {}).values()) for c in sd.cells])
        its = "0" if sd.evaluates else f"{sd.spec['iterations']:,}" if sd.is_train else "–"
        rows.append([sd.name, fmt(cell_s, 1), fmt(tr, 1), fmt(ev, 1), f"{100 * mj:.0f} %",
                     its, f"{moves:,.0f}" if sd.is_train else "–"])
    return ["## Where the time goes", "",
            "Per cell, mean over the finished cells (seconds of wall time in the cell's process; "
            "mj_step share measured by timing every `mujoco.mj_step` call). A training iteration and "
            "an evaluation move each cost one move and one rest of the body.", "",
            *_md_table(["setting", "cell (s)", "train (s)", "evaluate (s)", "in mj_step", "training iterations",
                        "evaluation moves"], rows), ""]


def states_section(settings: list[SettingData], rows_data: dict[str, Any], results: dict[str, Any]) -> list[str]:
    train = [s for s in settings if s.is_train and s.cells and not s.evaluates]  # evaluate-only: the same learning
    if not train:
        return []
    lines = ["## States visited", "",
             "Visited states after n iterations of the setting's own run (`visited_states` of metrics.jsonl): "
             "mean ± sd over seeds, and every seed's value in brackets.", ""]
    rows = []
    statements = rows_data.get("statement", [])
    st_rows = []
    points = sorted({p for sd in train for p in state_points(sd)})
    for sd in train:
        n_states = sd.cells[0].get("n_states")
        res = results.setdefault(sd.name, {})
        res["states"] = {}
        row = [sd.name, str(n_states)]
        for p in points:
            vals = [visited_at(c, p) for c in sd.cells]
            ok = [v for v in vals if v is not None]
            if not ok or p not in state_points(sd):
                row.append("")
                continue
            res["states"][str(p)] = vals
            row.append(f"{np.mean(ok):.1f} ± {np.std(ok, ddof=1) if len(ok) > 1 else 0:.1f} ({' '.join(str(v) for v in vals)})")
        rows.append(row)
        grid = (sd.spec.get("options") or {}).get("grid")
        for st in statements:
            if "iteration" not in st or sd.spec.get("continue") or (grid or "5x5") not in st.get("grids", []):
                continue
            vals = [visited_at(c, st["iteration"]) for c in sd.cells]
            ok = [v for v in vals if v is not None]
            if not ok:
                continue
            if "max_missing" in st:
                need = n_states - st["max_missing"]
                hits = sum(v >= need for v in ok)
                rule = f"≥ {need} of {n_states}"
            else:
                lim = st["min_fraction"] * n_states
                hits = sum((v > lim) if st.get("strict") else (v >= lim) for v in ok)
                rule = f"{'>' if st.get('strict') else '≥'} {lim:g} of {n_states}"
            res.setdefault("statements", {})[st["id"]] = {"hits": hits, "seeds": len(ok)}
            st_rows.append([sd.name, f"“{st['text']}” ({st['source']})", f"{rule} by iteration {st['iteration']:,}",
                            f"{hits} of {len(ok)} seeds"])
    lines += _md_table(["setting", "N", *[f"by {p:,}" for p in points]], rows)
    if st_rows:
        lines += ["", "The thesis's statements, checked seed by seed:", ""]
        lines += _md_table(["setting", "thesis", "test", "seeds meeting it"], st_rows)
    return lines + [""]


def _ci(d: dict[str, Any] | None) -> str:
    if not d or d.get("rate") is None:
        return "–"
    lo, hi = d["ci"]
    return f"{d['rate']:.2f} [{lo:.2f}, {hi:.2f}]"


def goto_section(exp_name: str, settings: list[SettingData], rows_data: dict[str, Any],
                 results: dict[str, Any]) -> list[str]:
    train = [s for s in settings if s.is_train and s.cells]
    if not train:
        return []
    lines = ["## Go-to tests", "",
             "Success rate per direction: mean over seeds with its 95 % bootstrap interval (over seeds), "
             "judged by the simulator's ground truth. The notation column applies the thesis's rule "
             f"(section 5.3.3) to the mean: a direction works at a mean success of at least {THRESHOLD}; "
             "“yes” both ways, → only back → X, ← only X → back, – neither. The thesis's own row "
             "(one run on the real robot) is beside it where the thesis has one.", ""]
    for sd in train:
        res = results.setdefault(sd.name, {})
        res["goto"] = {}
        for p in sd.spec["eval_at"]:
            g = goto_table(sd, p)
            if not g["directions"]:
                continue
            res["goto"][str(p)] = g
            absolute = sd.start() + p
            th = thesis_row(rows_data, exp_name, sd.spec["name"], absolute)
            trials = "/".join(str(t) for t in g["trials"])
            lines += [f"### {sd.name} at {_label(sd, p)} ({len(sd.cells)} seeds × {trials} trials per test)", ""]
            rows = []
            for key, label, a, b in ROWS:
                if key not in g["table"]:
                    continue
                dirs = g["directions"]
                thesis = th[0].get(key, "") if th else ""
                rows.append([label, SYMBOL[g["table"][key]], _ci(dirs.get(a)), _ci(dirs.get(b)) if b else "",
                             _thesis_symbol(thesis)])
            lines += _md_table(["test", "notation (mean ≥ 0.5)", "a → b (cw)", "b → a (ccw)", "thesis"], rows)
            if th:
                lines += ["", f"Thesis row: {th[1]}, iteration {absolute:,}."]
            mg = [mean_goto(c, p) for c in sd.cells]
            ok = [v for v in mg if v is not None]
            if ok:
                lo, hi = bootstrap_ci(ok)
                lines += ["", f"Mean over the directions: {np.mean(ok):.2f} [{lo:.2f}, {hi:.2f}]; per seed: "
                          + " ".join(fmt(v) for v in mg)]
            lines.append("")
    return lines


def _last_point_counts(sd: SettingData, field: str) -> tuple[int, dict[str, dict[str, int]], dict[str, int]]:
    """A setting's per-direction counts at its last point, summed over its cells: trials,
    successes, ``field`` and what goes with it, over the directions whose summaries have
    ``field`` (cells evaluated before it was counted have none). (point, per direction, total)."""
    keys = {"believed": ("believed", "failed_believed")}.get(field, (field,))
    p = sd.spec["eval_at"][-1]
    per: dict[str, dict[str, int]] = {}
    for c in sd.cells:
        for name, d in ((c.get("evals") or {}).get(str(p), {}).get("directions") or {}).items():
            if field not in d:
                continue
            t = per.setdefault(name, dict.fromkeys(("trials", "successes", *keys), 0))
            for k in t:
                t[k] += d[k]
    tot = {k: sum(v[k] for v in per.values()) for k in ("trials", "successes", *keys)}
    return p, per, tot


def _failure_split(per: dict[str, dict[str, int]], key: str) -> str:
    """"name k/rest" for each direction with failures: k of them counted by ``key``, the rest not."""
    return ", ".join(f"{name} {v[key]}/{v['trials'] - v['successes'] - v[key]}"
                     for name, v in per.items() if v["trials"] > v["successes"])


def _last_point_totals(settings: list[SettingData], results: dict[str, Any], field: str,
                       key: str) -> Iterator[tuple[SettingData, dict[str, dict[str, int]], dict[str, int]]]:
    """Each training setting's ``_last_point_counts`` of ``field`` (those that have any), kept in
    ``results[setting][key]`` as it is yielded."""
    for sd in (s for s in settings if s.is_train and s.cells):
        p, per, tot = _last_point_counts(sd, field)
        if per:
            results.setdefault(sd.name, {})[key] = {"point": p, "directions": per, "total": tot}
            yield sd, per, tot


def belief_section(settings: list[SettingData], results: dict[str, Any]) -> list[str]:
    """Go-tos split by what the brain believed when each started (records that keep it)."""
    rows = []
    for sd, per, tot in _last_point_totals(settings, results, "believed", "belief"):
        n, b = tot["trials"], tot["believed"]
        ok_b = b - tot["failed_believed"]
        ok_n = tot["successes"] - ok_b
        fails = n - tot["successes"]
        rate = (lambda a, m: f"{a / m:.2f} ({a} of {m})" if m else "–")
        detail = _failure_split(per, "failed_believed")
        rows.append([sd.name, str(n), f"{b} ({100 * b / n:.0f} %)" if n else "–", rate(ok_b, b), rate(ok_n, n - b),
                     f"{100 * (fails - tot['failed_believed']) / fails:.0f} %" if fails else "–", detail])
    if not rows:
        return []
    return ["## Why go-to fails: what the brain believed", "",
            "At the last evaluation point, summed over seeds and trials: every go-to by what the brain "
            "believed when it started, before any move. *Believed* means the target was visited and the "
            "probability that the greedy path succeeds at every step, without a retry, within the step limit "
            "(`Planner.reach_probability`) was at least `goto_min_p` (0.25); a roll counts as believed when every "
            "leg it started was. Success when believed measures how far the brain's trust holds on the body; "
            "a failure it did not believe in points at what it has not learnt (no route it trusts).", "",
            *_md_table(["setting", "trials", "believed", "success when believed", "success when not",
                        "failures not believed", "per direction (failed believed / not)"], rows), ""]


def left_goal_section(settings: list[SettingData], results: dict[str, Any]) -> list[str]:
    """Failed go-tos split by whether the body passed through the goal posture on the way."""
    rows = []
    for sd, per, tot in _last_point_totals(settings, results, "failed_left_goal", "left_goal"):
        fails = tot["trials"] - tot["successes"]
        left = tot["failed_left_goal"]
        detail = _failure_split(per, "failed_left_goal")
        share = (lambda k: f"{k} ({100 * k / fails:.0f} %)" if fails else "–")
        rows.append([sd.name, str(tot["trials"]), str(fails), share(left), share(fails - left), detail])
    if not rows:
        return []
    return ["## Why go-to fails: did the body get there and leave", "",
            "At the last evaluation point, summed over seeds and trials, the failed go-tos of the one-way tests "
            "(not the rolls) by the simulator's ground truth after each move: *got there and left* means the body "
            "was in the goal posture after some move and ended the go-to elsewhere (the brain's target state is "
            "one tilt cell, and the goal posture may span several, so the go-to went on from a cell of the goal "
            "posture and lost it); *never got there* means no move brought it into the goal posture.", "",
            *_md_table(["setting", "trials", "failures", "got there and left", "never got there",
                        "per direction (left / never)"], rows), ""]


def drift_pairs(source: SettingData, cont: SettingData) -> dict[str, Any]:
    """The (seed, direction) pairs at >= DRIFT_HIGH at the source's last point, and those of them
    that fall below DRIFT_LOW at any evaluation point of the continuation (same seed)."""
    last = source.spec["eval_at"][-1]
    later = {c["seed"]: c for c in cont.cells}
    per_seed: dict[int, list[int]] = {}
    fell: list[dict[str, Any]] = []
    for c in source.cells:
        nxt = later.get(c["seed"])
        if nxt is None:
            continue
        counts = per_seed.setdefault(c["seed"], [0, 0])
        rates_later = [(p, direction_rates(nxt, p)) for p in sorted(int(k) for k in (nxt.get("evals") or {}))]
        for d, r in direction_rates(c, last).items():
            if r is None or r < DRIFT_HIGH:
                continue
            counts[0] += 1
            lows = [p for p, rates in rates_later if rates.get(d) is not None and rates[d] < DRIFT_LOW]
            if lows:
                counts[1] += 1
                fell.append({"seed": c["seed"], "direction": d, "first_below_at": lows[0]})
    return {"point": last, "high": sum(v[0] for v in per_seed.values()), "fell": len(fell),
            "per_seed": {str(k): {"high": v[0], "fell": v[1]} for k, v in per_seed.items()}, "pairs_fell": fell}


def skill_turnover(source: SettingData, cont: SettingData) -> dict[str, Any]:
    """Per direction, over the seeds both settings hold: how many seeds had it working (success
    >= THRESHOLD) at the source's last point, at the continuation's last point, and how many
    gained or lost it in between. Section 6.1.2's "transition conflicts" read as counts: a
    learner that only trades one skill for another gains about as many as it loses."""
    first, last = source.spec["eval_at"][-1], cont.spec["eval_at"][-1]
    later = {c["seed"]: c for c in cont.cells}
    dirs: dict[str, dict[str, int]] = {}
    seeds = 0
    for c in source.cells:
        nxt = later.get(c["seed"])
        if nxt is None:
            continue
        before, after = direction_rates(c, first), direction_rates(nxt, last)
        if not before or not after:
            continue
        seeds += 1
        for d, r0 in before.items():
            r1 = after.get(d)
            if r0 is None or r1 is None:
                continue
            row = dirs.setdefault(d, {"before": 0, "after": 0, "gained": 0, "lost": 0})
            was, now = r0 >= THRESHOLD, r1 >= THRESHOLD
            row["before"] += was
            row["after"] += now
            row["gained"] += now and not was
            row["lost"] += was and not now
    total = {k: sum(r[k] for r in dirs.values()) for k in ("before", "after", "gained", "lost")}
    return {"from": first, "to": last, "from_iteration": source.start() + first, "to_iteration": cont.start() + last,
            "seeds": seeds, "directions": dirs, "total": total}


def drifts(settings: list[SettingData]) -> list[tuple[SettingData, SettingData, dict[str, Any]]]:
    """(source, continuation, drift_pairs) for every continuation on the same body (after a
    removed arm a fall is the loss, not drift: Experiment 3's regain table reads those)."""
    by_name = {s.name: s for s in settings}
    found = []
    for sd in settings:
        src = by_name.get(sd.prefix + sd.spec.get("continue", "")) if sd.spec.get("continue") else None
        if (src is None or not src.cells or not sd.cells
                or any(k in (sd.spec.get("options") or {}) for k in BODY_OPTIONS)):
            continue
        found.append((src, sd, drift_pairs(src, sd)))
    return found


def drift_section(settings: list[SettingData], results: dict[str, Any], out: Path | None = None) -> list[str]:
    """Issue 12's drift target, a table over ``drifts(settings)``, and the continuations compared;
    with ``out``, also goto-run.png, mean go-to over the whole run."""
    found = drifts(settings)
    if not found:
        return []
    plotted = out is not None and plot_goto_over_run(found, out / "goto-run.png")
    rows = []
    for src, sd, d in found:
        results.setdefault(sd.name, {})["drift"] = d
        per_seed = ", ".join(f"{k}: {v['fell']}/{v['high']}" for k, v in d["per_seed"].items())
        names = ", ".join(f"{f['direction']} (seed {f['seed']}, at {f['first_below_at']})" for f in d["pairs_fell"]) or "none"
        share = f"{d['fell'] / d['high']:.2f}" if d["high"] else "–"
        rows.append([sd.name, src.name, str(d["point"]), str(d["high"]), str(d["fell"]), share,
                     "met" if d["high"] and not d["fell"] else "missed" if d["fell"] else "–", per_seed, names])
    lines = ["## Drift over the continued run", "",
             f"A (seed, direction) pair is *high* when its go-to success at the source's last point is ≥ {DRIFT_HIGH}; it "
             f"*falls* when, at any evaluation point of the continuation, it is below {DRIFT_LOW} (issue 12's drift "
             "target: none falls). Points of the continuation count from where it started.", "",
             *_md_table(["continuation", "source", "source's point", "high pairs", "fell later", "share fell", "target",
                         "per seed (fell / high)", "pairs that fell (first point below)"], rows), ""]
    if plotted:
        lines += ["Mean go-to success at every evaluation point of the source and its continuation, on the "
                  "iteration axis of the whole run (95 % bootstrap interval over seeds; thin lines: single seeds; "
                  "fewer trials at the intermediate points):", "", "![go-to over the run](goto-run.png)", ""]
    turn_rows = []
    for src_sd, sd, _ in found:
        t = skill_turnover(src_sd, sd)
        results.setdefault(sd.name, {})["turnover"] = t
        if not t["seeds"]:
            continue
        tot = t["total"]
        per = ", ".join(f"{d} +{r['gained']}/−{r['lost']}" for d, r in t["directions"].items() if r["gained"] or r["lost"])
        turn_rows.append([sd.name, src_sd.name, f"{t['from_iteration']:,} → {t['to_iteration']:,}", str(t["seeds"]),
                          str(tot["before"]),
                          str(tot["after"]), str(tot["gained"]), str(tot["lost"]), per or "none"])
    if turn_rows:
        lines += ["Skills gained and lost: a (seed, direction) pair *works* at a success of at least "
                  f"{THRESHOLD}; counted at the source's last point and at the continuation's last point "
                  "(iterations of the whole run), "
                  "over the seeds both hold (section 6.1.2's transition conflicts: a learner that only trades "
                  "one skill for another gains about as many pairs as it loses).", "",
                  *_md_table(["continuation", "source", "iterations", "seeds", "pairs working before", "after",
                              "gained", "lost", "per direction (+gained / −lost)"], turn_rows), ""]
    pairs = [(a, b) for i, a in enumerate(found) for b in found[i + 1:]]
    if pairs:
        lines += ["Shares of fallen pairs compared with the two-sided Fisher exact test over pairs. It treats the "
                  "pairs as independent, which pairs of one seed are not, so it is a planning figure.", ""]
        for (_, a, da), (_, b, db) in pairs:
            p = fisher_exact(da["fell"], da["high"] - da["fell"], db["fell"], db["high"] - db["fell"])
            results[a.name].setdefault("drift_vs", {})[b.name] = p
            lines.append(f"- {a.name} vs {b.name}: {da['fell']} of {da['high']} against {db['fell']} of {db['high']} "
                         f"fell, {p_is(p)}.")
        lines.append("")
    return lines


def _thesis_symbol(text: str) -> str:
    if not text:
        return ""
    head, _, rest = text.partition(" ")
    return SYMBOL.get(head, head) + (f" {rest}" if rest else "")


def regain_section(settings: list[SettingData], rows_data: dict[str, Any], results: dict[str, Any],
                   out: Path) -> list[str]:
    lines: list[str] = []
    for sd in settings:
        if not sd.cells or not sd.spec.get("regain"):
            continue
        pts = sd.spec["eval_at"]
        png = f"regain-{_slug(sd.name)}.png"
        has_png = plot_regain(sd, out / png)
        lines += [f"## Regain after the loss ({sd.name})", "",
                  "Mean go-to success over seeds at each number of iterations after the arm was removed "
                  "(95 % bootstrap interval over seeds).", ""]
        if has_png:
            lines += [f"![regain]({png})", ""]
        rows = []
        res = results.setdefault(sd.name, {}).setdefault("regain", {})
        for d in sd.spec["regain"]:
            cells_ = []
            for p in pts:
                vals = [direction_rates(c, p).get(d) for c in sd.cells]
                ok = [v for v in vals if v is not None]
                lo, hi = bootstrap_ci(ok)
                cells_.append(f"{np.mean(ok):.2f} [{lo:.2f}, {hi:.2f}]" if ok else "–")
            firsts = []
            for c in sd.cells:
                first = next((p for p in pts if (direction_rates(c, p).get(d) or 0) >= THRESHOLD), None)
                firsts.append(first)
            res[d] = {"first_at_threshold": firsts}
            within = [f for f in firsts if f is not None and f <= 100]
            rows.append([d, *cells_, " ".join("never" if f is None else str(f) for f in firsts),
                         f"{len(within)} of {len(firsts)}"])
        lines += _md_table(["direction", *[str(p) for p in pts], f"per seed: first point ≥ {THRESHOLD}",
                            "seeds within 100"], rows)
        for st in rows_data.get("statement", []):
            if "regain_within" in st:
                lines += ["", f"Thesis ({st['source']}): “{st['text']}”. The last column counts the seeds whose "
                          f"direction reached a success of {THRESHOLD} within {st['regain_within']} iterations."]
        lines.append("")
    return lines


def unit_section(settings: list[SettingData], results: dict[str, Any]) -> list[str]:
    unit = [s for s in settings if not s.is_train and s.cells]
    if not unit:
        return []
    lines = ["## Results", ""]
    for sd in unit:
        keys = [k for k, v in sd.cells[0]["unit"].items() if isinstance(v, (int, float)) and not isinstance(v, bool)
                and k not in ("seed", "iterations", "size")]
        rows = []
        res = results.setdefault(sd.name, {}).setdefault("unit", {})
        for k in keys:
            vals = [c["unit"].get(k) for c in sd.cells]
            ok = [v for v in vals if v is not None]
            res[k] = vals
            lo, hi = bootstrap_ci(ok)
            rows.append([k, f"{np.mean(ok):.3g} [{lo:.3g}, {hi:.3g}]" if ok else "–", " ".join(f"{v:.3g}" for v in ok)])
        lines += [f"### {sd.name} ({len(sd.cells)} seeds, {sd.spec['iterations']:,} iterations)", ""]
        lines += _md_table(["measure", "mean [95 % interval]", "per seed"], rows) + [""]
    return lines


MEASURE_WORDS = {"goto": "mean go-to success at its last point", "states-100": "states visited by iteration 100",
                 "states-1000": "states visited by iteration 1,000"}


def judge_decision(d: dict[str, Any], settings: list[SettingData]) -> dict[str, Any]:
    """One [[decision]] rule against this report's cells: met, not met, or not judged here."""
    by = {s.name: s for s in settings}
    a, b = by[d["a"]], by[d["b"]]
    out: dict[str, Any] = {**d}
    if not set(a.seeds) == set(b.seeds) == set(d["seeds"]):
        out.update(outcome="not judged here", why=f"the rule is judged on seeds {seed_ranges(d['seeds'])}; "
                   f"this report holds {seed_ranges(a.seeds)} for {a.name} and {seed_ranges(b.seeds)} for {b.name}")
        return out
    if d["measure"] == "goto":
        c = compare_goto(a, b)
    else:
        it = int(d["measure"].split("-")[1])
        c = compare([visited_at(x, it) for x in a.cells], [visited_at(x, it) for x in b.cells])
    out.update(test=c)
    if c["p"] is None or c["mean"][0] is None or c["mean"][1] is None:
        out.update(outcome="not judged here", why="no data")
    elif c["p"] < d["p"] and c["mean"][0] > c["mean"][1]:
        out.update(outcome="met", why=f"{a.name} above {b.name}, {p_is(c['p'])}")
    else:
        why = f"{p_is(c['p'])}" if c["mean"][0] > c["mean"][1] else f"{a.name} is not above {b.name}"
        out.update(outcome="not met", why=why)
    return out


def decision_section(spec: dict[str, Any], settings: list[SettingData], results: dict[str, Any]) -> list[str]:
    rules = spec.get("decisions") or []
    if not rules:
        return []
    judged = [judge_decision(d, settings) for d in rules]
    results["decisions"] = judged
    rows = []
    for j in judged:
        c = j.get("test") or {}
        means = f"{fmt(c['mean'][0])} / {fmt(c['mean'][1])}" if c.get("mean") and c["mean"][0] is not None else "–"
        test = f"{fmt_p(c.get('p'))} ({c['method']})" if c.get("method") else "–"
        rows.append([f"{j['a']} above {j['b']} on {MEASURE_WORDS[j['measure']]}, two-sided p < {j['p']:g}",
                     seed_ranges(j["seeds"]), means, test, f"**{j['outcome']}**: {j['why']}",
                     j["then"] if j["outcome"] == "met" else "–"])
    return ["## Decision rules", "",
            "The experiment's `[[decision]]` tables, stored in experiment.json when its first cell ran "
            "(a `--resume` with other rules is refused), judged on this report's cells: the two-sided "
            "Mann–Whitney U test over seeds, or the signed-rank test when both settings evaluate the same "
            "brains, as in the comparisons below. A rule is judged only on the seeds it names.", "",
            *_md_table(["rule", "seeds", "mean a / b", "p", "outcome", "then"], rows), ""]


def comparison_section(comps: list[dict[str, Any]]) -> list[str]:
    if not comps:
        return []
    rows = [[c["a"], c["b"], c["metric"], f"{fmt(c['mean'][0])} / {fmt(c['mean'][1])}",
             f"{fmt_p(c['p'])} ({c['method']})", fmt(c["cliffs_delta"]), fmt(c.get("detectable")),
             _seeds_words(c), verdict(c)]
            for c in comps]
    paired = any(c.get("paired") for c in comps)
    return ["## Comparisons between settings", "",
            f"Two-sided Mann–Whitney U test over seeds (exact when n₁·n₂ ≤ 400, ties by mid-ranks), effect size "
            f"Cliff's δ = P(a > b) − P(a < b). “The seeds do not separate” means p ≥ {ALPHA}: with this many "
            "seeds the difference cannot be told from chance; it is not evidence that the settings are equal.", "",
            *([("Rows “paired by seed” compare two evaluations of the same brains (one setting evaluates the "
                "other's, or both evaluate a third's): there the test is the two-sided Wilcoxon signed-rank test "
                "of the seeds' differences (exact, zero differences dropped, ties by mid-ranks), and the effect "
                "size in the δ column is the matched-pairs rank-biserial correlation r = (W₊ − W₋)/(W₊ + W₋)."), ""]
              if paired else []),
            "“Detectable” is a planning figure, not a test: the smallest difference of means that this many seeds, "
            "with the spread seen here, would find at p < 0.05 with 80 % power (normal approximation, divided by "
            "the rank tests' efficiency 3/π; paired rows from the spread of the seeds' differences). A difference "
            "well below it is one the experiment could not have seen. “Seeds to see it” turns the same formula round: "
            "the seeds (pairs, or seeds per setting) at which the difference seen here would be detectable, "
            "for planning a confirmation; it assumes the difference and spread seen are the true ones.", "",
            *_md_table(["a", "b", "measure", "mean a / b", "p", "Cliff's δ", "detectable", "seeds to see it", "reading"],
                       rows), ""]


def _seeds_words(c: dict[str, Any]) -> str:
    n = c.get("seeds_needed")
    return "–" if n is None else f"{n:,}" + (" pairs" if c.get("paired") else " per setting")


def failed_section(settings: list[SettingData]) -> list[str]:
    bad = [(s.name, c) for s in settings for c in s.bad]
    if not bad:
        return []
    rows = [[n, str(c["seed"]), c.get("status", "?"), (c.get("error") or "").replace("|", "/")] for n, c in bad]
    return ["## Cells that failed", "", "They are left out of every number below; `--resume` runs them again.", "",
            *_md_table(["setting", "seed", "status", "error"], rows), ""]


def _slug(name: str) -> str:
    return "".join(ch if ch.isalnum() else "-" for ch in name)


def _prefixes(specs: list[dict[str, Any]]) -> list[str]:
    """``name:`` per compared experiment; ``name[seeds]:`` where one experiment comes twice (say,
    run on two seed sets), and ``name#k:`` (the k-th DIR) where even its seeds are the same, so
    that the settings of two DIRs are never taken for each other."""
    names = [sp["name"] for sp in specs]
    seeded = [f"{n}[{seed_ranges(sp.get('seeds', []))}]" for n, sp in zip(names, specs)]
    return [f"{n}:" if names.count(n) == 1 else f"{sn}:" if seeded.count(sn) == 1 else f"{n}#{k}:"
            for k, (n, sn) in enumerate(zip(names, seeded), start=1)]


def pool_experiments(dirs: list[Path]) -> tuple[dict[str, Any], list[SettingData]]:
    """One experiment over the union of the seeds of several runs of it (``curiosom report --pool``).

    Every DIR must hold the same experiment (the same name and the same settings) on seeds no
    other DIR holds; a ValueError says which DIR does not. The pooled spec keeps every run's
    provenance, so each number still traces to its command.
    """
    loaded = [load_experiment(d) for d in dirs]
    first, base = loaded[0][0], dirs[0]
    seen: dict[int, Path] = {s: base for s in first.get("seeds", [])}
    for d, (sp, _) in zip(dirs[1:], loaded[1:]):
        if sp["name"] != first["name"]:
            raise ValueError(f"--pool: {d} holds experiment {sp['name']!r}, {base} holds {first['name']!r}")
        if sp["settings"] != first["settings"]:
            diff = sorted({s["name"] for s in sp["settings"]} ^ {s["name"] for s in first["settings"]}) or \
                [a["name"] for a, b in zip(sp["settings"], first["settings"]) if a != b]
            raise ValueError(f"--pool: {d} and {base} define the settings differently ({', '.join(diff)})")
        for seed in sp.get("seeds", []):
            if seed in seen:
                raise ValueError(f"--pool: seed {seed} is in both {seen[seed]} and {d}; pool disjoint seed sets")
            seen[seed] = d
    spec = {**first, "seeds": sorted(seen), "runs": [r for sp, _ in loaded for r in sp.get("runs", [])]}
    settings = []
    for i, sd in enumerate(loaded[0][1]):
        cells = sorted((c for _, ss in loaded for c in ss[i].cells), key=lambda c: c["seed"])
        bad = sorted((c for _, ss in loaded for c in ss[i].bad), key=lambda c: c["seed"])
        settings.append(SettingData(sd.name, sd.spec, cells, bad))
    return spec, settings


def build_report(dirs: list[Path], out: Path, pool: bool = False) -> tuple[str, dict[str, Any]]:
    rows_data = thesis_rows()
    if pool:
        loaded = [pool_experiments(dirs)]
    else:
        specs = [json.loads((d / "experiment.json").read_text()) for d in dirs]
        prefixes = _prefixes(specs) if len(dirs) > 1 else [""]
        loaded = [load_experiment(d, prefix=pre) for d, pre in zip(dirs, prefixes)]
    one = len(loaded) == 1
    settings = [s for _, ss in loaded for s in ss]
    spec = loaded[0][0]
    exp_name = spec["name"] if one else "+".join(sp["name"] for sp, _ in loaded)
    title = spec.get("title") or spec["name"] if one else f"Comparison of {', '.join(sp['name'] for sp, _ in loaded)}"
    results: dict[str, Any] = {}
    lines = [f"# {title}", ""]
    if one:
        rebuild = f"curiosom report {' '.join(str(d) for d in dirs)} --pool --out {out}" if pool else f"curiosom report {dirs[0]}"
        lines += [f"{spec.get('description', '')} Thesis section {spec.get('section', '?')}. "
                  f"Seeds: {', '.join(str(s) for s in spec.get('seeds', []))}.", "",
                  *([f"Pooled over {len(dirs)} runs of this experiment on disjoint seed sets "
                     f"({'; '.join(str(d) for d in dirs)}): every seed's cells count once, as if one run had "
                     "held them all.", ""] if pool else []),
                  f"Rebuild with `{rebuild}`.", ""]
    for sp, _ in loaded:
        lines += ([f"### {sp['name']}", ""] if not one else []) + provenance(sp, [s for s in settings])
    decided: dict[str, Any] = {}
    lines += decision_section(spec, settings, decided) if one and not pool else []
    lines += failed_section(settings)
    lines += eval_design(settings)
    out.mkdir(parents=True, exist_ok=True)
    if plot_curves(settings, out / "curves.png"):
        lines += ["## Curves", "", "![curves](curves.png)", ""]
    if plot_p_fail(settings, out / "p_fail.png"):
        lines += ["## Failure probabilities at the evaluation points (Figure 5.5)", "", "![p_fail](p_fail.png)", ""]
    lines += states_section(settings, rows_data, results)
    lines += goto_section(exp_name if one else "", settings, rows_data, results)
    lines += belief_section(settings, results)
    lines += left_goal_section(settings, results)
    lines += failed_moves_section(settings, results)
    lines += roll_section(settings, results)
    lines += posture_section(settings, results)
    lines += grid_section(settings, results)
    lines += regain_section(settings, rows_data, results, out)
    lines += drift_section(settings, results, out)
    lines += unit_section(settings, results)
    comps = comparisons(settings)
    lines += comparison_section(comps)
    lines += timing(settings)
    data = {"experiment": exp_name, "specs": [sp for sp, _ in loaded], "settings": results, "comparisons": comps,
            **({"pooled": [str(d) for d in dirs]} if pool else {}), **decided,
            "cells": {s.name: {"ok": s.seeds, "failed": [c["seed"] for c in s.bad]} for s in settings},
            "curves": curves_summary(settings)}
    return "\n".join(lines).rstrip() + "\n", data


def curves_summary(settings: list[SettingData]) -> dict[str, Any]:
    """Per training setting, the curves over its seeds (mean, smallest, largest) at about
    CURVE_POINTS iterations: what ``curiosom run --compare DIR`` overlays when DIR has no cells."""
    from server.api_history import aggregate_curves

    out = {}
    for sd in settings:
        curves = [c["curve"] for c in sd.cells if isinstance(c.get("curve"), dict)]
        if sd.is_train and curves:
            n = min(len(c["iteration"]) for c in curves)
            out[sd.name] = aggregate_curves(curves, int(sd.cells[0]["n_states"]), int(sd.cells[0]["n_sa"]),
                                            step=max(1, n // CURVE_POINTS))
    return out


def write_report(dirs: list[Path], out: Path | None = None, pool: bool = False) -> list[Path]:
    """Write report.md, the PNGs and results.json into ``out`` (default the experiment's DIR)."""
    dirs = [Path(d) for d in dirs]
    out = Path(out) if out is not None else dirs[0]
    text, data = build_report(dirs, out, pool=pool)
    (out / "report.md").write_text(text)
    (out / "results.json").write_text(json.dumps(data, indent=1, default=_json_default))
    return [out / "report.md", out / "results.json"]


def _json_default(o: Any) -> Any:
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    raise TypeError(type(o))


# ----------------------------------------------------------------------------- docs/results.md
def summary_markdown(dirs: list[Path], report_dirs: list[Path] | None = None, bench: dict[str, Any] | None = None) -> str:
    """One page over several experiments: the headline numbers of each report, generated."""
    rows_data = thesis_rows()
    lines = ["# Learning in the simulator: the thesis's experiments over seeds", "",
             "Generated by `curiosom report ... --summary` from the experiment directories below; do not edit by "
             "hand. Every number comes from `curiosom experiment` cells (docs/experiments.md); the full reports, "
             "with curves, Figure 5.5, per-seed values and every go-to table, are linked per experiment.", ""]
    for i, d in enumerate(dirs):
        spec, settings = load_experiment(Path(d))
        where = (report_dirs[i] if report_dirs else Path(d)) / "report.md"
        runs = spec.get("runs", [])
        cmds = [" ".join(r["command"]) for r in runs if r.get("command")]
        lines += [f"## {spec.get('title') or spec['name']}", "",
                  f"{spec.get('description', '')} Thesis section {spec.get('section', '?')}. "
                  f"Seeds {seed_ranges(spec.get('seeds', []))}. Report: [{where}]({_rel(where)}).",
                  ""]
        if cmds:
            lines += ["```sh", *dict.fromkeys(cmds), "```", ""]
        commits = sorted({f"{r.get('commit')} (hardware/sim {r.get('body_commit')})" for r in runs})
        lines += [f"Commit {', '.join(commits)}; wall time {sum(r.get('wall_s', 0.0) for r in runs) / 60:.0f} min "
                  f"on {'; '.join(sorted({r.get('machine', '?') for r in runs}))}.", ""]
        head = ["setting", "seeds done", "states by 100", "states by 1,000", "last point", "mean go-to [95 %]", "notation", "thesis"]
        rows, not_run = [], []
        # the settings no run named: only runs with --settings record "settings"
        left_out = {sd.name for sd in settings} - set().union(*(r["settings"] for r in runs)) \
            if runs and all(r.get("settings") for r in runs) else set()
        for sd in settings:
            if not sd.is_train:
                continue
            n = len(sd.cells)
            failed = len(sd.bad)
            seeds_done = f"{n}" + (f" ({failed} failed)" if failed else "")
            if not n and not failed and sd.name in left_out:
                not_run.append(sd.name)  # a row of blanks would read as a setting that ran and gave nothing
                continue
            if not n:
                rows.append([sd.name, seeds_done, "", "", "", "", "", ""])
                continue
            st = []
            for p in (100, 1000):
                vals = [v for v in (visited_at(c, p) for c in sd.cells) if v is not None]
                st.append(f"{sd.evaluates}'s" if sd.evaluates else
                          f"{np.mean(vals):.1f} ± {np.std(vals, ddof=1) if len(vals) > 1 else 0:.1f}"
                          if vals and not sd.spec.get("continue") else "–")
            p = sd.spec["eval_at"][-1]
            g = goto_table(sd, p)
            mg = [v for v in (mean_goto(c, p) for c in sd.cells) if v is not None]
            lo, hi = bootstrap_ci(mg)
            notation = ", ".join(f"{SHORT[k]} {SYMBOL[v]}" for k, v in g["table"].items())
            th = thesis_row(rows_data, spec["name"], sd.spec["name"], sd.start() + p)
            thesis = ", ".join(f"{SHORT[k]} {_thesis_symbol(th[0][k])}"
                               for k in g["table"] if k in th[0]) if th else ""
            rows.append([sd.name, seeds_done, st[0], st[1], f"{sd.start() + p:,}",
                         f"{np.mean(mg):.2f} [{lo:.2f}, {hi:.2f}]" if mg else "–", notation, thesis])
        if rows:
            lines += _md_table(head, rows) + [""]
        if not_run:
            lines += [f"Not run here (every run's `--settings` left them out): {', '.join(not_run)}.", ""]
        unit = [s for s in settings if not s.is_train and s.cells]
        for sd in unit:
            vals = []
            for m in sd.spec.get("compare", []):
                v = [c["unit"].get(m) for c in sd.cells if c["unit"].get(m) is not None]
                if v:
                    vals.append(f"{m} {np.mean(v):.3g} ± {np.std(v, ddof=1) if len(v) > 1 else 0:.2g}")
            lines.append(f"- {sd.name} ({len(sd.cells)} seeds): {'; '.join(vals)}")
        if unit:
            lines.append("")
        comps = comparisons(settings)
        if comps:
            lines += ["Comparisons (two-sided Mann–Whitney U over seeds, Cliff's δ"
                      + ("; rows paired by seed: Wilcoxon signed-rank, rank-biserial r in place of δ" if any(
                          c.get("paired") for c in comps) else "") + "):", ""]
            for c in comps:
                lines.append(f"- {c['a']} vs {c['b']}, {c['metric']}: {fmt(c['mean'][0])} vs {fmt(c['mean'][1])}, "
                             f"{p_is(c['p'])}, δ = {fmt(c['cliffs_delta'])}: {verdict(c)}.")
            lines.append("")
        found = drifts(settings)
        if found:
            lines += [f"Drift (pairs at ≥ {DRIFT_HIGH} at the source's last point that fall below {DRIFT_LOW} later; "
                      "the target is none):", ""]
            for src_sd, sd, d in found:
                t = skill_turnover(src_sd, sd)
                turn = (f" Pairs working (≥ {THRESHOLD}) from iteration {t['from_iteration']:,} to "
                        f"{t['to_iteration']:,}: {t['total']['before']} → "
                        f"{t['total']['after']}, {t['total']['gained']} gained and {t['total']['lost']} lost."
                        if t["seeds"] else "")
                lines.append(f"- {sd.name}: {d['fell']} of {d['high']} fell.{turn}")
            lines.append("")
        tl = timing(settings)
        lines += ["Time per cell:", "", *tl[4:]]
    if bench:
        lines += ["## Speed (`curiosom bench experiment --backend both`)", ""]
        for r in bench["runs"]:
            lines.append(f"- {r['backend']} × {r['jobs']}: {r['cells']} cells of {r['iterations']} iterations in "
                         f"{r['wall_s']:.1f} s = {r['cells_per_min']:.2f} cells/min; per cell train {r['train_s']:.1f} s, "
                         f"evaluate {r['eval_s']:.1f} s; {100 * r['mj_step_share']:.0f} % of cell time in mj_step.")
        if "ray_overhead_per_cell_s" in bench:
            lines.append(f"- Ray overhead against forked processes: {bench['ray_overhead_per_cell_s']:+.1f} s per cell "
                         "(Ray start-up included).")
        lines.append("")
    return "\n".join(lines).rstrip() + "\n"


def seed_ranges(seeds: list[int]) -> str:
    """[0, 1, 2, 5, 100, 101] -> "0–2, 5, 100–101"."""
    runs: list[list[int]] = []
    for v in sorted(seeds):
        if runs and v == runs[-1][1] + 1:
            runs[-1][1] = v
        else:
            runs.append([v, v])
    return ", ".join(f"{a}" if a == b else f"{a}–{b}" for a, b in runs) or "none"


def _rel(p: Path) -> str:
    s = str(p)
    return s[len("docs/"):] if s.startswith("docs/") else s
