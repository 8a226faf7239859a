"""``curiosom bench experiment``: time a fixed small experiment end to end.

Two of Experiment 2's settings (AC + GB and RA + GB) over seeds 0-1, 200 iterations each, go-to
evaluation at 100 (1 trial) and 200 (2 trials): four cells of real training and evaluation.
Reports cells per minute, the wall time of training and of evaluation per cell, and the share of
each cell's wall time spent inside ``mujoco.mj_step``. ``--backend ray`` (or ``both``) runs the
same cells as Ray tasks on a local Ray, and ``both`` prints the overhead per cell against the
forked processes of the local backend.
"""
from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path
from typing import Any

from server.cli import CliError

BENCH_TOML = {
    "name": "bench", "seeds": "0-1", "iterations": 200, "eval_at": [100, 200], "trials": 2, "trials_intermediate": 1,
    "setting": [{"name": "AC+GB", "grid": "5x5", "chooser": "ac"}, {"name": "RA+GB", "grid": "5x5", "chooser": "ra"}],
}


def bench_once(backend: str, jobs: int, iterations: int) -> dict[str, Any]:
    from lab.experiment import CELL_NAME, run_experiment, spec_from_dict

    spec = {**BENCH_TOML, "iterations": iterations,
            "eval_at": sorted({max(1, iterations // 2), iterations})}
    exp = spec_from_dict(spec, "bench.toml")
    with tempfile.TemporaryDirectory(prefix="curiosom-bench-") as tmp:
        out = Path(tmp) / "bench"
        t0 = time.perf_counter()
        res = run_experiment(exp, out, jobs=jobs, backend=backend, progress=False, stream=open("/dev/null", "w"))
        wall = time.perf_counter() - t0
        cells = [json.loads(p.read_text()) for p in sorted(out.glob(f"cells/*/*/{CELL_NAME}"))]
    if res["failed"]:
        raise CliError(f"bench experiment: cells failed: {', '.join(res['failed'])}")
    times = [c["times"] for c in cells]
    cell_s = sum(t["cell_s"] for t in times)
    return {
        "backend": backend, "jobs": jobs, "cells": len(cells), "iterations": iterations, "wall_s": wall,
        "cells_per_min": 60.0 * len(cells) / wall,
        "cell_s": cell_s / len(cells), "train_s": sum(t["train_s"] for t in times) / len(cells),
        "eval_s": sum(t["eval_s"] for t in times) / len(cells),
        "mj_step_share": sum(t["mj_step_s"] for t in times) / cell_s,
        "train_mj_step_share": sum(t["train_mj_step_s"] for t in times) / max(1e-9, sum(t["train_s"] for t in times)),
        "eval_moves": sum(sum(e["moves"] for e in c["evals"].values()) for c in cells) / len(cells),
    }


def _cmd(args: argparse.Namespace) -> int:
    if args.jobs < 1:
        raise CliError(f"--jobs must be >= 1, got {args.jobs}")
    if args.iterations < 2:
        raise CliError(f"--iterations must be >= 2, got {args.iterations}")
    backends = ["local", "ray"] if args.backend == "both" else [args.backend]
    rows = [bench_once(b, args.jobs, args.iterations) for b in backends]
    out: dict[str, Any] = {"runs": rows}
    if len(rows) == 2:
        out["ray_overhead_per_cell_s"] = (rows[1]["wall_s"] - rows[0]["wall_s"]) / rows[0]["cells"]
    if args.json:
        print(json.dumps(out))
        return 0
    for r in rows:
        print(f"{r['backend']:5s} × {r['jobs']}: {r['cells']} cells of {r['iterations']} iterations in {r['wall_s']:.1f} s "
              f"= {r['cells_per_min']:.2f} cells/min; per cell {r['cell_s']:.1f} s (train {r['train_s']:.1f} s, "
              f"evaluate {r['eval_s']:.1f} s, {r['eval_moves']:.0f} evaluation moves); "
              f"{100 * r['mj_step_share']:.0f} % of the cell time in mj_step "
              f"({100 * r['train_mj_step_share']:.0f} % while training)")
    if "ray_overhead_per_cell_s" in out:
        print(f"Ray overhead: {out['ray_overhead_per_cell_s']:+.1f} s per cell (Ray start-up included)")
    return 0


def register(bsub: argparse._SubParsersAction) -> None:
    p = bsub.add_parser("experiment", help="a fixed small experiment: cells/min and the share of time in mj_step")
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--backend", choices=["local", "ray", "both"], default="local")
    p.add_argument("--iterations", type=int, default=200)
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_cmd)
