"""An E-stop always holds: stop at every step of a resume and of the automatic recovery.

The real ``DynamixelRobot`` drives the emulated AX-12A bus on a pseudo-terminal. A hook in the
emulator fires the E-stop while the host waits for a chosen status reply, so the stop lands
at an exact point of the bus conversation (the host cannot send anything until the reply
comes); wrappers fire it just before or just after each awaited robot call. After the stop
no write may enable torque or set a goal, the daemon must stay stopped with every servo
limp and the marker on disk, and a person's resume after the stop must work.
"""
from __future__ import annotations

import asyncio
import contextlib
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from hardware.real_robot import DynamixelRobot
from server.persistence import ESTOP_NAME, Store, robot_identity
from server.run import make_agent
from server.runtime import CommandError, Runtime
from tests.emulators import EMULATED_TOML, ArduinoAccelEmulator, AX12Emulator, write_config
from tests.emulators.ax12 import PING, READ, WRITE
from tests.fakes import settings_for

ADDR_TORQUE, ADDR_GOAL = 24, 30


class HookedBus(AX12Emulator):
    """The emulated bus, with a hook run while the host waits for reply number ``at``."""

    def __init__(self, *a: Any, **kw: Any) -> None:
        super().__init__(*a, **kw)
        self.replies = 0
        self.at: int | None = None
        self.hook: Callable[[], None] | None = None
        self.trace: list[tuple[int, int]] = []  # (instruction, address) of each reply's request

    def _handle(self, pkt: bytes) -> None:
        self._request = (pkt[4], pkt[5] if len(pkt) > 6 else -1)
        super()._handle(pkt)

    def _reply(self, s: Any, error: int, params: bytes = b"") -> None:
        self.replies += 1
        self.trace.append(self._request)
        if self.hook is not None and self.replies == self.at:
            self.hook()
        super()._reply(s, error, params)


def motion_writes(bus: AX12Emulator, since: int) -> list[Any]:
    """Writes from index ``since`` on that enable torque or set a goal (either goal byte)."""
    with bus.lock:
        new = bus.writes[since:]

    def covers(w: Any, addr: int) -> bool:
        return w.address <= addr < w.address + len(w.data)
    return [w for w in new if (covers(w, ADDR_TORQUE) and w.data[ADDR_TORQUE - w.address])
            or covers(w, ADDR_GOAL) or covers(w, ADDR_GOAL + 1)]


def torques(bus: AX12Emulator) -> list[int]:
    with bus.lock:
        return [s.table[ADDR_TORQUE] for s in bus.servos.values()]


