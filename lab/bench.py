"""Benchmarks: ``curiosom bench brain`` (one learning step), ``curiosom bench sim`` (the loop) and
``curiosom bench hardware`` (the real-robot backend's iteration period on emulated buses).

Speed targets live here, not in timed unit tests. Results go in the README.
"""
from __future__ import annotations

import argparse
import json
import platform
import time
from typing import Any

import numpy as np

from brain import Agent, AgentConfig
from brain.learner import PRESETS
from server.cli import CliError

BRAIN_CASES = [
    ("5x5", 1), ("13x3s", 1), ("5x5x3", 1), ("7x7", 2), ("50x50", 1), ("100x100", 1),
]


class ToyBody:
    """A fixed smooth map from 18 servo values to a tilt and g3, so that steps visit many states."""

    def __init__(self, dim_x: int = 18, seed: int = 0) -> None:
        rng = np.random.default_rng(seed)
        self.a = rng.standard_normal((2, dim_x)) * 0.6
        self.b = rng.standard_normal(dim_x) * 0.4

    def __call__(self, x: np.ndarray) -> tuple[np.ndarray, float]:
        t = np.tanh(self.a @ x)
        r = float(np.hypot(*t))
        if r > 1:
            t = t / r
        return t, float(np.tanh(self.b @ x))


# Every learner option of issue 12 at once (docs/algorithm.md, "Learner options") but L9 and L10,
# which cost nothing per step (README, "Benchmarks"), and L12, which is refused with L2 (both
# decide what a node's mass is made of). L11 is in: a rehearsal step solves the go-to values
# once more, so a quarter of the steps (50 of every 200) cost more. L13 and L14 are in since
# 2026-12-17 (a copy in place of a mean, for a node and for an edge), and L15 (one more edge
# record on a move that arrived elsewhere).
ALL_OPTIONS: dict[str, Any] = dict(edge_postures=True, sa_mass=True, decay_start=True, ts_init="per_neighbour",
                                   fail_value="stay", chooser="conn", train_x="goal",
                                   rehearse_every=200, rehearse_for=50, node_x="last", edge_x="sent",
                                   edge_hindsight=True, record_outcomes=True, record_landings=True, landing_keep=4)


def bench_brain_case(grid: str, ra: int, seconds: float = 2.0, warmup: int = 20, seed: int = 0,
                     options: dict[str, Any] | None = None) -> dict[str, Any]:
    agent = Agent(AgentConfig(grid=grid, ra=ra, dim_x=18, seed=seed, **(options or {})))
    body = ToyBody(18, seed)
    x = np.zeros(18)
    times, sweeps, cpu = [], [], []
    deadline = None
    step = 0
    while True:
        tilt, g3 = body(x)
        g = agent.space.global_from_sensors(tilt, g3)
        t0, c0 = time.perf_counter(), time.process_time()
        res = agent.step(x, g)  # train, plan, target: the whole step
        dt, dc = time.perf_counter() - t0, time.process_time() - c0
        x = res.x_target
        step += 1
        if step > warmup:
            times.append(dt)
            cpu.append(dc)
            sweeps.append(agent.planner.sweeps_last)
            if deadline is None:
                deadline = time.perf_counter() + seconds
            elif time.perf_counter() > deadline and len(times) >= 20:
                break
    t = np.array(times) * 1e3
    return {"grid": grid, "ra": ra, "learner": agent.config.learner, "chooser": agent.config.chooser,
            "n": agent.space.n, "m": agent.space.m, "steps": len(times),
            "ms_mean": float(t.mean()), "ms_median": float(np.median(t)), "ms_p95": float(np.percentile(t, 95)),
            "sweeps_mean": float(np.mean(sweeps)), "us_per_sa": float(t.mean() * 1e3 / agent.space.m),
            # CPU time of this process per step: what the step costs on a machine shared with others
            "cpu_ms_mean": float(np.mean(cpu) * 1e3)}


def _table(rows: list[dict[str, Any]], cols: list[tuple[str, str, str]]) -> str:
    head = "| " + " | ".join(c[1] for c in cols) + " |"
    sep = "|" + "|".join("---" for _ in cols) + "|"
    body = ["| " + " | ".join(format(r[c[0]], c[2]) for c in cols) + " |" for r in rows]
    return "\n".join([head, sep, *body])


def _brain_cmd(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    if args.all_options and args.learner:
        raise CliError("--all-options and --learner are two different option sets: give one")
    opts = ALL_OPTIONS if args.all_options else (dict(PRESETS[args.learner]) if args.learner else None)
    small_only = args.all_options or args.learner not in (None, "thesis")  # their target is up to N = 100
    cases = [c for c in BRAIN_CASES if not small_only or c[0] in ("5x5", "13x3s", "5x5x3", "7x7")]
    rows = [bench_brain_case(g, ra, seconds=args.seconds, options=opts)
            for g, ra in tqdm(cases, desc="bench brain", unit="grid", disable=args.json)]
    if args.json:
        print(json.dumps({"machine": platform.processor() or platform.machine(),
                          "learner": "all-options" if args.all_options else (args.learner or "thesis"),
                          "options": opts or {}, "cases": rows}))
    else:
        print(_table(rows, [("grid", "grid", ""), ("ra", "r_a", "d"), ("n", "N", "d"), ("m", "M", "d"),
                            ("ms_mean", "ms/step mean", ".3f"), ("ms_median", "median", ".3f"),
                            ("ms_p95", "p95", ".3f"), ("sweeps_mean", "VI sweeps", ".1f"),
                            ("us_per_sa", "µs per state-action", ".3f"), ("cpu_ms_mean", "CPU ms/step", ".3f")]))
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="benchmarks: brain (one learning step), sim (the whole loop), "
                                     "hardware (the real robot's iteration period) or experiment (cells)")
    bsub = p.add_subparsers(dest="target", metavar="TARGET", required=True)
    b = bsub.add_parser("brain", help="cost of one full step with 18 direct dimensions")
    b.add_argument("--json", action="store_true")
    b.add_argument("--seconds", type=float, default=2.0, help="timed seconds per grid")
    b.add_argument("--all-options", action="store_true",
                   help="every learner option on (issue 12), on the grids with N <= 100")
    b.add_argument("--learner", choices=sorted(PRESETS), default=None,
                   help="a learner preset (brain/learner.py); the default is the thesis's brain")
    b.set_defaults(func=_brain_cmd)
    try:
        import lab.bench_sim as bench_sim
    except ModuleNotFoundError as exc:
        if exc.name != "lab.bench_sim":
            raise
    else:
        bench_sim.register(bsub)
    import lab.bench_hardware as bench_hardware

    bench_hardware.register(bsub)
    from lab.bench_experiment import register as register_experiment

    register_experiment(bsub)
