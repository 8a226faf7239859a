"""``curiosom train``: the learning loop of thesis section 3.2.6, headless, in the simulator.

One iteration is: observe -> g = space.global_from_sensors(tilt, g3) -> agent.step(x, g)
-> robot.move(x_target, t_move) -> robot.hold() -> robot.rest(t_rest), with the robot's half
in ``core.iteration``, shared with the daemon (``server.runtime``), so N iterations are N
observations with N - 1 moves between.

RUN_DIR receives:
- ``brain.npz`` (+ ``.prev``): the checkpoint in the brain's file format (``core.checkpoint``),
  so ``curiosom run --brain RUN_DIR/brain.npz`` and ``curiosom evaluate RUN_DIR`` read it;
  written every ``--checkpoint-every`` iterations, at the end and on Ctrl-C / SIGTERM.
- ``config.json``: how the run was made (agent config, body, seed, timings, body commit).
- ``metrics.jsonl``: one JSON object per iteration (state, goal, success, rewards, the
  ground-truth posture of the simulator, visited counts, mean failure probability).
- ``snapshots.json``: mass, V_S and failure probability of every state at four points in time.
- ``mass.png``, ``progress.png``, ``p_fail.png``: thesis Figures 5.3, 5.4 and 5.5.

Pre-trained brains on a changed body (Experiment 3, ``--brain`` with ``--remove-arm``): the
brain's hyperSOM stores one direct coordinate per servo. The servos the new body still has are
matched by name and their columns kept; the removed servos' columns are dropped. Masses,
visit counts and transition statistics are kept unchanged, since they describe the global
space, which the body change does not alter; the learner then has to find out which of its
old postures still work (section 4.5). A body with servos the brain does not know is refused.
"""
from __future__ import annotations

import argparse
import asyncio
import json
import logging
import math
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import Any, TextIO

import numpy as np

from brain import Agent, AgentConfig, GridSpec, tilt_axes_problem
from hardware.errors import BadConfigError
from server.learner_flags import (
    add_learner_arguments,
    add_parameter_arguments,
    add_tilt_axes_argument,
    continue_config,
    learner_options,
    parameter_options,
)
from core.checkpoint import (
    CHECKPOINT_FORMAT,
    CHECKPOINT_NAME,
    atomic_write,
    axes_of,
    checkpoint_header,
    encode_checkpoint,
    read_checkpoint,
)
from core.checkpoint import robot_identity as persisted_identity
from core.iteration import act, observe
from server.cli import CliError

log = logging.getLogger(__name__)

CONFIG_NAME = "config.json"
KEPT_DIR = "checkpoints"  # --keep-checkpoints N,...: RUN_DIR/checkpoints/<N>.npz after N iterations of this run
METRICS_NAME = "metrics.jsonl"
SNAPSHOTS_NAME = "snapshots.json"
HIST_EDGES = np.linspace(0.0, 1.0, 11)  # brain.metrics.failure_histogram's 10 bins over [0, 1]
N_SNAPSHOTS = 4  # Figure 5.3 shows the mass maps at 500, 1000, 1500 and 2000 iterations
REPO = Path(__file__).resolve().parent.parent


def one_line(exc: BaseException) -> str:
    """An error message on one line (MuJoCo's parser messages span several)."""
    return " ".join(str(exc).split())


# ----------------------------------------------------------------------------- the body
def make_robot(model: str | None = None, *, seed: int = 0, fast: bool = True, remove_arm: str | None = None,
               tilt_axes: int = 2) -> Any:
    """The simulated body; BadConfigError (one line) for a missing or malformed model."""
    from hardware.sim import SimRobot

    return SimRobot(model, paced=not fast, seed=seed, remove_arm=remove_arm, tilt_axes=tilt_axes)


def robot_identity(info: Any) -> dict[str, Any]:
    # servo_names lets a later run on a changed body map the hyperSOM's columns by name.
    return {**persisted_identity(info), "servo_names": list(info.servo_names)}


