"""``curiosom experiment``: every (setting, seed) cell of an experiment, then a report.

An experiment is a TOML file (the built-ins live in ``lab/experiments/``; docs/experiments.md
describes the format). A setting is a set of ``curiosom train`` options (any option the train
parser knows, so options added later need no change here), or of ``curiosom maze`` /
``curiosom manifold`` for the unit experiments, and may continue the final brain of another
setting of the same seed (Experiment 3's PT).

A setting may also train nothing and *evaluate* another setting's brains (``evaluate = "NAME"``):
its cell takes that setting's kept checkpoints of the same seed and runs the go-to tests again,
with its own trials and go-to settings (``eval_goto``). The two settings' numbers are then paired
by seed (the same brain, the same trial seeds), and the report compares them with a paired test.

A cell is one (setting, seed). It runs in its own process (a forked child on this machine, a
Ray task on a cluster) in a private temporary directory: ``curiosom train`` with the setting's
options and ``--keep-checkpoints`` at the evaluation points, then the go-to tests of
``lab.evaluate`` on each kept checkpoint, so training is never rerun for evaluation. The cell
returns its files as bytes, and only the driver writes DIR, so no shared file system is needed
and the numbers cannot depend on where or in which order cells ran.

DIR/experiment.json holds the normalised spec; DIR/cells/SETTING/seed-N/ a cell's files, with
cell.json written last: a cell with cell.json of status "ok" is finished and never rerun by
``--resume``. A failed cell is reported (and tried again by ``--resume``); cells continuing it
are skipped.
"""
from __future__ import annotations

import argparse
import contextlib
import io
import json
import logging
import math
import multiprocessing as mp
import os
import pickle
import platform
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import tomllib
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from server.cli import CliError

log = logging.getLogger(__name__)

BUILTIN_DIR = Path(__file__).resolve().parent / "experiments"
REPO = Path(__file__).resolve().parent.parent
SPEC_NAME = "experiment.json"
CELL_NAME = "cell.json"
CELLS_DIR = "cells"
COMMANDS = ("train", "maze", "manifold")
# Keys of a setting that are not options of its command.
RESERVED = {"name", "command", "iterations", "eval_at", "trials", "trials_intermediate", "continue",
            "regain", "note", "compare", "eval_max_steps", "evaluate", "eval_goto"}
# Keys an evaluate-only setting may hold (it trains nothing, so no train options).
EVALUATE_KEYS = {"name", "evaluate", "eval_at", "trials", "trials_intermediate", "eval_max_steps", "eval_goto",
                 "note"}
# Options the runner sets itself for every cell.
RUNNER_OWNED = {"out", "seed", "iterations", "brain", "json", "no-progress", "keep-checkpoints", "fast"}
DEFAULT_OPTIONS = {"train": {"no-plots": True}, "maze": {}, "manifold": {}}
DEFAULT_EVAL_AT = [500, 1000, 1500, 2000]
DEFAULT_TRIALS = 5
DEFAULT_TRIALS_INTERMEDIATE = 2


# ----------------------------------------------------------------------------- the spec
@dataclass
class Setting:
    name: str
    command: str = "train"
    options: dict[str, Any] = field(default_factory=dict)
    iterations: int = 2000
    eval_at: list[int] = field(default_factory=list)
    trials: int = DEFAULT_TRIALS
    trials_intermediate: int = DEFAULT_TRIALS_INTERMEDIATE
    continue_from: str | None = None
    regain: list[str] = field(default_factory=list)
    note: str = ""
    compare: list[str] = field(default_factory=list)
    eval_max_steps: int | None = None  # step limit of one go-to in the evaluation (None: the brain's)
    evaluate_from: str | None = None  # train nothing: evaluate this setting's brains
    eval_goto: list[str] = field(default_factory=list)  # go-to settings of the evaluation (GOTO_FLAGS)

    def argv(self) -> list[str]:
        """The command-line options of the setting (without the runner's own)."""
        out: list[str] = []
        for key, value in {**DEFAULT_OPTIONS[self.command], **self.options}.items():
            if value is True:
                out.append(f"--{key}")
            elif value is False or value is None:
                continue
            elif isinstance(value, list):
                out += [f"--{key}", ",".join(str(v) for v in value)]
            else:
                out += [f"--{key}", str(value)]
        return out

    def trials_at(self, point: int) -> int:
        return self.trials if point == self.eval_at[-1] else min(self.trials, self.trials_intermediate)

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "command": self.command, "options": self.options,
                "iterations": self.iterations, "eval_at": self.eval_at, "trials": self.trials,
                "trials_intermediate": self.trials_intermediate, "continue": self.continue_from,
                "regain": self.regain, "note": self.note, "compare": self.compare,
                "eval_max_steps": self.eval_max_steps,
                **({"evaluate": self.evaluate_from} if self.evaluate_from else {}),
                **({"eval_goto": self.eval_goto} if self.eval_goto else {})}


@dataclass
class Experiment:
    name: str
    title: str
    section: str
    description: str
    seeds: list[int]
    settings: list[Setting]
    source: str
    decisions: list[dict[str, Any]] = field(default_factory=list)

    def setting(self, name: str) -> Setting:
        return next(s for s in self.settings if s.name == name)

    def identity(self) -> dict[str, Any]:
        """What must match for --resume (seeds may grow)."""
        return {"name": self.name, "settings": [s.to_dict() for s in self.settings]}

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "title": self.title, "section": self.section,
                "description": self.description, "seeds": self.seeds, "source": self.source,
                "settings": [s.to_dict() for s in self.settings],
                **({"decisions": self.decisions} if self.decisions else {})}


def parse_seeds(text: str) -> list[int]:
    """ "0-9", "3", "0,2,5-7" -> sorted distinct seeds; CliError for "5-2", "-1", "x"."""
    seeds: set[int] = set()
    for part in str(text).split(","):
        part = part.strip()
        m = re.fullmatch(r"(\d+)(?:-(\d+))?", part)
        if not m:
            raise CliError(f"bad seed range {text!r}: expected N, A-B or a comma list of them (seeds >= 0)")
        a = int(m.group(1))
        b = int(m.group(2)) if m.group(2) is not None else a
        if b < a:
            raise CliError(f"bad seed range {part!r}: the end is below the start")
        seeds.update(range(a, b + 1))
    return sorted(seeds)


def builtin_names() -> list[str]:
    return sorted(p.stem for p in BUILTIN_DIR.glob("*.toml") if p.stem != "thesis_rows")


def _positive_int(v: Any, what: str, zero: bool = False) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or v < (0 if zero else 1):
        raise CliError(f"{what} must be an integer >= {0 if zero else 1}, got {v!r}")
    return v


