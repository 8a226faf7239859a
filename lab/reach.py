"""``curiosom reach``: what one posture move can do on the simulated body.

Issue 12 asks, where a learner misses a target, by how much and *why*, measured. This command
measures the body, not a learner. The thesis's learner makes one transition per iteration: it
sends one posture, the body moves for t_move, holds and rests for t_rest (section 3.2.6), and
the state it ends in is the outcome. So, from each lying posture A (back, right, left, belly):

- where does one random posture take the body ("survey": the share of moves that end in B),
- and how reliably can one posture, searched for directly in the simulator, make A -> B?

Method, for each seed:

1. **Starts.** A is reached from a fresh body on its back: back needs no move, the others play
   the hand-written script back -> A (``hardware.sim.scripts``). From there, each start is one
   more uniformly random posture after which the body is still in A (the learner, too, arrives
   in a state holding whatever posture brought it there). The first half are the *search*
   starts, the second half are kept apart to *judge* with.
2. **Survey.** ``samples`` postures drawn uniformly from [-1, 1]^m (the direct space, section
   2.3.1), each sent once from one search start (in turn); the ground truth after the rest
   (``hardware.sim.classify_posture``) is counted.
3. **Search.** For each B != A: the first ``keep`` survey postures that reached B are scored on
   every search start, and the best is refined by ``rounds`` steps of hill climbing (a Gaussian
   step of ``sigma`` per servo, clipped to [-1, 1], kept when it scores no worse).
4. **Judge.** That posture's success on the held-out starts, k of n.

A posture that works from every held-out start shows that the body can make A -> B in one move;
finding none in ``samples`` random postures and their refinements does not prove that it
cannot. Judged by ground truth only; nothing here reads or writes a brain.

``--learner-runs`` adds, for comparison, how often training runs (``curiosom train`` or
experiment cells: any directory with a ``metrics.jsonl``) actually made each transition: moves
from A that ended in B, of all moves from A, by the same ground truth.
"""
from __future__ import annotations

import argparse
import asyncio
import json
import logging
import math
import os
import sys
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from lab.stats import wilson
from server.cli import CliError

STARTS = ("back", "right", "left", "belly")  # lying postures the survey starts from
OUTCOMES = ("back", "right", "left", "belly", "sitting", "standing", "other")
TARGETS = ("back", "right", "left", "belly", "sitting")  # where a searched posture may head
# The transitions the go-to tests of lab/evaluate are made of (rolls: back -> right -> belly ->
# left -> back and its mirror), in the order the report lists them.
TEST_MOVES = (("back", "right"), ("right", "back"), ("back", "left"), ("left", "back"), ("back", "belly"),
              ("belly", "back"), ("right", "belly"), ("belly", "left"), ("left", "belly"), ("belly", "right"),
              ("back", "sitting"))
RESULT_NAME = "reach.json"
# How the one extra posture that makes each start is drawn. "uniform": anywhere in [-1, 1]^m.
# "near": around the posture the body holds once in A (the script's last, read back; on the
# back, the rest posture), as GetTarget draws a try around a node of mass 1 (eq 2.13:
# x + u n / 2, u ~ U(0, 1), n ~ N(0, I), clipped), so the body holds a posture like the one
# that got it there. (Near x = 0 instead, as an untrained learner tries, no start stays on a side.)
SETTLE = ("uniform", "near")


