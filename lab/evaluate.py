"""``curiosom evaluate RUN_DIR``: the go-to tests of thesis section 3.2.5 in the simulator.

The brain is frozen (``agent.start_goto`` freezes the hyperSOM and plans greedily on P_SA; no
step of a go-to trains anything, and every trial starts from a fresh copy of the checkpoint).
Whether the robot got somewhere is judged from the simulator's ground truth
(``hardware.sim.classify_posture`` on ``observe().extra``), never from the agent's state.

Tests, each run ``--trials`` times from a freshly reset body lying on its back:
- back <-> right side, back <-> left side, back <-> belly: one go-to back -> X, counted for
  "back -> X". For "X -> back" the body must first be in X: if the first go-to missed, the
  body is reset and the simulator's hand-written script back -> X (``hardware.sim.scripts``)
  is played; if that misses too, up to ``SETUP_RETRIES`` more go-tos to X are tried (not
  counted). Only trials that got there count for "X -> back"; each record says how ("setup").
- a full roll cw (back -> right -> belly -> left -> back) and ccw (back -> left -> belly ->
  right -> back): every leg must end in its posture, and the body must never sit or stand.
- back -> sitting; back -> standing when the grid has a g3 layer.

Targets of named postures: ``hardware.postures.NAMED_TILTS`` -> ``space.global_from_sensors``
-> ``space.state_of``. On a g3 grid the tilt names only a column of layers: standing is the
top (stretched-legs) layer of the upright cell, sitting the best known (largest mass) of the
other layers there, and a lying posture the best known layer of its cell. On a full-sphere grid
(a 3-axis body, docs/algorithm.md L7) the target is the posture's up vector ``NAMED_UP``, so
sitting (head up) and "head" (on the head, the same 2-axis reading) are different states; see
``_sphere_target`` for targets on a ring edge. ``--goto-edge`` (eval_goto "edge") applies that
rule to a tilt within ``EDGE_MARGIN`` of a cell edge on the other grids: 5x5's sides (+-0.98, 0.2)
lie on the edge of two cells, and the target becomes the best known of them.

The thesis-style cell (section 5.3.3): "yes" when both directions work, "->" only a -> b,
"<-" only b -> a, "-" neither; a direction works when its success rate is >= ``--threshold``.
For the roll: "yes", "cw", "ccw" or "-"; for sitting / standing: "yes" or "-".
"""
from __future__ import annotations

import argparse
import asyncio
import json
import logging
import math
import sys
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from brain import Agent
from brain.agent import STABLE_WEIGHT
from brain.hypersom import search_radius
from core.checkpoint import axes_of
from core.iteration import act, observe
from hardware.errors import BadConfigError
from hardware.postures import NAMED_TILTS, NAMED_UP, PAIRS, ROLLS
from hardware.sim.bioloid import SERVO_NAMES as BIOLOID_NAMES
from lab.train import CONFIG_NAME, check_tilt_axes, checkpoint_path, load_checkpoint, make_robot, one_line
from server.cli import CliError

log = logging.getLogger(__name__)

SETUP_RETRIES = 2  # extra go-tos to get into X before testing X -> back
UPRIGHT_TILT = (0.0, 0.0)  # standing: the accelerometer reads no tilt
UPRIGHT = ("sitting", "standing")
TESTS_ORDER = (*PAIRS, *ROLLS, *UPRIGHT)  # stable per-test seeds (hash() of a str is salted per process)


# ----------------------------------------------------------------------------- targets
BOUNDARY_RAD = np.radians(5.0)  # a full-sphere target this close to a ring edge may lie in either ring


EDGE_MARGIN = 0.02  # g: the thesis gives its resting readings to two decimals (0.98, 0.2, -0.14)


def edge_tilts(tilt: np.ndarray, margin: float = EDGE_MARGIN) -> list[np.ndarray]:
    """The tilt itself, then nudged by +-``margin`` along each axis: a named reading that lies on
    a cell edge (5x5's sides, (+-0.98, 0.2), are on the edge gy = 0.2 of two cells) touches both."""
    out = [tilt]
    for axis in range(len(tilt)):
        for sign in (-1.0, 1.0):
            t = tilt.copy()
            t[axis] += sign * margin
            out.append(t)
    return out