def body_commit() -> dict[str, Any]:
    """Which commit of hardware/sim the body came from, and whether it had local edits."""
    def git(*args: str) -> str:
        try:
            out = subprocess.run(["git", *args], cwd=REPO, capture_output=True, text=True, timeout=5)
        except (OSError, subprocess.SubprocessError):
            return ""
        return out.stdout.strip() if out.returncode == 0 else ""

    commit = git("log", "-1", "--format=%h", "--", "hardware/sim")
    dirty = bool(git("status", "--porcelain", "--", "hardware/sim"))
    return {"commit": commit or None, "dirty": dirty}


# ----------------------------------------------------------------------------- checkpoints
def write_checkpoint(path: Path, agent: Agent, robot_id: dict[str, Any], last: dict[str, Any]) -> None:
    """The daemon's checkpoint layout (core.checkpoint), so both read each other's files."""
    agent_header, arrays = agent.to_state()
    header = checkpoint_header(agent_header, iteration=agent.iteration, grid=agent.config.grid,
                               robot=robot_id, last=last)
    atomic_write(path, encode_checkpoint(header, {k: np.asarray(v) for k, v in arrays.items()}), keep_prev=True)


def checkpoint_path(path: Path) -> Path:
    """A checkpoint file, or a run directory holding one."""
    path = Path(path)
    return path / CHECKPOINT_NAME if path.is_dir() else path


def load_checkpoint(path: Path) -> tuple[dict[str, Any], dict[str, np.ndarray], Path]:
    """Header and arrays of a brain checkpoint; BadConfigError / CliError with one line otherwise."""
    path = checkpoint_path(path)
    try:
        header, arrays = read_checkpoint(path)
    except FileNotFoundError as exc:
        raise CliError(f"brain checkpoint not found: {path}") from exc
    except BadConfigError as exc:
        raise CliError(one_line(exc)) from exc
    if header.get("format") != CHECKPOINT_FORMAT or not isinstance(header.get("agent"), dict):
        raise CliError(f"{path} is not a curiosom checkpoint (format {header.get('format')!r})")
    return header, arrays, path


def old_servo_names(header: dict[str, Any]) -> list[str]:
    robot = header.get("robot") or {}
    names = robot.get("servo_names")
    if names:
        return list(names)
    # Daemon checkpoints do not list the servos; an 18-servo one is the Bioloid's table order.
    from hardware.sim.bioloid import SERVO_NAMES

    if robot.get("dim_x") == len(SERVO_NAMES):
        return list(SERVO_NAMES)
    raise CliError(f"the checkpoint does not name its {robot.get('dim_x')} servos; cannot map them to this body")


def adapt_to_body(header: dict[str, Any], arrays: dict[str, np.ndarray],
                  new_names: list[str]) -> tuple[dict[str, Any], dict[str, np.ndarray], str | None]:
    """Keep the hyperSOM columns of the servos the body still has (Experiment 3); see the module doc."""
    agent_header = header["agent"]
    old = old_servo_names(header)
    if old == list(new_names):
        return agent_header, arrays, None
    unknown = [n for n in new_names if n not in old]
    if unknown:
        raise CliError(f"this body has servo(s) {', '.join(unknown)} that the pre-trained brain does not know")
    cols = [old.index(n) for n in new_names]
    dropped = [n for n in old if n not in new_names]
    arrays = dict(arrays)
    arrays["som.x"] = np.asarray(arrays["som.x"])[:, cols]
    # L1's edge postures, G6's recorded postures and G9's kept ones (and their starts) hold servos too
    for key in ("edge.x", "land.x", "land.kept_start", "land.kept_x"):
        if key in arrays:
            arrays[key] = np.asarray(arrays[key])[:, cols]  # (K, dim_x), K = 0 for an empty record
    for key in ("pending_x", "pending_start"):
        if key in arrays:
            arrays[key] = np.asarray(arrays[key])[cols]
    agent_header = json.loads(json.dumps(agent_header))  # a copy; the caller's header stays as read
    agent_header["config"]["dim_x"] = len(new_names)
    msg = (f"pre-trained brain has {len(old)} servos, this body {len(new_names)}: dropped the hyperSOM "
           f"columns of {', '.join(dropped)}; masses, visits and transition statistics are kept")
    return agent_header, arrays, msg