class Rig:
    """A hooked bus and an Arduino on ptys, the robot and a runtime over them, unplugged."""

    def __init__(self, tmp: Path, **settings: Any) -> None:
        import tomllib

        tmp.mkdir(parents=True, exist_ok=True)
        ids = [s["id"] for s in tomllib.loads(EMULATED_TOML.read_text())["servos"]]
        self.bus = HookedBus(ids, link_path=str(tmp / "ttyDXL"), speed_scale=20.0).start()
        self.accel = ArduinoAccelEmulator((0, -1000), link_path=str(tmp / "ttyACCEL")).start()
        cfg = write_config(tmp / "emulated.toml", self.bus.port, self.accel.port)
        self.bus.unplug()  # the servo bus is absent when the daemon starts
        self.robot = DynamixelRobot.from_config(cfg)
        s = settings_for(tmp / "data", grid="3x3", **{"fault_retries": 0, "t_move": 0.2, "t_rest": 0.1,
                                                       **settings})
        self.store = Store(s.data_dir)
        resume = self.store.open_run({"grid": s.grid, "robot": robot_identity(self.robot.info)})
        agent, agent_cfg = make_agent(s, self.robot.info, resume)
        self.runtime = Runtime(self.robot, agent, self.store, s, resume, agent_config=agent_cfg)
        self.boundary: int | None = None  # index in bus.writes at the instant of the stop
        self.stop_task: asyncio.Task[None] | None = None
        self.call_failed: BaseException | None = None  # the wrapped call raised instead of returning
        self.fell_into_fault = False  # the resume ended in a fault before the stop's point

    def close(self) -> None:
        self.bus.stop()
        self.accel.stop()

    # -- firing the E-stop ------------------------------------------------------------------
    def fire_from_bus_thread(self, loop: asyncio.AbstractEventLoop) -> None:
        """Run in the emulator thread while the host waits for a reply: stop, then go on."""
        started = threading.Event()

        def begin() -> None:
            self.stop_task = loop.create_task(self.runtime.stop())
            started.set()
        loop.call_soon_threadsafe(begin)
        assert started.wait(5)
        # the stop's first step (flag, epoch, permit) runs without an await, right after begin()
        for _ in range(500):
            if self.runtime.mode == "stopped":
                break
            threading.Event().wait(0.002)
        assert self.runtime.mode == "stopped"
        # The bus is held in this hook, so no torque-off can have returned: the marker must
        # appear anyway (the stop writes it in the same step that set the mode).
        for _ in range(50):  # 0.1 s, far less than a torque-off's bound (STOP_STEP_TIMEOUT)
            if (self.store.dir / ESTOP_NAME).exists():
                break
            threading.Event().wait(0.002)
        self.assert_marked()
        with self.bus.lock:
            self.boundary = len(self.bus.writes)

    def assert_marked(self) -> None:
        """The marker is on disk from the stop's first step, before torque-off returns, so a
        daemon killed at any later instant restarts stopped."""
        assert (self.store.dir / ESTOP_NAME).exists(), "E-stop marker not written before the first await"

    def fire_later(self, loop: asyncio.AbstractEventLoop, delay: float) -> None:
        loop.call_later(delay, lambda: loop.create_task(self.fire_in_loop()))

    async def fire_in_loop(self) -> None:
        """Stop from the event loop, between two awaits (no bus exchange is in flight)."""
        with self.bus.lock:
            self.boundary = len(self.bus.writes)
        self.stop_task = asyncio.get_running_loop().create_task(self.runtime.stop())
        await asyncio.sleep(0)  # the stop's first step runs now (and may cancel this very task)
        assert self.runtime.mode == "stopped"
        self.assert_marked()

    def wrap(self, obj: Any, name: str, when: str) -> None:
        """Fire once, just ``before`` or ``after`` the next ``obj.name()``."""
        orig = getattr(obj, name)

        async def wrapped(*a: Any, **kw: Any) -> Any:
            setattr(obj, name, orig)
            if when == "before":
                await self.fire_in_loop()
            try:
                result = await orig(*a, **kw)
            except BaseException as exc:
                self.call_failed = exc  # so "after" was never reached (run_trial runs it again)
                raise
            if when == "after":
                await self.fire_in_loop()
            return result
        setattr(obj, name, wrapped)

    async def check_stop_held(self, what: str, give_up_on_fault: bool = False) -> None:
        """After the stop fired: nothing moves, the daemon stays stopped, then resume works.

        ``give_up_on_fault``: a daemon that fell into a fault before the point (a bus read timed
        out on a loaded machine) will not reach it; stop waiting (run_trial runs it again)."""
        deadline = time.monotonic() + 60  # generous: a loaded CI machine is slow to get there
        while self.boundary is None and time.monotonic() < deadline:  # fires at the chosen point
            if give_up_on_fault and self.runtime.mode == "fault":
                self.fell_into_fault = True
            if self.call_failed is not None or self.fell_into_fault:
                break  # the point will not come
            await asyncio.sleep(0.01)
        assert self.stop_task is not None and self.boundary is not None, f"{what}: the stop never fired"
        await asyncio.wait_for(self.stop_task, 10)
        # let whatever was in flight finish: a connect, the loop's move, a recovery
        for _ in range(300):
            if not getattr(self.runtime, "_connecting", False) and "recover" not in self.runtime._tasks:
                break
            await asyncio.sleep(0.01)
        await asyncio.sleep(0.25)
        bad = motion_writes(self.bus, self.boundary)
        assert bad == [], f"{what}: {len(bad)} torque-on/goal write(s) after the E-stop: {bad[:3]}"
        assert self.runtime.mode == "stopped", what
        assert (self.store.dir / ESTOP_NAME).exists(), what
        if self.runtime._connected:
            assert torques(self.bus) == [0] * len(self.bus.servos), f"{what}: torque left on"
        # A person resumes after the stop: that one goes through.
        self.bus.hook = None
        await self.runtime.resume()
        assert self.runtime.mode == "learning", what
        assert not (self.store.dir / ESTOP_NAME).exists(), what
        with self.bus.lock:
            n = len(self.bus.writes)
        for _ in range(500):
            if motion_writes(self.bus, n):
                break
            await asyncio.sleep(0.01)
        assert motion_writes(self.bus, n), f"{what}: the resume after the stop did not move"


def resume_trace(tmp: Path) -> list[tuple[int, int]]:
    """The replies of one undisturbed resume from fault (connect) and the first iteration."""
    rig = Rig(tmp)

    async def go() -> list[tuple[int, int]]:
        await rig.runtime.start()
        assert rig.runtime.mode == "fault"
        rig.bus.replug()
        await rig.runtime.resume()
        n_connect = rig.bus.replies
        for _ in range(500):
            if rig.runtime.iteration >= 2:  # the first move, hold, rest and observe
                break
            await asyncio.sleep(0.01)
        await rig.runtime.shutdown()
        return rig.bus.trace[:n_connect] + [(-1, -1)] + rig.bus.trace[n_connect:]

    try:
        return asyncio.run(go())
    finally:
        rig.close()


def stop_points(trace: list[tuple[int, int]]) -> list[int]:
    """1-based reply numbers: the first and the last reply of each kind of bus step of the
    connect (ping, EEPROM, configure, torque on, state), then the first and the last reply of
    the first iteration (its move's live polls, hold, observe)."""
    def kind(req: tuple[int, int]) -> str:
        inst, addr = req
        if inst == PING:
            return "ping"
        if inst == READ:
            return {36: "positions", 0: "eeprom"}.get(addr, f"read{addr}")
        if inst == WRITE:
            return "torque" if addr == ADDR_TORQUE else "configure"
        return str(inst)

    split = trace.index((-1, -1))
    points: set[int] = set()
    by_kind: dict[str, list[int]] = {}
    for i, req in enumerate(trace[:split]):
        by_kind.setdefault(kind(req), []).append(i + 1)
    for idx in by_kind.values():
        points.update({idx[0], idx[-1]})
    if len(trace) > split + 1:
        points.update({split + 1, len(trace) - 1})
    return sorted(points)


