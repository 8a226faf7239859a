"""The 3D view: the robot's pose and the learnt maps in a viser scene.

``ViserView`` owns a ``viser.ViserServer`` (which runs its own thread and event loop) and one
update thread of its own. The daemon calls ``update_pose`` / ``update_maps`` / ``update_status``
from wherever it likes: they only store the newest data under a lock and return, so the
learning loop never waits on rendering. The update thread wakes at ``rate_hz`` at most, takes
whatever is newest, does the forward kinematics and the tile meshes, and pushes the changes to
the browsers inside ``server.atomic()`` so a frame never shows half a pose.

Scene layout (metres, z up): the robot stands at the origin on a floor grid; the state-space
map sits beside it, one tile per state, tile height = V_S and tile colour = mass (same colour
ramp as the dashboard's mass map). Cartesian grids are flat tiles in a plane (one plane per g3
layer); spherical grids are ring sectors on a hemisphere, lifted from the tilt plane the way the
tilt was projected (``geometry["projection"]``: "tilt" is the orthographic r = sin(theta),
"azimuthal" the full sphere with r = theta / pi). Markers show the last state (cyan), the goal
(orange) and the live tilt g(t) (white).
"""
from __future__ import annotations

import json
import logging
import math
import secrets
import threading
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
import trimesh
import viser

log = logging.getLogger(__name__)

POSTURE_NAMES = ("back", "belly", "left", "right", "sitting")

# The dashboard's mass ramp (web/app.js RAMPS.mass), so a colour means the same in both views.
MASS_RAMP = [(0.0, (0x14, 0x1A, 0x38)), (0.22, (0x24, 0x3F, 0x86)), (0.48, (0x1B, 0x8C, 0x8C)),
             (0.74, (0x6D, 0xC3, 0x5A)), (1.0, (0xF3, 0xEA, 0x4D))]
STATE_COLOR = (0x34, 0xE0, 0xFF)
GOAL_COLOR = (0xFF, 0x9F, 0x1C)
LIVE_COLOR = (0xFF, 0xFF, 0xFF)
UNREACHABLE_COLOR = (0x50, 0x55, 0x60)

MAP_HALF = 0.3  # half the side of a flat map / radius of a hemisphere map, metres
MAP_HALF_LAYERED = 0.2  # the same when g3 layers stand side by side
MAP_CENTER = np.array([0.0, 0.75, 0.0])  # beside the robot, towards its left
LAYER_GAP = 0.16  # between the maps of g3 layers
TILE_MIN = 0.004  # height of a tile with the lowest V_S, so its colour still shows
TILE_MAX = 0.12  # height of the tile with the highest V_S
REPLAY_POSES = 100  # the GUI's replay slider scrubs the poses of the last this many iterations
EDGE = 0.08  # longest tile edge in tilt units before it is split (keeps curved tiles on the sphere)


def ramp(t: float) -> tuple[int, int, int]:
    t = 0.0 if not math.isfinite(t) else min(1.0, max(0.0, t))
    for (t0, c0), (t1, c1) in zip(MASS_RAMP, MASS_RAMP[1:]):
        if t <= t1:
            f = (t - t0) / ((t1 - t0) or 1.0)
            return tuple(int(round(a + (b - a) * f)) for a, b in zip(c0, c1))  # type: ignore[return-value]
    return MASS_RAMP[-1][1]


# ----------------------------------------------------------------------------- polygons
def _clean(poly: list[list[float]]) -> np.ndarray:
    """Drop repeated points (a ring sector touching the pole repeats the pole) and make CCW."""
    pts: list[np.ndarray] = []
    for p in np.asarray(poly, dtype=float)[:, :2]:
        if not pts or np.linalg.norm(p - pts[-1]) > 1e-9:
            pts.append(p)
    while len(pts) > 1 and np.linalg.norm(pts[0] - pts[-1]) <= 1e-9:
        pts.pop()
    a = np.array(pts)
    area = 0.5 * np.sum(a[:, 0] * np.roll(a[:, 1], -1) - np.roll(a[:, 0], -1) * a[:, 1])
    return a if area >= 0 else a[::-1].copy()


def _densify(a: np.ndarray, edge: float) -> np.ndarray:
    out = []
    for i in range(len(a)):
        p, q = a[i], a[(i + 1) % len(a)]
        n = max(1, int(math.ceil(np.linalg.norm(q - p) / edge)))
        out.extend(p + (q - p) * (j / n) for j in range(n))
    return np.array(out)


def _cross(o: tuple[float, float], a: tuple[float, float], b: tuple[float, float]) -> float:
    return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])


def triangulate(a: np.ndarray) -> list[tuple[int, int, int]]:
    """Ear clipping of a simple CCW polygon (ring sectors are not convex)."""
    pts = [(float(x), float(y)) for x, y in a]  # plain floats: this runs per tile at start-up
    idx = list(range(len(pts)))
    tris: list[tuple[int, int, int]] = []
    while len(idx) > 3:
        for k in range(len(idx)):
            i0, i1, i2 = idx[k - 1], idx[k], idx[(k + 1) % len(idx)]
            p0, p1, p2 = pts[i0], pts[i1], pts[i2]
            if _cross(p0, p1, p2) <= 1e-12:
                continue  # reflex or flat corner: not an ear
            inside = False
            for j in idx:
                q = pts[j]
                if j in (i0, i1, i2) or q in (p0, p1, p2):
                    continue
                if _cross(p0, p1, q) >= 0 and _cross(p1, p2, q) >= 0 and _cross(p2, p0, q) >= 0:
                    inside = True
                    break
            if not inside:
                tris.append((i0, i1, i2))
                idx.pop(k)
                break
        else:
            break  # no ear found (degenerate input): fan the rest
    for k in range(1, len(idx) - 1):
        tris.append((idx[0], idx[k], idx[k + 1]))
    return tris