@dataclass(frozen=True)
class ReachConfig:
    samples: int = 500  # random postures surveyed per start posture
    starts: int = 12  # start variants per start posture: half to search with, half to judge
    keep: int = 6  # survey hits per target scored on every search start
    rounds: int = 40  # hill-climbing steps per target
    sigma: float = 0.15  # hill-climbing step, per servo, in direct coordinates
    t_move: float = 1.0
    t_rest: float = 1.0
    from_postures: tuple[str, ...] = STARTS
    settle: str = "uniform"  # how each start's extra posture is drawn: see SETTLE

    def check(self) -> None:
        bad = [f"samples must be >= 0 (0: judge --brains only), got {self.samples}" if self.samples < 0 else "",
               f"starts must be >= 2 (half search, half judge), got {self.starts}" if self.starts < 2 else "",
               f"keep must be >= 1, got {self.keep}" if self.keep < 1 else "",
               f"rounds must be >= 0, got {self.rounds}" if self.rounds < 0 else "",
               f"sigma must be a number > 0, got {self.sigma}" if not (self.sigma > 0 and math.isfinite(self.sigma)) else "",
               f"t_move and t_rest must be > 0 s, got {self.t_move}, {self.t_rest}"
               if not (self.t_move > 0 and self.t_rest > 0 and math.isfinite(self.t_move + self.t_rest)) else ""]
        if self.settle not in SETTLE:
            bad.append(f"--settle must be one of {', '.join(SETTLE)}, got {self.settle!r}")
        unknown = [p for p in self.from_postures if p not in STARTS]
        if unknown or not self.from_postures:
            bad.append(f"--from must be some of {', '.join(STARTS)}, got {', '.join(self.from_postures) or 'none'}")
        bad = [b for b in bad if b]
        if bad:
            raise CliError("; ".join(bad))


# ----------------------------------------------------------------------------- one seed
class Body:
    """The Bioloid in the simulator, sent one posture at a time from saved starts."""

    def __init__(self, seed: int, cfg: ReachConfig) -> None:
        from hardware.sim import SimRobot

        self.robot = SimRobot(seed=seed)
        self.cfg = cfg
        self.moves = 0

    async def connect(self) -> str:
        await self.robot.connect()
        return await self.posture()

    async def posture(self) -> str:
        return str((await self.robot.observe()).extra["posture"])

    async def send(self, x: np.ndarray) -> str:
        await self.robot.move(np.asarray(x, dtype=float), self.cfg.t_move)
        await self.robot.hold()
        await self.robot.rest(self.cfg.t_rest)
        self.moves += 1
        return await self.posture()

    async def from_start(self, snap: dict[str, Any], x: np.ndarray) -> str:
        self.robot.restore(snap)
        return await self.send(x)

    async def base(self, posture: str) -> dict[str, Any]:
        """A fresh body on its back, then the script back -> ``posture``: a snapshot in it."""
        from hardware.sim.scripts import SCRIPTS, run_script

        if await self.connect() != "back":
            raise RuntimeError("the simulated body did not start on its back")
        if posture != "back":
            await run_script(self.robot, SCRIPTS[f"back_to_{posture}"])
            got = await self.posture()
            if got != posture:
                raise RuntimeError(f"the script back -> {posture} ended in {got}")
            self.moves += len(SCRIPTS[f"back_to_{posture}"].steps)
        return self.robot.snapshot()

    async def starts(self, posture: str, n: int, rng: np.random.Generator) -> tuple[list[dict[str, Any]], int]:
        """n starts in ``posture``, each after one random posture that kept the body there."""
        base = await self.base(posture)
        held = (await self.robot.observe()).x
        self.robot.restore(base)  # the reading above must not change what follows
        out, tries = [], 0
        while len(out) < n:
            if tries >= 50 * n:
                raise RuntimeError(f"only {len(out)} of {n} random postures kept the body in {posture} "
                                   f"after {tries} tries")
            tries += 1
            m = self.robot.info.dim_x
            x = (rng.uniform(-1.0, 1.0, m) if self.cfg.settle == "uniform"
                 else np.clip(held + rng.random() * rng.standard_normal(m) / 2.0, -1.0, 1.0))
            if await self.from_start(base, x) == posture:
                out.append(self.robot.snapshot())
        return out, tries

    async def score(self, x: np.ndarray, starts: list[dict[str, Any]], goal: str) -> int:
        return sum([await self.from_start(s, x) == goal for s in starts])