def target_state(agent: Agent, name: str, edges: bool = False) -> int:
    """The state a named posture's tilt falls in (see the module docstring for g3 grids).

    ``edges`` (``--goto-edge``, eval_goto "edge"): when the named tilt lies within
    ``EDGE_MARGIN`` of a cell edge, the target is the best known (largest mass) of the cells it
    touches, as on a g3 grid's layers and the full sphere's ring edges; ties keep the tilt's own
    cell, so an unvisited brain aims where it did without the option."""
    space = agent.space
    if getattr(space, "full_sphere", False):
        return _sphere_target(agent, name)
    tilt = np.asarray(UPRIGHT_TILT if name == "standing" else NAMED_TILTS[name], dtype=float)
    tilts = edge_tilts(tilt) if edges and name != "standing" else [tilt]
    mass = agent.som.m
    if space.dim_g == 2:
        if name == "standing":
            raise ValueError("standing needs a g3 layer (a grid like 5x5x3)")
        cands = list(dict.fromkeys(int(space.state_of(space.global_from_sensors(t))[0]) for t in tilts))
        return max(cands, key=lambda s: (mass[s], -cands.index(s)))
    layers = sorted({float(v) for v in space.g[:, 2]})
    if name == "standing":  # g3 = +1: legs stretched out, only possible when standing
        return int(space.state_of(space.global_from_sensors(tilt, layers[-1]))[0])
    if name == "sitting":
        layers = layers[:-1]
    cands = list(dict.fromkeys(int(space.state_of(space.global_from_sensors(t, g3))[0])
                               for g3 in layers for t in tilts))
    return max(cands, key=lambda s: (mass[s], -cands.index(s)))


def _sphere_target(agent: Agent, name: str) -> int:
    """A named up vector (``NAMED_UP``) on the full sphere (3 axes, docs/algorithm.md L7).

    Lying postures sit on the equator, which is a ring edge when the number of rings is even
    (13x6S): there the state of the up vector tilted by +-``BOUNDARY_RAD`` in theta may differ,
    and the best known one (largest mass) is the target, as for the layers of a g3 grid.
    """
    if name not in NAMED_UP:
        raise ValueError(f"no up vector for {name!r} on the full sphere; known: {', '.join(NAMED_UP)}")
    space = agent.space
    u = np.asarray(NAMED_UP[name], dtype=float)
    u /= np.linalg.norm(u)
    theta, phi = math.acos(max(-1.0, min(1.0, u[2]))), math.atan2(u[0], u[1])
    cands: list[int] = []
    for t in (theta, theta - BOUNDARY_RAD, theta + BOUNDARY_RAD):
        t = min(math.pi, max(0.0, t))
        v = np.array([math.sin(t) * math.sin(phi), math.sin(t) * math.cos(phi), math.cos(t)])
        s = int(space.state_of(space.global_from_sensors(v))[0])
        if s not in cands:
            cands.append(s)
    mass = agent.som.m
    return max(cands, key=lambda s: (mass[s], -cands.index(s)))


def target_names(agent: Agent) -> list[str]:
    """The named postures whose target state a result lists (on the full sphere also "head")."""
    names = ["back", *PAIRS, "sitting"]
    if agent.space.dim_g == 3:
        names.append("standing")
    if getattr(agent.space, "full_sphere", False):
        names.append("head")
    return names


# ----------------------------------------------------------------------------- a session
@dataclass
class Session:
    """One body and one frozen brain copy; go-tos are chained from wherever the body is."""

    robot: Any
    agent: Agent
    t_move: float
    t_rest: float
    max_steps: int
    obs: Any = None
    postures: list[str] = field(default_factory=list)  # ground truth after every move
    # ``curiosom evaluate --trace``: when a list, every go-to appends one leg with a row per move
    # (what the brain chose and why, where the body went); tracing draws no random numbers.
    trace: list[dict[str, Any]] | None = None
    edges: bool = False  # target_state's edges: a named tilt on a cell edge aims at the best known cell

    async def start(self) -> str:
        await self.robot.connect()
        self.obs = await self.robot.observe()
        return str(self.obs.extra["posture"])

    def _g(self) -> np.ndarray:
        return self.agent.space.global_from_sensors(self.obs.tilt, self.obs.g3)

    async def goto(self, name: str) -> dict[str, Any]:
        """Head for the named posture's state until the brain says done; judge by ground truth."""
        target = target_state(self.agent, name, self.edges)
        start_posture = str(self.obs.extra["posture"])
        self.agent.discard_pending()  # the last planned move of the previous go-to is not made
        self.agent.start_goto(target, self.max_steps)
        res = self.agent.step(self.obs.x, self._g())
        # The brain's own belief at the start, before any move: the probability that its greedy
        # path succeeds at every step within the limit (Planner.reach_probability), and whether
        # that makes the target "reachable" to it (visited, and p_reach >= goto_min_p).
        belief = res.goto or {}
        seen = [start_posture]
        moves = 0
        rows: list[dict[str, Any]] | None = None
        if self.trace is not None:
            rows = []
            self.trace.append({"to": name, "from": start_posture, "target_state": target,
                               "p_reach": float(belief.get("p_reach", 0.0)), "moves": rows,
                               "plan": [list(r) for r in belief.get("route", [])]})
        steps: list[list[Any]] = []  # per move [state, goal, posture sent, state landed in]: the report's census
        while not (res.goto and res.goto.get("done")):
            if rows is not None:
                rows.append(trace_row(self.agent, res))
            steps.append([int(res.state), int(res.next_goal), sent_kind(self.agent)])
            await act(self.robot, res.x_target, self.t_move, self.t_rest)
            self.obs, g = await observe(self.robot, self.agent.space)
            seen.append(str(self.obs.extra["posture"]))
            moves += 1
            res = self.agent.step(self.obs.x, g)
            steps[-1].append(int(res.state))
            if rows is not None:
                rows[-1].update(landed=int(res.state), posture=seen[-1])
        if self.agent.goto_state is not None:  # defensive: never leave a go-to running
            self.agent.stop_goto()
        final = str(self.obs.extra["posture"])
        truth = {k: self.obs.extra[k] for k in ("sensor_up", "torso_height") if k in self.obs.extra}
        self.postures.extend(seen[1:])
        return {"to": name, "from": start_posture, "target_state": target, "final_state": int(res.state),
                "agent_reached": bool(res.goto and res.goto.get("reached")), "moves": moves,
                "p_reach": float(belief.get("p_reach", 0.0)), "believed": bool(belief.get("reachable", False)),
                "final_posture": final, "final_truth": truth, "success": final == name, "postures": seen,
                "steps": steps}

    async def scripted(self, name: str) -> bool:
        """Reset onto the back and play the simulator's hand-written script to ``name``, if any.

        Gives "X -> back" a start in X even when the brain cannot get there itself. Only for
        the full Bioloid, which the scripts are written for; judged by ground truth.
        """
        try:
            from hardware.sim.scripts import SCRIPTS, run_script
        except ImportError:
            return False
        script = SCRIPTS.get(f"back_to_{name}")
        if script is None or tuple(self.robot.info.servo_names) != tuple(BIOLOID_NAMES):
            return False
        await self.robot.close()
        if await self.start() != "back":
            return False
        observations = await run_script(self.robot, script)
        if observations:
            self.obs = observations[-1]
        if self.trace is not None:
            self.trace.append({"script": f"back_to_{name}", "posture": str(self.obs.extra["posture"])})
        return str(self.obs.extra["posture"]) == name

    async def close(self) -> None:
        await self.robot.close()


