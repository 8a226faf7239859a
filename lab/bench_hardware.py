"""``curiosom bench hardware``: the iteration period of the real-robot backend on a slow bus.

The real ``DynamixelRobot`` (dynamixel-sdk, pyserial, the Arduino line protocol) runs the loop
of ``curiosom train`` (move, hold, rest, observe, agent.step, metrics line) against the
emulated AX-12A bus and Arduino on pseudo-terminals (``hardware.emulators``), under three bus
conditions: clean, 5 % of status packets dropped (each costs the configured reply timeout,
150 ms in the emulated config, and a retry), and every reply 3 ms late. The period is the time
between two consecutive iterations; the target is a median <= 1.03 x (t_move + t_rest).
"""
from __future__ import annotations

import argparse
import asyncio
import json
import logging
import platform
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from brain import Agent, AgentConfig

PERIOD_TARGET = 1.03  # median period / (t_move + t_rest)
CONDITIONS: list[tuple[str, float, float]] = [  # name, dropped fraction, reply delay (s)
    ("clean", 0.0, 0.0),
    ("5% dropped", 0.05, 0.0),
    ("3 ms delay", 0.0, 0.003),
]


def measure_condition(name: str, drop: float, delay_s: float, *, iterations: int = 30,
                      t_move: float = 1.0, t_rest: float = 1.0, overlap: bool = True,
                      grid: str = "5x5", seed: int = 0) -> dict[str, Any]:
    """Run ``iterations`` + 1 iterations on a fresh emulated rig; periods of the last ones."""
    from hardware.emulators import start_emulated_robot
    from hardware.real_robot import DynamixelRobot
    from lab.train import RunRecorder, StopFlag, run_loop

    stamps: list[float] = []
    with tempfile.TemporaryDirectory(prefix="curiosom-bench-hw-") as tmp:
        rig = start_emulated_robot(tmp)
        try:
            rig.servos.set_noise(drop, delay_s, seed=seed)
            robot = DynamixelRobot.from_config(rig.config_path, overlap=overlap)
            agent = Agent(AgentConfig(grid=grid, dim_x=robot.info.dim_x, seed=seed))
            rec = RunRecorder(Path(tmp), agent, 0, [])
            rec.open()
            try:
                with StopFlag() as stop:
                    asyncio.run(run_loop(robot, agent, iterations + 1, rec, stop, t_move, t_rest,
                                         lambda row: stamps.append(time.perf_counter()),
                                         lambda row: None, 0))
            finally:
                rec.close()
            bus = robot.bus.health()
            with rig.servos.lock:
                sent, dropped = rig.servos.replies_sent, rig.servos.replies_dropped
        finally:
            rig.stop()
    periods = np.diff(stamps)
    budget = t_move + t_rest
    median = float(np.median(periods)) if len(periods) else float("nan")
    comm: dict[str, int] = {}
    for s in bus["servos"]:
        for kind, n in s["comm_errors"].items():
            comm[kind] = comm.get(kind, 0) + n
    return {
        "condition": name, "drop": drop, "delay_ms": delay_s * 1e3, "overlap": overlap,
        "iterations": len(periods), "t_move": t_move, "t_rest": t_rest,
        "median_s": median, "p95_s": float(np.percentile(periods, 95)) if len(periods) else float("nan"),
        "max_s": float(periods.max()) if len(periods) else float("nan"),
        "ratio": median / budget, "target_s": PERIOD_TARGET * budget,
        "meets_target": bool(median <= PERIOD_TARGET * budget),
        "replies": sent + dropped, "replies_dropped": dropped, "comm_errors": comm,
        "read_recoveries": bus["read_recoveries"], "partial_polls": bus["partial_polls"],
        "reconnects": bus["reconnects"],
    }