def load_spec(ref: str) -> Experiment:
    """A built-in name or a TOML file -> Experiment; CliError (one line) for anything wrong."""
    path = Path(ref)
    if ref in builtin_names():
        path = BUILTIN_DIR / f"{ref}.toml"
    elif not (ref.endswith(".toml") or path.is_file()):
        raise CliError(f"unknown experiment {ref!r}: built-ins are {', '.join(builtin_names())}, or give a FILE.toml")
    if not path.is_file():
        raise CliError(f"experiment file not found: {path}")
    try:
        data = tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise CliError(f"{path}: malformed TOML: {exc}") from exc
    return spec_from_dict(data, str(path), default_name=path.stem)


def spec_from_dict(data: dict[str, Any], source: str, default_name: str = "experiment") -> Experiment:
    where = Path(source).name
    known_top = {"title", "section", "description", "seeds", "setting", "decision", *RESERVED}
    unknown = sorted(set(data) - known_top)
    if unknown:
        raise CliError(f"{where}: unknown key(s) {', '.join(unknown)} (settings go in [[setting]] tables)")
    per_setting = sorted({"continue", "evaluate"} & set(data))
    if per_setting:
        raise CliError(f"{where}: {', '.join(per_setting)} belongs in a [[setting]] table (it names another setting)")
    raw = data.get("setting")
    if not isinstance(raw, list) or not raw:
        raise CliError(f"{where}: no [[setting]] tables")
    seeds = parse_seeds(data.get("seeds", "0-9"))
    defaults = {k: data[k] for k in RESERVED - {"name", "note", "continue", "evaluate"} if k in data}
    settings: list[Setting] = []
    for i, s in enumerate(raw):
        if not isinstance(s, dict) or not isinstance(s.get("name"), str) or not s["name"]:
            raise CliError(f"{where}: setting #{i + 1} needs a name")
        merged = {**defaults, **s}
        name = s["name"]
        if not re.fullmatch(r"[A-Za-z0-9_.+=-]+", name):
            raise CliError(f"{where}: setting name {name!r} may only hold letters, digits and _.+=-")
        if any(x.name == name for x in settings):
            raise CliError(f"{where}: two settings are named {name!r}")
        goto = _eval_goto(merged.get("eval_goto", []), f"{where}: setting {name}")
        if s.get("evaluate") is not None:
            settings.append(_evaluate_setting(s, merged, settings, goto, where))
            continue
        command = merged.get("command", "train")
        if command not in COMMANDS:
            raise CliError(f"{where}: setting {name}: command must be one of {', '.join(COMMANDS)}, got {command!r}")
        iterations = _positive_int(merged.get("iterations", 2000), f"{where}: setting {name}: iterations")
        eval_at = merged.get("eval_at", [p for p in DEFAULT_EVAL_AT if p <= iterations] or [iterations])
        if command != "train":
            eval_at = []
        elif (not isinstance(eval_at, list) or not eval_at
              or any(isinstance(p, bool) or not isinstance(p, int) or not 0 <= p <= iterations for p in eval_at)):
            raise CliError(f"{where}: setting {name}: eval_at must be a list of iterations in 0..{iterations}")
        if command == "train" and iterations not in eval_at:
            eval_at = [*eval_at, iterations]  # the end of the run is always evaluated
        options = {k.replace("_", "-"): v for k, v in merged.items()
                   if k not in RESERVED and k not in ("title", "section", "description", "seeds", "setting")}
        owned = sorted(set(options) & RUNNER_OWNED)
        if owned:
            raise CliError(f"{where}: setting {name}: option(s) {', '.join(owned)} are set by the runner")
        cont = merged.get("continue")
        if cont is not None and not any(x.name == cont for x in settings):
            raise CliError(f"{where}: setting {name} continues {cont!r}, which is not a setting defined before it")
        regain = merged.get("regain", [])
        compare = merged.get("compare", [])
        settings.append(Setting(
            name=name, command=command, options=options, iterations=iterations, eval_at=sorted(set(eval_at)),
            continue_from=cont, regain=list(regain), note=str(merged.get("note", "")), compare=list(compare),
            eval_goto=goto, **_evaluation_fields(merged, f"{where}: setting {name}")))
    exp = Experiment(name=str(data.get("name", default_name)), title=str(data.get("title", "")),
                     section=str(data.get("section", "")), description=str(data.get("description", "")),
                     seeds=seeds, settings=settings, source=source,
                     decisions=_decisions(data.get("decision", []), settings, seeds, where))
    for s in exp.settings:
        check_options(s, where)
    return exp


DECISION_MEASURES = ("goto", "states-100", "states-1000")
DECISION_KEYS = {"a", "b", "measure", "seeds", "p", "then"}


def _decisions(raw: Any, settings: list[Setting], seeds: list[int], where: str) -> list[dict[str, Any]]:
    """The [[decision]] tables: rules written before the cells run, judged by the report.

    Each says: setting ``a`` above setting ``b`` on ``measure`` at two-sided p < ``p`` over
    ``seeds`` (default the TOML's own seeds, not --seeds), and ``then`` what follows when it holds.
    """
    if not isinstance(raw, list):
        raise CliError(f"{where}: decision must be [[decision]] tables")
    names = {s.name: s for s in settings}
    out = []
    for i, d in enumerate(raw, start=1):
        what = f"{where}: decision #{i}"
        if not isinstance(d, dict):
            raise CliError(f"{what} must be a table")
        unknown = sorted(set(d) - DECISION_KEYS)
        if unknown:
            raise CliError(f"{what}: unknown key(s) {', '.join(unknown)} (known: {', '.join(sorted(DECISION_KEYS))})")
        for k in ("a", "b"):
            if d.get(k) not in names:
                raise CliError(f"{what}: {k} = {d.get(k)!r} is not a setting of this experiment")
            if names[d[k]].command != "train":
                raise CliError(f"{what}: {k} = {d[k]!r} is a {names[d[k]].command} setting; rules judge go-to settings")
        if d["a"] == d["b"]:
            raise CliError(f"{what}: a and b are both {d['a']!r}")
        measure = d.get("measure", "goto")
        if measure not in DECISION_MEASURES:
            raise CliError(f"{what}: measure must be one of {', '.join(DECISION_MEASURES)}, got {measure!r}")
        if measure != "goto" and any(names[d[k]].evaluate_from or names[d[k]].continue_from for k in ("a", "b")):
            raise CliError(f"{what}: measure {measure} needs two settings that train from scratch")
        p = d.get("p", 0.05)
        if isinstance(p, bool) or not isinstance(p, (int, float)) or not 0 < p < 1:
            raise CliError(f"{what}: p must be a number in (0, 1), got {p!r}")
        then = d.get("then")
        if not isinstance(then, str) or not then.strip():
            raise CliError(f"{what}: then must say what follows when the rule holds")
        try:
            judged = parse_seeds(d["seeds"]) if "seeds" in d else list(seeds)
        except CliError as exc:
            raise CliError(f"{what}: seeds: {exc}") from exc
        out.append({"a": d["a"], "b": d["b"], "measure": measure, "seeds": judged, "p": float(p),
                    "then": then.strip()})
    return out