def sent_kind(agent: Agent) -> str:
    """Whose posture the planned move sends: "node", "edge" (L1), "settle" (L1's second step),
    "replay" (G5: the edge's recorded posture itself) or "landing" (G6: a recorded hop's)."""
    return agent.pending_kind


def trace_row(agent: Agent, res: Any) -> dict[str, Any]:
    """One planned go-to move, as ``--trace`` prints it: the state it starts in, the goal the
    greedy plan picked, whose posture is sent (the node's x_g, an L1 edge's x_{s->g}, L1's
    second step "settle", G5's "replay" of the edge's posture itself, or a G6 "landing" hop's
    recorded posture), the attempt's success probability P_SA the plan used (G3's go-to copy when
    on; None for a settle, which is no attempt, and for a hop beyond r_a), the goal node's mass and
    the edge's, and GetTarget's search radius (None when go-to sends a posture itself, as a
    settle, a replay and a landing hop always do)."""
    s, g = int(res.state), int(res.next_goal)
    e = agent.space.edge(s, g)
    kind = sent_kind(agent)
    p = agent.goto_p()
    p = agent.planner.p_success() if p is None else p
    m = float(agent.edges.m[e]) if kind in ("edge", "replay") and e is not None else float(agent.som.m[g])
    radius = (search_radius(m, agent.radius_widen(s, g, goto=True))
              if agent.config.goto_explore and kind not in ("settle", "replay", "landing") else None)
    return {"state": s, "goal": g, "sent": kind,
            "p_sa": None if e is None or kind == "settle" else float(p[e]),
            "m_goal": float(agent.som.m[g]),
            "m_edge": None if agent.edges is None or e is None else float(agent.edges.m[e]),
            "radius": radius}


# ----------------------------------------------------------------------------- loading
# The names of go-to settings an evaluation may use instead of the brain's own: `curiosom
# evaluate --goto-NAME`, and an experiment setting's eval_goto = ["NAME"].
GOTO_FLAGS = {"exact": ("goto_explore", False), "widen": ("goto_widen", True), "retry": ("goto_retry", True),
              "adapt": ("goto_adapt", True), "full": ("goto_full", True),
              "replay": ("goto_replay", True), "landings": ("goto_landings", True),
              "settle": ("goto_settle", True),
              "settle-once": ("goto_settle_once", True), "likely": ("goto_landings_route", "likely"),
              "stable": ("goto_landings_route", "stable"), "landing-last": ("landing_keep", 1),
              "edge": ("target_edges", True)}