async def _search(body: Body, goal: str, hits: list[np.ndarray], search: list[dict[str, Any]],
                  judge: dict[str, list[dict[str, Any]]], rng: np.random.Generator,
                  keep: int | None = None) -> dict[str, Any]:
    """The best of the first ``keep`` hits on the search starts, hill-climbed; then judged on the
    held-out starts of each start posture in ``judge`` (one posture for all of them)."""
    cfg = body.cfg
    keep = cfg.keep if keep is None else keep
    n_judge = {a: len(v) for a, v in judge.items()}
    if not hits:
        return {"found": False, "search": 0, "n_search": len(search), "held_out": dict.fromkeys(judge, 0),
                "n_held_out": n_judge, "rounds": 0, "x": None}
    scored = [(await body.score(x, search, goal), i) for i, x in enumerate(hits[:keep])]
    best_score, i = max(scored, key=lambda t: (t[0], -t[1]))
    best = hits[i]
    rounds = 0
    for _ in range(cfg.rounds):
        if best_score == len(search):
            break
        rounds += 1
        cand = np.clip(best + rng.normal(0.0, cfg.sigma, best.shape), -1.0, 1.0)
        sc = await body.score(cand, search, goal)
        if sc >= best_score:
            best, best_score = cand, sc
    held = {a: await body.score(best, v, goal) for a, v in judge.items()}
    return {"found": True, "search": int(best_score), "n_search": len(search), "held_out": held,
            "n_held_out": n_judge, "rounds": rounds, "x": [round(float(v), 4) for v in best]}



async def _reach_seed(seed: int, cfg: ReachConfig, brains: list[dict[str, list[float]]] | None = None) -> dict[str, Any]:
    body = Body(seed, cfg)
    rng = np.random.default_rng([seed, 0x7EAC])
    out: dict[str, Any] = {"seed": seed, "survey": {}, "best": {}, "shared": {}, "start_tries": {}}
    search: dict[str, list[dict[str, Any]]] = {}
    judge: dict[str, list[dict[str, Any]]] = {}
    hits: dict[str, dict[str, list[np.ndarray]]] = {}
    try:
        for a in cfg.from_postures:
            starts, out["start_tries"][a] = await body.starts(a, cfg.starts, rng)
            half = cfg.starts // 2
            search[a], judge[a] = starts[:half], starts[half:]
            counts = dict.fromkeys(OUTCOMES, 0)
            hits[a] = {b: [] for b in OUTCOMES}
            for j in range(cfg.samples):
                x = rng.uniform(-1.0, 1.0, body.robot.info.dim_x)
                b = await body.from_start(search[a][j % len(search[a])], x)
                counts[b] = counts.get(b, 0) + 1
                hits[a].setdefault(b, []).append(x)
            out["survey"][a] = counts
        # The learners' own node postures x_B, each sent from every other start posture's held-out starts.
        out["brains"] = [{a: {b: await body.score(np.asarray(x, dtype=float), judge[a], b)
                              for b, x in postures.items() if b != a}
                          for a in cfg.from_postures} for postures in brains or []]
        # One posture per target for every start (what the thesis's node posture x_B must be) ...
        for b in TARGETS:
            froms = [a for a in cfg.from_postures if a != b]
            if len(froms) < 2:
                continue
            pooled = [hits[a][b][k] for k in range(max(len(hits[a][b]) for a in froms))
                      for a in froms if k < len(hits[a][b])]  # interleaved, so every start posture has a say
            out["shared"][b] = await _search(body, b, pooled, [s for a in froms for s in search[a]],
                                             {a: judge[a] for a in froms}, rng)
        # ... and one per start and target (what per-transition postures, L1, could learn). The
        # shared posture is one more candidate, so this search never starts worse than it.
        for a in cfg.from_postures:
            out["best"][a] = {}
            for b in TARGETS:
                if b == a:
                    continue
                cands = hits[a][b][:cfg.keep]
                shared = out["shared"].get(b, {}).get("x")
                if shared is not None:
                    cands = [*cands, np.asarray(shared, dtype=float)]
                r = await _search(body, b, cands, search[a], {a: judge[a]}, rng, keep=len(cands))
                out["best"][a][b] = {**r, "held_out": r["held_out"][a], "n_held_out": r["n_held_out"][a],
                                     "survey_hits": len(hits[a][b])}
        # ... and the mean of the survey's hits, which is what a centre-of-mass node trained on
        # those successes alone would hold (eq 2.17 with equal masses).
        out["mean_hits"] = {a: {b: {"held_out": await body.score(np.mean(hits[a][b], axis=0), judge[a], b),
                                    "n_held_out": len(judge[a]), "hits": len(hits[a][b])}
                                for b in TARGETS if b != a and hits[a][b]} for a in cfg.from_postures}
    finally:
        await body.robot.close()
    out["moves"] = body.moves
    return out