def _evaluation_fields(merged: dict[str, Any], what: str) -> dict[str, Any]:
    """trials, trials_intermediate and eval_max_steps of a setting, checked."""
    steps = merged.get("eval_max_steps")
    return {"trials": _positive_int(merged.get("trials", DEFAULT_TRIALS), f"{what}: trials"),
            "trials_intermediate": _positive_int(merged.get("trials_intermediate", DEFAULT_TRIALS_INTERMEDIATE),
                                                 f"{what}: trials_intermediate"),
            "eval_max_steps": None if steps is None else _positive_int(steps, f"{what}: eval_max_steps")}


def _eval_goto(value: Any, what: str) -> list[str]:
    from lab.evaluate import GOTO_FLAGS, GOTO_WEIGHT, goto_item

    if not isinstance(value, list) or any(goto_item(v) is None for v in value):
        names = ", ".join([*(repr(k) for k in GOTO_FLAGS), repr(GOTO_WEIGHT + "K") + " (K > 0)"])
        raise CliError(f"{what}: eval_goto must be a list of {names}, got {value!r}")
    return sorted(set(value))


def _evaluate_setting(s: dict[str, Any], merged: dict[str, Any], before: list[Setting], goto: list[str],
                      where: str) -> Setting:
    """A setting that trains nothing and evaluates the brains of a train setting defined before it."""
    name, src_name = s["name"], s["evaluate"]
    src = next((x for x in before if x.name == src_name), None)
    if src is None:
        raise CliError(f"{where}: setting {name} evaluates {src_name!r}, which is not a setting defined before it")
    if src.command != "train" or src.evaluate_from:
        raise CliError(f"{where}: setting {name} evaluates {src_name!r}, which trains no brains")
    extra = sorted(set(s) - EVALUATE_KEYS)
    if extra:
        raise CliError(f"{where}: setting {name} evaluates {src_name}'s brains and so takes no "
                       f"{', '.join(extra)} (only {', '.join(sorted(EVALUATE_KEYS - {'name', 'evaluate'}))})")
    eval_at = s.get("eval_at", src.eval_at)
    if (not isinstance(eval_at, list) or not eval_at
            or any(isinstance(p, bool) or p not in src.eval_at for p in eval_at)):
        raise CliError(f"{where}: setting {name}: eval_at must be a list of {src_name}'s evaluation points "
                       f"{src.eval_at}, got {eval_at!r}")
    return Setting(
        name=name, options={}, iterations=src.iterations, eval_at=sorted(set(eval_at)),
        continue_from=src.continue_from, note=str(merged.get("note", "")),
        evaluate_from=src_name, eval_goto=goto, **_evaluation_fields(merged, f"{where}: setting {name}"))


def check_options(s: Setting, where: str) -> argparse.Namespace:
    """Parse the setting's options with the command's own parser: one line for anything unknown."""
    from server.cli import build_parser

    argv = [s.command, *s.argv(), "--seed", "0", "--iterations", str(s.iterations)]
    if s.command == "train":
        argv += ["--out", os.devnull]
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err):
            return build_parser().parse_args(argv)
    except SystemExit as exc:
        lines = [ln for ln in err.getvalue().splitlines() if ln.strip()]
        msg = lines[-1].split("error: ", 1)[-1] if lines else "bad options"
        raise CliError(f"{where}: setting {s.name}: {msg}") from exc


def check_bodies(exp: Experiment) -> None:
    """Build each fresh train setting's body and brain once, so a bad grid or model stops everything."""
    from hardware.errors import BadConfigError
    from lab.train import build_agent, make_robot, one_line

    for s in exp.settings:
        if s.command != "train" or s.continue_from or s.evaluate_from:
            continue
        args = check_options(s, Path(exp.source).name)
        try:
            robot = make_robot(args.model, seed=0, fast=True, remove_arm=args.remove_arm,
                               tilt_axes=args.tilt_axes or 2)
        except BadConfigError as exc:
            raise CliError(f"setting {s.name}: {one_line(exc)}") from exc
        try:
            build_agent(args, robot.info)
        except CliError as exc:
            raise CliError(f"setting {s.name}: {exc}") from exc


def scaled(exp: Experiment, iterations: int | None, trials: int | None) -> Experiment:
    """--iterations N scales every setting's run and evaluation points to N; --trials K sets K."""
    for s in exp.settings:
        if iterations is not None and s.command == "train":
            f = iterations / s.iterations
            s.eval_at = sorted({min(iterations, round(p * f)) for p in s.eval_at})
            s.iterations = iterations
        elif iterations is not None:
            s.iterations = iterations
        if trials is not None:
            s.trials = trials
            s.trials_intermediate = min(s.trials_intermediate, trials)
    return exp


# ----------------------------------------------------------------------------- a cell
def cell_dir(out: Path, setting: str, seed: int) -> Path:
    return Path(out) / CELLS_DIR / setting / f"seed-{seed}"


def cell_task(exp: Experiment, s: Setting, seed: int) -> dict[str, Any]:
    """What a cell runs. ``work`` identifies its numbers: the same work gives the same files."""
    from lab.evaluate import goto_overrides

    trials = {str(p): s.trials_at(p) for p in s.eval_at}
    if s.evaluate_from:
        src = cell_task(exp, exp.setting(s.evaluate_from), seed)
        work: dict[str, Any] = {"evaluate": src["work"], "eval_at": s.eval_at, "trials": trials,
                                "max_steps": s.eval_max_steps, "goto": s.eval_goto}
        return {"experiment": exp.name, "setting": s.name, "seed": seed, "continue": None,
                "evaluate": s.evaluate_from, "work": work, "command": "train", "argv": [], "iterations": s.iterations,
                "eval_at": s.eval_at, "trials": trials, "max_steps": s.eval_max_steps,
                "goto": goto_overrides(s.eval_goto)}
    work = {"command": s.command, "argv": s.argv(), "seed": seed, "iterations": s.iterations, "eval_at": s.eval_at,
            "trials": trials, "max_steps": s.eval_max_steps,
            "parent": cell_task(exp, exp.setting(s.continue_from), seed)["work"] if s.continue_from else None}
    if s.eval_goto:  # only then: the work of every cell written before eval_goto existed is unchanged
        work["goto"] = s.eval_goto
    return {"experiment": exp.name, "setting": s.name, "seed": seed, "continue": s.continue_from, "work": work,
            "goto": goto_overrides(s.eval_goto),
            **{k: work[k] for k in ("command", "argv", "iterations", "eval_at", "trials", "max_steps")}}