def interior_point(poly: list[list[float]]) -> np.ndarray:
    """A point well inside the cell (the centroid of a curved ring sector can lie outside)."""
    a = _clean(poly)
    lo, hi = a.min(axis=0), a.max(axis=0)
    best, best_d = (lo + hi) / 2, -1.0
    path = np.vstack([a, a[:1]])
    for x in np.linspace(lo[0], hi[0], 15):
        for y in np.linspace(lo[1], hi[1], 15):
            p = np.array([x, y])
            if not _inside(p, a):
                continue
            seg = path[1:] - path[:-1]
            t = np.clip(np.einsum("ij,ij->i", p - path[:-1], seg) / np.maximum(np.einsum("ij,ij->i", seg, seg), 1e-18), 0, 1)
            d = float(np.min(np.linalg.norm(path[:-1] + seg * t[:, None] - p, axis=1)))
            if d > best_d:
                best, best_d = p, d
    return best


def _inside(p: np.ndarray, a: np.ndarray) -> bool:
    x, y = p
    inside = False
    j = len(a) - 1
    for i in range(len(a)):
        xi, yi = a[i]
        xj, yj = a[j]
        if (yi > y) != (yj > y) and x < (xj - xi) * (y - yi) / (yj - yi) + xi:
            inside = not inside
        j = i
    return inside


class Tile:
    """One state's column: a top surface at height h over the cell and its walls down to 0.

    The topology is fixed when the tile is made; only the vertices move when V_S changes.
    """

    def __init__(self, poly: list[list[float]], lift: Callable[[np.ndarray, float], np.ndarray], curved: bool):
        boundary = _densify(_clean(poly), EDGE) if curved else _clean(poly)
        tris = triangulate(boundary)
        pts = [tuple(p) for p in boundary]
        faces: list[tuple[int, int, int]] = []
        if curved:
            # Split the ear-clipped triangles so the surface follows the sphere; the boundary
            # edges are already short, so neighbouring tiles still meet without cracks.
            cache: dict[tuple[float, float], int] = {p: i for i, p in enumerate(pts)}

            def vid(p: np.ndarray) -> int:
                key = (round(float(p[0]), 9), round(float(p[1]), 9))
                if key not in cache:
                    cache[key] = len(pts)
                    pts.append(key)
                return cache[key]

            for t in tris:
                A, B, C = (boundary[i] for i in t)
                n = max(1, int(math.ceil(max(np.linalg.norm(A - B), np.linalg.norm(B - C), np.linalg.norm(C - A)) / EDGE)))
                grid = {}
                for i in range(n + 1):
                    for j in range(n + 1 - i):
                        grid[i, j] = vid(A + (B - A) * (i / n) + (C - A) * (j / n))
                for i in range(n):
                    for j in range(n - i):
                        faces.append((grid[i, j], grid[i + 1, j], grid[i, j + 1]))
                        if i + j < n - 1:
                            faces.append((grid[i + 1, j], grid[i + 1, j + 1], grid[i, j + 1]))
        else:
            faces = list(tris)
        self.plane = np.array(pts, dtype=float)  # top-surface points in the tilt plane
        nb = len(boundary)
        nt = len(self.plane)
        # Vertex layout: [top surface (nt)] + [boundary at the base (nb)]; the top's first nb
        # points are the boundary, so the walls join top[i] to base[i].
        walls = []
        for i in range(nb):
            j = (i + 1) % nb
            walls += [(i, nt + i, nt + j), (i, nt + j, j)]
        self.faces = np.array(faces + walls, dtype=np.uint32)
        self.nb = nb
        self.lift = lift
        self.height = None
        self.base = lift(self.plane[:nb], 0.0)

    def vertices(self, h: float) -> np.ndarray:
        self.height = h
        return np.vstack([self.lift(self.plane, h), self.base]).astype(np.float32)


def tilt_plane_point(geometry: dict[str, Any], tilt: np.ndarray) -> np.ndarray:
    """A tilt reading as a point of the maps' plane (web/app.js tiltPoint does the same).

    The "tilt" projection is the reading's (x, y); the full-sphere grid is azimuthal,
    r = theta / pi, and needs the third axis.
    """
    t = np.asarray(tilt, dtype=float)
    x, y = float(np.clip(t[0], -1, 1)), float(np.clip(t[1], -1, 1))
    if geometry.get("projection") != "azimuthal" or t.shape[0] < 3:
        return np.array([x, y])
    z = float(np.clip(t[2], -1, 1))
    theta = math.acos(max(-1.0, min(1.0, z / (math.sqrt(x * x + y * y + z * z) or 1.0))))
    rxy = math.hypot(x, y)
    if rxy < 1e-12:
        return np.zeros(2)
    return np.array([x, y]) / rxy * theta / math.pi


def make_lift(geometry: dict[str, Any], origin: np.ndarray,
              half: float = MAP_HALF) -> tuple[Callable[[np.ndarray, float], np.ndarray], bool]:
    """The map from (tilt-plane points, height) to scene points, and whether it is curved."""
    kind = geometry.get("kind")
    projection = geometry.get("projection", "tilt")
    if kind != "spherical":
        def flat(p: np.ndarray, h: float) -> np.ndarray:
            p = np.atleast_2d(p)
            return origin + np.column_stack([p[:, 0] * half, p[:, 1] * half, np.full(len(p), h)])
        return flat, False

    full = projection == "azimuthal"
    center = origin + np.array([0.0, 0.0, half + 0.02 if full else 0.0])

    def sphere(p: np.ndarray, h: float) -> np.ndarray:
        p = np.atleast_2d(p)
        r = np.linalg.norm(p, axis=1)
        if full:  # r = theta / pi over the whole sphere
            theta = np.clip(r, 0, 1) * math.pi
        else:  # r = sin(theta) on the upper hemisphere
            theta = np.arcsin(np.clip(r, 0, 1))
        safe = np.where(r > 1e-12, r, 1.0)
        d = np.column_stack([p[:, 0] / safe * np.sin(theta), p[:, 1] / safe * np.sin(theta), np.cos(theta)])
        return center + d * (half + h)
    return sphere, True