# ----------------------------------------------------------------------------- the run
@dataclass
class RunRecorder:
    """The metrics lines and the map snapshots of one run."""

    out: Path
    agent: Agent
    start_iteration: int
    snapshot_at: list[int]
    stream: TextIO | None = None
    rows: list[dict[str, Any]] = field(default_factory=list)
    snapshots: list[dict[str, Any]] = field(default_factory=list)

    def open(self) -> None:
        self.stream = (self.out / METRICS_NAME).open("a", encoding="utf-8")

    def close(self) -> None:
        if self.stream is not None:
            self.stream.close()
            self.stream = None

    def flush(self) -> None:
        if self.stream is not None:
            self.stream.flush()

    def metrics(self) -> dict[str, Any]:
        """``agent.metrics()``'s learning measures, computed without np.histogram.

        np.histogram costs about as much as a whole agent.step on a 25-state grid; binning with
        searchsorted against the same edges gives the identical counts (last bin closed).
        """
        a = self.agent
        pf = a.p_fail()
        bins = np.minimum(np.searchsorted(HIST_EDGES, pf, side="right") - 1, len(HIST_EDGES) - 2)
        return {"visited_states": int(np.count_nonzero(a.visits)), "visited_sa": a.planner.visited_sa,
                "n_states": a.space.n, "n_sa": a.space.m, "mean_p_fail": float(pf.mean()),
                "p_fail_hist": np.bincount(bins, minlength=len(HIST_EDGES) - 1).tolist()}

    def record(self, res: Any, attempt_mode: str, obs: Any, g: np.ndarray, robot_health: dict[str, Any]) -> dict[str, Any]:
        m = self.metrics()
        row = {
            "iteration": res.iteration, "t_sim": round(float(obs.t), 3),
            "state": res.state, "prev_state": res.prev_state, "goal": res.goal,
            "success": res.success, "next_goal": res.next_goal, "mode": attempt_mode,
            "reward_s": res.reward_s, "reward_sa": res.reward_sa, "reward": res.reward,
            "visited_states": m["visited_states"], "visited_sa": m["visited_sa"],
            "n_states": m["n_states"], "n_sa": m["n_sa"], "mean_p_fail": m["mean_p_fail"],
            "p_fail_hist": m["p_fail_hist"],
            "posture": obs.extra.get("posture"),  # ground truth of the simulator, not the agent's state
            "torso_height": obs.extra.get("torso_height"),
            # the world's up in the sensor frame: whether the head was up or down, which a
            # 2-axis sensor cannot tell (up/down blindness, docs/algorithm.md L7)
            "sensor_up": _rounded(obs.extra.get("sensor_up")),
            "g": [round(float(v), 4) for v in g], "tilt": [round(float(v), 4) for v in obs.tilt],
            "g3": None if obs.g3 is None else round(float(obs.g3), 4),
            "divergences": robot_health.get("divergences", 0),
        }
        if self.stream is None:
            raise RuntimeError("RunRecorder.open() first")
        self.stream.write(json.dumps(row, separators=(",", ":")) + "\n")
        self.rows.append(row)
        done = res.iteration - self.start_iteration
        if done in self.snapshot_at:
            self.snapshot()
        return row

    def snapshot(self) -> None:
        maps = self.agent.maps()
        self.snapshots.append({"iteration": self.agent.iteration, **maps,
                               "visits": self.agent.visits.tolist()})


def _rounded(v: Any) -> list[float] | None:
    return None if v is None else [round(float(c), 3) for c in v]


def snapshot_points(n: int, k: int = N_SNAPSHOTS) -> list[int]:
    """k evenly spaced iteration counts ending at n (500/1000/1500/2000 for n = 2000)."""
    return sorted({max(1, round(n * (i + 1) / k)) for i in range(k)})