def reach_seed(seed: int, cfg: ReachConfig, brains: list[dict[str, list[float]]] | None = None) -> dict[str, Any]:
    # Every start connects the body anew: its INFO lines would bury the progress bar (its
    # warnings, a divergence among them, still show).
    logging.getLogger("hardware.sim.robot").setLevel(logging.WARNING)
    return asyncio.run(_reach_seed(seed, cfg, brains))


# ----------------------------------------------------------------------------- the learner's own moves
def learner_moves(dirs: list[Path]) -> dict[str, Any]:
    """Ground-truth transitions of training runs: {A: {B: count}} over every move from A."""
    # os.walk skips what it cannot read, and what vanishes while it walks (another program's
    # temporary directories under a shared parent), where Path.rglob would raise.
    runs = sorted({Path(root) for d in dirs for root, _, files in os.walk(d) if "metrics.jsonl" in files})
    if not runs:
        raise CliError(f"--learner-runs: no metrics.jsonl under {', '.join(map(str, dirs))}")
    counts: dict[str, dict[str, int]] = {}
    for run in runs:
        prev = None
        try:
            f = open(run / "metrics.jsonl", encoding="utf-8")
        except OSError as exc:
            raise CliError(f"--learner-runs: cannot read {run / 'metrics.jsonl'}: {exc.strerror}") from None
        with f:
            for line in f:
                try:
                    p = json.loads(line).get("posture")
                except json.JSONDecodeError as exc:
                    raise CliError(f"{run / 'metrics.jsonl'}: not JSON lines ({exc})") from None
                if p is None:
                    raise CliError(f"{run / 'metrics.jsonl'}: a row without 'posture' (a simulator run is needed)")
                if prev is not None:
                    row = counts.setdefault(prev, {})
                    row[p] = row.get(p, 0) + 1
                prev = p
    return {"runs": [str(r) for r in runs], "moves": counts}


# ----------------------------------------------------------------------------- learned postures
def brain_postures(paths: list[Path]) -> list[dict[str, Any]]:
    """For each trained brain (a run directory or checkpoint of the two-armed 2-axis Bioloid):
    its node posture x_B of each target's state (lab.evaluate.target_state), as the thesis's go-to
    sends it without exploration (C16)."""
    from lab.evaluate import load_run, target_state

    out = []
    for path in paths:
        run = load_run(path)
        name = str((run.header.get("robot") or {}).get("name", ""))
        sim = run.config.get("sim") or {}
        if "arm removed" in name or sim.get("remove_arm") or sim.get("model") or run.tilt_axes != 2:
            raise CliError(f"--brains {path}: reach judges brains of the two-armed Bioloid with a 2-axis sensor, "
                           f"not {name or 'this body'}")
        agent = run.agent([0])
        if agent.config.dim_x != 18:
            raise CliError(f"--brains {path}: the brain has {agent.config.dim_x} servos, the Bioloid 18")
        postures = {b: [float(v) for v in np.clip(agent.som.x[target_state(agent, b)], -1.0, 1.0)] for b in TARGETS}
        out.append({"path": str(path), "iteration": int(run.header.get("iteration", 0) or 0), "x": postures})
    return out


