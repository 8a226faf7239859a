"""The default robot: a MuJoCo Bioloid (or any body following docs/sim.md) behind ``Robot``.

Servos are AX-12A-like position actuators (torque limited, speed limited by back-EMF damping);
the accelerometer is sampled at 100 Hz with noise and impulse peaks and passed through the same
filter chain as the real device (``hardware.sensor``). Physics is stepped in chunks with
``mj_step(nstep=...)`` so the fast mode adds little Python per simulated second.
"""
from __future__ import annotations

import asyncio
import copy
import logging
import math
import time
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from hardware.errors import BadConfigError, DeviceNotConnectedError
from hardware.preprocess import (
    ServoSpec,
    rad_to_ticks,
    stretch_g3,
    ticks_to_rad,
    ticks_to_x,
    x_to_ticks,
)
from hardware.robot import LiveSample, Observation, Robot, RobotInfo
from hardware.sensor import TiltFilter
from hardware.sim.bioloid import LEG_SERVOS, leg_postures_x
from hardware.sim.model import BIOLOID_XML, SAMPLE_HZ, load_body, servo_specs
from hardware.sim.truth import classify_posture, ground_truth

log = logging.getLogger(__name__)

ONE_G_COUNTS = 1000.0  # raw counts per g (thesis section 2.3.2)
PACED_CHUNK_S = 0.02  # paced mode: physics between two wall-clock checks
_STATE = mujoco.mjtState.mjSTATE_INTEGRATION
_BADQACC = int(mujoco.mjtWarning.mjWARN_BADQACC)
_BADQVEL = int(mujoco.mjtWarning.mjWARN_BADQVEL)
_BADQPOS = int(mujoco.mjtWarning.mjWARN_BADQPOS)
_NOISE_BLOCK = 4096  # sensor samples of noise drawn per RNG refill
# Anything faster than this (rad/s or m/s) is an explosion, not a movement of a 1.6 kg robot.
_MAX_SPEED = 500.0


