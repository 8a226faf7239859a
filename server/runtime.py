"""The one object that owns the robot, the agent and the learning loop (thesis section 3.2.6).

Invariants:
- The agent is used from the event loop thread only, and ``agent.step`` and ``to_state`` are
  synchronous, so a command or a checkpoint at any await point sees a whole brain.
- One iteration: [move to the pending x_target for t_move, hold, rest t_rest] -> observe (x, g)
  -> ``agent.step`` (steps 2-7) -> commit the row and the checkpoint -> publish.
- A planned attempt the body did not carry out from where it was planned (restart, E-stop,
  fault, thermal rest: the body may have gone limp) is discarded with
  ``agent.discard_pending()``, so the brain never learns a transition that did not happen.
  A pause keeps torque on, so the attempt planned before it stays valid.
- The mode is derived from a few flags and the agent's go-to state, never stored twice:
  stopped > connecting > fault > paused > resting > goto > learning.
- An E-stop always holds (docs/daemon.md, "Safety guarantees"). ``stop()`` first bumps the stop
  epoch, sets the flag and revokes the robot's ``MotionPermit`` without an await; every resume
  (a person's or the automatic recovery) checks the epoch after each of its awaits and gives
  up if a stop came in between, and only its last, await-free step clears the stop and grants
  the permit again. Resumes are serialised by a lock and wait for a running stop to finish.
  So a resume clears a stop only if it started after that stop, and a backend that writes from
  a worker thread refuses torque-on and goal writes while the permit is revoked.
- Storage is best effort for everything but the learning commit: the event log and the E-stop
  marker never stop a state change; the condition is shown in status and health.
"""
from __future__ import annotations

import asyncio
import contextlib
import logging
import secrets
import sqlite3
import time
from typing import TYPE_CHECKING, Any, Callable

import numpy as np

from core.iteration import act, observe
from hardware.errors import CommunicationError, CuriosomError, SimulationDivergedError
from hardware.interlock import MotionPermit
from hardware.postures import NAMED_TILTS, NAMED_UP, named_reading, posture_names, thesis_routes
from hardware.robot import Robot
from hardware.thermal import RestRequired
from server import sdnotify
from server.hub import Hub
from server.persistence import IterationRow, Resume, Store, checkpoint_header, robot_identity
from server.settings import Settings

if TYPE_CHECKING:
    from brain import Agent

log = logging.getLogger(__name__)

MODES = ("learning", "paused", "goto", "resting", "connecting", "fault", "stopped")
RETRY_REST_S = 30.0  # longest wait before asking a resting robot again
MAX_DIVERGENCES = 3  # consecutive simulation divergences before we call it a fault
STOP_STEP_TIMEOUT = 1.0  # seconds hold or torque off may take at shutdown
CLOSE_TIMEOUT = 2.0  # ... and releasing the devices (the real robot closes bus and sensor)


class CommandError(CuriosomError):
    """A well-formed command that cannot be done in the current mode (HTTP 409)."""


class InvalidTargetError(CuriosomError, ValueError):
    """A go-to target outside this state space (HTTP 422)."""


def _floats(a: Any) -> list[float] | None:
    return None if a is None else [float(v) for v in np.asarray(a, dtype=float).ravel()]


def _int(v: Any) -> int | None:
    return None if v is None else int(v)