# ----------------------------------------------------------------------------- summary
def _pooled(name: str, k: int, n: int) -> dict[str, Any]:
    """k successes of n pooled over seeds, as a row's {name}_held_out, n_{name}, {name}_rate, {name}_ci."""
    return {f"{name}_held_out": k, f"n_{name}": n, f"{name}_rate": k / n if n else 0.0, f"{name}_ci": list(wilson(k, n))}


def summarize(seeds: list[dict[str, Any]], learner: dict[str, Any] | None = None) -> list[dict[str, Any]]:
    """One row per transition A -> B: survey share, best posture's held-out success (pooled over
    seeds, with a Wilson interval), per-seed held-out results; the learner's rate if given."""
    rows = []
    froms = [a for a in STARTS if any(a in s["survey"] for s in seeds)]
    pairs = [m for m in TEST_MOVES if m[0] in froms]
    pairs += [(a, b) for a in froms for b in TARGETS
              if a != b and (a, b) not in pairs]
    for a, b in pairs:
        surveyed = sum(sum(s["survey"][a].values()) for s in seeds)
        hit = sum(s["survey"][a].get(b, 0) for s in seeds)
        best = [s["best"][a][b] for s in seeds]
        k, n = sum(r["held_out"] for r in best), sum(r["n_held_out"] for r in best)
        lo, hi = wilson(k, n)
        row = {"from": a, "to": b, "test": (a, b) in TEST_MOVES, "survey_hits": hit, "surveyed": surveyed,
               "survey_share": hit / surveyed if surveyed else 0.0, "held_out": k, "n_held_out": n,
               "held_out_rate": k / n if n else 0.0, "ci": [lo, hi],
               "per_seed": [f"{r['held_out']}/{r['n_held_out']}" if r["found"] else "none" for r in best],
               "seeds_all": sum(r["found"] and r["held_out"] == r["n_held_out"] for r in best)}
        shared = [s["shared"][b] for s in seeds if b in s.get("shared", {}) and a in s["shared"][b]["n_held_out"]]
        if shared:
            row.update(_pooled("shared", sum(r["held_out"][a] for r in shared), sum(r["n_held_out"][a] for r in shared)))
        means = [s["mean_hits"][a][b] for s in seeds if b in s.get("mean_hits", {}).get(a, {})]
        if means:
            row.update(_pooled("mean", sum(r["held_out"] for r in means), sum(r["n_held_out"] for r in means)))
        judged = [s for s in seeds if s.get("brains")]
        if judged:
            row.update(_pooled("brains", sum(br[a][b] for s in judged for br in s["brains"]),
                               sum(s["best"][a][b]["n_held_out"] * len(s["brains"]) for s in judged)))
        if learner is not None:
            moves = learner["moves"].get(a, {})
            row["learner_moves"], row["learner_from"] = int(moves.get(b, 0)), int(sum(moves.values()))
        rows.append(row)
    return rows


def _interval(rate: float, ci: list[float]) -> str:
    return f"{rate:.2f} [{ci[0]:.2f}, {ci[1]:.2f}]"


def _column(row: dict[str, Any], name: str) -> str:
    """A ``_pooled`` column of a row, or a dash where the row has none."""
    return _interval(row[f"{name}_rate"], row[f"{name}_ci"]) if f"{name}_rate" in row else "–"


def _pct(v: float) -> str:
    return f"{100 * v:.1f} %" if v >= 0.001 or v == 0 else f"{100 * v:.2f} %"