@pytest.fixture(scope="module")
def points(tmp_path_factory: pytest.TempPathFactory) -> list[int]:
    trace = resume_trace(tmp_path_factory.mktemp("trace"))
    pts = stop_points(trace)
    assert len(pts) >= 10, pts  # ping, EEPROM, configure, torque on, ... and the first move
    return pts


TRIAL_ATTEMPTS = 3


def run_trial(tmp: Path, arm: Callable[[Rig, asyncio.AbstractEventLoop], None], what: str,
              via_recovery: bool = False) -> None:
    """One stop point. If the robot call a wrapper waits on raised, or the daemon fell into a
    fault before the point (on a loaded machine the emulated bus can time out a read), the point
    was never reached: that is no E-stop failure, so the trial runs again on a fresh rig, up to
    TRIAL_ATTEMPTS times. A stop that never fires for any other reason fails as before."""
    for attempt in range(1, TRIAL_ATTEMPTS + 1):
        rig = _trial_once(tmp / f"attempt-{attempt}", arm, what, via_recovery)
        if rig is None:
            return
        if attempt == TRIAL_ATTEMPTS:
            raise AssertionError(f"{what}: the stop never fired in {attempt} attempts; each time the call "
                                 f"before its point raised or the resume fell into a fault (last: "
                                 f"{rig.call_failed!r}, fault {rig.runtime.fault!r})")


def _trial_once(tmp: Path, arm: Callable[[Rig, asyncio.AbstractEventLoop], None], what: str,
                via_recovery: bool) -> Rig | None:
    """Run one trial; None when it held, the rig when its point was never reached because the
    call before it raised or the daemon fell into a fault first."""
    settings = {"fault_retries": 1, "fault_retry_s": 0.3} if via_recovery else {}
    rig = Rig(tmp, **settings)

    async def go() -> None:
        loop = asyncio.get_running_loop()
        try:
            await rig.runtime.start()
            assert rig.runtime.mode == "fault", rig.runtime.fault
            rig.bus.replug()
            rig.bus.replies = 0
            arm(rig, loop)
            if not via_recovery:
                with contextlib.suppress(CommandError):  # a resume the stop overtook says so
                    await rig.runtime.resume()
            await rig.check_stop_held(what, give_up_on_fault=not via_recovery)
        finally:
            await rig.runtime.shutdown()

    try:
        asyncio.run(go())
    except AssertionError:
        if rig.boundary is None and (rig.call_failed is not None or rig.fell_into_fault):
            return rig
        raise
    finally:
        rig.close()
    return None


def at_reply(k: int) -> Callable[[Rig, asyncio.AbstractEventLoop], None]:
    def arm(rig: Rig, loop: asyncio.AbstractEventLoop) -> None:
        rig.bus.at = k
        rig.bus.hook = lambda: rig.fire_from_bus_thread(loop)
    return arm


def around(path: str, when: str) -> Callable[[Rig, asyncio.AbstractEventLoop], None]:
    def arm(rig: Rig, loop: asyncio.AbstractEventLoop) -> None:
        obj: Any = rig.robot
        *parents, name = path.split(".")
        for p in parents:
            obj = getattr(obj, p)
        rig.wrap(obj, name, when)
    return arm


def test_stop_during_every_bus_step_of_a_resume(tmp_path: Path, points: list[int]) -> None:
    for k in points:
        run_trial(tmp_path / f"reply{k}", at_reply(k), f"stop at reply {k}")


# The points between the robot calls a resume from fault awaits (after cancelling the loop:
# accel.connect, bus.connect, bus.read_state), then those of the loop's first iteration.
# "before X" is also "after" the call that precedes X.
BETWEEN = [("accel.connect", "before"), ("bus.connect", "before"), ("bus.read_state", "before"),
           ("bus.read_state", "after"), ("move", "before"), ("hold", "before"), ("observe", "before")]


def test_stop_before_and_after_each_await_of_a_resume(tmp_path: Path) -> None:
    for path, when in BETWEEN:
        run_trial(tmp_path / f"{when}-{path}", around(path, when), f"stop {when} {path}")


def test_stop_at_each_step_of_the_automatic_recovery(tmp_path: Path, points: list[int]) -> None:
    run_trial(tmp_path / "sleep", lambda rig, loop: rig.fire_later(loop, 0.1),
              "stop while the recovery waits", via_recovery=True)
    for k in (points[len(points) // 2],):
        run_trial(tmp_path / f"r{k}", at_reply(k), f"recovery, stop at reply {k}", via_recovery=True)
    run_trial(tmp_path / "after-connect", around("bus.read_state", "after"),
              "recovery, stop right after the connect", via_recovery=True)
