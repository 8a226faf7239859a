"""Up/down blindness of a trained run (docs/algorithm.md L7; thesis section 6.1.2).

``python -m lab.updown DIR...`` reads runs of ``curiosom train`` (or an experiment directory,
whose cells it finds) and tables, per run, how often the learner was in its "sitting" state
(``lab.evaluate.target_state``), and in any state it takes for upright (``upright_states``), with
the head down. A 2-axis sensor reads sitting (head up) and
standing on the head (head down) alike, so its sitting state takes both; on the full sphere of a
3-axis body the two are different states, and "head" is a state of its own.

Head up / down is the simulator's ground truth: the world's up in the sensor frame
(``sensor_up`` of metrics.jsonl, z towards the head) more than ``UPRIGHT`` above / below the
horizontal, the bound ``hardware.sim.classify_posture`` uses for an upright torso.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

from lab.evaluate import load_run, target_state
from lab.train import CONFIG_NAME, METRICS_NAME
from server.cli import CliError

UPRIGHT = 0.6  # |up_z| above this: head up (sitting, standing) or head down (on the head)


def head(row: dict[str, Any]) -> str | None:
    """ "up", "down" or "level" from a metrics row's ground truth; None without one."""
    up = row.get("sensor_up")
    if up is None:
        return None
    return "up" if up[2] > UPRIGHT else "down" if up[2] < -UPRIGHT else "level"


def upright_states(space: Any) -> set[int]:
    """States of a spherical grid whose ring centre is head up by ``UPRIGHT`` (cos theta > 0.6):
    where the learner believes the torso is upright. Empty for other grids."""
    if getattr(space, "kind", "") != "spherical":
        return set()
    return {i for i, (r, _c) in enumerate(space.k) if math.cos((r - 0.5) * space.d_theta) > UPRIGHT}


def blindness(run_dir: Path) -> dict[str, Any]:
    """The counts of one run (see the module docstring)."""
    run = load_run(run_dir)
    agent = run.agent([0])
    sit = target_state(agent, "sitting")
    rows = [json.loads(line) for line in (Path(run_dir) / METRICS_NAME).read_text().splitlines() if line]
    if any(head(r) is None for r in rows):
        raise ValueError(f"{run_dir}: metrics rows without sensor_up (made before it was recorded?)")
    in_sit = [r for r in rows if r["state"] == sit]
    upright = upright_states(agent.space)
    in_up = [r for r in rows if r["state"] in upright]
    down = [r for r in rows if head(r) == "down"]
    cfg = agent.config
    return {
        "run": str(run_dir), "grid": cfg.grid, "tilt_axes": run.tilt_axes, "seed": cfg.seed,
        "iterations": len(rows), "visited_states": rows[-1]["visited_states"] if rows else 0,
        "n_states": agent.space.n, "sitting_state": sit,
        "head_state": target_state(agent, "head") if getattr(agent.space, "full_sphere", False) else sit,
        "in_sitting": len(in_sit),
        "in_sitting_head_up": sum(1 for r in in_sit if head(r) == "up"),
        "in_sitting_head_down": sum(1 for r in in_sit if head(r) == "down"),
        "in_upright": len(in_up), "in_upright_head_down": sum(1 for r in in_up if head(r) == "down"),
        "head_down": len(down),
        "head_down_states": sorted({int(r["state"]) for r in down}),
    }


def runs_in(path: Path) -> list[Path]:
    """A run directory, or every cell of an experiment directory (DIR/cells/SETTING/seed-N)."""
    path = Path(path)
    if (path / METRICS_NAME).is_file() and (path / CONFIG_NAME).is_file():
        return [path]
    cells = sorted(p.parent for p in path.glob("cells/*/seed-*/" + METRICS_NAME))
    if not cells:
        raise ValueError(f"{path} holds no run (metrics.jsonl and config.json) and no experiment cells")
    return cells


def table(results: list[dict[str, Any]]) -> str:
    lines = ["| run | grid | axes | seed | states visited | iterations in the sitting state | "
             "of them head up | of them head down | in upright states | of them head down | "
             "head-down iterations | their states |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in results:
        name = "/".join(Path(r["run"]).parts[-2:])
        lines.append(f"| {name} | {r['grid']} | {r['tilt_axes']} | {r['seed']} | {r['visited_states']}/{r['n_states']} "
                     f"| {r['in_sitting']} (state {r['sitting_state']}) | {r['in_sitting_head_up']} | "
                     f"{r['in_sitting_head_down']} | {r['in_upright']} | {r['in_upright_head_down']} | "
                     f"{r['head_down']} | "
                     f"{', '.join(map(str, r['head_down_states'])) or '–'} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m lab.updown", description=__doc__.splitlines()[0])
    p.add_argument("dirs", nargs="+", type=Path, metavar="DIR", help="run or experiment directory")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    try:
        results = [blindness(r) for d in args.dirs for r in runs_in(d)]
    except (CliError, ValueError, OSError) as exc:  # one line, as the CLI does
        print(f"lab.updown: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    print(json.dumps(results) if args.json else table(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