def _back_quat(model: mujoco.MjModel, data: mujoco.MjData, root_body: int, site_id: int) -> np.ndarray:
    """Root orientation that lays the body on its back: the sensor's y axis points down.

    Back is tilt (0, -1) (thesis Fig 3.2): world up = -y of the sensor. The head (sensor z)
    points along world -x.
    """
    mujoco.mj_resetData(model, data)
    mujoco.mj_kinematics(model, data)
    r_root = data.xmat[root_body].reshape(3, 3)
    r_site = data.site_xmat[site_id].reshape(3, 3)
    r_rel = r_root.T @ r_site  # site in root coordinates
    r_world_site = np.array([[0.0, 0.0, -1.0], [1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    r_world_root = r_world_site @ r_rel.T
    q = np.empty(4)
    mujoco.mju_mat2Quat(q, r_world_root.flatten())
    return q


class SimRobot(Robot):
    """MuJoCo robot. ``paced=True`` follows the wall clock (``t_scale`` sim seconds per second).

    Model variants for robustness checks: ``kp`` (N m/rad), ``damping`` (N m s/rad) and
    ``friction`` (sliding friction of every geom) override the model's values when given.
    ``start``: "back" lays a free-floating body on its back, "model" keeps the MJCF's initial
    pose (keyframe "start" if it has one); default "back" for the Bioloid, "model" otherwise.
    """

    def __init__(
        self,
        model_path: str | Path | None = None,
        *,
        paced: bool = False,
        tilt_axes: int = 2,
        remove_arm: str | None = None,
        torque_limit: float = 1.5,
        seed: int = 0,
        timestep: float = 0.005,
        t_scale: float = 1.0,
        kp: float | None = None,
        damping: float | None = None,
        friction: float | None = None,
        tilt_lam: float = 0.8,
        noise_g: float = 0.01,
        peak_prob: float = 0.01,
        k_candidates: int = 4,
        settle_s: float = 1.0,
        start: str | None = None,
    ) -> None:
        if tilt_axes not in (2, 3):
            raise BadConfigError(f"tilt_axes must be 2 or 3, got {tilt_axes}")
        if not (torque_limit > 0 and math.isfinite(torque_limit)):
            raise BadConfigError(f"torque_limit must be a positive number of N m, got {torque_limit}")
        if not (0 < timestep <= 0.02):
            raise BadConfigError(f"timestep must be in (0, 0.02] s, got {timestep}")
        if not t_scale > 0:
            raise BadConfigError(f"t_scale must be positive, got {t_scale}")
        if not (noise_g >= 0 and 0 <= peak_prob <= 1 and k_candidates >= 1 and settle_s >= 0):
            raise BadConfigError(
                f"sensor/settle options out of range: noise_g={noise_g} (>= 0), peak_prob={peak_prob} "
                f"(0..1), k_candidates={k_candidates} (>= 1), settle_s={settle_s} (>= 0)")
        self.body = load_body(model_path, remove_arm=remove_arm)
        self.model_path: Path = self.body.path
        self.model: mujoco.MjModel = self.body.model
        m = self.model
        m.opt.timestep = timestep
        m.actuator_forcelimited[:] = 1
        m.actuator_forcerange[:] = [-torque_limit, torque_limit]
        if kp is not None:
            m.actuator_gainprm[:, 0] = kp
            m.actuator_biasprm[:, 1] = -kp
        if damping is not None:
            m.dof_damping[self.body.joint_dof] = damping
        if friction is not None:
            m.geom_friction[:, 0] = friction
        self.specs: list[ServoSpec] = servo_specs(self.body)
        names = set(self.body.servo_names)
        self._leg_idx = np.array([self.body.servo_names.index(n) for n in LEG_SERVOS if n in names])
        has_g3 = all(n in names for n in LEG_SERVOS)
        if has_g3:
            self._y1, self._y0 = leg_postures_x()
        is_bioloid = self.model_path.resolve() == BIOLOID_XML.resolve()
        self.start = start or ("back" if is_bioloid else "model")
        if self.start not in ("back", "model"):
            raise BadConfigError(f"start must be 'back' or 'model', got {self.start!r}")
        arm = f", {remove_arm} arm removed" if remove_arm else ""
        self.info = RobotInfo(
            name=f"sim:{self.model_path.stem}{arm}",
            servo_names=self.body.servo_names,
            tilt_axes=tilt_axes,
            has_g3=has_g3,
            kind="sim",
        )
        self.paced, self.t_scale, self.seed = paced, t_scale, seed
        self.tilt_lam, self.noise_g, self.peak_prob, self.k = tilt_lam, noise_g, peak_prob, k_candidates
        self.settle_s = settle_s
        self.data = mujoco.MjData(m)
        # One mj_step call may cover at most the history ring's span, less a sample of margin.
        self._max_chunk = max(1, int((self.body.accel_history_n - 2) / SAMPLE_HZ / timestep))
        self._g = float(np.linalg.norm(m.opt.gravity)) or 9.81
        self._qadr = self.body.joint_qpos
        self._dadr = self.body.joint_dof
        self._state = np.empty(mujoco.mj_stateSize(m, _STATE))
        self._connected = False
        self._torque = False
        self._divergences = 0
        self._steps = 0
        self._filter = TiltFilter(axes=tilt_axes, lam=tilt_lam, stack=int(SAMPLE_HZ))
        self._unread_t = 0.0  # sim time from which history samples are not yet filtered
        self._noise = np.empty((0, k_candidates, tilt_axes))
        self._noise_pos = 0
        self._rng = np.random.default_rng(seed)
        self._wall0 = 0.0
        self._sim0 = 0.0
        self._start_qpos = self._initial_qpos()

    # ----- setup -----
    def _initial_qpos(self) -> np.ndarray:
        m, d = self.model, self.data
        key = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_KEY, "start")
        if self.start == "model":
            if key >= 0:
                mujoco.mj_resetDataKeyframe(m, d, key)
            else:
                mujoco.mj_resetData(m, d)
            return d.qpos.copy()
        root = self.body.site_body
        while m.body_parentid[root] != 0:
            root = int(m.body_parentid[root])
        j = int(m.body_jntadr[root])
        if j < 0 or m.jnt_type[j] != mujoco.mjtJoint.mjJNT_FREE:
            raise BadConfigError(f"{self.model_path.name}: start='back' needs a free-floating body")
        quat = _back_quat(m, d, root, self.body.site_id)
        qpos = m.qpos0.copy()
        a = int(m.jnt_qposadr[j])
        qpos[a + 3:a + 7] = quat
        # Put the lowest point (by bounding spheres, conservative) just above the floor;
        # the settle in connect() lets it come to rest.
        d.qpos[:] = qpos
        mujoco.mj_kinematics(m, d)
        robot_geoms = [g for g in range(m.ngeom) if m.geom_bodyid[g] != 0]
        low = min(d.geom_xpos[g][2] - m.geom_rbound[g] for g in robot_geoms)
        qpos[a + 2] += 0.002 - low
        return qpos

    def _check_connected(self) -> None:
        if not self._connected:
            raise DeviceNotConnectedError(f"{self.info.name}: call connect() first")

    # ----- Robot -----
    async def connect(self) -> None:
        """Power on: start from the initial pose (also on a reconnect), torque on, settle."""
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        d.qpos[:] = self._start_qpos
        d.ctrl[:] = d.qpos[self._qadr]  # goal = present: the servos hold the start pose
        mujoco.mj_forward(m, d)
        self._rng = np.random.default_rng(self.seed)
        self._filter = TiltFilter(axes=self.info.tilt_axes, lam=self.tilt_lam, stack=int(SAMPLE_HZ))
        self._noise, self._noise_pos = self._noise[:0], 0
        self._unread_t = float(d.time)
        self._divergences = 0
        self._warnings = self._bad_warnings()
        self._steps = 0
        self._set_torque(True)
        self._connected = True
        self._mark_stable()
        self._wall0, self._sim0 = time.monotonic(), d.time
        self._step(int(round(self.settle_s / m.opt.timestep)))
        self._wall0, self._sim0 = time.monotonic(), d.time
        log.info("%s connected: %d servos, tilt_axes=%d, paced=%s", self.info.name,
                 self.info.dim_x, self.info.tilt_axes, self.paced)

    async def close(self) -> None:
        if self._connected:
            self._set_torque(False)
            self._connected = False
            log.info("%s closed after %.1f s simulated", self.info.name, self.data.time)

    async def observe(self) -> Observation:
        self._check_connected()
        d = self.data
        q = d.qpos[self._qadr]
        x = ticks_to_x(np.rint(rad_to_ticks(q)), self.specs)  # present position as the bus reports it
        g3 = stretch_g3(x[self._leg_idx], self._y1, self._y0) if self.info.has_g3 else None
        extra = ground_truth(d, self.body.site_id)
        extra["posture"] = classify_posture(extra)
        extra["divergences"] = self._divergences
        return Observation(x=x, tilt=self._flush_sensor().read(), g3=g3, joints=q.copy(), t=float(d.time),
                           extra=extra)

    async def move(self, x: np.ndarray, t_move: float) -> np.ndarray:
        self._check_connected()
        x = np.asarray(x, dtype=float)
        if x.shape != (self.info.dim_x,):
            raise ValueError(f"posture x must have shape ({self.info.dim_x},), got {x.shape}")
        ticks = x_to_ticks(x, self.specs)  # raises ValueError on NaN/inf (clamp_x)
        self.data.ctrl[:] = ticks_to_rad(ticks)  # MuJoCo clamps to ctrlrange itself
        self._set_torque(True)  # writing a goal position enables torque on an AX-12A
        await self._run(t_move)
        return ticks_to_x(ticks, self.specs)

    async def hold(self) -> None:
        """Goal := present position, in whole ticks as the servo would store it."""
        self._check_connected()
        present = np.rint(rad_to_ticks(self.data.qpos[self._qadr]))
        self.data.ctrl[:] = ticks_to_rad(present)
        self._set_torque(True)

    async def rest(self, t_rest: float) -> None:
        self._check_connected()
        await self._run(t_rest)
        if not self.paced:
            await asyncio.sleep(0)  # once per iteration, let the daemon's other tasks run

    async def torque_off(self) -> None:
        self._set_torque(False)

    def set_speed(self, t_scale: float | None) -> None:
        """From now on follow the wall clock at ``t_scale`` sim seconds per second; None: unpaced."""
        if t_scale is not None and not (t_scale > 0 and math.isfinite(t_scale)):
            raise BadConfigError(f"t_scale must be positive, got {t_scale}")
        self.paced = t_scale is not None
        if t_scale is not None:
            self.t_scale = float(t_scale)
        self._wall0, self._sim0 = time.monotonic(), float(self.data.time)  # pace (and measure) anew

    def live(self) -> LiveSample:
        joints = self.data.qpos[self._qadr].copy() if self._connected else None
        return LiveSample(tilt=self._flush_sensor().latest.copy(), joints=joints, t=float(self.data.time))

    def health(self) -> dict[str, Any]:
        wall = time.monotonic() - self._wall0
        return {
            "kind": "sim",
            "connected": self._connected,
            "torque": self._torque,
            "divergences": self._divergences,
            "sim_time": float(self.data.time),
            "steps": self._steps,
            "paced": self.paced,
            "t_scale": self.t_scale,
            "real_time_factor": (float(self.data.time) - self._sim0) / wall if wall > 0 else None,
            "contacts": int(self.data.ncon),
        }

    # ----- snapshots (lab/reach.py) -----
    def snapshot(self) -> dict[str, Any]:
        """Everything that decides what happens next: the physics (with ctrl and the sensor's
        history ring), the sensor filter and noise stream, torque. ``restore`` of it makes the
        same commands give the same result, bit for bit. Changes nothing; no physics is run."""
        self._check_connected()
        state = np.empty(mujoco.mj_stateSize(self.model, _STATE))
        mujoco.mj_getState(self.model, self.data, state, _STATE)
        return {"state": state, "unread_t": self._unread_t, "filter": copy.deepcopy(self._filter),
                "rng": copy.deepcopy(self._rng.bit_generator.state), "noise": self._noise.copy(),
                "noise_pos": self._noise_pos, "torque": self._torque}

    def restore(self, snap: dict[str, Any]) -> None:
        """Go back to a ``snapshot`` of this robot (counters such as ``steps`` keep counting)."""
        self._check_connected()
        mujoco.mj_setState(self.model, self.data, snap["state"], _STATE)
        mujoco.mj_forward(self.model, self.data)
        self._unread_t = float(snap["unread_t"])
        self._filter = copy.deepcopy(snap["filter"])
        self._rng.bit_generator.state = copy.deepcopy(snap["rng"])
        self._noise, self._noise_pos = snap["noise"].copy(), int(snap["noise_pos"])
        self._set_torque(bool(snap["torque"]))
        self._warnings = self._bad_warnings()  # MuJoCo's counters are not state: keep counting from now
        self._mark_stable()

    # ----- viewer helpers -----
    def mj_model(self) -> mujoco.MjModel:
        """The compiled model (geoms to draw); ``self.body.xml`` is its MJCF text."""
        return self.model

    # ----- physics -----
    def _set_torque(self, on: bool) -> None:
        flag = int(mujoco.mjtDisableBit.mjDSBL_ACTUATION)
        if on:
            self.model.opt.disableflags &= ~flag
        else:
            self.model.opt.disableflags |= flag
        self._torque = on

    async def _run(self, duration: float) -> None:
        if not (duration >= 0 and math.isfinite(duration)):
            raise ValueError(f"duration must be a finite number of seconds >= 0, got {duration}")
        dt = self.model.opt.timestep
        total = int(round(duration / dt))
        if not self.paced:
            self._step(total)
            return
        chunk = max(1, int(round(PACED_CHUNK_S / dt)))
        done = 0
        while done < total:  # counted in steps: float time would drift
            k = min(chunk, total - done)
            if not self._step(k):
                return  # diverged: the command is over, the robot is back in a stable state
            done += k
            due = self._wall0 + (self.data.time - self._sim0) / self.t_scale
            await asyncio.sleep(max(0.0, due - time.monotonic()))

    def _step(self, n_steps: int) -> bool:
        """Step the physics; MuJoCo samples the accelerometer. False if it diverged (undone).

        The samples stay in the sensor's history ring until a reading is wanted (or the ring
        would overflow), so an iteration costs one pass of the filter chain, not one per call.
        """
        m, d = self.model, self.data
        left = n_steps
        while left > 0:
            room = self._max_chunk - int(round((d.time - self._unread_t) / m.opt.timestep))
            if room <= 0:
                self._flush_sensor()
                room = self._max_chunk
            k = min(left, room)
            mujoco.mj_step(m, d, nstep=k)
            # MuJoCo answers a bad qacc/qvel/qpos with a warning and a reset of the data;
            # NaN or absurd speeds that it lets through count as divergence too.
            warnings = self._bad_warnings()
            # "not <=" is also true for NaN; NaN in qpos alone is MuJoCo's bad-qpos warning
            if warnings != self._warnings or not np.abs(d.qvel).max(initial=0.0) <= _MAX_SPEED:
                self._warnings = warnings
                self._reset_to_stable()
                return False
            self._steps += k
            left -= k
            self._mark_stable()
        return True

    def _bad_warnings(self) -> int:
        w = self.data.warning
        return w[_BADQACC].number + w[_BADQVEL].number + w[_BADQPOS].number

    def _reset_to_stable(self) -> None:
        """The diverged state (and the samples taken in it, which live in the restored history
        ring) is replaced by the last checked one; counted and logged."""
        m, d = self.model, self.data
        mujoco.mj_setState(m, d, self._state, _STATE)  # with ctrl and the history ring
        mujoco.mj_forward(m, d)
        self._divergences += 1
        log.warning("%s: simulation diverged; reset to the last stable state at t=%.3f s "
                    "(divergence %d)", self.info.name, d.time, self._divergences)

    def _flush_sensor(self) -> TiltFilter:
        """Run the samples taken since the last reading through the device's filter chain."""
        buf = self._history_since(self._unread_t)
        self._unread_t = float(self.data.time)
        if len(buf):
            self._filter.push_many(self._sensor_candidates(buf))
        return self._filter

    def _mark_stable(self) -> None:
        """Remember a checked state; a later divergence (or a corrupted state) returns here."""
        mujoco.mj_getState(self.model, self.data, self._state, _STATE)

    def _history_since(self, t0: float) -> np.ndarray:
        """Accelerometer samples MuJoCo took since ``t0``, oldest first, shape (n, 3).

        The ring is [last due time, cursor (index of the newest), times[n], values[n x 3]]; the
        samples of this chunk are the newest ones, ending at the cursor.
        """
        n, a = self.body.accel_history_n, self.body.accel_history_adr
        h = self.data.history
        eps = 0.25 * self.model.opt.timestep  # sample times are step start times
        k = int(np.count_nonzero(h[a + 2:a + 2 + n] >= t0 - eps))
        cursor = int(h[a + 1])
        idx = np.arange(cursor - k + 1, cursor + 1) % n
        return h[a + 2 + n:a + 2 + 4 * n].reshape(n, 3)[idx]

    def _sensor_candidates(self, accel: np.ndarray) -> np.ndarray:
        """k noisy raw readings per sample period, a few of them hit by impulse peaks."""
        n, axes = len(accel), self.info.tilt_axes
        if self._noise_pos + n > len(self._noise):
            self._refill_noise(n)
        noise = self._noise[self._noise_pos:self._noise_pos + n]
        self._noise_pos += n
        c = (accel[:, None, :axes] * (ONE_G_COUNTS / self._g)) + noise
        return np.clip(c, -3 * ONE_G_COUNTS, 3 * ONE_G_COUNTS, out=c)  # the sensor's +-3 g span

    def _refill_noise(self, at_least: int) -> None:
        """Draw sensor noise for many samples at once (fewer, larger RNG calls; same seed, same
        stream): Gaussian noise on every candidate plus rare impulse peaks up to 3 g."""
        shape = (max(_NOISE_BLOCK, at_least), self.k, self.info.tilt_axes)
        noise = self._rng.normal(0.0, self.noise_g * ONE_G_COUNTS, shape)
        hit = self._rng.random(shape[:2]) < self.peak_prob
        noise[hit] += self._rng.uniform(-3.0, 3.0, (int(hit.sum()), shape[2])) * ONE_G_COUNTS
        self._noise, self._noise_pos = noise, 0