class StopFlag:
    """First SIGINT/SIGTERM asks the loop to stop after the current iteration; a second aborts.

    Stopping between iterations keeps the brain consistent: a KeyboardInterrupt in the middle of
    agent.step could leave the hyperSOM updated and the planner not, and checkpoint that.
    """

    def __init__(self) -> None:
        self.signal: int | None = None
        self._old: dict[int, Any] = {}

    def __enter__(self) -> StopFlag:
        if threading.current_thread() is not threading.main_thread():
            return self  # signals reach only the main thread (e.g. a Ray task's worker thread)
        for sig in (signal.SIGINT, signal.SIGTERM):
            self._old[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc: object) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        if self.signal is not None:
            raise KeyboardInterrupt
        self.signal = signum
        log.info("%s: stopping after this iteration (again to abort)", signal.Signals(signum).name)

    def __bool__(self) -> bool:
        return self.signal is not None


async def run_loop(robot: Any, agent: Agent, iterations: int, rec: RunRecorder, stop: StopFlag,
                   t_move: float, t_rest: float, on_iteration: Callable[[dict[str, Any]], None],
                   checkpoint: Callable[[dict[str, Any]], None], checkpoint_every: int) -> int:
    """Section 3.2.6 for ``iterations`` iterations (or until stopped); returns how many were done."""
    await robot.connect()
    done = 0
    x_target: np.ndarray | None = None
    attempt_mode = "learn"
    try:
        while done < iterations and not stop:
            if x_target is not None:
                await act(robot, x_target, t_move, t_rest)  # steps 8-11
            obs, g = await observe(robot, agent.space)  # step 1
            res = agent.step(obs.x, g)  # steps 2-7
            x_target = res.x_target
            row = rec.record(res, attempt_mode, obs, g, robot.health())
            attempt_mode = res.mode
            done += 1
            on_iteration(row)
            if checkpoint_every and done % checkpoint_every == 0:
                rec.flush()  # metrics first, then the checkpoint they lead up to
                checkpoint(row)
    finally:
        await robot.close()
    return done


# ----------------------------------------------------------------------------- the command
def kept_checkpoint(run_dir: Path, done: int) -> Path:
    """Where ``--keep-checkpoints`` puts the brain after ``done`` iterations of the run."""
    return Path(run_dir) / KEPT_DIR / f"{done}.npz"


def _iteration_list(text: str) -> list[int]:
    """An argparse type: "0,500,1000" -> sorted distinct counts >= 0."""
    try:
        vals = sorted({int(v) for v in text.split(",") if v.strip()})
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected iteration counts like 500,1000, got {text!r}") from exc
    if not vals or vals[0] < 0:
        raise argparse.ArgumentTypeError(f"expected iteration counts >= 0, got {text!r}")
    return vals


def _positive(cast: type, what: str) -> Any:
    """An argparse type: a finite number > 0 of ``cast``, with a message naming ``what``."""
    def parse(text: str) -> Any:
        try:
            v = cast(text)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from exc
        if not (math.isfinite(v) and v > 0):
            raise argparse.ArgumentTypeError(f"must be a positive {what}, got {text}")
        return v

    return parse