class _StepTimer:
    """Counts the wall time spent inside mujoco.mj_step in this process."""

    def __init__(self) -> None:
        import mujoco

        self.mujoco = mujoco
        self.orig = mujoco.mj_step
        self.seconds = 0.0
        self.steps = 0

    def __enter__(self) -> _StepTimer:
        orig, clock = self.orig, time.perf_counter

        def timed(m: Any, d: Any, nstep: int = 1) -> None:
            t = clock()
            orig(m, d, nstep=nstep)
            self.seconds += clock() - t
            self.steps += nstep

        self.mujoco.mj_step = timed
        return self

    def __exit__(self, *exc: object) -> None:
        self.mujoco.mj_step = self.orig


def _run_command(argv: list[str]) -> tuple[int, str]:
    from server.cli import build_parser

    args = build_parser().parse_args(argv)
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        rc = int(args.func(args) or 0)
    return rc, out.getvalue()


def run_cell(task: dict[str, Any], parent_brain: Any = None) -> dict[str, Any]:
    """Run one cell in a private temporary directory; return its result and files (as bytes).

    ``parent_brain``: the brain.npz bytes a continuing cell starts from, or for an evaluate-only
    cell the evaluated cell's inputs (``evaluate_inputs``).

    Never raises: a failure is a result with status "failed" and the error on one line.
    """
    logging.getLogger("hardware.sim.robot").setLevel(logging.WARNING)
    logging.getLogger("lab.train").setLevel(logging.ERROR)
    t0 = time.perf_counter()
    result: dict[str, Any] = {"setting": task["setting"], "seed": task["seed"], "status": "failed",
                              "error": None, "task": task, "host": platform.node(), "pid": os.getpid()}
    files: dict[str, bytes] = {}
    with tempfile.TemporaryDirectory(prefix="curiosom-cell-") as tmp_s:
        tmp = Path(tmp_s)
        run = tmp / "run"
        try:
            with _StepTimer() as timer:
                if task.get("evaluate"):
                    _evaluate_cell(task, parent_brain, run, result, timer)
                elif task["command"] == "train":
                    _train_cell(task, parent_brain, tmp, run, result, timer)
                else:
                    rc, out = _run_command([task["command"], *task["argv"], "--seed", str(task["seed"]),
                                            "--iterations", str(task["iterations"]), "--json"])
                    result["unit"] = json.loads(out.strip().splitlines()[-1])
                    result["times"] = {"train_s": time.perf_counter() - t0, "eval_s": 0.0}
            result["times"]["mj_step_s"] = timer.seconds
            result["times"]["mj_steps"] = timer.steps
            result["status"] = "ok"
        except BaseException as exc:  # noqa: BLE001 - a bad cell is reported, never fatal
            if isinstance(exc, KeyboardInterrupt):
                result["error"] = "interrupted"
            else:
                result["error"] = f"{type(exc).__name__}: {' '.join(str(exc).split())}"[:500]
                result["traceback"] = traceback.format_exc()[-4000:]
        if run.is_dir():
            for p in sorted(run.rglob("*")):
                if p.is_file() and not p.name.endswith(".prev"):
                    files[str(p.relative_to(run))] = p.read_bytes()
    result.setdefault("times", {})["cell_s"] = time.perf_counter() - t0
    return {"result": result, "files": files}


def _train_cell(task: dict[str, Any], parent_brain: bytes | None, tmp: Path, run: Path,
                result: dict[str, Any], timer: _StepTimer) -> None:
    from lab.train import CONFIG_NAME, METRICS_NAME

    argv = ["train", *task["argv"], "--out", str(run), "--seed", str(task["seed"]),
            "--iterations", str(task["iterations"]), "--fast", "--no-progress", "--json",
            "--keep-checkpoints", ",".join(str(p) for p in task["eval_at"])]
    if not task["continue"] and "--learner" not in task["argv"]:
        # A setting names its learner or is the thesis's (with the options it gives), whatever
        # `curiosom train` defaults to: the cells of a TOML mean the same work in every version.
        argv += ["--learner", "thesis"]
    if task["continue"]:
        if parent_brain is None:
            raise RuntimeError(f"setting {task['setting']} continues {task['continue']}, whose brain is missing")
        parent = tmp / "parent.npz"
        parent.write_bytes(parent_brain)
        argv += ["--brain", str(parent)]
    t0 = time.perf_counter()
    m0 = timer.seconds
    rc, out = _run_command(argv)
    train_s = time.perf_counter() - t0
    train_mj = timer.seconds - m0
    if rc != 0:
        raise RuntimeError(f"curiosom train exited with {rc}")
    result["summary"] = {k: v for k, v in json.loads(out.strip().splitlines()[-1]).items() if k not in ("out", "files")}
    config = json.loads((run / CONFIG_NAME).read_text())
    rows = [json.loads(line) for line in (run / METRICS_NAME).read_text().splitlines()]
    result["curve"] = {k: [r[k] for r in rows] for k in ("iteration", "visited_states", "visited_sa", "mean_p_fail")}
    result["n_states"] = rows[-1]["n_states"] if rows else None
    result["n_sa"] = rows[-1]["n_sa"] if rows else None
    result["start_iteration"] = config.get("start_iteration", 0)
    result["divergences"] = int(rows[-1]["divergences"]) if rows else 0
    start = result["start_iteration"]
    by_done = {r["iteration"] - start: r for r in rows}
    result["p_fail_hist"] = {str(p): by_done[p]["p_fail_hist"] for p in task["eval_at"] if p in by_done}
    t1 = time.perf_counter()
    result["evals"] = _evaluate_points(task, run, config, timer)
    result["times"] = {"train_s": train_s, "train_mj_step_s": train_mj, "eval_s": time.perf_counter() - t1}