# What each go-to setting does, as `curiosom evaluate --help` says it (one entry per GOTO_FLAGS name)
GOTO_HELP = {
    "exact": "go-to sends each node's posture x_i itself, not GetTarget around it (goto_explore=False)",
    "widen": "G1: each failed go-to attempt at s->g doubles that attempt's search radius (goto_widen=True)",
    "retry": "G2: go-to plans a failed attempt as a retry from where it started (goto_retry=True)",
    "adapt": "G3: each go-to attempt's outcome is counted in that go-to's own P_SA and the plan "
        "solved again (goto_adapt=True)",
    "full": "G4: go-to values where failed attempts led, as the brain recorded them (goto_full=True; "
        "a brain trained with --record-outcomes)",
    "replay": "G5: a go-to attempt whose edge holds the posture sent that last made that move sends it "
        "itself until it fails in that go-to (goto_replay=True; a brain with --edge-x sent)",
    "landings": "G6: a go-to follows the fewest hops that training recorded to its target, sending "
        "each hop's posture (goto_landings=True; a brain trained with --record-landings)",
    "settle": "G7: a go-to move that lands in the target is followed by one move to the target's "
        "node posture x_g itself, and the go-to ends once that leaves the body in the target "
        "(goto_settle=True)",
    "settle-once": "G7b: with G7, a settle that leaves the target is not made again in that go-to "
        "(goto_settle_once=True)",
    "likely": "G8: G6 follows the recorded route whose hops are likeliest to succeed in turn, a hop "
        "recorded c times counting as c / (c + 2) (goto_landings_route='likely'; with G6)",
    "stable": "G10: G6 follows the recorded route of the least cost, a hop into a state b on the way "
        f"costing 1 + {STABLE_WEIGHT:g} / (1 + m_b), b's search radius (eq 2.14) weighed, so the route keeps to states "
        "the hyperSOM knows (goto_landings_route='stable'; with G6)",
    "landing-last": "G6's hops send each pair's last recorded posture alone, though the brain kept "
        "more with G9 (landing_keep=1; the same record G6 alone keeps)",
    "edge": "a named posture whose tilt lies on a cell edge (5x5's sides) aims at the best known "
        "(largest mass) of the cells it touches, not the one the tie falls to",
}
GOTO_WEIGHT = "adapt-weight="  # "adapt-weight=K": G3w's goto_adapt_weight K (with "adapt")
# Not a brain's field: which state a named posture's go-to aims at (target_state's ``edges``)
TARGET_FIELDS = ("target_edges",)
# AgentConfig fields that only go-to reads, and TARGET_FIELDS
GOTO_OVERRIDES = (*(f for f, _ in GOTO_FLAGS.values()), "goto_adapt_weight")
AGENT_GOTO_FIELDS = tuple(f for f in GOTO_OVERRIDES if f not in TARGET_FIELDS)


def goto_item(name: Any) -> tuple[str, Any] | None:
    """The AgentConfig field and value a go-to setting's name stands for; None if it is none."""
    if not isinstance(name, str):
        return None
    if name in GOTO_FLAGS:
        return GOTO_FLAGS[name]
    if name.startswith(GOTO_WEIGHT):
        try:
            k = float(name[len(GOTO_WEIGHT):])
        except ValueError:
            return None
        return ("goto_adapt_weight", k) if math.isfinite(k) and k > 0 else None
    return None


def goto_overrides(names: list[str]) -> dict[str, Any]:
    """["exact", "widen", "adapt-weight=3"] -> {"goto_explore": False, "goto_widen": True,
    "goto_adapt_weight": 3.0}."""
    return dict(goto_item(n) for n in names)  # type: ignore[misc]


@dataclass
class Run:
    path: Path
    header: dict[str, Any]
    arrays: dict[str, np.ndarray]
    config: dict[str, Any]
    reuse_robot: bool = True
    # Go-to settings to use instead of the brain's own (AgentConfig fields that only go-to reads):
    # goto_explore=False sends x_i itself (C16), goto_widen=True widens retries (G1).
    overrides: dict[str, Any] = field(default_factory=dict)
    _robot: Any = None

    @property
    def target_edges(self) -> bool:
        return bool(self.overrides.get("target_edges", False))

    def agent(self, seed: list[int]) -> Agent:
        agent = Agent.from_state(self.header["agent"], self.arrays)
        agent.rng = np.random.default_rng(seed)  # trials differ in the go-to's GetTarget samples
        fields = {k: v for k, v in self.overrides.items() if k not in TARGET_FIELDS}
        if fields:
            try:
                agent.config = replace(agent.config, **fields)
            except ValueError as exc:  # e.g. G3w's weight on a brain without G3
                raise CliError(f"{self.path}: {exc}") from None
        if agent.goto_state is not None:
            agent.stop_goto()
        agent.discard_pending()
        agent.som.frozen = True
        return agent

    def robot(self, seed: int) -> Any:
        """The body for one trial, seeded with ``seed``.

        With ``reuse_robot`` one compiled body serves every trial: ``connect()`` resets the
        physics, the sensor filter and the noise generator from ``robot.seed``, so a reused body
        behaves as a freshly built one (tests/test_lab_evaluate.py checks the records match)
        without compiling the MJCF again for each trial.
        """
        if self.reuse_robot:
            if self._robot is None:
                self._robot = self._build_robot(seed)
            self._robot.seed = seed
            return self._robot
        return self._build_robot(seed)

    def _build_robot(self, seed: int) -> Any:
        sim = self.config.get("sim") or {}
        name = (self.header.get("robot") or {}).get("name", "")
        arm = sim.get("remove_arm")
        if arm is None and "arm removed" in name:
            arm = "left" if "left arm" in name else "right"
        return make_robot(sim.get("model"), seed=seed, fast=True, remove_arm=arm, tilt_axes=self.tilt_axes)

    @property
    def tilt_axes(self) -> int:
        """The body's accelerometer axes: the run's config, else the checkpoint's robot."""
        sim = self.config.get("sim") or {}
        return int(sim.get("tilt_axes") or axes_of(self.header.get("robot") or {}))