# ----------------------------------------------------------------------------- robot
def _quat_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Shortest rotation (wxyz) taking unit vector a to unit vector b."""
    a = a / np.linalg.norm(a)
    b = b / np.linalg.norm(b)
    c = float(np.dot(a, b))
    if c < -1 + 1e-9:  # opposite: any perpendicular axis will do
        axis = np.cross(a, [1.0, 0, 0])
        if np.linalg.norm(axis) < 1e-6:
            axis = np.cross(a, [0, 1.0, 0])
        axis /= np.linalg.norm(axis)
        return np.array([0.0, *axis])
    q = np.array([1 + c, *np.cross(a, b)])
    return q / np.linalg.norm(q)


HEAD_RADIUS = 0.032  # metres; the Bioloid's head box is 4 x 5 x 4 cm
HEAD_COLOR = (225, 228, 235)
LEFT_TINT, RIGHT_TINT = (95, 179, 249), (255, 159, 28)  # the dashboard's accent and goal colours


def _limb_color(name: str, base: tuple[int, int, int]) -> tuple[int, int, int]:
    """Left limbs tinted blue, right limbs orange (servos stay dark): which arm or leg is which
    can be told apart from any side."""
    tint = LEFT_TINT if name.startswith("l_") else RIGHT_TINT if name.startswith("r_") else None
    if tint is None or max(base) < 90:  # the torso, and the dark servo cases
        return base
    return tuple(int(0.45 * b + 0.55 * t) for b, t in zip(base, tint))  # type: ignore[return-value]


def _geom_mesh(model: mujoco.MjModel, g: int) -> trimesh.Trimesh | None:
    """The geom's shape in its own frame, or None for what is not drawn (planes, hfields)."""
    t = model.geom_type[g]
    s = model.geom_size[g]
    T = mujoco.mjtGeom
    if t == T.mjGEOM_BOX:
        return trimesh.creation.box(extents=2 * s)
    if t == T.mjGEOM_SPHERE:
        return trimesh.creation.icosphere(subdivisions=2, radius=s[0])
    if t == T.mjGEOM_CAPSULE:
        return trimesh.creation.capsule(height=2 * s[1], radius=s[0], count=[12, 12])
    if t == T.mjGEOM_CYLINDER:
        return trimesh.creation.cylinder(radius=s[0], height=2 * s[1], sections=20)
    if t == T.mjGEOM_ELLIPSOID:
        m = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
        m.apply_scale(s)
        return m
    if t == T.mjGEOM_MESH:
        mid = model.geom_dataid[g]
        va, vn = model.mesh_vertadr[mid], model.mesh_vertnum[mid]
        fa, fn = model.mesh_faceadr[mid], model.mesh_facenum[mid]
        return trimesh.Trimesh(model.mesh_vert[va:va + vn].copy(), model.mesh_face[fa:fa + fn].copy(), process=False)
    return None


def _lowest_point(model: mujoco.MjModel, data: mujoco.MjData, geoms: list[int]) -> float:
    """Lowest world z over the drawn geoms, from each primitive's extent along world z."""
    lo = math.inf
    T = mujoco.mjtGeom
    for g in geoms:
        z = data.geom_xpos[g][2]
        R = data.geom_xmat[g].reshape(3, 3)
        s = model.geom_size[g]
        t = model.geom_type[g]
        if t == T.mjGEOM_BOX:
            ext = float(np.sum(np.abs(R[2]) * s))
        elif t == T.mjGEOM_SPHERE:
            ext = s[0]
        elif t == T.mjGEOM_CAPSULE:
            ext = abs(R[2, 2]) * s[1] + s[0]
        elif t == T.mjGEOM_CYLINDER:
            ext = abs(R[2, 2]) * s[1] + s[0] * math.sqrt(max(0.0, 1 - R[2, 2] ** 2))
        elif t == T.mjGEOM_ELLIPSOID:
            ext = float(np.linalg.norm(R[2] * s))
        else:
            ext = model.geom_rbound[g]
        lo = min(lo, z - ext)
    return lo


class _Robot:
    """Forward kinematics of the MJCF body; used only on the update thread."""

    def __init__(self, model: mujoco.MjModel) -> None:
        self.model = model
        self.data = mujoco.MjData(model)
        m = model
        self.root_qadr = None
        for j in range(m.njnt):
            if m.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE:
                self.root_qadr = int(m.jnt_qposadr[j])
                break
        # Joint order for `joints`: the servos, i.e. the actuators in model order (docs/sim.md);
        # a body without actuators takes its hinge/slide joints in model order.
        jids = [int(m.actuator_trnid[a, 0]) for a in range(m.nu)
                if m.actuator_trntype[a] == mujoco.mjtTrn.mjTRN_JOINT]
        if not jids:
            jids = [j for j in range(m.njnt) if m.jnt_type[j] in (mujoco.mjtJoint.mjJNT_HINGE, mujoco.mjtJoint.mjJNT_SLIDE)]
        self.joint_qadr = np.array([m.jnt_qposadr[j] for j in jids], dtype=int)
        # The accelerometer's site, to turn a tilt reading into a torso orientation.
        self.imu_site = None
        for s in range(m.nsensor):
            if m.sensor_type[s] == mujoco.mjtSensor.mjSENS_ACCELEROMETER:
                self.imu_site = int(m.sensor_objid[s])
                break
        self.geoms = [g for g in range(m.ngeom)
                      if m.geom_group[g] <= 2 and self._rgba(g)[3] > 0 and _geom_mesh(m, g) is not None]
        self.qpos = m.qpos0.copy()

    def _rgba(self, g: int) -> np.ndarray:
        mat = self.model.geom_matid[g]
        return self.model.mat_rgba[mat] if mat >= 0 else self.model.geom_rgba[g]

    def color(self, g: int) -> tuple[int, int, int]:
        return tuple(int(round(255 * c)) for c in self._rgba(g)[:3])  # type: ignore[return-value]

    def pose(self, qpos: np.ndarray | None, joints: np.ndarray | None, root_quat: np.ndarray | None,
             root_pos: np.ndarray | None, tilt: np.ndarray | None) -> None:
        m, d = self.model, self.data
        if qpos is not None:
            q = np.asarray(qpos, dtype=float).reshape(-1)
            if q.shape[0] != m.nq:
                raise ValueError(f"qpos has {q.shape[0]} values, the model has nq={m.nq}")
            self.qpos = q.copy()
            d.qpos[:] = self.qpos
            mujoco.mj_kinematics(m, d)
            return
        if joints is not None:
            j = np.asarray(joints, dtype=float).reshape(-1)
            if j.shape[0] != len(self.joint_qadr):
                raise ValueError(f"joints has {j.shape[0]} values, the model has {len(self.joint_qadr)} servos")
            self.qpos[self.joint_qadr] = j
        r = self.root_qadr
        if r is not None:
            if root_quat is not None:
                qq = np.asarray(root_quat, dtype=float)
                self.qpos[r + 3:r + 7] = qq / np.linalg.norm(qq)
            elif tilt is not None and self.imu_site is not None:
                self.qpos[r + 3:r + 7] = self._quat_from_tilt(np.asarray(tilt, dtype=float))
            if root_pos is not None:
                self.qpos[r:r + 3] = np.asarray(root_pos, dtype=float)
        d.qpos[:] = self.qpos
        mujoco.mj_kinematics(m, d)
        if r is not None and root_pos is None:
            # Measured on hardware there is no position: rest the body on the floor.
            self.qpos[r + 2] += -_lowest_point(m, d, self.geoms)
            d.qpos[:] = self.qpos
            mujoco.mj_kinematics(m, d)

    def _quat_from_tilt(self, tilt: np.ndarray) -> np.ndarray:
        """Root orientation whose accelerometer would read ``tilt`` (up, in the sensor frame).

        With 2 axes the vertical component is taken positive, like the brain does. The heading
        about the vertical is unobservable; this takes the smallest rotation.
        """
        m, d = self.model, self.data
        x, y = float(np.clip(tilt[0], -1, 1)), float(np.clip(tilt[1], -1, 1))
        if tilt.shape[0] >= 3:
            u = np.array([x, y, float(tilt[2])])
        else:
            rr = math.hypot(x, y)
            if rr > 1:
                x, y = x / rr, y / rr
            u = np.array([x, y, math.sqrt(max(0.0, 1 - x * x - y * y))])
        if np.linalg.norm(u) < 1e-9:
            u = np.array([0.0, 0.0, 1.0])
        r = self.root_qadr
        q = self.qpos.copy()
        q[r + 3:r + 7] = [1, 0, 0, 0]
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        R_root = d.xmat[m.jnt_bodyid[self._free_joint()]].reshape(3, 3)
        R_site = d.site_xmat[self.imu_site].reshape(3, 3)
        v = R_root.T @ (R_site @ (u / np.linalg.norm(u)))  # the sensor's "up", in the root frame
        return _quat_between(v, np.array([0.0, 0.0, 1.0]))

    def _free_joint(self) -> int:
        return next(j for j in range(self.model.njnt) if self.model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE)

    def horizontal_offset(self) -> np.ndarray:
        """(x, y, 0) of the root body, or zeros for a body fixed in the world."""
        if self.root_qadr is None:
            return np.zeros(3)
        p = self.data.xpos[self.model.jnt_bodyid[self._free_joint()]]
        return np.array([p[0], p[1], 0.0])

    def tilt(self) -> np.ndarray | None:
        """What the accelerometer reads in the current pose (up in the sensor frame)."""
        if self.imu_site is None:
            return None
        R = self.data.site_xmat[self.imu_site].reshape(3, 3)
        return R.T @ np.array([0.0, 0.0, 1.0])