def _evaluate_points(task: dict[str, Any], run: Path, config: dict[str, Any], timer: _StepTimer) -> dict[str, Any]:
    """The go-to tests of every kept checkpoint of ``run``; writes run/eval-P.json."""
    from lab.evaluate import evaluate_run
    from lab.train import kept_checkpoint

    evals: dict[str, Any] = {}
    for p in task["eval_at"]:
        te, me = time.perf_counter(), timer.seconds
        r = evaluate_run(kept_checkpoint(run, p), trials=int(task["trials"][str(p)]), seed=task["seed"],
                         max_steps=task.get("max_steps"), config=config, goto=task.get("goto") or None)
        (run / f"eval-{p}.json").write_text(json.dumps(r["records"], separators=(",", ":")))
        moves = sum(int(x.get("moves", 0)) + sum(int(leg.get("moves", 0)) for leg in x.get("legs", []))
                    for x in r["records"])
        evals[str(p)] = {**{k: v for k, v in r.items() if k not in ("records", "run")}, "moves": moves,
                         "seconds": time.perf_counter() - te, "mj_step_s": timer.seconds - me}
    return evals


# What an evaluate-only cell copies from the cell it evaluates: the learning, which it shares.
SHARED_RESULT = ("summary", "curve", "n_states", "n_sa", "start_iteration", "divergences", "p_fail_hist")


def evaluate_inputs(src: Path, eval_at: list[int]) -> dict[str, Any]:
    """What an evaluate-only cell needs of the cell it evaluates (read on the driver)."""
    from lab.train import CONFIG_NAME, kept_checkpoint

    res = json.loads((src / CELL_NAME).read_text())
    files = {str(kept_checkpoint(Path(), p)): kept_checkpoint(src, p).read_bytes() for p in eval_at}
    files[CONFIG_NAME] = (src / CONFIG_NAME).read_bytes()
    return {"files": files, "result": {k: res[k] for k in SHARED_RESULT if k in res},
            "from": {"setting": res["setting"], "seed": res["seed"]}}


def _evaluate_cell(task: dict[str, Any], inputs: dict[str, Any] | None, run: Path, result: dict[str, Any],
                   timer: _StepTimer) -> None:
    from lab.train import CONFIG_NAME

    if inputs is None:
        raise RuntimeError(f"setting {task['setting']} evaluates {task['evaluate']}, whose brains are missing")
    src = run.parent / "evaluated"
    for rel, data in inputs["files"].items():
        (src / rel).parent.mkdir(parents=True, exist_ok=True)
        (src / rel).write_bytes(data)
    run.mkdir(parents=True)
    result.update(inputs["result"])
    result["evaluated"] = inputs["from"]
    t1 = time.perf_counter()
    config = json.loads((src / CONFIG_NAME).read_text())
    evals = _evaluate_points(task, src, config, timer)
    for p in task["eval_at"]:  # only the evaluations are this cell's own files
        (src / f"eval-{p}.json").replace(run / f"eval-{p}.json")
    result["evals"] = evals
    result["times"] = {"train_s": 0.0, "train_mj_step_s": 0.0, "eval_s": time.perf_counter() - t1}


# ----------------------------------------------------------------------------- the runner
@dataclass
class Cell:
    setting: Setting
    seed: int

    @property
    def key(self) -> tuple[str, int]:
        return (self.setting.name, self.seed)


def cell_status(out: Path, setting: str, seed: int) -> str | None:
    p = cell_dir(out, setting, seed) / CELL_NAME
    if not p.is_file():
        return None
    try:
        return json.loads(p.read_text()).get("status")
    except ValueError:
        return None


def store_cell(out: Path, payload: dict[str, Any]) -> dict[str, Any]:
    """Write a cell's files into DIR on the driver; cell.json last (it marks the cell done)."""
    res = payload["result"]
    d = cell_dir(out, res["setting"], res["seed"])
    if d.exists():
        shutil.rmtree(d)
    d.mkdir(parents=True)
    for rel, data in payload["files"].items():
        p = d / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_bytes(data)
    tmp = d / (CELL_NAME + ".tmp")
    tmp.write_text(json.dumps(res, separators=(",", ":")))
    tmp.replace(d / CELL_NAME)
    return res