def load_run(path: Path, config: dict[str, Any] | None = None) -> Run:
    """A checkpoint and the run's config.json (read beside it unless ``config`` is given)."""
    path = Path(path)
    if not path.exists():
        raise CliError(f"run not found: {path}")
    header, arrays, ckpt = load_checkpoint(path)
    cfg_path = (path if path.is_dir() else ckpt.parent) / CONFIG_NAME
    if config is None:
        config = {}
        if cfg_path.is_file():
            try:
                config = json.loads(cfg_path.read_text())
            except ValueError as exc:
                raise CliError(f"{cfg_path} is not valid JSON: {exc}") from exc
    try:
        Agent.from_state(header["agent"], arrays)
    except (KeyError, ValueError) as exc:
        raise CliError(f"{checkpoint_path(path)}: {exc}") from exc
    run = Run(path, header, arrays, config)
    check_tilt_axes(header["agent"]["config"]["grid"], run.tilt_axes, f"{checkpoint_path(path)}: ")
    return run


# ----------------------------------------------------------------------------- the tests
async def _trial(run: Run, test: str, trial: int, seed: int, max_steps: int,
                 trace: list[dict[str, Any]] | None = None) -> list[dict[str, Any]]:
    sim_seed = seed * 10_000 + trial
    agent = run.agent([seed, trial, TESTS_ORDER.index(test)])
    robot = run.robot(sim_seed)
    if robot.info.dim_x != agent.config.dim_x:
        raise CliError(f"{run.path}: the brain has {agent.config.dim_x} servos, the body {robot.info.dim_x}")
    x0, m0 = agent.som.x.copy(), agent.som.m.copy()
    s = Session(robot, agent, float(run.config.get("t_move", 1.0)), float(run.config.get("t_rest", 1.0)), max_steps,
                trace=trace, edges=run.target_edges)
    base = {"test": test, "trial": trial, "sim_seed": sim_seed}
    records: list[dict[str, Any]] = []
    try:
        start = await s.start()
        if start != "back":
            return [{**base, "skipped": f"started in {start}, not on the back"}]
        if test in PAIRS:
            r = await s.goto(test)
            records.append({**base, **r, "direction": f"back->{test}"})
            setup = "goto" if r["success"] else None
            if setup is None and await s.scripted(test):
                setup = "script"
            for _ in range(SETUP_RETRIES):
                if setup is not None:
                    break
                if (await s.goto(test))["success"]:
                    setup = "goto retry"
            if setup is not None:
                r = await s.goto("back")
                records.append({**base, **r, "direction": f"{test}->back", "setup": setup})
        elif test in ROLLS:
            legs, ok = [], True
            for name in ROLLS[test]:
                r = await s.goto(name)
                legs.append({k: r[k] for k in ("from", "to", "final_posture", "success", "moves", "p_reach", "believed")})
                if not r["success"]:
                    ok = False
                    break
            sat_up = any(p in UPRIGHT for p in s.postures)
            records.append({**base, "direction": f"roll {test}", "success": ok and not sat_up,
                            "sat_up": sat_up, "legs": legs, "final_posture": str(s.obs.extra["posture"])})
        else:
            r = await s.goto(test)
            records.append({**base, **r, "direction": f"back->{test}"})
    finally:
        await s.close()
    unchanged = bool(np.array_equal(agent.som.x, x0) and np.array_equal(agent.som.m, m0))
    for rec in records:
        rec["brain_unchanged"] = unchanged
    return records


def tests_for(agent: Agent) -> list[str]:
    tests = [*PAIRS, *ROLLS, "sitting"]
    if agent.space.dim_g == 3:
        tests.append("standing")
    return tests


def directions_for(tests: list[str]) -> list[str]:
    out = []
    for t in tests:
        if t in PAIRS:
            out += [f"back->{t}", f"{t}->back"]
        elif t in ROLLS:
            out.append(f"roll {t}")
        else:
            out.append(f"back->{t}")
    return out