def measure_recovery(repeats: int = 5, servo: int = 9) -> dict[str, Any]:
    """How long one observation takes when one servo's reply is corrupted (or lost) three
    times in a row, against a clean one. Before the bus retried a failed read once after a
    pause, this raised, and the daemon went through fault, torque off and a reconnect."""
    from hardware.emulators import start_emulated_robot
    from hardware.real_robot import DynamixelRobot

    async def timed(robot: DynamixelRobot) -> float:
        t = time.perf_counter()
        await robot.observe()
        return time.perf_counter() - t

    async def run(rig: Any) -> dict[str, Any]:
        robot = DynamixelRobot.from_config(rig.config_path)
        await robot.connect()
        out: dict[str, Any] = {}
        try:
            out["clean_ms"] = 1e3 * float(np.median([await timed(robot) for _ in range(repeats)]))
            for fault, inject in (("corrupt", rig.servos.corrupt_replies), ("drop", rig.servos.drop_replies)):
                times = []
                for _ in range(repeats):
                    inject(servo, n=3)
                    times.append(await timed(robot))
                out[f"{fault}_x3_ms"] = 1e3 * float(np.median(times))
            out["read_recoveries"] = robot.bus.read_recoveries
            out["faults"] = robot.bus.reconnects
        finally:
            await robot.close()
        return out

    with tempfile.TemporaryDirectory(prefix="curiosom-bench-hw-") as tmp:
        rig = start_emulated_robot(tmp)
        try:
            return {"servo": servo, "repeats": repeats, **asyncio.run(run(rig))}
        finally:
            rig.stop()


def _fmt(r: dict[str, Any]) -> str:
    comm = ", ".join(f"{k} {v}" for k, v in sorted(r["comm_errors"].items())) or "none"
    return (f"| {r['condition']} | {r['iterations']} | {r['median_s']:.3f} | {r['p95_s']:.3f} | "
            f"{r['max_s']:.3f} | {r['ratio']:.3f} | {'yes' if r['meets_target'] else 'NO'} | "
            f"{r['replies_dropped']}/{r['replies']} | {comm} | {r['read_recoveries']} |")


def _cmd(args: argparse.Namespace) -> int:
    if not getattr(args, "verbose", False):  # the per-servo start-up lines would bury the table
        logging.getLogger("hardware").setLevel(logging.WARNING)
    rows = []
    for name, drop, delay in CONDITIONS:
        rows.append(measure_condition(name, drop, delay, iterations=args.iterations, t_move=args.t_move,
                                      t_rest=args.t_rest, overlap=not args.no_overlap, seed=args.seed))
    rec = measure_recovery()
    if args.json:
        print(json.dumps({"machine": platform.processor() or platform.machine(),
                          "target_ratio": PERIOD_TARGET, "conditions": rows, "recovery": rec}))
        return 0
    budget = args.t_move + args.t_rest
    print(f"real DynamixelRobot on the pty emulators, t_move {args.t_move:g} s + t_rest {args.t_rest:g} s, "
          f"overlap {'off' if args.no_overlap else 'on'}; target median <= {PERIOD_TARGET} x {budget:g} s "
          f"= {PERIOD_TARGET * budget:.3f} s")
    print("| bus | periods | median s | p95 s | max s | median / (t_move + t_rest) | target met "
          "| replies dropped | failed exchanges | reads recovered |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(_fmt(r))
    print(f"one servo's reply bad 3 times in a row (median of {rec['repeats']}): observe() takes "
          f"{rec['corrupt_x3_ms']:.0f} ms when corrupted, {rec['drop_x3_ms']:.0f} ms when lost, "
          f"{rec['clean_ms']:.0f} ms clean; {rec['read_recoveries']} reads recovered, "
          f"{rec['faults']} reconnects")
    return 0


def register(bsub: argparse._SubParsersAction) -> None:
    from lab.train import _positive_int, _seconds

    b = bsub.add_parser("hardware", help="iteration period of the real-robot backend on emulated, "
                                         "slow or lossy buses")
    b.add_argument("--json", action="store_true")
    b.add_argument("--iterations", type=_positive_int, default=30, metavar="N",
                   help="timed periods per bus condition (default 30)")
    b.add_argument("--t-move", type=_seconds, default=1.0, metavar="S")
    b.add_argument("--t-rest", type=_seconds, default=1.0, metavar="S")
    b.add_argument("--seed", type=int, default=0, help="seed of the brain and of the dropped replies")
    b.add_argument("--no-overlap", action="store_true",
                   help="the plain sequence (bus work after each window), for comparison")
    b.set_defaults(func=_cmd)