class Runtime:
    """Owns the loop; every front end (REST, websocket, viser) calls these methods."""

    def __init__(self, robot: Robot, agent: Agent, store: Store, settings: Settings,
                 resume: Resume, on_finished: Callable[[], None] | None = None,
                 agent_config: dict[str, Any] | None = None) -> None:
        self.robot = robot
        self.agent = agent
        # One id per daemon process: a page that sees a new one after a gap knows the daemon
        # (and its 3D view server) restarted, however short the gap was.
        self.boot = secrets.token_hex(8)
        self.store = store
        self.settings = settings
        self.hub = Hub(settings.ws_queue)
        self.on_finished = on_finished  # called once --iterations is reached
        self.agent_config = agent_config or {}  # for /api/config
        self.viser_url: str | None = None  # set when the 3D view is running
        self.geometry: dict[str, Any] = agent.space.describe()
        header = resume.header or {}
        self.iteration: int = int(header.get("iteration", 0))
        # The body was not where the attempt was planned (restarted, maybe reset or limp).
        agent.discard_pending()
        self._x_target: np.ndarray | None = None  # the planned move, executed next
        self._attempt_mode = "learn"  # brain mode ("learn"/"goto") of that planned attempt
        last = header.get("last") or {}
        self.state: int | None = _int(last.get("state"))
        self.goal: int | None = None
        self.g: list[float] | None = last.get("g")
        self._g3: float | None = last.get("g3")
        self._skills: tuple[tuple[Any, ...], dict[str, Any]] | None = None  # believed_skills's last answer
        # flags the mode is derived from
        self._paused = settings.paused
        self._stopped = False
        self._resting = False
        self.fault: str | None = None
        self._goto_last: dict[str, Any] | None = None  # outcome of the last go-to, for status
        self._published_mode: str | None = None
        self.phase = "idle"  # what the loop is doing right now: move/rest/observe/step/commit
        self._progress_at = time.monotonic()
        self._divergences = 0
        self._recoveries = 0  # automatic resumes since the last good iteration
        self._done_this_run = 0
        self._connected = False
        self._closed = False
        self._tasks: dict[str, asyncio.Task[None]] = {}
        self._wake = asyncio.Event()  # set whenever the loop may be able to run
        self._commit_lock = asyncio.Lock()  # agent.step + its commit vs. other checkpoints
        # E-stop interlock: see the module docstring.
        self._stop_epoch = 0  # bumped by every stop (and by shutdown)
        self._permit = MotionPermit()
        if hasattr(robot, "set_motion_permit"):  # every hardware.robot.Robot has it
            robot.set_motion_permit(self._permit)
        self._resume_lock = asyncio.Lock()  # one resume (person or recovery) at a time
        self._stops_running = 0
        self._no_stop_running = asyncio.Event()
        self._no_stop_running.set()
        self._connecting = False  # a connect (start, resume, recovery) is in progress

    # ----------------------------------------------------------------- derived state
    @property
    def mode(self) -> str:
        if self._stopped:
            return "stopped"
        if self._connecting:
            return "connecting"
        if self.fault is not None:
            return "fault"
        if self._paused:
            return "paused"
        if self._resting:
            return "resting"
        if self.agent.mode == "goto":
            return "goto"
        return "learning"

    @property
    def _runnable(self) -> bool:
        # resting runs too: the loop keeps asking the robot whether it may move again
        return self.mode in ("learning", "goto", "resting")

    def _changed(self) -> None:
        """Wake the loop and tell clients when the mode changed."""
        self._wake.set()
        mode = self.mode
        if mode != self._published_mode:
            self._published_mode = mode
            log.info("mode: %s", mode)
            self.hub.publish({"type": "status", **self.status()})

    def robot_identity(self) -> dict[str, Any]:
        return robot_identity(self.robot.info)

    def status(self) -> dict[str, Any]:
        info = self.robot.info
        try:
            health = self.robot.health()
        except Exception as exc:  # health is advisory; never let it break /api/status
            health = {"error": str(exc)}
        return {
            "mode": self.mode,
            "iteration": self.iteration,
            "state": self.state,
            "goal": self.goal,
            "g": self.g,
            "phase": self.phase,
            "fault": self.fault,
            "robot": {"kind": info.kind, "name": info.name, "servos": list(info.servo_names),
                      "tilt_axes": info.tilt_axes, "connected": self._connected, "health": health},
            "goto": self.agent.goto_info() or self._goto_last,
            "clients": len(self.hub),
            "storage": self.store.storage(),
        }

    def maps(self) -> dict[str, Any]:
        return {"geometry": self.geometry, **self.agent.maps()}

    def hello(self) -> dict[str, Any]:
        return {"type": "hello", "boot": self.boot, "status": self.status(),
                "geometry": self.geometry, "maps": self.agent.maps()}

    def metrics_since(self, since: int, limit: int = 10_000) -> list[dict[str, Any]]:
        return self.store.log.metrics_since(since, limit)

    def _stalled_s(self) -> float | None:
        """Seconds without progress while the loop should run and is past its limit, else None."""
        if self.mode not in ("learning", "goto"):
            return None
        stall = 10.0 + 5.0 * (self.settings.t_move + self.settings.t_rest)
        idle = time.monotonic() - self._progress_at
        return idle if idle >= stall else None

    def healthy(self) -> bool:
        """The watchdog's test: False when shutting down, or when the loop should be running
        but has made no progress for too long (a wedged bus call). A fault, an E-stop, a pause
        or a rest is not unhealthy here: a restart would not help them."""
        return not self._closed and self._stalled_s() is None

    def health(self) -> dict[str, Any]:
        """/api/health: ``ok`` only while learning (or in a go-to) with progress and storage."""
        mode, storage, stalled = self.mode, self.store.storage(), self._stalled_s()
        reasons = []
        if self._closed:
            reasons.append("shutting down")
        if mode == "fault":
            reasons.append(f"fault: {self.fault}")
        elif mode not in ("learning", "goto"):
            reasons.append(mode)
        if stalled is not None:
            reasons.append(f"no progress for {stalled:.0f} s in phase {self.phase}")
        if not storage["ok"]:
            reasons.append(f"storage: {storage['error']}")
        return {"ok": not reasons, "mode": mode, "phase": self.phase, "watchdog": self.healthy(),
                "reason": "; ".join(reasons) or None, "storage": storage}

    # ----------------------------------------------------------------- lifecycle
    async def start(self) -> None:
        """Connect the robot and start the loop, the live stream and the watchdog."""
        if self.store.estop_engaged:
            self._stopped = True
            self._permit.revoke()
            log.warning("the E-stop of an earlier run is still engaged: torque stays off until resume")
        await self._connect()
        # The data directory holds a checkpoint from the first second on, so a new run or one
        # started from --brain resumes as itself even if it dies before its first iteration.
        try:
            await self.checkpoint()
        except CommandError as exc:  # a disk that filled up since the start-up check
            log.error("%s", exc)
        self._spawn("loop", self._learn_loop())
        self._spawn("live", self._live_loop())
        interval = sdnotify.watchdog_interval()
        if interval:
            self._spawn("watchdog", self._watchdog_loop(interval))
        self._changed()
        sdnotify.notify("READY=1")

    def _spawn(self, name: str, coro: Any) -> None:
        self._tasks[name] = asyncio.get_running_loop().create_task(coro, name=f"curiosom-{name}")

    async def _connect(self) -> None:
        """Connect the robot; a failure becomes a fault. Shown as mode "connecting" meanwhile.

        If an E-stop is engaged when the connect returns (it may have come during it), torque
        goes off at once: connect() turns torque on where the backend does not check the permit.
        """
        self._connecting = True
        self.phase = "connect"
        self._changed()
        failed: Exception | None = None
        try:
            await self.robot.connect()
            self._connected = True
        except Exception as exc:
            failed = exc
        finally:
            self._connecting = False
            self.phase = "idle"
        if failed is not None:
            # Keep serving: the dashboard shows why, and resume retries the connection.
            self._set_fault(f"cannot connect the robot: {failed}")
            self._maybe_recover(failed)
        elif self._stopped:
            await self._bounded("torque off", self.robot.torque_off())
        self._changed()

    async def _cancel(self, name: str) -> None:
        task = self._tasks.pop(name, None)
        if task is None:
            return
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError, Exception):
            await task

    async def shutdown(self) -> None:
        """Abort the move, hold, checkpoint, torque off, release. Idempotent; bounded in time."""
        if self._closed:
            return
        self._closed = True
        self._stop_epoch += 1  # a resume in flight gives up
        sdnotify.notify("STOPPING=1")
        for name in ("recover", "loop", "live", "watchdog"):
            await self._cancel(name)
        # hold() writes goal := present, which switches an AX-12A's torque back on: not after
        # an E-stop or a fault, whose torque off must stand.
        if self._connected and not self._stopped and self.fault is None:
            await self._bounded("hold", self.robot.hold())
        try:
            await self.checkpoint()
        except Exception:
            log.exception("final checkpoint failed")
        self._permit.revoke()  # after the hold: from here on, only torque off
        await self._bounded("torque off", self.robot.torque_off())
        log.info("torque off")
        await self._bounded("close", self.robot.close(), CLOSE_TIMEOUT)
        self._connected = False
        self.hub.close_all()
        self.store.close()
        log.info("runtime stopped at iteration %d", self.iteration)

    async def _bounded(self, what: str, coro: Any, timeout: float = STOP_STEP_TIMEOUT) -> None:
        try:
            await asyncio.wait_for(coro, timeout)
        except Exception as exc:
            log.error("%s failed: %s", what, exc or type(exc).__name__)

    # ----------------------------------------------------------------- commands
    def _require_alive(self, what: str) -> None:
        if self._closed:
            raise CommandError("the daemon is shutting down")
        if self._stopped or self.fault is not None:
            raise CommandError(f"cannot {what} while {self.mode}; resume first")

    def pause(self) -> None:
        self._require_alive("pause")
        self._paused = True
        self._changed()

    async def resume(self) -> None:
        """Continue learning; after stop or fault, reconnect the robot (torque on) first.

        An E-stop pressed at any moment of a resume wins: the resume then raises CommandError
        and the daemon stays stopped with torque off.
        """
        await self._resume(self._stop_epoch, only_from_fault=False)

    async def _resume(self, epoch: int, only_from_fault: bool) -> None:
        """Resume as if asked when the stop epoch was ``epoch`` (a later stop wins)."""
        if self._closed:
            raise CommandError("the daemon is shutting down")
        if self.mode == "resting":
            raise CommandError("servos are cooling down; learning resumes by itself")
        async with self._resume_lock:
            await self._no_stop_running.wait()  # a stop that is still turning torque off
            self._check_epoch(epoch)
            if only_from_fault and self.mode != "fault":
                return  # the automatic recovery only resumes from a fault, never from a stop
            if self._stopped or self.fault is not None:
                await self._cancel("loop")
                self._check_epoch(epoch)
                if self.fault is not None:
                    # The devices may be gone: release and open them again (torque on).
                    if self._connected:
                        await self._bounded("close", self.robot.close(), CLOSE_TIMEOUT)
                        self._connected = False
                        self._check_epoch(epoch)
                    self.fault = None
                    await self._connect()
                    self._check_epoch(epoch)
                    if self.fault is not None:
                        self._changed()
                        raise CommandError(self.fault)
                # No await from here on: a stop cannot come in between.
                # After torque off the body may have collapsed: the planned attempt is void. The
                # next move re-enables torque (an AX-12A does so on a goal-position write).
                self._discard_attempt()
                self._stopped = False
                self._divergences = 0
                self._permit.grant()
                self.store.set_estop(False)
                self.store.event("resume", "after stop/fault")
            self._paused = False
            self._goto_last = None
            self._progress_at = time.monotonic()
            self._ensure_loop()
            self._changed()

    def _check_epoch(self, epoch: int) -> None:
        """After an await of a resume: give up if an E-stop (or shutdown) came meanwhile."""
        if self._closed:
            raise CommandError("the daemon is shutting down")
        if self._stop_epoch != epoch:
            raise CommandError("the E-stop was pressed during the resume: still stopped, torque off")

    def _ensure_loop(self) -> None:
        task = self._tasks.get("loop")
        if task is None or task.done():
            self._spawn("loop", self._learn_loop())

    async def stop(self) -> None:
        """E-stop: abort the move and turn torque off now; learning stays stopped until resume.

        Takes effect before its first await and completes whatever the disk does.
        """
        self._stop_epoch += 1
        self._stopped = True
        self._permit.revoke()
        # The marker's name before anything else (a rename, no fsync): a daemon that dies from
        # here on, even before torque-off returns, restarts stopped. Made durable below.
        self.store.set_estop(True, "E-stop", durable=False)
        if self._closed:  # shutting down turns torque off anyway; keep the stop for the restart
            self.store.set_estop(True, "E-stop during shutdown")
            return
        self._stops_running += 1
        self._no_stop_running.clear()
        try:
            # Cancel, then torque off at once, then wait for the loop to unwind (it may be
            # finishing a commit): once cancelled the loop makes no robot call.
            task = self._tasks.pop("loop", None)
            if task is not None:
                task.cancel()
            await self._bounded("torque off", self.robot.torque_off())
            self._changed()
            if task is not None:
                with contextlib.suppress(asyncio.CancelledError, Exception):
                    await task
            self.agent.stop_goto()
            self.phase = "idle"
            self.store.set_estop(True, "E-stop")
            self.store.event("stop", "e-stop")
            log.warning("E-stop: torque off")
        finally:
            self._stops_running -= 1
            if not self._stops_running:
                self._no_stop_running.set()

    async def checkpoint(self) -> dict[str, Any]:
        """Write the checkpoint now (also done after every iteration)."""
        async with self._commit_lock:
            header, arrays = self._snapshot()
            try:
                await self._commit(None, header, arrays)
            except (OSError, sqlite3.Error) as exc:
                raise CommandError(f"checkpoint not written: {exc}") from exc
        return {"iteration": self.iteration, "path": str(self.store.checkpoint_path),
                "bytes": self.store.last_checkpoint_bytes,
                "seconds": round(self.store.last_checkpoint_s, 6)}

    def resolve_target(self, state: int | None = None, k: list[int] | None = None,
                       posture: str | None = None) -> int:
        """A go-to target given as state index, grid position k (1-based) or named posture."""
        space = self.agent.space
        if state is not None:
            if not 0 <= state < space.n:
                raise InvalidTargetError(f"state {state} is outside 0..{space.n - 1}")
            return int(state)
        if k is not None:
            try:
                return int(space.index_of_k(list(k)))
            except ValueError as exc:
                raise InvalidTargetError(str(exc)) from exc
        if posture is not None:
            sphere = bool(getattr(space, "full_sphere", False))
            if posture not in NAMED_UP:
                raise InvalidTargetError(f"unknown posture {posture!r}; known: {sorted(posture_names(3 if sphere else 2))}")
            if not sphere and posture not in NAMED_TILTS:
                raise InvalidTargetError(f"posture {posture!r} needs the full-sphere state space of a 3-axis "
                                         f"body (--tilt-axes 3): a 2-axis sensor cannot tell it from sitting")
            # A full-sphere grid (3-axis body, L7) reads the posture's up vector, head up or down.
            tilt = np.asarray(named_reading(posture, 3 if sphere else 2), dtype=float)
            # A g3 layer keeps the current stretch: the posture names only the tilt.
            g3 = (self._g3 if self._g3 is not None else 0.0) if space.dim_g == 3 else None
            g = space.global_from_sensors(tilt, g3)
            index, _ = space.state_of(g)
            return int(index)
        raise InvalidTargetError("give one of state, k or posture")

    def believed_skills(self) -> dict[str, Any]:
        """What the brain believes of the thesis's go-to tests (section 5.3.3): per test, the
        probability that go-to reaches each leg's named posture from the previous one within the
        step limit, on the P_SA of now (``Agent.goto_plan``, as a go-to by name would aim), and
        for a route of several legs their product. A path counts only if every attempt on it
        succeeds (the preview's p(reach)): the success model does not know where a miss leads.
        With G6 each test also says, per leg, the recorded hops its go-to starts on (``hops``) and
        whether every leg has them (``recorded``). Nothing moves and nothing is learnt; the body's own answer is ``curiosom evaluate``'s."""
        agent = self.agent
        # The belief changes only when the brain steps: one computation per brain iteration, so
        # polling clients (or a page hammering this unauthenticated GET) cannot keep the event
        # loop busy with value iterations (~70 ms each on a 100x100 grid).
        key = (agent, agent.iteration, self._g3)
        if self._skills is not None and self._skills[0] == key:
            return self._skills[1]
        steps = int(agent.config.goto_max_steps)
        routes = thesis_routes()
        names = sorted({n for r in routes.values() for n in r})
        states = {n: self.resolve_target(posture=n) for n in names}
        reach: dict[int, np.ndarray] = {}

        def leg(a: str, b: str) -> float:
            t = states[b]
            if t not in reach:
                reach[t] = agent.goto_plan(t, steps)[1]
            return float(reach[t][states[a]])

        tests = []
        for name, route in routes.items():
            legs = [leg(a, b) for a, b in zip(route, route[1:])]
            test = {"name": name, "route": list(route), "legs": legs, "p": float(np.prod(legs)),
                    "visited": all(bool(agent.visits[states[n]] > 0) for n in route)}
            if agent.config.goto_landings:
                # G6: per leg the recorded hops its go-to starts on (None: none recorded); on
                # learner-goto-landings' seeds 0-9 a go-to that started on one arrived 0.89 of
                # the time (630 go-tos), one with none never (70), whatever P_SA believed.
                hops = [agent.recorded_route(states[a], states[b]) for a, b in zip(route, route[1:])]
                test["hops"] = hops
                test["recorded"] = all(h is not None for h in hops)
            tests.append(test)
        out = {"iteration": self.iteration, "max_steps": steps, "states": states, "tests": tests}
        self._skills = (key, out)
        return out

    def goto(self, target: int, max_steps: int | None = None) -> dict[str, Any]:
        """Freeze the hyperSOM and follow the go-to policy to ``target`` (thesis 3.2.5).

        Runs until the target is reached, the step limit is hit or it is cancelled; then the
        runtime pauses there, so what was reached can be looked at. A new go-to replaces one
        that is running.
        """
        self._require_alive("go to a state")
        if self.mode == "resting":
            raise CommandError("servos are cooling down; try again later")
        if not 0 <= target < self.agent.space.n:
            raise InvalidTargetError(f"state {target} is outside 0..{self.agent.space.n - 1}")
        info = self.agent.start_goto(int(target), max_steps)
        self.store.event("goto", f"target {target}, max_steps {info['max_steps']}")
        self._goto_last = None
        self._paused = False
        self._changed()
        return info

    def cancel_goto(self) -> None:
        if self.agent.mode != "goto":
            raise CommandError("no go-to is running")
        info = self.agent.goto_info()
        self.agent.stop_goto()
        self._goto_last = {**info, "done": True, "cancelled": True} if info else None
        self.store.event("goto", "cancelled")
        self._paused = True  # stay where we are, like a finished go-to
        self._changed()

    def _discard_attempt(self) -> None:
        self.agent.discard_pending()
        self._x_target = None
        self._attempt_mode = "learn"
        self.goal = None

    # ----------------------------------------------------------------- the loop
    async def _wait_runnable(self) -> None:
        while not self._runnable:
            self.phase = "idle"
            self._wake.clear()
            await self._wake.wait()
        self._progress_at = time.monotonic()

    def _mark(self, phase: str) -> None:
        self.phase = phase
        self._progress_at = time.monotonic()

    async def _learn_loop(self) -> None:
        try:
            while True:
                await self._wait_runnable()
                try:
                    await self._iterate()
                    self._divergences = self._recoveries = 0
                except RestRequired as exc:
                    await self._rest_for(exc)
                    continue
                except SimulationDivergedError as exc:
                    # The simulation reset itself; redo the same move from the reset body.
                    self._divergences += 1
                    self.store.event("diverged", str(exc))
                    log.warning("simulation diverged (%d in a row): %s", self._divergences, exc)
                    if self._divergences >= MAX_DIVERGENCES:
                        raise
                    continue
                if self.settings.iterations and self._done_this_run >= self.settings.iterations:
                    log.info("reached --iterations %d", self.settings.iterations)
                    self._paused = True
                    self._changed()
                    if self.on_finished:
                        self.on_finished()
                    return
        except asyncio.CancelledError:
            raise
        except Exception as exc:
            log.exception("learning loop fault")
            self._set_fault(f"{type(exc).__name__}: {exc}")
            await self._bounded("torque off", self.robot.torque_off())
            self._maybe_recover(exc)

    def _maybe_recover(self, exc: BaseException) -> None:
        """A lost or noisy bus (not a servo fault, not a bug) is retried a few times by itself.

        Long unattended runs should survive a USB hiccup; an E-stop in the meantime wins,
        because the retry only resumes from "fault".
        """
        if self._closed or self._stopped or not isinstance(exc, (CommunicationError, OSError)):
            return
        if self._recoveries >= self.settings.fault_retries or "recover" in self._tasks:
            return
        delay = self.settings.fault_retry_s * 2 ** self._recoveries
        self._recoveries += 1
        epoch = self._stop_epoch  # an E-stop after this fault cancels the retry
        log.warning("trying to resume by itself in %.0f s (attempt %d of %d)", delay,
                    self._recoveries, self.settings.fault_retries)

        async def recover() -> None:
            await asyncio.sleep(delay)
            self._tasks.pop("recover", None)
            if self.mode != "fault" or self._closed or self._stop_epoch != epoch:
                return
            self.store.event("recover", f"attempt {self._recoveries}")
            try:
                await self._resume(epoch, only_from_fault=True)
            except CommandError as exc:  # a failed connect schedules the next try itself
                log.warning("automatic resume did not succeed: %s", exc)
            except Exception:  # never "Task exception was never retrieved"
                log.exception("automatic resume failed")

        self._spawn("recover", recover())

    def _set_fault(self, detail: str) -> None:
        self.fault = detail
        self.phase = "idle"
        self.store.event("fault", detail)
        self._changed()

    def _end_rest(self) -> None:
        if self._resting:  # the robot accepted a move again: the rest is over
            self._resting = False
            self._changed()

    async def _iterate(self) -> None:
        s = self.settings
        x_sent: np.ndarray | None = None
        if self._x_target is not None:  # steps 8-11 (core.iteration, shared with lab.train)
            x_sent = await act(self.robot, self._x_target, s.t_move, s.t_rest, self._mark, self._end_rest)
        obs, g = await observe(self.robot, self.agent.space, self._mark)  # step 1
        # Step and commit under one lock: a checkpoint of iteration n is never written before
        # row n (the recovery rule depends on that order), not even by POST /api/checkpoint.
        async with self._commit_lock:
            self._mark("step")
            res, row = self._learn(obs, g, x_sent)
            header, arrays = self._snapshot()
            self._mark("commit")
            await self._commit(row, header, arrays)
        self._done_this_run += 1
        self._mark("publish")
        self.hub.publish({
            "type": "iteration", "iteration": self.iteration, "state": self.state,
            "prev_state": row.s_i, "goal": row.s_g, "next_goal": self.goal,
            "success": row.success, "mode": self.mode, "attempt_mode": row.mode, "g": self.g,
            "goto": res.goto,
            "maps": self.agent.maps(), "metrics": row.metrics,
            "checkpoint": {"bytes": self.store.last_checkpoint_bytes,
                           "seconds": round(self.store.last_checkpoint_s, 6)}})
        if res.goto is not None and res.goto.get("done"):
            why = "reached" if res.goto.get("reached") else "step limit"
            log.info("go-to %s ended: %s after %s steps", res.goto.get("target"), why, res.goto.get("steps"))
            self.store.event("goto", f"target {res.goto.get('target')} ended: {why}")
            self._changed()

    def _learn(self, obs: Any, g: np.ndarray, x_sent: np.ndarray | None) -> tuple[Any, IterationRow]:
        """agent.step (steps 2-7) and everything that follows from it, without an await."""
        res = self.agent.step(obs.x, g)
        attempt_mode, self._attempt_mode = self._attempt_mode, str(res.mode)
        self.iteration = int(res.iteration)
        self.state = _int(res.state)
        self.goal = _int(res.next_goal)
        self.g = _floats(g)
        self._g3 = None if obs.g3 is None else float(obs.g3)
        self._x_target = np.asarray(res.x_target, dtype=float)
        metrics = self.agent.metrics()
        row = IterationRow(
            iteration=self.iteration, time=time.time(), s_i=_int(res.prev_state), s_g=_int(res.goal),
            s_f=int(res.state), success=None if res.success is None else bool(res.success),
            x_try=_floats(x_sent), x_reached=_floats(obs.x) or [], g=self.g or [],
            reward_s=_opt_float(res.reward_s), reward_sa=_opt_float(res.reward_sa),
            reward=_opt_float(res.reward), mode=attempt_mode, metrics=metrics)
        if res.goto is not None and res.goto.get("done"):
            # The brain ended the go-to (reached or step limit). Stay there, paused, so what
            # was reached can be seen; resume learns again. Set before any await: the brain
            # already left go-to mode, and status must never show "learning" in between.
            self._goto_last = dict(res.goto)
            self._paused = True
        return res, row

    async def _commit(self, row: IterationRow | None, header: dict[str, Any],
                      arrays: dict[str, np.ndarray]) -> None:
        """Row then checkpoint, on a worker thread; a cancel (E-stop, SIGTERM) lets it finish."""
        fut = asyncio.ensure_future(asyncio.to_thread(self.store.commit, row, header, arrays))
        try:
            await asyncio.shield(fut)
        except asyncio.CancelledError:
            await fut  # a few ms; a row without its checkpoint would be dropped at restart
            raise

    def _snapshot(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        agent_header, arrays = self.agent.to_state()
        header = checkpoint_header(agent_header, iteration=self.iteration, grid=self.settings.grid,
                                   robot=self.robot_identity(),
                                   last={"state": self.state, "g": self.g, "g3": self._g3})
        return header, {k: np.asarray(v) for k, v in arrays.items()}

    async def _rest_for(self, exc: RestRequired) -> None:
        """The robot refused the move to let its servos cool (hardware.thermal): wait, retry.

        The robot itself holds or turns torque off meanwhile.
        """
        d = exc.decision
        wait = RETRY_REST_S if d.resume_at is None else d.resume_at - time.monotonic()
        # resume_at is on the robot's monotonic clock; the cap bounds a clock mix-up.
        wait = min(max(wait, 0.5), RETRY_REST_S)
        if not self._resting:
            log.warning("robot needs rest (%s): %s", d.action, d.reason)
            self.store.event("rest", f"{d.action}: {d.reason}")
        self._resting = True
        # The body may go limp meanwhile, so the brain must not learn the attempt; the move is
        # still tried again, and its outcome is a plain observation (first turn).
        self.agent.discard_pending()
        self._attempt_mode = "learn"
        self._changed()
        self._mark("resting")
        await asyncio.sleep(wait)  # then the loop's next move asks the robot again

    async def _live_loop(self) -> None:
        period = 1.0 / self.settings.live_hz
        loop = asyncio.get_running_loop()
        next_t = loop.time()
        warned = False
        while True:
            next_t += period
            await asyncio.sleep(max(0.0, next_t - loop.time()))
            if not len(self.hub):
                continue
            try:
                sample = self.robot.live()
                g = self.agent.space.global_from_sensors(sample.tilt, self._g3)
            except Exception as exc:
                if not warned:
                    log.warning("live sample failed: %s", exc)
                    warned = True
                continue
            self.hub.publish({"type": "live", "t": float(sample.t), "g": _floats(g),
                              "tilt": _floats(sample.tilt), "joints": _floats(sample.joints)})

    async def _watchdog_loop(self, interval: float) -> None:
        # Pinging from the event loop proves it is not blocked; healthy() adds "loop not stuck".
        while True:
            if self.healthy():
                sdnotify.notify("WATCHDOG=1")
            else:
                log.error("learning loop made no progress in phase %r; withholding watchdog", self.phase)
            await asyncio.sleep(interval)


def _opt_float(v: Any) -> float | None:
    return None if v is None else float(v)