def evaluate_run(path: Path, trials: int = 5, seed: int = 0, max_steps: int | None = None,
                 threshold: float = 0.5, config: dict[str, Any] | None = None,
                 reuse_robot: bool = True, goto: dict[str, Any] | None = None) -> dict[str, Any]:
    """``goto``: go-to settings instead of the brain's own (GOTO_OVERRIDES fields)."""
    bad = sorted(set(goto or {}) - set(GOTO_OVERRIDES))
    if bad:
        raise CliError(f"not a go-to setting: {', '.join(bad)} (one of {', '.join(GOTO_OVERRIDES)})")
    run = load_run(path, config)
    run.reuse_robot = reuse_robot
    run.overrides = dict(goto or {})
    probe = run.agent([seed])
    steps = int(max_steps or probe.config.goto_max_steps)
    tests = tests_for(probe)
    records: list[dict[str, Any]] = []

    async def all_trials() -> None:
        for test in tests:
            for t in range(trials):
                records.extend(await _trial(run, test, t, seed, steps))

    try:
        asyncio.run(all_trials())
    except BadConfigError as exc:
        raise CliError(one_line(exc)) from exc
    skipped = [r for r in records if "skipped" in r]
    if skipped:
        log.warning("%s: %d trial(s) skipped: %s", path, len(skipped), skipped[0]["skipped"])
    directions = summarize(records, directions_for(tests))
    return {"run": str(path), "iteration": int(run.header.get("iteration", 0)),
            "grid": probe.config.grid, **{k: getattr(probe.config, k) for k in AGENT_GOTO_FIELDS},
            "target_edges": run.target_edges,
            "robot": (run.header.get("robot") or {}).get("name"),
            "body": run.config.get("body"), "trials": trials, "seed": seed, "max_steps": steps,
            "threshold": threshold, "targets": {n: target_state(probe, n, run.target_edges) for n in target_names(probe)},
            "skipped": len(skipped), "directions": directions, "table": table_cells(directions, threshold),
            "records": records}


def parse_trace(spec: str) -> tuple[str, int]:
    """``--trace TEST[:TRIAL]`` -> (test, trial); TRIAL defaults to 0."""
    test, _, trial = spec.partition(":")
    if not trial:
        return test, 0
    if not trial.isdigit():
        raise CliError(f"--trace takes TEST or TEST:TRIAL with TRIAL an integer >= 0, got {spec!r}")
    return test, int(trial)


def trace_run(path: Path, test: str, trial: int = 0, seed: int = 0, max_steps: int | None = None,
              goto: dict[str, Any] | None = None) -> dict[str, Any]:
    """One trial of one test, exactly as ``evaluate_run`` plays it (the same brain and body
    seeds, so the same moves), with every go-to move of it traced (``trace_row``)."""
    run = load_run(path)
    run.overrides = dict(goto or {})
    probe = run.agent([seed])
    tests = tests_for(probe)
    if test not in tests:
        raise CliError(f"--trace: no test {test!r} for this brain; one of {', '.join(tests)}")
    steps = int(max_steps or probe.config.goto_max_steps)
    legs: list[dict[str, Any]] = []
    try:
        records = asyncio.run(_trial(run, test, trial, seed, steps, trace=legs))
    except BadConfigError as exc:
        raise CliError(one_line(exc)) from exc
    return {"run": str(path), "iteration": int(run.header.get("iteration", 0)), "test": test, "trial": trial,
            "seed": seed, "max_steps": steps, **{k: getattr(probe.config, k) for k in AGENT_GOTO_FIELDS},
            "target_edges": run.target_edges,
            "records": records, "legs": legs}


def _num(v: float | None, fmt: str) -> str:
    return "–" if v is None else format(v, fmt)


def format_trace(t: dict[str, Any]) -> str:
    """The trace as text: a table per go-to leg, then each counted direction's result."""
    out = [f"go-to trace of {t['run']} (iteration {t['iteration']}): test {t['test']}, trial {t['trial']}, "
           f"seed {t['seed']}, step limit {t['max_steps']}; postures by the simulator's ground truth"]
    for leg in t["legs"]:
        if "script" in leg:
            out += ["", f"setup: the simulator's script {leg['script']} ended in {leg['posture']}"]
            continue
        plan = leg.get("plan") or []
        planned = (f"{plan[0][0]}" + "".join(f" -> {g} ({p:.2f})" for _, g, p in plan)) if plan else "none known"
        out += ["", f"go-to {leg['from']} -> {leg['to']} (target state {leg['target_state']}, "
                    f"believed p_reach {leg['p_reach']:.2f}): {len(leg['moves'])} move(s)",
                f"plan before the first move, if every attempt succeeds: {planned}",
                "| move | state | goal | sent | P_SA | m goal | m edge | radius | landed | posture |",
                "|---|---|---|---|---|---|---|---|---|---|"]
        for i, r in enumerate(leg["moves"], 1):
            out.append(f"| {i} | {r['state']} | {r['goal']} | {r['sent']} | {_num(r['p_sa'], '.2f')} | "
                       f"{r['m_goal']:.2f} | {_num(r['m_edge'], '.2f')} | {_num(r['radius'], '.2f')} | "
                       f"{r.get('landed', '–')} | {r.get('posture', '–')} |")
    out.append("")
    for r in t["records"]:
        if "skipped" in r:
            out.append(f"skipped: {r['skipped']}")
        else:
            out.append(f"{r['direction']}: {'success' if r['success'] else 'failure'} "
                       f"(ended in {r['final_posture']})")
    return "\n".join(out)