def _die_with_parent() -> None:
    """Linux: have the kernel kill this cell's process when the driver dies (even by SIGKILL)."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def _fork_child(task: dict[str, Any], parent_brain: bytes | None, path: str) -> None:
    _die_with_parent()
    # The cell's own temporary directory goes inside the backend's, so that a cell that dies
    # without cleaning up (killed, os._exit, out of memory) leaves nothing once the driver closes.
    tempfile.tempdir = os.path.dirname(path)
    payload = run_cell(task, parent_brain)
    with open(path + ".tmp", "wb") as f:
        pickle.dump(payload, f, protocol=pickle.HIGHEST_PROTOCOL)
    os.replace(path + ".tmp", path)


def _failed_payload(cell: Cell, error: str, status: str = "failed") -> dict[str, Any]:
    """What is stored for a cell that never ran to its end (it is reported, not rerun): its
    worker never returned, its input was missing, or ("skipped") the cell it needs failed."""
    return {"result": {"setting": cell.setting.name, "seed": cell.seed, "status": status,
                       "error": error, "times": {}}, "files": {}}


class LocalBackend:
    """Each cell a forked child process; at most ``jobs`` at once."""

    def __init__(self, jobs: int) -> None:
        self.jobs = jobs
        self.ctx = mp.get_context("fork")
        self.tmp = Path(tempfile.mkdtemp(prefix="curiosom-exp-"))
        self.running: dict[Any, tuple[Any, str, Cell]] = {}
        self.n = 0

    def capacity(self) -> int:
        return self.jobs - len(self.running)

    def cells(self) -> list[Cell]:
        return [v[2] for v in self.running.values()]

    def submit(self, cell: Cell, task: dict[str, Any], parent_brain: bytes | None) -> None:
        self.n += 1
        path = str(self.tmp / f"cell-{self.n}.pkl")
        proc = self.ctx.Process(target=_fork_child, args=(task, parent_brain, path), daemon=True)
        proc.start()
        self.running[proc.sentinel] = (proc, path, cell)

    def wait(self, timeout: float) -> list[tuple[Cell, dict[str, Any]]]:
        from multiprocessing.connection import wait

        ready = wait(list(self.running), timeout=timeout)
        done = []
        for sentinel in ready:
            proc, path, cell = self.running.pop(sentinel)
            proc.join()
            try:
                with open(path, "rb") as f:
                    payload = pickle.load(f)
                os.unlink(path)
            except OSError:
                payload = _failed_payload(cell, f"the cell's process died (exit code {proc.exitcode})")
            done.append((cell, payload))
        return done

    def close(self) -> None:
        for proc, _, _ in self.running.values():
            proc.terminate()
            proc.join()
        self.running.clear()
        shutil.rmtree(self.tmp, ignore_errors=True)


class RayBackend:
    """Each cell a Ray task (one CPU); files come back as bytes, so the workers need no shared FS."""

    def __init__(self, jobs: int, address: str | None) -> None:
        try:
            import ray
        except ImportError as exc:
            raise CliError("--backend ray needs Ray: pip install 'curiosom[ray]'") from exc
        self.ray = ray
        self.started = not ray.is_initialized()
        if self.started:
            kw: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False}
            if address:
                kw["address"] = address
            else:
                kw["num_cpus"] = jobs
            for attempt in range(3):
                try:
                    ray.init(**kw)
                    break
                except Exception as exc:  # noqa: BLE001 - Ray's start-up timeout (30 s) on a loaded machine
                    ray.shutdown()
                    if attempt == 2 or "timed out" not in str(exc):
                        raise CliError(f"Ray did not start: {' '.join(str(exc).split())[:300]}") from exc
                    log.warning("Ray start-up timed out; trying again")
        self.remote = ray.remote(num_cpus=1, max_retries=0)(run_cell)
        self.running: dict[Any, Cell] = {}
        # Submitting far more tasks than the cluster has CPUs only queues them in Ray.
        self.jobs = max(1, int(ray.cluster_resources().get("CPU", jobs))) * 2

    def capacity(self) -> int:
        return self.jobs - len(self.running)

    def cells(self) -> list[Cell]:
        return list(self.running.values())

    def submit(self, cell: Cell, task: dict[str, Any], parent_brain: bytes | None) -> None:
        self.running[self.remote.remote(task, parent_brain)] = cell

    def wait(self, timeout: float) -> list[tuple[Cell, dict[str, Any]]]:
        if not self.running:
            return []
        ready, _ = self.ray.wait(list(self.running), num_returns=1, timeout=timeout)
        done = []
        for ref in ready:
            cell = self.running.pop(ref)
            try:
                payload = self.ray.get(ref)
            except Exception as exc:  # noqa: BLE001 - a lost worker fails the cell only
                payload = _failed_payload(cell, f"Ray task failed: {' '.join(str(exc).split())[:300]}")
            done.append((cell, payload))
        return done

    def close(self) -> None:
        for ref in self.running:
            self.ray.cancel(ref, force=True)
        self.running.clear()
        if self.started:
            self.ray.shutdown()


def git_commit(*paths: str) -> str | None:
    try:
        out = subprocess.run(["git", "log", "-1", "--format=%h", "--", *paths], cwd=REPO, capture_output=True,
                             text=True, timeout=5)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None


def machine() -> str:
    cpu = ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{platform.node()}: {os.cpu_count()} CPUs {cpu}, {platform.system()} {platform.release()}, Python {platform.python_version()}"


def prepare_out(out: Path, exp: Experiment, resume: bool) -> dict[str, Any]:
    """Check --out against the experiment; return the stored spec (created if new)."""
    spec_path = out / SPEC_NAME
    if spec_path.is_file():
        try:
            stored = json.loads(spec_path.read_text())
        except ValueError as exc:
            raise CliError(f"{spec_path} is not valid JSON; choose another --out") from exc
        ident = exp.identity()
        if {"name": stored.get("name"), "settings": stored.get("settings")} != ident:
            raise CliError(f"{out} holds a different experiment ({stored.get('name')!r} with other settings); "
                           "choose another --out")
        if not resume:
            raise CliError(f"{out} already holds experiment {exp.name!r}; add --resume to continue it")
        if stored.get("decisions", []) != exp.decisions:
            raise CliError(f"{out}: the experiment's [[decision]] rules differ from those stored when its first "
                           "cell ran; a rule is written before the cells run (start another --out to judge a new one)")
        stored["seeds"] = sorted(set(stored.get("seeds", [])) | set(exp.seeds))
        return stored
    if out.exists() and any(out.iterdir()):
        raise CliError(f"{out} is not empty and holds no experiment; choose another --out")
    return {**exp.to_dict(), "runs": []}


def find_reusable(dirs: list[Path]) -> dict[str, Path]:
    """Finished cells of other experiment directories, by their work (see ``cell_task``)."""
    found: dict[str, Path] = {}
    for d in dirs:
        for p in sorted(Path(d).glob(f"{CELLS_DIR}/*/seed-*/{CELL_NAME}")):
            try:
                res = json.loads(p.read_text())
            except ValueError:
                continue
            work = (res.get("task") or {}).get("work")
            if res.get("status") == "ok" and work is not None:
                found.setdefault(json.dumps(work, sort_keys=True), p.parent)
    return found


def reuse_cell(out: Path, cell: Cell, task: dict[str, Any], src: Path) -> dict[str, Any]:
    """Copy a finished cell with the same work from another experiment (same options, same numbers)."""
    files = {str(p.relative_to(src)): p.read_bytes() for p in sorted(src.rglob("*"))
             if p.is_file() and p.name != CELL_NAME}
    res = json.loads((src / CELL_NAME).read_text())
    res.update(setting=cell.setting.name, seed=cell.seed, task=task, reused_from=str(src))
    return store_cell(out, {"result": res, "files": files})


def settings_needed(exp: Experiment, names: str) -> set[str]:
    """``--settings A,B``: those settings and, transitively, the ones they evaluate or continue;
    CliError naming any that the experiment does not have."""
    asked = [n.strip() for n in names.split(",") if n.strip()]
    known = {s.name for s in exp.settings}
    unknown = [n for n in asked if n not in known]
    if not asked or unknown:
        raise CliError(f"--settings {names!r}: {'no setting named' if asked else 'names no setting'}"
                       f"{' ' + ', '.join(unknown) if unknown else ''}; {exp.name} has {', '.join(sorted(known))}")
    need: set[str] = set()
    stack = list(asked)
    while stack:
        name = stack.pop()
        if name in need:
            continue
        need.add(name)
        src = exp.setting(name)
        stack += [d for d in (src.evaluate_from, src.continue_from) if d]
    return need


def run_experiment(exp: Experiment, out: Path, jobs: int = 1, backend: str = "local", ray_address: str | None = None,
                   resume: bool = False, progress: bool = True, command: list[str] | None = None,
                   stream: Any = None, reuse: list[Path] | None = None,
                   only: set[str] | None = None) -> dict[str, Any]:
    """Every cell of ``exp`` (or of the settings in ``only``: see ``settings_needed``) into ``out``."""
    from tqdm import tqdm

    stream = stream or sys.stdout
    stored = prepare_out(out, exp, resume)
    # Seed-major: a partly finished experiment has every setting for its first seeds.
    cells = [Cell(s, seed) for seed in exp.seeds for s in exp.settings if only is None or s.name in only]
    todo = [c for c in cells if cell_status(out, c.setting.name, c.seed) != "ok"]
    out.mkdir(parents=True, exist_ok=True)
    run_info = {"command": command, "commit": git_commit(), "body_commit": git_commit("hardware/sim"),
                "machine": machine(), "backend": backend, "jobs": jobs, "started": time.time(),
                "cells_to_run": len(todo), **({"settings": sorted(only)} if only is not None else {})}
    stored.setdefault("runs", []).append(run_info)
    (out / SPEC_NAME).write_text(json.dumps(stored, indent=1))
    reusable = find_reusable(reuse or [])
    reused = 0
    for c in list(todo):
        task = cell_task(exp, c.setting, c.seed)
        src = reusable.get(json.dumps(task["work"], sort_keys=True))
        if src is not None:
            print(_cell_line(reuse_cell(out, c, task, src)) + f" [reused from {src}]", file=stream)
            todo.remove(c)
            reused += 1
    run_info["cells_reused"] = reused
    be: Any = RayBackend(jobs, ray_address) if backend == "ray" else LocalBackend(jobs)
    total_its = sum(_trained(c) for c in todo)
    bar = tqdm(total=len(todo), unit="cell", desc=exp.name, disable=not progress, dynamic_ncols=True,
               mininterval=1.0, file=sys.stderr)
    t0 = time.perf_counter()
    its_done = 0
    failed: list[str] = []
    pending = list(todo)
    blocked: set[tuple[str, int]] = set()

    def parent_state(c: Cell) -> str:
        """ "ok" (may start), "wait" (parent pending or running) or "failed" (parent failed in this run)."""
        dep = c.setting.evaluate_from or c.setting.continue_from
        if not dep:
            return "ok"
        pk = (dep, c.seed)
        if pk in blocked:
            return "failed"
        if any(x.key == pk for x in pending) or any(x.key == pk for x in be.cells()):
            return "wait"
        return "ok" if cell_status(out, *pk) == "ok" else "failed"

    def not_run(c: Cell, payload: dict[str, Any]) -> None:
        """A pending cell that will not run: stored as failed or skipped, and reported."""
        pending.remove(c)
        blocked.add(c.key)
        res = store_cell(out, payload)
        failed.append(f"{c.setting.name} seed {c.seed}")
        bar.update(1)
        bar.write(_cell_line(res), file=stream)

    old_term = signal.signal(signal.SIGTERM, _raise_interrupt) if _main_thread() else None
    try:
        while pending or be.running:
            for c in list(pending):
                if be.capacity() <= 0:
                    break
                st = parent_state(c)
                if st == "ok":
                    brain: Any = None
                    try:
                        if c.setting.evaluate_from:
                            brain = evaluate_inputs(cell_dir(out, c.setting.evaluate_from, c.seed), c.setting.eval_at)
                        elif c.setting.continue_from:
                            brain = (cell_dir(out, c.setting.continue_from, c.seed) / "brain.npz").read_bytes()
                    except (OSError, KeyError, ValueError) as exc:  # e.g. a reused cell without kept checkpoints
                        not_run(c, _failed_payload(c, f"its input is missing: {type(exc).__name__}: "
                                                      f"{' '.join(str(exc).split())[:300]}"))
                        continue
                    be.submit(c, cell_task(exp, c.setting, c.seed), brain)
                    pending.remove(c)
                elif st == "failed":
                    how = (f"evaluates {c.setting.evaluate_from}" if c.setting.evaluate_from
                           else f"continues {c.setting.continue_from}")
                    not_run(c, _failed_payload(c, f"{how} seed {c.seed}, which failed", status="skipped"))
            for c, payload in be.wait(timeout=1.0):
                res = store_cell(out, payload)
                if res["status"] != "ok":
                    failed.append(f"{c.setting.name} seed {c.seed}")
                    blocked.add(c.key)
                its_done += _trained(c)
                el = time.perf_counter() - t0
                bar.set_postfix_str(f"{its_done / el:.0f} it/s" if el > 0 else "", refresh=False)
                bar.update(1)
                bar.write(_cell_line(res), file=stream)
    except KeyboardInterrupt:
        bar.close()
        be.close()
        run_info.update(wall_s=time.perf_counter() - t0, iterations=its_done, failed=failed, interrupted=True)
        (out / SPEC_NAME).write_text(json.dumps(stored, indent=1))
        print(f"interrupted: finished cells are kept in {out}; continue with --resume", file=sys.stderr)
        raise
    finally:
        if old_term is not None:
            signal.signal(signal.SIGTERM, old_term)
    bar.close()
    be.close()
    wall = time.perf_counter() - t0
    run_info.update(wall_s=wall, iterations=total_its, failed=failed, finished=time.time())
    (out / SPEC_NAME).write_text(json.dumps(stored, indent=1))
    return {"wall_s": wall, "cells": len(todo), "failed": failed}


def _trained(c: Cell) -> int:
    """Iterations a cell trains (none for an evaluate-only cell)."""
    return 0 if c.setting.evaluate_from else c.setting.iterations


def _raise_interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt


def _main_thread() -> bool:
    import threading

    return threading.current_thread() is threading.main_thread()


def _cell_line(res: dict[str, Any]) -> str:
    head = f"{res['setting']} seed {res['seed']}: "
    if res["status"] != "ok":
        return head + f"{res['status'].upper()} {res.get('error')}"
    t = res.get("times", {})
    if "unit" in res:
        nums = ", ".join(f"{k} {v:.3g}" for k, v in res["unit"].items() if isinstance(v, (int, float))
                         and not isinstance(v, bool) and k not in ("seed", "iterations", "size"))
        return head + nums + f" ({t.get('cell_s', 0):.0f} s)"
    s = res.get("summary", {})
    ev = res.get("evals", {})
    last = ev[max(ev, key=int)] if ev else None
    rates = [d["rate"] for d in (last or {}).get("directions", {}).values() if d.get("rate") is not None]
    goto = f", mean go-to {sum(rates) / len(rates):.2f}" if rates else ""
    return (head + f"visited {s.get('visited_states')}/{s.get('n_states')} states{goto} "
            f"(train {t.get('train_s', 0):.0f} s, evaluate {t.get('eval_s', 0):.0f} s)")


# ----------------------------------------------------------------------------- the commands
def cmd_experiment(args: argparse.Namespace) -> int:
    if args.list:
        for name in builtin_names():
            exp = load_spec(name)
            print(f"{name:6s} {exp.title} (thesis section {exp.section}): "
                  f"{', '.join(s.name for s in exp.settings)}")
        return 0
    if args.experiment is None:
        raise CliError("name an experiment (curiosom experiment --list) or a FILE.toml")
    if args.out is None:
        raise CliError("--out DIR is required")
    if args.jobs < 1:
        raise CliError(f"--jobs must be >= 1, got {args.jobs}")
    if args.iterations is not None and args.iterations < 1:
        raise CliError(f"--iterations must be >= 1, got {args.iterations}")
    if args.trials is not None and args.trials < 1:
        raise CliError(f"--trials must be >= 1, got {args.trials}")
    if args.ray_address and args.backend != "ray":
        raise CliError("--ray-address needs --backend ray")
    exp = load_spec(args.experiment)
    if args.seeds is not None:
        exp.seeds = parse_seeds(args.seeds)
    scaled(exp, args.iterations, args.trials)
    only = settings_needed(exp, args.settings) if args.settings is not None else None
    check_bodies(exp)
    if args.backend == "ray":
        try:
            import ray  # noqa: F401
        except ImportError as exc:
            raise CliError("--backend ray needs Ray: pip install 'curiosom[ray]'") from exc
    prepare_out(args.out, exp, args.resume)  # bad --out before anything starts
    command = ["curiosom", "experiment", *sys.argv[2:]] if sys.argv[1:2] == ["experiment"] else None
    for d in args.reuse:
        if not (d / SPEC_NAME).is_file():
            raise CliError(f"--reuse {d}: holds no experiment ({SPEC_NAME} missing)")
    res = run_experiment(exp, args.out, jobs=args.jobs, backend=args.backend, ray_address=args.ray_address,
                         resume=args.resume, progress=args.progress, command=command, reuse=args.reuse,
                         only=only)
    from lab.report import write_report

    files = write_report([args.out])
    print(f"{exp.name}: {res['cells']} cell(s) in {res['wall_s']:.0f} s, {len(res['failed'])} failed; "
          f"report {files[0]}")
    return 1 if res["failed"] else 0


def cmd_report(args: argparse.Namespace) -> int:
    from lab.report import write_report

    if args.decisions is not None:
        if args.summary is not None or args.pool or args.out is not None or args.report_dirs is not None:
            raise CliError("--decisions reads results.json files and writes one table: give it no other mode")
        from lab.ledger import ledger_markdown

        text = ledger_markdown(args.dirs)  # reads every DIR before anything is written
        args.decisions.write_text(text)
        print(args.decisions)
        return 0
    for d in args.dirs:
        if not (d / SPEC_NAME).is_file():
            raise CliError(f"{d} holds no experiment ({SPEC_NAME} missing)")
    if args.report_dirs is not None and len(args.report_dirs) != len(args.dirs):
        raise CliError("--report-dirs needs one directory per DIR")
    if args.out is None and len(args.dirs) > 1 and args.summary is None:
        raise CliError(f"{'pooling' if args.pool else 'comparing'} several experiments needs --out DIR for the report")
    if args.pool and args.summary is not None:
        raise CliError("--pool writes one report; --summary reads each DIR on its own: give one of them")
    if args.summary is not None:
        from lab.report import summary_markdown

        bench = None
        if args.bench is not None:
            try:
                bench = json.loads(args.bench.read_text())
            except (OSError, ValueError) as exc:
                raise CliError(f"--bench {args.bench}: {exc}") from exc
        args.summary.write_text(summary_markdown(args.dirs, args.report_dirs, bench))
        print(args.summary)
        return 0
    try:
        files = write_report(args.dirs, out=args.out, pool=args.pool)
    except ValueError as exc:
        if not args.pool:
            raise
        raise CliError(str(exc)) from exc
    for f in files:
        print(f)
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("experiment", help="run an experiment's (setting, seed) cells and write a report",
                       description="Run every (setting, seed) cell of a built-in or TOML experiment, then "
                                   "write DIR/report.md, its plots and DIR/results.json.")
    p.add_argument("experiment", nargs="?", metavar="NAME|FILE.toml")
    p.add_argument("--list", action="store_true", help="list the built-in experiments")
    p.add_argument("--out", type=Path, metavar="DIR")
    p.add_argument("--seeds", default=None, help='e.g. "0-9" (default the experiment\'s)')
    p.add_argument("--settings", default=None, metavar="A,B",
                   help="run only these settings and those they evaluate or continue (default all); "
                        "the others can be run later into the same --out with --resume")
    p.add_argument("--iterations", type=int, default=None, metavar="N",
                   help="run every setting for N iterations, evaluation points scaled to match")
    p.add_argument("--trials", type=int, default=None, metavar="K", help="go-to trials per test at the last point")
    p.add_argument("--jobs", type=int, default=1, metavar="N", help="cells at once (local backend)")
    p.add_argument("--backend", choices=["local", "ray"], default="local")
    p.add_argument("--ray-address", default=None, metavar="ADDR", help="an existing Ray cluster")
    p.add_argument("--resume", action="store_true", help="continue an experiment in DIR; finished cells are kept")
    p.add_argument("--reuse", type=Path, nargs="+", default=[], metavar="DIR",
                   help="copy finished cells with the very same work (options, seed, evaluation) from these "
                        "experiment directories instead of running them again")
    p.add_argument("--no-progress", dest="progress", action="store_false")
    p.set_defaults(func=cmd_experiment)
    r = sub.add_parser("report", help="rebuild an experiment's report, or compare several experiments",
                       description="Write DIR/report.md (+ PNGs, results.json) from the cells in DIR.")
    r.add_argument("dirs", nargs="+", type=Path, metavar="DIR")
    r.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="where the report goes (default DIR; required when comparing several)")
    r.add_argument("--summary", type=Path, default=None, metavar="FILE",
                   help="write one page of headline numbers over the DIRs (docs/results.md) instead")
    r.add_argument("--report-dirs", type=Path, nargs="+", default=None, metavar="DIR",
                   help="with --summary: where each DIR's report was published, for the links")
    r.add_argument("--pool", action="store_true",
                   help="the DIRs are runs of one experiment on disjoint seed sets: one report over all their seeds")
    r.add_argument("--bench", type=Path, default=None, metavar="JSON",
                   help="with --summary: a `curiosom bench experiment --json` output to include")
    r.add_argument("--decisions", type=Path, default=None, metavar="FILE",
                   help="write one table of every [[decision]] rule in the DIRs' results.json (published "
                        "copies will do): judged on the seeds it names, checked on the others")
    r.set_defaults(func=cmd_report)


if __name__ == "__main__":
    from server.cli import main

    sys.exit(main(["experiment", *sys.argv[1:]]))