def report_md(result: dict[str, Any]) -> str:
    cfg, rows = result["config"], result["rows"]
    learner = "learner" in result
    lines = ["# What one posture move can do on the simulated Bioloid (`curiosom reach`)", "",
             f"Seeds {result['seeds_text']}; per seed and start posture: {cfg['samples']} random postures surveyed, "
             f"{cfg['starts']} starts ({cfg['starts'] // 2} to search with, {cfg['starts'] - cfg['starts'] // 2} "
             f"held out), the first {cfg['keep']} hits per target scored and refined by up to {cfg['rounds']} "
             f"hill-climbing steps (sigma {cfg['sigma']}); starts settled by a {cfg.get('settle', 'uniform')} posture; t_move {cfg['t_move']} s, t_rest {cfg['t_rest']} s. "
             f"{result['moves']:,} moves in {result['wall_s']:.0f} s. Method: lab/reach.py.", "",
             *([f"Command: `{result['command']}`" + (f" (commit {result['commit']})" if result.get("commit") else ""), ""]
               if result.get("command") else []),
             *(["No survey and so no search (`--samples 0`): only the brains' postures were judged; the "
                "random-posture and best-posture columns are empty.", ""] if cfg["samples"] == 0 else []),
             "- **random postures**: the share of surveyed random postures that made the move.",
             "- **best posture, held out**: the searched posture's success from starts it was not searched on, "
             "pooled over seeds [95 % Wilson]; per seed, k of n (\"none\": no candidate: no random posture made the move, "
             "and there was no shared posture for B).",
             "- **seeds all**: seeds whose posture worked from every held-out start.",
             "- **one posture per target**: one posture for B, searched on the starts of every other start "
             "posture at once, as the thesis's node posture x_B must serve every move into B (section 6.2.6); "
             "its success from A's held-out starts, pooled over seeds [95 % Wilson].",
             "- **mean of the hits**: the mean of the survey's postures that made the move (what a centre-of-mass "
             "node trained on those successes alone would hold, eq 2.17), sent from A's held-out starts."]
    brains = "brains" in result
    if brains:
        lines.append(f"- **learned x_B**: the node posture of B's state in {len(result['brains'])} trained brains "
                     f"(as the go-to sends it without exploration), sent from A's held-out starts; pooled over "
                     f"brains and seeds [95 % Wilson].")
    if learner:
        lines.append(f"- **learner**: moves from A that ended in B, of all its moves from A, in "
                     f"{len(result['learner']['runs'])} training runs (ground truth).")
    head = ("| move | in a go-to test | random postures | best posture, held out | per seed | seeds all "
            "| one posture per target |")
    sep = "|---|---|---|---|---|---|---|"
    means = any("mean_rate" in r for r in rows)
    if means:
        head += " mean of the hits |"
        sep += "---|"
    if brains:
        head += " learned x_B |"
        sep += "---|"
    if learner:
        head += " learner |"
        sep += "---|"
    lines += ["", head, sep]
    for r in rows:
        line = (f"| {r['from']} → {r['to']} | {'yes' if r['test'] else ''} | {_pct(r['survey_share'])} "
                f"({r['survey_hits']:,}/{r['surveyed']:,}) | {_interval(r['held_out_rate'], r['ci'])} | "
                f"{' '.join(r['per_seed'])} | {r['seeds_all']} of {len(r['per_seed'])} | {_column(r, 'shared')} |")
        if means:
            line += f" {_column(r, 'mean')} |"
        if brains:
            line += f" {_column(r, 'brains')} |"
        if learner:
            share = r["learner_moves"] / r["learner_from"] if r["learner_from"] else 0.0
            line += f" {_pct(share)} ({r['learner_moves']:,}/{r['learner_from']:,}) |"
        lines.append(line)
    lines += ["", "![survey and best postures](reach.png)", ""]
    return "\n".join(lines)