def _layer(item: dict[str, Any]) -> int:
    """A state's g3 layer: its "layer" field, else from its 1-based grid position k."""
    if "layer" in item:
        return int(item["layer"])
    k = item.get("k") or []
    return int(k[2]) - 1 if len(k) >= 3 else 0


def _load_model(model: str | Path | mujoco.MjModel) -> mujoco.MjModel:
    if isinstance(model, mujoco.MjModel):
        return model
    p = Path(model)
    if p.exists():
        return mujoco.MjModel.from_xml_path(str(p))
    if isinstance(model, str) and model.lstrip().startswith("<"):
        return mujoco.MjModel.from_xml_string(model)
    raise FileNotFoundError(f"MJCF not found: {model}")


# ----------------------------------------------------------------------------- the view
# viser messages a client may never trigger here, whoever it is: a share tunnel would put the
# view (and its buttons) on the internet.
NEVER_FROM_CLIENTS = ("ShareUrlRequest", "ShareUrlDisconnect")


class ViserView:
    """A viser 3D view of the robot and the maps; every public method is thread-safe and cheap.

    Args:
        host, port: where viser serves its page (``url`` has the address it really got).
        model: an MJCF path, an MJCF string, or a compiled ``mujoco.MjModel``.
        geometry: the state space's ``describe()`` dict (docs/interfaces.md), or None.
        on_pause, on_resume, on_stop: called with no arguments when the GUI buttons are
            pressed (on_stop: the red E-STOP, as ``POST /api/stop``).
        on_goto: called with a go-to body as for ``POST /api/goto``: ``{"posture": name}``,
            ``{"state": i}`` (clicking a tile) or ``{"cancel": True}``.
        rate_hz: the most pushes per second to the browsers.
        postures: the names offered in the go-to dropdown.
        control_header: ``(name, value)``: a button press or tile click calls back only when
            the browser's websocket handshake carried this header with this value (the daemon's
            authenticating proxy adds it). None: every client may press (standalone use).
        connect_header: ``(name, value)``: a connection whose handshake lacks it is closed
            (1008) before viser sends it anything: the daemon's proxy adds it to every
            connection it relays, so only clients that passed its Host and Origin checks can
            even watch (a page on another site, or one reached by DNS rebinding, cannot read
            the robot's pose from viser's port). None: anyone may connect.
        collapsed: start with viser's control panel minimised to its title bar, so the robot
            and the tiles are not hidden under it (the dashboard's small frame, phones); its
            expand control opens it. viser replays the state to every client that connects.

    Callbacks run on viser's threads; the daemon bridges them to its loop itself.
    """

    def __init__(self, host: str, port: int, model: str | Path | mujoco.MjModel,
                 geometry: dict[str, Any] | None = None, *,
                 on_pause: Callable[[], Any] | None = None,
                 on_resume: Callable[[], Any] | None = None,
                 on_stop: Callable[[], Any] | None = None,
                 on_goto: Callable[[dict[str, Any]], Any] | None = None,
                 rate_hz: float = 20.0, postures: tuple[str, ...] | list[str] = POSTURE_NAMES,
                 qpos_source: Callable[[], np.ndarray] | None = None,
                 control_header: tuple[str, str] | None = None,
                 connect_header: tuple[str, str] | None = None,
                 collapsed: bool = True) -> None:
        self._robot = _Robot(_load_model(model))
        self._control_header = control_header
        self._connect_header = connect_header
        self.refused = 0  # presses, messages and connections refused (not authenticated, not relayed)
        # Called on the update thread for the exact simulated pose when a `live` message is fed.
        self._qpos_source = qpos_source
        self._inbox: deque[str | dict[str, Any]] = deque(maxlen=256)  # raw protocol messages
        self._status: dict[str, Any] = {}
        self._callbacks = {"pause": on_pause, "resume": on_resume, "stop": on_stop, "goto": on_goto}
        self._period = 1.0 / max(1.0, float(rate_hz))
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._pending: dict[str, Any] = {}
        self.frames = 0  # pushes done, for tests and diagnostics
        self.maps_pushed: tuple[Any, ...] | None = None  # the last maps drawn
        self.errors = 0
        # Replay: the pose drawn when each iteration arrived (its observed posture), newest last;
        # while the GUI's "Live" box is off the robot shows one of them instead of the live pose.
        self.history: deque[tuple[int, dict[str, Any]]] = deque(maxlen=REPLAY_POSES)
        self._last_pose: dict[str, Any] | None = None
        self._replaying: list[tuple[int, dict[str, Any]]] | None = None  # the history frozen for scrubbing
        self.replayed: int | None = None  # the iteration whose pose is drawn while replaying
        self._gui_quiet = False  # set while the view itself sets a GUI value

        self.server = viser.ViserServer(host=host, port=port, verbose=False)
        self._guard_incoming()
        self._build_scene()
        self._collapsed = bool(collapsed)
        self._build_gui(list(postures))
        if collapsed:
            self.server.gui.main_panel.minimize()
        self._tiles: list[Tile] = []
        self._tile_handles: list[Any] = []
        self._map_handles: list[Any] = []
        self._geometry: dict[str, Any] | None = None
        self._lift: Callable[[np.ndarray, float], np.ndarray] | None = None
        self._live_layer = 0
        if geometry is not None:
            self._set_geometry(geometry)
        with self.server.atomic():
            self._push_pose()
        self._thread = threading.Thread(target=self._loop, name="viser-view", daemon=True)
        self._thread.start()

    # -- public API: store and return
    @property
    def port(self) -> int:
        return self.server.get_port()

    @property
    def url(self) -> str:
        host = self.server.get_host()
        return f"http://{'127.0.0.1' if host in ('0.0.0.0', '::', '') else host}:{self.port}"

    def update_pose(self, joints: np.ndarray | None = None, *, qpos: np.ndarray | None = None,
                    root_quat: np.ndarray | None = None, root_pos: np.ndarray | None = None,
                    tilt: np.ndarray | None = None) -> None:
        """The robot's pose: a full ``qpos`` (simulation), or servo ``joints`` (radians, servo
        order) with the root given as ``root_quat`` (wxyz) / ``root_pos`` or as the measured
        ``tilt`` (hardware: the body is then rested on the floor)."""
        pose = {"qpos": None if qpos is None else np.array(qpos, dtype=float),
                "joints": None if joints is None else np.array(joints, dtype=float),
                "root_quat": None if root_quat is None else np.array(root_quat, dtype=float),
                "root_pos": None if root_pos is None else np.array(root_pos, dtype=float),
                "tilt": None if tilt is None else np.array(tilt, dtype=float)}
        self._put("pose", pose)

    def update_maps(self, mass: Any, v_s: Any, state: int | None = None, goal: int | None = None) -> None:
        """The maps (one value per state) and the last/aimed-at states."""
        self._put("maps", (np.array(mass, dtype=float), np.array(v_s, dtype=float), state, goal))

    def update_geometry(self, geometry: dict[str, Any]) -> None:
        """A new state space (a different grid was loaded)."""
        self._put("geometry", geometry)

    def update_status(self, status: dict[str, Any]) -> None:
        """Mode, iteration, ... as in ``GET /api/status``; shown in the GUI panel."""
        self._put("status", dict(status))

    def feed(self, message: str | dict[str, Any]) -> None:
        """A websocket protocol message (docs/interfaces.md), as JSON text or dict.

        Only queued here; the update thread decodes it and keeps the newest of each kind, so
        the daemon can hand over every message of its hub without paying for the decoding.
        """
        self._inbox.append(message)
        self._wake.set()

    def close(self) -> None:
        self._stop.set()
        self._wake.set()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout=5)
        self.server.stop()

    def __enter__(self) -> "ViserView":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def _put(self, key: str, value: Any) -> None:
        with self._lock:
            self._pending[key] = value
        self._wake.set()

    # -- the update thread
    def _loop(self) -> None:
        last = 0.0
        while not self._stop.is_set():
            self._wake.wait(timeout=0.5)
            if self._stop.is_set():
                break
            wait = self._period - (time.monotonic() - last)
            if wait > 0:
                time.sleep(wait)  # coalesce bursts: only the newest data is drawn
            self._wake.clear()
            with self._lock:
                pending, self._pending = self._pending, {}
            try:
                self._decode_inbox(pending)
            except Exception:
                self._failed("3D view: bad message")
            if not pending:
                continue
            last = time.monotonic()
            try:
                self._apply(pending)
                self.frames += 1
            except Exception:  # a bad sample must not end the view
                self._failed("3D view update failed")

    def _failed(self, what: str) -> None:
        # The same bad input arrives 20 times a second: log the 1st, 10th, 100th, ... only.
        self.errors += 1
        if math.log10(self.errors).is_integer():
            log.exception("%s (%d so far)", what, self.errors)

    def _decode_inbox(self, pending: dict[str, Any]) -> None:
        """Turn queued protocol messages into pending updates, newest winning."""
        while self._inbox:
            raw = self._inbox.popleft()
            msg = json.loads(raw) if isinstance(raw, (str, bytes)) else raw
            kind = msg.get("type")
            if kind == "live":
                if self._qpos_source is not None:
                    pending["pose"] = {"qpos": np.array(self._qpos_source(), dtype=float), "joints": None,
                                       "root_quat": None, "root_pos": None, "tilt": None}
                elif msg.get("joints") is not None:
                    pending["pose"] = {"qpos": None, "joints": np.array(msg["joints"], dtype=float),
                                       "root_quat": None, "root_pos": None,
                                       "tilt": None if msg.get("tilt") is None else np.array(msg["tilt"], dtype=float)}
            elif kind == "hello":
                geo = msg.get("geometry")
                if geo is not None and geo != self._geometry:
                    pending["geometry"] = geo
                st = msg.get("status") or {}
                self._status.update(st)
                pending["status"] = dict(self._status)
                m = msg.get("maps")
                if m:
                    pending["maps"] = (np.array(m["mass"], dtype=float), np.array(m["v_s"], dtype=float),
                                       st.get("state"), st.get("goal"))
            elif kind == "iteration":
                goal = msg.get("next_goal", msg.get("goal"))
                self._status.update({k: msg[k] for k in ("mode", "iteration", "state") if k in msg})
                self._status["goal"] = goal
                pending["status"] = dict(self._status)
                m = msg.get("maps")
                if m:
                    pending["maps"] = (np.array(m["mass"], dtype=float), np.array(m["v_s"], dtype=float),
                                       msg.get("state"), goal)
            elif kind == "status":
                self._status.update({k: v for k, v in msg.items() if k != "type"})
                pending["status"] = dict(self._status)

    def _apply(self, pending: dict[str, Any]) -> None:
        with self.server.atomic():
            if "geometry" in pending:
                self._set_geometry(pending["geometry"])
            if "pose" in pending:
                self._last_pose = pending["pose"]
                if self._replaying is None:
                    self._draw_pose(self._last_pose)
            if "maps" in pending:
                self._push_maps(*pending["maps"])
            if "status" in pending:
                self._push_status(pending["status"])
                it = pending["status"].get("iteration")
                if isinstance(it, int) and self._last_pose is not None and (not self.history or self.history[-1][0] != it):
                    self.history.append((it, self._last_pose))
                    self._replay_info()
            if "replay" in pending:
                self._replay(pending["replay"])

    def _draw_pose(self, p: dict[str, Any]) -> None:
        self._robot.pose(p["qpos"], p["joints"], p["root_quat"], p["root_pos"], p["tilt"])
        self._push_pose(p["tilt"])

    def _replay(self, back: int | None) -> None:
        """Draw the pose of ``-back`` iterations ago (0: the newest kept), or go live (None)."""
        if back is None:
            self._replaying, self.replayed = None, None
            if self._last_pose is not None:
                self._draw_pose(self._last_pose)
            self._replay_info()
            return
        if self._replaying is None:  # freeze: new iterations must not shift what is scrubbed
            self._replaying = list(self.history)
        if not self._replaying:
            self._replay_info()
            return
        i = max(0, len(self._replaying) - 1 + min(0, int(back)))
        self.replayed, pose = self._replaying[i]
        self._draw_pose(pose)
        self._replay_info()

    def _replay_info(self) -> None:
        if self.replayed is not None:
            text = f"showing iteration **{self.replayed}** (untick *Live* to scrub, tick it to follow)"
        else:
            text = f"live · {len(self.history)} iterations kept to replay"
        if self._replay_md.content != text:
            self._replay_md.content = text

    # -- scene
    def _build_scene(self) -> None:
        sc = self.server.scene
        sc.set_up_direction("+z")
        # A quiet floor: on the dark background bright lines would outshine the tiles.
        sc.add_grid("/floor", cell_size=0.1, section_size=0.5, plane="xy", infinite_grid=True,
                    fade_distance=5.0, cell_color=(52, 57, 68), section_color=(85, 92, 108))
        self.server.initial_camera.position = (1.05, -0.35, 0.75)
        self.server.initial_camera.look_at = (0.0, 0.42, 0.12)
        r = self._robot
        self._geom_handles = []
        self._head: tuple[int, Any] | None = None
        for g in r.geoms:
            mesh = _geom_mesh(r.model, g)
            name = mujoco.mj_id2name(r.model, mujoco.mjtObj.mjOBJ_GEOM, g) or f"geom{g}"
            self._geom_handles.append(sc.add_mesh_simple(
                f"/robot/{g:03d}_{name}", vertices=mesh.vertices, faces=mesh.faces,
                color=_limb_color(name, r.color(g)),
                flat_shading=r.model.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX))
            if name == "head":
                # The model's head is a small box; a ball around it reads as a head at a glance.
                self._head = (g, sc.add_icosphere("/robot_head", radius=HEAD_RADIUS, color=HEAD_COLOR))
        self._marker_state = sc.add_icosphere("/maps/marker/state", radius=0.018, color=STATE_COLOR, visible=False)
        self._marker_goal = sc.add_icosphere("/maps/marker/goal", radius=0.018, color=GOAL_COLOR, visible=False)
        self._marker_live = sc.add_icosphere("/maps/marker/live", radius=0.012, color=LIVE_COLOR, visible=False)

    def _push_pose(self, tilt: np.ndarray | None = None) -> None:
        r = self._robot
        q = np.zeros(4)
        # The body is drawn over the origin whatever its horizontal position: a simulated
        # robot crawls away over thousands of iterations, and it belongs next to its maps.
        shift = r.horizontal_offset()
        for h, g in zip(self._geom_handles, r.geoms):
            mujoco.mju_mat2Quat(q, r.data.geom_xmat[g])
            h.position = r.data.geom_xpos[g] - shift
            h.wxyz = q.copy()
        if self._head is not None:
            self._head[1].position = r.data.geom_xpos[self._head[0]] - shift
        # The live g(t) cursor: the tilt the body's accelerometer reads now.
        t = r.tilt() if tilt is None or len(tilt) < 2 else np.asarray(tilt, dtype=float)
        if t is not None and self._tiles and self._lift is not None:
            # g3 is not part of the pose: draw g(t) on the layer of the last visited state.
            p = tilt_plane_point(self._geometry or {}, t)
            self._marker_live.position = self._lift_layer(p[None, :], TILE_MAX + 0.03, self._live_layer)[0]
            self._marker_live.visible = True

    def _set_geometry(self, geometry: dict[str, Any]) -> None:
        for h in self._tile_handles:
            h.remove()
        for h in self._map_handles:
            h.remove()
        self._tiles, self._tile_handles, self._map_handles = [], [], []
        self._geometry = geometry
        self._layer_of = []
        self._anchors = []
        self._lift = None
        states = geometry.get("states") or []
        if not states:
            return
        n_layers = 1 + max(_layer(s) for s in states)
        half = MAP_HALF if n_layers == 1 else MAP_HALF_LAYERED
        self._layer_step = 2 * half + LAYER_GAP
        lift, curved = make_lift(geometry, MAP_CENTER + np.array([0.0, half - MAP_HALF, 0.0]), half)
        self._lift, self._curved = lift, curved
        # Frame robot and maps together for browsers that connect from now on.
        far = MAP_CENTER[1] + (half - MAP_HALF) + self._layer_step * (n_layers - 1) + half
        mid = far / 2
        # With the control panel open (it floats over the right of the view), aim right of the
        # middle so the scene is not under it; collapsed, the panel is only a title bar.
        self.server.initial_camera.look_at = (0.0, mid + (0.05 if self._collapsed else 0.2) * far, 0.1)
        # Far enough back that the robot and the maps both fit a narrow view (the dashboard's).
        self.server.initial_camera.position = (0.55 + 0.6 * far, mid - 0.35 - 0.4 * far, 0.3 + 0.35 * far)
        for s in states:
            layer = _layer(s)
            tile = Tile(s["polygon"], self._layer_lift(layer), curved)
            h = self.server.scene.add_mesh_simple(
                f"/maps/tiles/{int(s['index']):04d}", vertices=tile.vertices(TILE_MIN), faces=tile.faces,
                color=ramp(0.0), flat_shading=True, side="double")
            h.on_click(self._tile_clicked(int(s["index"])))
            self._tiles.append(tile)
            self._tile_handles.append(h)
            self._layer_of.append(layer)
            self._anchors.append(interior_point(s["polygon"]))
        # Which way is which on the map (the tilt plane's named directions, as on the dashboard),
        # on the ground around the first map; layers are named when there are several.
        ground = make_lift({"kind": "cartesian"}, MAP_CENTER + np.array([0.0, half - MAP_HALF, 0.0]), half)[0]
        # Out beyond the hemisphere's rim, so that from the usual viewpoints none of them sits
        # on top of the tiles.
        for text, (x, y) in (("belly", (0, 1.4)), ("back", (0, -1.4)), ("left", (-1.4, 0)), ("right", (1.4, 0))):
            self._map_handles.append(self.server.scene.add_label(
                f"/maps/labels/{text}", text, position=ground(np.array([[x, y]]), 0.0)[0],
                anchor="center-center", font_screen_scale=0.9))
        if n_layers > 1:
            for layer in range(n_layers):
                pos = ground(np.zeros((1, 2)), TILE_MAX + 0.1)[0] + np.array([0.0, self._layer_step * layer, 0.0])
                self._map_handles.append(self.server.scene.add_label(
                    f"/maps/labels/layer{layer}", f"g3 layer {layer + 1}", position=pos,
                    anchor="bottom-center", font_screen_scale=0.8))
        for i, u in enumerate(geometry.get("unreachable") or []):
            layer = _layer(u)
            tile = Tile(u["polygon"], self._layer_lift(layer), curved)
            self._map_handles.append(self.server.scene.add_mesh_simple(
                f"/maps/unreachable/{i:04d}", vertices=tile.vertices(0.0005), faces=tile.faces,
                color=UNREACHABLE_COLOR, opacity=0.45, flat_shading=True, side="double"))

    def _layer_lift(self, layer: int) -> Callable[[np.ndarray, float], np.ndarray]:
        return lambda p, h: self._lift(p, h) + np.array([0.0, self._layer_step * layer, 0.0])

    def _lift_layer(self, p: np.ndarray, h: float, layer: int) -> np.ndarray:
        return self._layer_lift(layer)(p, h)

    def _tile_clicked(self, index: int) -> Callable[[Any], None]:
        def clicked(event: Any) -> None:
            self._press(event, "goto", {"state": index})
        return clicked

    def _push_maps(self, mass: np.ndarray, v_s: np.ndarray, state: int | None, goal: int | None) -> None:
        n = len(self._tiles)
        if n == 0:
            return
        if len(mass) != n or len(v_s) != n:
            raise ValueError(f"maps have {len(mass)}/{len(v_s)} values for {n} states")
        m_hi = float(np.nanmax(mass)) if np.any(np.isfinite(mass)) else 0.0
        finite = v_s[np.isfinite(v_s)]
        v_lo, v_hi = (float(finite.min()), float(finite.max())) if finite.size else (0.0, 1.0)
        span = v_hi - v_lo if v_hi - v_lo > 1e-12 else 1.0
        heights = np.empty(n)
        for i, (tile, h) in enumerate(zip(self._tiles, self._tile_handles)):
            hv = TILE_MIN + (TILE_MAX - TILE_MIN) * ((v_s[i] - v_lo) / span if np.isfinite(v_s[i]) else 0.0)
            heights[i] = hv
            # Re-send a tile's vertices only when it visibly changed height (0.5 mm).
            if tile.height is None or abs(tile.height - hv) > 5e-4:
                h.vertices = tile.vertices(hv)
            # Square-root scale, as on the dashboard (web/app.js rampPosition).
            h.color = ramp(math.sqrt(max(0.0, mass[i] / m_hi)) if m_hi > 0 and np.isfinite(mass[i]) else 0.0)
        for marker, idx in ((self._marker_state, state), (self._marker_goal, goal)):
            if idx is None or not 0 <= int(idx) < n:
                marker.visible = False
                continue
            i = int(idx)
            marker.position = self._lift_layer(self._anchors[i][None, :], heights[i] + 0.02, self._layer_of[i])[0]
            marker.visible = True
            if marker is self._marker_state:
                self._live_layer = self._layer_of[i]
        self.maps_pushed = (mass.copy(), v_s.copy(), state, goal)

    # -- GUI
    def _build_gui(self, postures: list[str]) -> None:
        gui = self.server.gui
        # Dark to sit well inside the dashboard; no share button (it needs the internet).
        gui.configure_theme(control_layout="floating", control_width="small", dark_mode=True, show_logo=False,
                            show_share_button=False, brand_color=(0x5F, 0xB3, 0xF9))
        self._status_md = gui.add_markdown("**mode** —  \n**iteration** —")
        with gui.add_folder("Control"):
            self._btn_stop = gui.add_button("E-STOP", color="red", hint="torque off; learning stays stopped until Resume")
            self._btn_pause = gui.add_button("Pause", color="yellow")
            self._btn_resume = gui.add_button("Resume", color="green")
            self._dd_posture = gui.add_dropdown("Posture", options=postures, initial_value=postures[0])
            self._btn_goto = gui.add_button("Go to posture", color="grape")
            self._btn_cancel = gui.add_button("Cancel go-to")
        gui.add_markdown("Tiles: height = V<sub>S</sub>, colour = mass.  \n"
                         "Cyan: last state, orange: goal, white: g(t).  \nClick a tile to go there.")
        with gui.add_folder("Replay", expand_by_default=False):
            self._replay_live = gui.add_checkbox("Live", initial_value=True,
                                                 hint="untick to hold the robot at a pose of the last iterations")
            self._replay_slider = gui.add_slider("Iterations ago", min=-(REPLAY_POSES - 1), max=0, step=1,
                                                 initial_value=0, hint="0: the newest kept pose")
            self._replay_md = gui.add_markdown("live")
        self._replay_live.on_update(self._replay_changed)
        self._replay_slider.on_update(self._replay_changed)
        self._btn_stop.on_click(lambda e: self._press(e, "stop"))
        self._btn_pause.on_click(lambda e: self._press(e, "pause"))
        self._btn_resume.on_click(lambda e: self._press(e, "resume"))
        self._btn_goto.on_click(lambda e: self._press(e, "goto", {"posture": self._dd_posture.value}))
        self._btn_cancel.on_click(lambda e: self._press(e, "goto", {"cancel": True}))

    def _replay_changed(self, event: Any) -> None:
        """The Live box or the slider moved (viser's thread): only queue it for the update
        thread, which owns the drawn pose. Moving the slider leaves Live. It changes what
        every viewer of this view sees, so like the buttons it needs an authorized client."""
        if self._gui_quiet:
            return
        if not self.client_authorized(getattr(event, "client_id", None)):
            self.refused += 1
            return
        if getattr(event, "target", None) is self._replay_slider and self._replay_live.value:
            self._gui_quiet = True
            try:
                self._replay_live.value = False
            finally:
                self._gui_quiet = False
        self._put("replay", None if self._replay_live.value else int(self._replay_slider.value))

    def _guard_incoming(self) -> None:
        """Drop every message an unauthorized client sends before viser acts on it.

        A press calls back only for an authorized client (``_press``), but viser applies a
        client's ``GuiUpdateMessage`` to the shared GUI state itself, for any field: a page on
        another site could pick the value of the go-to dropdown that the operator's next press
        sends, or overwrite a button's callbacks so that Pause does nothing. So with a
        ``control_header`` the server-wide handlers (GUI updates, clicks, forms, uploads) see
        only authorized clients; a client's own camera (per-connection handlers) still works, so
        the view can be watched. A share-tunnel request is dropped from every client: the view
        is never put on the internet. Fails closed: viser internals it cannot find refuse to
        start the view (the daemon then runs without it).
        """
        ws = getattr(self.server, "_websock_server", None)
        dispatch = getattr(ws, "_handle_incoming_message", None)
        handlers = getattr(ws, "_incoming_handlers", None)
        if dispatch is None or not isinstance(handlers, dict):
            self.server.stop()  # not left serving unguarded behind the error
            raise RuntimeError(f"viser {viser.__version__}: cannot guard its incoming messages; "
                               "the 3D view is not started")

        async def guarded(client_id: int, message: Any) -> None:
            kind = type(message).__name__
            if kind in NEVER_FROM_CLIENTS:
                self.refused += 1
                log.warning("3D view: %s from client %s dropped", kind, client_id)
                return
            if type(message) in handlers and not self.client_authorized(client_id):
                self.refused += 1
                log.info("3D view: %s from unauthenticated client %s dropped", kind, client_id)
                return
            await dispatch(client_id, message)

        ws._handle_incoming_message = guarded
        if self._connect_header is not None:
            ws.on_client_connect(self._close_unrelayed)  # awaited before viser sends the client anything

    def _connection(self, client_id: int | None) -> Any:
        """viser's live websocket connection of ``client_id``, or None."""
        live = getattr(getattr(self.server, "_websock_server", None), "_live_connections", None)
        return live.get(client_id) if isinstance(live, dict) and client_id is not None else None

    def _handshake_has(self, client_id: int | None, header: tuple[str, str]) -> bool:
        """Whether the live connection ``client_id`` carried ``header`` at its handshake."""
        name, value = header
        headers = getattr(getattr(self._connection(client_id), "request", None), "headers", None)
        given = headers.get(name) if headers is not None else None
        return isinstance(given, str) and secrets.compare_digest(given.encode(), value.encode())

    async def _close_unrelayed(self, client: Any) -> None:
        client_id = getattr(client, "client_id", None)
        assert self._connect_header is not None
        if self._handshake_has(client_id, self._connect_header):
            return
        self.refused += 1
        log.warning("3D view: a connection to viser's port that did not come through the daemon closed")
        conn = self._connection(client_id)
        if conn is not None:
            await conn.close(1008, "connect through the daemon's /view")

    def client_authorized(self, client_id: int | None) -> bool:
        """Whether the viser client ``client_id`` may press buttons (see ``control_header``).

        viser tells a GUI callback only the client's id; the handshake's headers are found in
        its table of live connections. Anything unexpected there refuses (fails closed).
        """
        if self._control_header is None:
            return True
        return self._handshake_has(client_id, self._control_header)

    def _press(self, event: Any, name: str, *args: Any) -> None:
        """A GUI event: run the callback only for an authorized client."""
        client_id = getattr(event, "client_id", None)
        if not self.client_authorized(client_id):
            self.refused += 1
            log.warning("3D view: %s from unauthenticated client %s refused", name, client_id)
            return
        self._call(name, *args)

    def _call(self, name: str, *args: Any) -> None:
        cb = self._callbacks.get(name)
        if cb is None:
            return
        try:
            cb(*args)
        except Exception:
            log.exception("3D view: the %s callback failed", name)

    def _push_status(self, st: dict[str, Any]) -> None:
        parts = [f"**mode** {st.get('mode', '—')}", f"**iteration** {st.get('iteration', '—')}"]
        if st.get("state") is not None:
            parts.append(f"**state** {st['state']} → **goal** {st.get('goal', '—')}")
        self._status_md.content = "  \n".join(parts)