def summarize(records: list[dict[str, Any]], names: list[str]) -> dict[str, dict[str, Any]]:
    out: dict[str, dict[str, Any]] = {}
    for name in names:
        rs = [r for r in records if r.get("direction") == name]
        n, k = len(rs), sum(1 for r in rs if r["success"])
        moves = [r["moves"] for r in rs if r["success"] and "moves" in r]
        out[name] = {"trials": n, "successes": k, "rate": (k / n) if n else None,
                     "mean_moves": float(np.mean(moves)) if moves else None}
        beliefs = [_believed(r) for r in rs]
        if rs and all(b is not None for b in beliefs):  # records written before the belief was kept have none
            out[name]["believed"] = sum(beliefs)
            out[name]["failed_believed"] = sum(1 for r, b in zip(rs, beliefs) if b and not r["success"])
        passed = [left_goal(r) for r in rs]
        if rs and all(v is not None for v in passed):  # a roll, or a record without postures: no claim
            out[name]["failed_left_goal"] = sum(passed)
    return out


def left_goal(r: dict[str, Any]) -> bool | None:
    """Did a go-to that failed pass through its goal posture (by ground truth, after a move) and
    end elsewhere? None where the record cannot say: a roll (its legs have their own goals) or a
    record without the postures seen."""
    if "legs" in r or "postures" not in r or "to" not in r:
        return None
    return bool(not r["success"] and r["to"] in r["postures"][1:])


def _believed(r: dict[str, Any]) -> bool | None:
    """Did the brain believe the target reachable when the go-to started? A roll: every leg it
    started; a leg it never started (an earlier one failed) does not count against it."""
    if "legs" in r:
        got = [leg.get("believed") for leg in r["legs"]]
        return None if any(b is None for b in got) else all(got)
    return r.get("believed")


def _works(d: dict[str, Any] | None, threshold: float) -> bool:
    return bool(d and d.get("rate") is not None and d["rate"] >= threshold)


def table_cells(directions: dict[str, dict[str, Any]], threshold: float) -> dict[str, str]:
    """The thesis's table of section 5.3.3, one cell per test."""
    cells = {}
    for t in PAIRS:
        a, b = _works(directions.get(f"back->{t}"), threshold), _works(directions.get(f"{t}->back"), threshold)
        cells[f"back<->{t}"] = "yes" if a and b else "->" if a else "<-" if b else "-"
    cw, ccw = _works(directions.get("roll cw"), threshold), _works(directions.get("roll ccw"), threshold)
    cells["rotate cw<->ccw"] = "yes" if cw and ccw else "cw" if cw else "ccw" if ccw else "-"
    for u in UPRIGHT:
        if f"back->{u}" in directions:
            cells[f"back->{u}"] = "yes" if _works(directions[f"back->{u}"], threshold) else "-"
    return cells