def plot(result: dict[str, Any], path: Path) -> None:
    from lab.train_plots import _plt

    plt = _plt()
    seeds = result["per_seed"]
    froms = [a for a in STARTS if a in seeds[0]["survey"]]
    share = np.array([[sum(s["survey"][a].get(b, 0) for s in seeds) / max(1, sum(sum(s["survey"][a].values())
                       for s in seeds)) for b in OUTCOMES] for a in froms])
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(12, 5.0), layout="constrained",
                                   gridspec_kw={"width_ratios": [1, 1.4]})
    im = ax1.imshow(share, cmap="viridis", vmin=0, vmax=1)
    ax1.set_xticks(range(len(OUTCOMES)), OUTCOMES, rotation=40, ha="right")
    ax1.set_yticks(range(len(froms)), froms)
    ax1.set_xlabel("where one random posture ended")
    ax1.set_ylabel("start")
    for i in range(len(froms)):
        for j in range(len(OUTCOMES)):
            ax1.text(j, i, f"{share[i, j]:.2f}" if share[i, j] >= 0.005 else "", ha="center", va="center",
                     color="w" if share[i, j] < 0.6 else "k", fontsize=8)
    fig.colorbar(im, ax=ax1, shrink=0.8, label="share of random postures")
    rows = [r for r in result["rows"] if r["test"]]
    y = np.arange(len(rows))
    rate = np.array([r["held_out_rate"] for r in rows])
    err = np.clip(np.array([[r["held_out_rate"] - r["ci"][0], r["ci"][1] - r["held_out_rate"]] for r in rows]).T,
                  0.0, None)  # Wilson's bound at k = n can sit a rounding below the rate
    ax2.barh(y, rate, xerr=err, color="#3b7dd8", capsize=3, label="best posture found, held-out starts")
    ax2.scatter([r["survey_share"] for r in rows], y, color="#d8553b", zorder=3, label="a random posture")
    ax2.scatter([r.get("shared_rate", np.nan) for r in rows], y, marker="D", color="#f2b705", edgecolors="k",
                zorder=3, label="one posture per target (as x_B)")
    if "brains" in result:
        ax2.scatter([r.get("brains_rate", np.nan) for r in rows], y, marker="s", color="#6a3d9a", zorder=3,
                    label="the learners' x_B")
    if "learner" in result:
        ax2.scatter([r["learner_moves"] / r["learner_from"] if r["learner_from"] else 0 for r in rows], y,
                    marker="x", color="k", zorder=3, label="share of training moves from A that ended in B")
    ax2.set_yticks(y, [f"{r['from']} → {r['to']}" for r in rows])
    ax2.invert_yaxis()
    ax2.set_xlim(0, 1.02)
    ax2.set_xlabel("success of one move")
    ax2.legend(loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=2, fontsize=8, frameon=False)
    ax2.set_title("the moves of the go-to tests", fontsize=10)
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ----------------------------------------------------------------------------- the command
def run_reach(seeds: list[int], cfg: ReachConfig, out: Path, jobs: int = 1, progress: bool = True,
              learner_runs: list[Path] | None = None, seeds_text: str = "",
              brains: list[Path] | None = None, command: str = "") -> dict[str, Any]:
    import time

    from tqdm import tqdm

    learner = learner_moves(learner_runs) if learner_runs else None
    judged = brain_postures(brains) if brains else []
    xs = [b["x"] for b in judged]
    t0 = time.monotonic()
    per_seed: dict[int, dict[str, Any]] = {}
    bar = tqdm(total=len(seeds), unit="seed", desc="reach", disable=not progress, dynamic_ncols=True)
    try:
        if jobs <= 1:
            for s in seeds:
                per_seed[s] = reach_seed(s, cfg, xs)
                bar.update()
        else:
            with ProcessPoolExecutor(max_workers=min(jobs, len(seeds))) as pool:
                futures = {pool.submit(reach_seed, s, cfg, xs): s for s in seeds}
                for f in as_completed(futures):
                    per_seed[futures[f]] = f.result()
                    bar.update()
    finally:
        bar.close()
    ordered = [per_seed[s] for s in seeds]
    from lab.experiment import git_commit

    result: dict[str, Any] = {"command": command, "commit": git_commit("lab", "hardware"), "seeds": seeds, "seeds_text": seeds_text or ",".join(map(str, seeds)),
                              "config": asdict(cfg), "per_seed": ordered, "moves": sum(s["moves"] for s in ordered),
                              "wall_s": time.monotonic() - t0}
    if learner is not None:
        result["learner"] = learner
    if judged:
        result["brains"] = judged
    result["rows"] = summarize(ordered, learner)
    out.mkdir(parents=True, exist_ok=True)
    tmp = out / (RESULT_NAME + ".tmp")
    tmp.write_text(json.dumps(result, indent=1), encoding="utf-8")
    os.replace(tmp, out / RESULT_NAME)
    (out / "report.md").write_text(report_md(result), encoding="utf-8")
    plot(result, out / "reach.png")
    return result