_positive_int = _positive(int, "integer")
_seconds = _positive(float, "number of seconds")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train", help="learn headless in the simulator; writes checkpoint, metrics and plots",
                       description="Run the learning loop of thesis section 3.2.6 in the simulator.")
    p.add_argument("--out", type=Path, required=True, metavar="RUN_DIR", help="directory for the run's files")
    p.add_argument("--iterations", type=_positive_int, default=2000, metavar="N")
    p.add_argument("--seed", type=int, default=0, help="seed of the agent and the simulation")
    p.add_argument("--fast", action="store_true", help="do not pace the simulation to the wall clock")
    p.add_argument("--grid", default=None, help='"5x5" (default), "13x3s", "7x7", "5x5x3", "13x6S" (3 axes)')
    p.add_argument("--ra", type=_positive_int, default=None, help="action radius r_a (default 1)")
    p.add_argument("--chooser", choices=["ac", "acw0", "ra", "mass", "conn"], default=None,
                   help="AC (default), AC with w=0, random actions (Experiment 2), or section 6.2.3's mass / conn")
    p.add_argument("--no-generalize", dest="generalize", action="store_false", default=None,
                   help="the non-generalising hyperSOM (NGB)")
    p.add_argument("--transition-model", choices=["success", "full"], default=None)
    p.add_argument("--model", default=None, metavar="FILE", help="MJCF body (default the Bioloid)")
    p.add_argument("--remove-arm", choices=["left", "right"], default=None, help="Experiment 3")
    add_tilt_axes_argument(p)
    p.add_argument("--brain", type=Path, default=None, metavar="CHECKPOINT",
                   help="start from a pre-trained checkpoint (file or run directory)")
    p.add_argument("--t-move", type=_seconds, default=1.0, metavar="S")
    p.add_argument("--t-rest", type=_seconds, default=1.0, metavar="S")
    p.add_argument("--checkpoint-every", type=int, default=200, metavar="N", help="0: only at the end")
    p.add_argument("--keep-checkpoints", type=_iteration_list, default=None, metavar="N,N,...",
                   help=f"also keep the brain after these iterations of this run in RUN_DIR/{KEPT_DIR}/N.npz "
                        "(0: the starting brain); curiosom experiment evaluates them")
    p.add_argument("--no-plots", dest="plots", action="store_false", help="skip the PNG figures")
    p.add_argument("--no-progress", dest="progress", action="store_false", help="no progress bar")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    add_learner_arguments(p)
    add_parameter_arguments(p)
    p.set_defaults(func=cmd_train)


def check_tilt_axes(grid: str, axes: int, where: str = "") -> None:
    """CliError with one line when ``grid`` cannot read a ``axes``-axis tilt (brain.states)."""
    problem = tilt_axes_problem(grid, axes)
    if problem:
        raise CliError(f"{where}{problem}")


def build_agent(args: argparse.Namespace, info: Any) -> tuple[Agent, str | None]:
    """A fresh agent for this body, or the pre-trained one adapted to it; CliError if it cannot fit."""
    if args.grid is not None:
        try:
            args.grid = str(GridSpec.parse(args.grid))
        except ValueError as exc:
            raise CliError(str(exc)) from exc
    if args.brain is None:
        grid = args.grid or "5x5"
        if GridSpec.parse(grid).n3 > 1 and not info.has_g3:
            raise CliError(f"grid {grid} has a g3 layer but {info.name} has no leg servos for g3")
        check_tilt_axes(grid, info.tilt_axes)
        try:
            # the chooser: --chooser, else the learner preset's (if it names one), else AC
            options = {"chooser": "ac", **learner_options(args, model=args.transition_model),
                       **parameter_options(args)}
            cfg = AgentConfig(grid=grid, ra=args.ra or 1, dim_x=info.dim_x, seed=args.seed,
                              generalize=True if args.generalize is None else args.generalize,
                              transition_model=args.transition_model or "success", **options)
        except ValueError as exc:
            raise CliError(str(exc)) from exc
        return Agent(cfg), None
    header, arrays, path = load_checkpoint(args.brain)
    old = header["agent"].get("config", {})
    had = axes_of(header.get("robot") or {})
    if had != info.tilt_axes:
        raise CliError(f"{path} was learned with a {had}-axis tilt sensor, this body has {info.tilt_axes}; "
                       f"continue it with --tilt-axes {had}, or train a new brain for this body")
    for name, want in (("grid", args.grid), ("ra", args.ra), ("transition_model", args.transition_model)):
        if want is not None and old.get(name) != want:
            raise CliError(f"{path} was trained with {name}={old.get(name)!r}, this run asks for {want!r}")
    agent_header, arrays, msg = adapt_to_body(header, arrays, list(info.servo_names))
    cfg_d = dict(agent_header["config"])
    # Experiment 2's variants may be switched on a trained brain; the arrays do not depend on them.
    # So may the thesis's parameters (a lower cap of eq 2.9 renormalises at the next update).
    for name, v in {"chooser": args.chooser, "generalize": args.generalize, **parameter_options(args)}.items():
        if v is not None and cfg_d.get(name) != v:
            log.info("--brain: %s changed from %r to %r", name, cfg_d.get(name), v)
            cfg_d[name] = v
    agent_header = {**agent_header, "config": continue_config(cfg_d, args)}
    if GridSpec.parse(cfg_d["grid"]).n3 > 1 and not info.has_g3:
        raise CliError(f"{path} uses grid {cfg_d['grid']} with g3, but {info.name} has no leg servos for g3")
    check_tilt_axes(cfg_d["grid"], info.tilt_axes, f"{path}: ")
    try:
        agent = Agent.from_state(agent_header, arrays)
    except (KeyError, ValueError) as exc:
        raise CliError(f"{path}: {exc}") from exc
    # The pre-trained brain planned a move for another (or a reset) body; that move never happens.
    agent.discard_pending()
    if agent.goto_state is not None:
        agent.stop_goto()
    return agent, msg