def mean_directions(results: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Per direction, the mean over runs of the success rate (runs without trials left out)."""
    names = list(results[0]["directions"])
    out = {}
    for name in names:
        rates = [r["directions"][name]["rate"] for r in results if r["directions"].get(name, {}).get("rate") is not None]
        out[name] = {"runs": len(rates), "rate": float(np.mean(rates)) if rates else None,
                     "trials": sum(r["directions"][name]["trials"] for r in results),
                     "successes": sum(r["directions"][name]["successes"] for r in results)}
    return out


# ----------------------------------------------------------------------------- printing
ROWS = [("back<->right", "back ↔ right side", "back->right", "right->back"),
        ("back<->left", "back ↔ left side", "back->left", "left->back"),
        ("back<->belly", "back ↔ belly", "back->belly", "belly->back"),
        ("rotate cw<->ccw", "rotate cw ↔ ccw", "roll cw", "roll ccw"),
        ("back->sitting", "back → sitting", "back->sitting", None),
        ("back->standing", "back → standing", "back->standing", None)]
SYMBOL = {"->": "→", "<-": "←", "-": "–", "yes": "yes", "cw": "cw", "ccw": "ccw"}


def _rate(d: dict[str, Any] | None) -> str:
    if not d:
        return ""
    if d.get("rate") is None:
        return "n/a (0 trials)"
    if "runs" in d:
        return f"{d['rate']:.2f} ({d['successes']}/{d['trials']}, {d['runs']} runs)"
    return f"{d['rate']:.2f} ({d['successes']}/{d['trials']})"


def format_table(directions: dict[str, dict[str, Any]], cells: dict[str, str], title: str) -> str:
    lines = [title, "", "| test | result | a → b (cw) | b → a (ccw) |", "|---|---|---|---|"]
    for key, label, a, b in ROWS:
        if key not in cells:
            continue
        lines.append(f"| {label} | {SYMBOL[cells[key]]} | {_rate(directions.get(a))} | "
                     f"{_rate(directions.get(b)) if b else ''} |")
    return "\n".join(lines)


def _eval_job(args: tuple[Path, int, int, int | None, float, dict[str, Any]]) -> dict[str, Any]:
    path, trials, seed, max_steps, threshold, goto = args
    return evaluate_run(path, trials, seed, max_steps, threshold, goto=goto)


def cmd_evaluate(args: argparse.Namespace) -> int:
    if args.trials < 1:
        raise CliError(f"--trials must be >= 1, got {args.trials}")
    if args.max_steps is not None and args.max_steps < 1:
        raise CliError(f"--max-steps must be >= 1, got {args.max_steps}")
    if args.jobs < 1:
        raise CliError(f"--jobs must be >= 1, got {args.jobs}")
    if not 0.0 < args.threshold <= 1.0:
        raise CliError(f"--threshold must be in (0, 1], got {args.threshold}")
    if not getattr(args, "verbose", False):
        # Two INFO lines (connect/close) per trial would bury the table.
        logging.getLogger("hardware.sim.robot").setLevel(logging.WARNING)
    goto = goto_overrides([n for n in GOTO_FLAGS if getattr(args, f"goto_{n}".replace("-", "_"))])
    if args.goto_adapt_weight is not None:
        if not (math.isfinite(args.goto_adapt_weight) and args.goto_adapt_weight > 0):
            raise CliError(f"--goto-adapt-weight must be a finite number > 0, got {args.goto_adapt_weight}")
        goto["goto_adapt_weight"] = args.goto_adapt_weight
    if args.trace is not None:
        if len(args.runs) != 1:
            raise CliError(f"--trace follows one run, got {len(args.runs)}")
        test, trial = parse_trace(args.trace)
        t = trace_run(args.runs[0], test, trial, args.seed, args.max_steps, goto)
        print(json.dumps(t) if args.json else format_trace(t))
        return 0
    grids = {load_run(p).header["agent"]["config"]["grid"] for p in args.runs}  # bad input before any trial
    if len(grids) > 1:
        raise CliError(f"cannot average runs of different grids: {sorted(grids)}; evaluate them one by one")
    jobs = [(p, args.trials, args.seed, args.max_steps, args.threshold, goto) for p in args.runs]
    if args.jobs > 1 and len(jobs) > 1:
        with ProcessPoolExecutor(max_workers=min(args.jobs, len(jobs))) as pool:
            results = list(pool.map(_eval_job, jobs))
    else:
        results = [_eval_job(j) for j in jobs]
    out: dict[str, Any] = {"runs": results}
    if len(results) > 1:
        mean = mean_directions(results)
        out["mean"] = {"directions": mean, "table": table_cells(mean, args.threshold)}
    if args.json:
        print(json.dumps(out if len(results) > 1 else results[0]))
        return 0
    for r in results:
        print(format_table(r["directions"], r["table"],
                           f"go-to tests of {r['run']} (iteration {r['iteration']}, grid {r['grid']}), "
                           f"{r['trials']} trials each, judged by the simulator's ground truth"))
        print()
    if "mean" in out:
        print(format_table(out["mean"]["directions"], out["mean"]["table"],
                           f"mean success rate over {len(results)} runs"))
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("evaluate", help="go-to tests of a trained brain in the simulator (section 3.2.5)",
                       description="Run the go-to tests with the brain frozen; judge by ground truth.")
    p.add_argument("runs", nargs="+", type=Path, metavar="RUN_DIR", help="run directory (or checkpoint file)")
    p.add_argument("--trials", type=int, default=5, metavar="K", help="trials per test (default 5)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--max-steps", type=int, default=None, help="step limit of one go-to (default the brain's, 30)")
    p.add_argument("--threshold", type=float, default=0.5, help="success rate for a direction to count as working")
    p.add_argument("--jobs", type=int, default=1, help="runs evaluated in parallel (at most 2 on this machine)")
    for name in GOTO_FLAGS:  # one store_true flag per go-to setting, read back by cmd_evaluate
        p.add_argument(f"--goto-{name}", action="store_true", help=GOTO_HELP[name])
    p.add_argument("--goto-adapt-weight", type=float, default=None, metavar="K",
                   help="G3w: one of the go-to's own outcomes counts as K learned ones (goto_adapt_weight; "
                        "with G3, the brain's or --goto-adapt)")
    p.add_argument("--trace", metavar="TEST[:TRIAL]",
                   help="play one trial of one test (right, left, belly, cw, ccw, sitting; trial 0 unless "
                        "given) as the evaluation plays it, and print every go-to move: state, goal, the "
                        "posture sent (node, edge, settle, replay or landing), P_SA, masses, radius, where the body landed")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_evaluate)


if __name__ == "__main__":
    from server.cli import main

    sys.exit(main(["evaluate", *sys.argv[1:]]))