def cmd_reach(args: argparse.Namespace) -> int:
    from lab.experiment import parse_seeds

    cfg = ReachConfig(samples=args.samples, starts=args.starts, keep=args.keep, rounds=args.rounds,
                      sigma=args.sigma, t_move=args.t_move, t_rest=args.t_rest, settle=args.settle,
                      from_postures=tuple(p.strip() for p in args.from_postures.split(",") if p.strip()))
    cfg.check()
    seeds = parse_seeds(args.seeds)
    if args.jobs < 1:
        raise CliError(f"--jobs must be >= 1, got {args.jobs}")
    out = Path(args.out)
    if (out / RESULT_NAME).exists():
        raise CliError(f"{out / RESULT_NAME} exists: choose another --out (nothing was overwritten)")
    if out.exists() and not out.is_dir():
        raise CliError(f"--out {out} is a file, not a directory")
    runs = [Path(p) for p in args.learner_runs or []]
    missing = [str(p) for p in runs if not p.is_dir()]
    if missing:
        raise CliError(f"--learner-runs: no such directory: {', '.join(missing)}")
    brains = [Path(p) for p in args.brains or []]
    import shlex

    command = "curiosom reach " + " ".join(shlex.quote(a) for a in sys.argv[2:]) if sys.argv[1:2] == ["reach"] else ""
    result = run_reach(seeds, cfg, out, args.jobs, not args.no_progress, runs or None, args.seeds, brains or None,
                       command)
    if args.json:
        print(json.dumps({"out": str(out), "rows": result["rows"]}))
    else:
        print(f"{out / 'report.md'}: {len(result['rows'])} moves over {len(seeds)} seeds, "
              f"{result['moves']:,} moves of the body in {result['wall_s']:.0f} s")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("reach", help="what one posture move can do on the simulated body (a ceiling for the learner)",
                       description=__doc__.split("\n\n")[0])
    p.add_argument("--out", required=True, help="directory for reach.json, report.md and reach.png")
    p.add_argument("--seeds", default="0-4", help="N, A-B or a comma list (default 0-4)")
    p.add_argument("--samples", type=int, default=ReachConfig.samples, help="random postures per start posture")
    p.add_argument("--starts", type=int, default=ReachConfig.starts, help="start variants per start posture")
    p.add_argument("--keep", type=int, default=ReachConfig.keep, help="survey hits per target to score")
    p.add_argument("--rounds", type=int, default=ReachConfig.rounds, help="hill-climbing steps per target")
    p.add_argument("--sigma", type=float, default=ReachConfig.sigma, help="hill-climbing step per servo")
    p.add_argument("--t-move", type=float, default=ReachConfig.t_move)
    p.add_argument("--t-rest", type=float, default=ReachConfig.t_rest)
    p.add_argument("--settle", default=ReachConfig.settle, choices=None,
                   help=f"how each start's extra posture is drawn: {' or '.join(SETTLE)} (default uniform)")
    p.add_argument("--from", dest="from_postures", default=",".join(STARTS),
                   help=f"start postures, a comma list of {', '.join(STARTS)}")
    p.add_argument("--learner-runs", nargs="+", metavar="DIR",
                   help="training runs (or directories holding them) whose own moves to table alongside")
    p.add_argument("--brains", nargs="+", metavar="RUN",
                   help="trained brains (run directories or checkpoints) whose node postures x_B to judge too")
    p.add_argument("--jobs", type=int, default=1, help="seeds in parallel")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--json", action="store_true", help="print the rows as JSON")
    p.set_defaults(func=cmd_reach)