def cmd_train(args: argparse.Namespace) -> int:
    out: Path = args.out
    if (out / CHECKPOINT_NAME).exists():
        raise CliError(f"{out} already holds a run; choose a new --out (continue with --brain {out})")
    if args.seed < 0:
        raise CliError(f"--seed must be >= 0, got {args.seed}")
    if args.checkpoint_every < 0:
        raise CliError(f"--checkpoint-every must be >= 0 (0: only at the end), got {args.checkpoint_every}")
    try:
        robot = make_robot(args.model, seed=args.seed, fast=args.fast, remove_arm=args.remove_arm,
                           tilt_axes=args.tilt_axes or 2)
    except BadConfigError as exc:
        raise CliError(one_line(exc)) from exc
    agent, adapt_msg = build_agent(args, robot.info)
    if adapt_msg:
        log.warning("%s", adapt_msg)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise CliError(f"cannot create {out}: {exc.strerror}") from exc
    robot_id = robot_identity(robot.info)
    start_it = agent.iteration
    config = {
        "command": ["curiosom", "train", *sys.argv[2:]] if sys.argv[1:2] == ["train"] else None,
        "agent": agent.config.to_dict(), "robot": robot_id,
        # "model" is what was asked for (None: the built-in Bioloid, wherever this checkout is),
        # so evaluate rebuilds the same body from another checkout too; model_path is for reading.
        "sim": {"model": str(Path(args.model).resolve()) if args.model else None,
                "model_path": str(robot.model_path), "remove_arm": args.remove_arm, "seed": args.seed,
                "fast": bool(args.fast), "tilt_axes": robot.info.tilt_axes},
        "t_move": args.t_move, "t_rest": args.t_rest, "iterations": args.iterations,
        "start_iteration": start_it, "brain": str(checkpoint_path(args.brain)) if args.brain else None,
        "brain_adapted": adapt_msg, "body": body_commit(), "started": time.time(),
    }
    atomic_write(out / CONFIG_NAME, json.dumps(config, indent=2).encode())
    rec = RunRecorder(out, agent, start_it, snapshot_points(args.iterations))
    ckpt = out / CHECKPOINT_NAME
    last: dict[str, Any] = {}

    def checkpoint(row: dict[str, Any] | None) -> None:
        if row is not None:
            last.update(state=row["state"], g=row["g"], g3=row["g3"])
        write_checkpoint(ckpt, agent, robot_id, dict(last))

    keep = set(args.keep_checkpoints or ())
    if keep:
        (out / KEPT_DIR).mkdir(exist_ok=True)
        if 0 in keep:
            write_checkpoint(kept_checkpoint(out, 0), agent, robot_id, {})

    from tqdm import tqdm

    bar = tqdm(total=args.iterations, unit="it", desc="train", disable=not args.progress,
               mininterval=0.5, dynamic_ncols=True)

    def on_iteration(row: dict[str, Any]) -> None:
        last.update(state=row["state"], g=row["g"], g3=row["g3"])
        if row["iteration"] - start_it in keep:
            write_checkpoint(kept_checkpoint(out, row["iteration"] - start_it), agent, robot_id, dict(last))
        bar.update(1)
        if row["iteration"] % 10 == 0 or row["iteration"] == start_it + 1:
            bar.set_postfix_str(f"visited {row['visited_states']}/{row['n_states']} "
                                f"sa {row['visited_sa']}/{row['n_sa']} p_fail {row['mean_p_fail']:.3f}",
                                refresh=False)

    rec.open()
    t0 = time.perf_counter()
    done = 0
    interrupted = False
    try:
        with StopFlag() as stop:
            done = asyncio.run(run_loop(robot, agent, args.iterations, rec, stop, args.t_move, args.t_rest,
                                        on_iteration, checkpoint, args.checkpoint_every))
            interrupted = bool(stop)
    except KeyboardInterrupt:
        # A second Ctrl-C: the brain may be mid-step, so keep the last periodic checkpoint.
        bar.close()
        rec.close()
        log.warning("aborted; %s holds the last periodic checkpoint", ckpt if ckpt.exists() else "nothing")
        return 130
    finally:
        bar.close()
    elapsed = time.perf_counter() - t0
    rec.close()
    checkpoint(None)
    if not rec.snapshots or rec.snapshots[-1]["iteration"] != agent.iteration:
        rec.snapshot()  # the end of an interrupted run is worth a map too
    atomic_write(out / SNAPSHOTS_NAME, json.dumps(rec.snapshots).encode())
    files = [CHECKPOINT_NAME, CONFIG_NAME, METRICS_NAME, SNAPSHOTS_NAME]
    if args.plots and rec.rows:
        from lab.train_plots import plot_run

        files += plot_run(out, agent.space.describe(), rec.rows, rec.snapshots, agent.space)
    summary = summarize(rec.rows, agent, done, elapsed, out, files, interrupted)
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"{'interrupted after' if interrupted else 'trained'} {done} iterations in {elapsed:.1f} s "
              f"({summary['iterations_per_s']:.1f} it/s): visited {summary['visited_states']}/"
              f"{summary['n_states']} states, {summary['visited_sa']}/{summary['n_sa']} state-actions, "
              f"mean p_fail {summary['mean_p_fail']:.3f}; wrote {out}")
    return 130 if interrupted else 0


def visited_by(rows: list[dict[str, Any]], iteration: int) -> int | None:
    """Visited states when ``iteration`` was reached (None if the run was shorter)."""
    for r in rows:
        if r["iteration"] == iteration:
            return int(r["visited_states"])
    return None


def summarize(rows: list[dict[str, Any]], agent: Agent, done: int, elapsed: float, out: Path,
              files: list[str], interrupted: bool) -> dict[str, Any]:
    m = agent.metrics()
    return {
        "out": str(out), "iterations": done, "iteration": agent.iteration, "seconds": round(elapsed, 3),
        "iterations_per_s": done / elapsed if elapsed > 0 else 0.0, "interrupted": interrupted,
        "visited_states": m["visited_states"], "n_states": m["n_states"], "visited_sa": m["visited_sa"],
        "n_sa": m["n_sa"], "mean_p_fail": m["mean_p_fail"],
        "visited_by": {str(k): visited_by(rows, k) for k in (100, 500, 1000, 2000)},
        "postures_seen": sorted({r["posture"] for r in rows if r.get("posture")}),
        "files": files,
    }


if __name__ == "__main__":  # python -m lab.train ... behaves like `curiosom train ...`
    from server.cli import main

    sys.exit(main(["train", *sys.argv[1:]]))
