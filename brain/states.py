"""State spaces: the nodes' fixed global coordinates, grid positions and allowed actions.

- ``CartesianGrid``: the n1 x n2 (x n3) grid of section 3.2.2 (eqs 3.2, 3.3, 3.6).
- ``SphericalGrid``: rings of equal solid angle over the tilt hemisphere (eqs 2.31-2.43).
- ``GraphSpace``: any set of states with an explicit action graph (the maze of Algorithm 4).

Every space exposes the allowed actions as a general graph: a list of directed edges
(``src``, ``dst``) sorted by ``src``, every edge within the action radius r_a, plus a flag
for the edges initiated at the start (the "direct neighbours", section 2.1.6 and eq 3.8).
The planner only sees that graph, so other state spaces plug in.
"""
from __future__ import annotations

import itertools
import math
import re
from dataclasses import dataclass
from typing import Any

import numpy as np

GRID_RE = re.compile(r"^(\d+)x(\d+)(?:x(\d+))?([sS]?)$")


@dataclass(frozen=True)
class GridSpec:
    """A parsed grid name: "5x5", "7x7", "5x5x3", "13x3s" (hemisphere) or "13x6S" (full sphere)."""

    n1: int
    n2: int
    n3: int
    spherical: bool
    full_sphere: bool

    @classmethod
    def parse(cls, text: str) -> GridSpec:
        m = GRID_RE.match(text.strip())
        if not m:
            raise ValueError(
                f"grid must look like 5x5, 7x7, 5x5x3 or 13x3s (spherical), got {text!r}"
            )
        n1, n2 = int(m.group(1)), int(m.group(2))
        n3 = int(m.group(3)) if m.group(3) else 1
        if min(n1, n2, n3) < 1:
            raise ValueError(f"grid sizes must be >= 1, got {text!r}")
        suffix = m.group(4)
        return cls(n1, n2, n3, spherical=bool(suffix), full_sphere=suffix == "S")

    def __str__(self) -> str:
        base = f"{self.n1}x{self.n2}" + (f"x{self.n3}" if self.n3 > 1 else "")
        return base + ("S" if self.full_sphere else "s" if self.spherical else "")


def _check_sizes(ra: int, **sizes: int) -> None:
    for name, v in sizes.items():
        if int(v) != v or v < 1:
            raise ValueError(f"grid size {name} must be an integer >= 1, got {v}")
    if int(ra) != ra or ra < 1:
        raise ValueError(f"ra (action radius) must be an integer >= 1, got {ra}")


class StateSpace:
    """Common machinery: nodes, edges, lookup. Subclasses fill the arrays in ``__init__``."""

    kind: str = "graph"
    n: int  # number of reachable states N
    dim_g: int  # dimension of the global space
    shape: tuple[int, ...]  # grid shape (n1, n2, n3); (N,) for a graph
    g: np.ndarray  # (N, dim_g) fixed global coordinates of the nodes
    k: np.ndarray  # (N, D) integer grid positions, 1-based as in eq 3.3
    ra: int
    src: np.ndarray  # (M,) edge sources, sorted
    dst: np.ndarray  # (M,) edge destinations
    initiated0: np.ndarray  # (M,) bool: initiated at the start (direct neighbour or self)
    axis_nb: np.ndarray  # (N, D, 2) index of the -/+ neighbour along each grid axis, -1 if none

    def _finish_edges(self, pairs: list[tuple[int, int, bool]]) -> None:
        pairs.sort()
        self.src = np.array([p[0] for p in pairs], dtype=np.int64)
        self.dst = np.array([p[1] for p in pairs], dtype=np.int64)
        self.initiated0 = np.array([p[2] for p in pairs], dtype=bool)
        self._edge = {(int(a), int(b)): e for e, (a, b) in enumerate(zip(self.src, self.dst))}
        counts = np.bincount(self.src, minlength=self.n)
        if np.any(counts == 0):
            raise ValueError("every state needs at least one allowed action")
        self.starts = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)

    @property
    def m(self) -> int:
        """M: the number of state-actions allowed by r_a."""
        return int(len(self.src))

    def edge(self, i: int, j: int) -> int | None:
        """Index of the action i -> j, or None when j is outside r_a of i."""
        return self._edge.get((int(i), int(j)))

    def actions(self, i: int) -> np.ndarray:
        """Edge indices leaving state i."""
        a = self.starts[i]
        b = self.starts[i + 1] if i + 1 < self.n else len(self.src)
        return np.arange(a, b)

    # -- lookup ---------------------------------------------------------------------------
    def state_of(self, g: np.ndarray) -> tuple[int, float]:
        """The state of a global coordinate (eq 2.11) and the datapoint's mass m' (eq 2.16)."""
        g = self._check_g(g)
        d = np.linalg.norm(self.g - g, axis=1)
        i1 = self._cell_of(g, d)
        d1 = d[i1]
        if len(d) == 1:
            return i1, 1.0
        d_other = d.copy()
        d_other[i1] = np.inf  # the nearest other node: the min of d without i1
        d2 = float(d_other.min())
        m_prime = 1.0 - d1 / d2 if d2 > 0 else 0.0
        return i1, float(min(1.0, max(0.0, m_prime)))

    def _cell_of(self, g: np.ndarray, d: np.ndarray) -> int:
        return int(np.argmin(d))

    def _check_g(self, g: np.ndarray) -> np.ndarray:
        g = np.asarray(g, dtype=float).reshape(-1)
        if g.shape != (self.dim_g,):
            raise ValueError(f"g must have {self.dim_g} values for this state space, got {g.shape[0]}")
        if not np.all(np.isfinite(g)):
            raise ValueError("g contains NaN or infinite values")
        return g

    def global_from_sensors(self, tilt: np.ndarray, g3: float | None = None) -> np.ndarray:
        raise NotImplementedError

    def project(self, tilt: np.ndarray) -> list[float]:
        """Where a tilt reading is drawn in the plane of ``describe()``'s polygons."""
        t = np.asarray(tilt, dtype=float)
        return [float(t[0]), float(t[1])]

    def signature(self) -> dict[str, Any]:
        """What a checkpoint must match to be loaded into this space."""
        return {"kind": self.kind, "shape": list(self.shape), "n": self.n, "ra": self.ra, "m": self.m}

    def describe(self) -> dict[str, Any]:
        raise NotImplementedError


# ---------------------------------------------------------------------------------------------
class CartesianGrid(StateSpace):
    """n1 x n2 (x n3) grid over g in [-1, 1]^D (section 3.2.2).

    Node positions follow eq 3.6, g_i = (2 k_i - n_i - 1) / n_i, and the full-grid index eq 3.3.
    A cell lying entirely outside the unit disk in (g1, g2) is unreachable (no tilt reading can
    land there) and is not a state, so 7x7 loses its four corners. ``disk=False`` keeps every
    cell, for global spaces that are not a tilt.
    """

    kind = "cartesian"

    def __init__(self, n1: int, n2: int, n3: int = 1, ra: int = 1, disk: bool = True) -> None:
        _check_sizes(ra, n1=n1, n2=n2, n3=n3)
        self.n1, self.n2, self.n3, self.ra = int(n1), int(n2), int(n3), int(ra)
        self.shape = (self.n1, self.n2, self.n3)
        self.dim_g = 2 if self.n3 == 1 else 3
        ks, gs, full_index, unreachable = [], [], [], []
        for k3 in range(1, self.n3 + 1):
            for k2 in range(1, self.n2 + 1):
                for k1 in range(1, self.n1 + 1):
                    g1 = (2 * k1 - self.n1 - 1) / self.n1  # eq 3.6
                    g2 = (2 * k2 - self.n2 - 1) / self.n2
                    g3 = (2 * k3 - self.n3 - 1) / self.n3
                    # nearest point of the cell to the origin in (g1, g2)
                    c1 = max(abs(g1) - 1 / self.n1, 0.0)
                    c2 = max(abs(g2) - 1 / self.n2, 0.0)
                    if disk and math.hypot(c1, c2) > 1.0 + 1e-12:
                        unreachable.append((k1, k2, k3))
                        continue
                    ks.append((k1, k2, k3))
                    gs.append((g1, g2, g3)[: self.dim_g])
                    full_index.append(k1 + (k2 - 1) * self.n1 + (k3 - 1) * self.n1 * self.n2)  # eq 3.3
        self.n = len(ks)
        self.k = np.array(ks, dtype=np.int64)[:, : self.dim_g]
        self.g = np.array(gs, dtype=float)
        self.full_index = np.array(full_index, dtype=np.int64)
        self.unreachable = unreachable
        self._pos = {tuple(int(v) for v in row): i for i, row in enumerate(self.k)}
        d = self.k.shape[1]
        self.axis_nb = -np.ones((self.n, d, 2), dtype=np.int64)
        for i, row in enumerate(self.k):
            for ax in range(d):
                for s, step in enumerate((-1, 1)):
                    q = row.copy()
                    q[ax] += step
                    self.axis_nb[i, ax, s] = self._pos.get(tuple(int(v) for v in q), -1)
        # Allowed actions: every state within max norm r_a over grid positions (section 3.2.1).
        # Enumerating offsets keeps construction O(N r_a^D) rather than O(N^2).
        rng_ = range(-self.ra, self.ra + 1)
        offsets = [np.array(o) for o in itertools.product(*([rng_] * d))]
        pairs = []
        for i, ki in enumerate(self.k):
            for off in offsets:
                j = self._pos.get(tuple(int(v) for v in ki + off))
                if j is not None:
                    pairs.append((i, j, int(np.max(np.abs(off))) <= 1))
        self._finish_edges(pairs)

    def index_of_k(self, k: list[int] | tuple[int, ...]) -> int:
        """State index of a 1-based grid position; ValueError when it is not a state."""
        key = tuple(int(v) for v in k)
        if len(key) == 2 and self.dim_g == 3:
            raise ValueError(f"grid position needs {self.dim_g} values, got {len(key)}")
        if key not in self._pos:
            raise ValueError(f"grid position {list(key)} is not a reachable state of {self.shape}")
        return self._pos[key]

    def _cell_of(self, g: np.ndarray, d: np.ndarray) -> int:
        # On a regular grid the nearest node is the node of the containing cell.
        return int(np.argmin(d))

    def global_from_sensors(self, tilt: np.ndarray, g3: float | None = None) -> np.ndarray:
        t = np.asarray(tilt, dtype=float).reshape(-1)
        if t.shape[0] < 2 or not np.all(np.isfinite(t)):
            raise ValueError(f"tilt must hold at least 2 finite values, got {t.tolist()}")
        g = np.clip(t[:2], -1.0, 1.0)
        if self.dim_g == 3:
            if g3 is None or not math.isfinite(g3):
                raise ValueError("this grid has a g3 layer but the robot gave no g3")
            g = np.append(g, np.clip(g3, -1.0, 1.0))
        return g

    def describe(self) -> dict[str, Any]:
        h1, h2 = 1 / self.n1, 1 / self.n2

        def square(k1: int, k2: int) -> list[list[float]]:
            c1 = (2 * k1 - self.n1 - 1) / self.n1
            c2 = (2 * k2 - self.n2 - 1) / self.n2
            return [[c1 - h1, c2 - h2], [c1 + h1, c2 - h2], [c1 + h1, c2 + h2], [c1 - h1, c2 + h2]]

        states = []
        for i in range(self.n):
            k = [int(v) for v in self.k[i]]
            states.append({
                "index": i, "k": k, "g": [float(v) for v in self.g[i]],
                "layer": (k[2] - 1) if self.dim_g == 3 else 0, "polygon": square(k[0], k[1]),
            })
        unreach = [{"k": list(u), "polygon": square(u[0], u[1])} for u in self.unreachable if u[2] == 1]
        return {"kind": self.kind, "shape": list(self.shape), "n": self.n, "dim_g": self.dim_g,
                "m": self.m, "ra": self.ra, "layers": self.n3, "projection": "tilt",
                "states": states, "unreachable": unreach}


# ---------------------------------------------------------------------------------------------
class SphericalGrid(StateSpace):
    """Rings of (nearly) equal solid angle over the tilt sphere, eqs 2.31-2.43.

    ``n_phi`` states on the widest ring, ``n_theta`` rings. Ring k holds
    n_phi_k = Round(Omega_k / Omega_max * n_phi) states (eq 2.39). Node k = (ring, column) sits in
    the n_theta x n_phi embedding grid of eq 3.6, g1 = 1 - 4 theta / pi (eq 2.43, so ring 1 at the
    pole has the largest g1) and g2 = phi' / pi - 1 with phi' = n_phi_k / n_phi * phi (eq 2.42).

    With ``full_sphere`` (needs a 3-axis sensor, thesis section 6.2.1) the rings cover
    theta in [0, pi] and g1 = 1 - 2 theta / pi.
    """

    kind = "spherical"

    def __init__(self, n_phi: int, n_theta: int, n3: int = 1, ra: int = 1, full_sphere: bool = False) -> None:
        _check_sizes(ra, n_phi=n_phi, n_theta=n_theta, n3=n3)
        if n3 != 1:
            raise ValueError("the spherical grid has no g3 layer; use a cartesian grid for n3 > 1")
        self.n_phi, self.n_theta, self.ra, self.full_sphere = int(n_phi), int(n_theta), int(ra), full_sphere
        self.shape = (self.n_phi, self.n_theta, 1)
        self.dim_g = 2
        span = math.pi if full_sphere else math.pi / 2
        self.d_theta = span / self.n_theta  # eq 2.34
        omega = [2 * math.pi * (math.cos((r - 1) * self.d_theta) - math.cos(r * self.d_theta))
                 for r in range(1, self.n_theta + 1)]  # eq 2.36
        om_max = max(omega)
        self.ring_sizes = [max(1, int(math.floor(o / om_max * self.n_phi + 0.5))) for o in omega]  # eq 2.39
        ks, gs = [], []
        for r in range(1, self.n_theta + 1):
            theta_c = (r - 0.5) * self.d_theta
            g1 = 1 - 2 * theta_c / span
            for c in range(1, self.ring_sizes[r - 1] + 1):
                g2 = (2 * c - self.n_phi - 1) / self.n_phi  # eq 3.6 in the embedding grid
                ks.append((r, c))
                gs.append((g1, g2))
        self.n = len(ks)  # eq 2.40
        self.k = np.array(ks, dtype=np.int64)
        self.g = np.array(gs, dtype=float)
        self._pos = {(int(r), int(c)): i for i, (r, c) in enumerate(ks)}
        # hyperSOM neighbours: along phi within the ring (cyclic), along theta the same column.
        self.axis_nb = -np.ones((self.n, 2, 2), dtype=np.int64)
        for i, (r, c) in enumerate(ks):
            nr = self.ring_sizes[r - 1]
            if nr > 1:
                self.axis_nb[i, 1, 0] = self._pos[(r, (c - 2) % nr + 1)]
                self.axis_nb[i, 1, 1] = self._pos[(r, c % nr + 1)]
            self.axis_nb[i, 0, 0] = self._pos.get((r - 1, c), -1)
            self.axis_nb[i, 0, 1] = self._pos.get((r + 1, c), -1)
        pairs = []
        for i, (ri, ci) in enumerate(ks):
            for j, (rj, cj) in enumerate(ks):
                if abs(ri - rj) > self.ra:
                    continue
                dist = self._distance(ri, ci, rj, cj)
                if dist <= self.ra + 1e-9:
                    pairs.append((i, j, dist <= 1 + 1e-9))
        self._finish_edges(pairs)

    def _distance(self, r1: int, c1: int, r2: int, c2: int) -> float:
        """Max norm of (ring difference, longitudinal distance at the ring closest to the pole).

        The longitudinal distance is measured in state widths of the polar-most of the two
        rings, between the states' centre longitudes, and wraps around (phi is cyclic). This rule
        is symmetric, so M counts each neighbour pair in both directions.
        """
        n_near = self.ring_sizes[min(r1, r2) - 1]
        u1 = (c1 - 0.5) / self.ring_sizes[r1 - 1] * n_near
        u2 = (c2 - 0.5) / self.ring_sizes[r2 - 1] * n_near
        du = abs(u1 - u2) % n_near
        du = min(du, n_near - du)
        return max(abs(r1 - r2), du)

    def index_of_k(self, k: list[int] | tuple[int, ...]) -> int:
        key = tuple(int(v) for v in k)
        if key not in self._pos:
            raise ValueError(f"grid position {list(key)} (ring, column) is not a state of this sphere")
        return self._pos[key]

    def angles(self, tilt: np.ndarray) -> tuple[float, float]:
        """(theta, phi) of a tilt reading (eqs 2.31-2.32); phi = 0 towards the belly, pi at the back.

        With 2 axes the vertical component is assumed positive (the thesis's up/down blindness).
        """
        t = np.asarray(tilt, dtype=float).reshape(-1)
        if t.shape[0] < 2 or not np.all(np.isfinite(t)):
            raise ValueError(f"tilt must hold at least 2 finite values, got {t.tolist()}")
        x, y = float(np.clip(t[0], -1, 1)), float(np.clip(t[1], -1, 1))
        if self.full_sphere:
            if t.shape[0] < 3:
                raise ValueError("the full-sphere grid needs a 3-axis tilt (up/down); got 2 values")
            z = float(np.clip(t[2], -1, 1))
            norm = math.sqrt(x * x + y * y + z * z) or 1.0
            x, y, z = x / norm, y / norm, z / norm
        else:
            rr = math.hypot(x, y)
            if rr > 1:
                x, y = x / rr, y / rr
            z = math.sqrt(max(0.0, 1 - x * x - y * y))  # eq 2.32, sign taken positive
        theta = math.acos(max(-1.0, min(1.0, z)))  # eq 2.31
        # Measured from the belly so that lying on the back (0, -1) is phi = pi: with odd n_phi
        # that is the middle of a state, as section 4.3.2 asks.
        phi = math.atan2(x, y) % (2 * math.pi)
        return theta, phi

    def global_from_sensors(self, tilt: np.ndarray, g3: float | None = None) -> np.ndarray:
        theta, phi = self.angles(tilt)
        span = math.pi if self.full_sphere else math.pi / 2
        r = min(self.n_theta, max(1, math.ceil(theta / self.d_theta - 1e-12)))  # eq 2.41
        phi_p = self.ring_sizes[r - 1] / self.n_phi * phi  # eq 2.42
        return np.array([1 - 2 * theta / span, phi_p / math.pi - 1])  # eq 2.43

    def _cell_of(self, g: np.ndarray, d: np.ndarray) -> int:
        span = math.pi if self.full_sphere else math.pi / 2
        theta = (1 - g[0]) * span / 2
        r = min(self.n_theta, max(1, math.ceil(theta / self.d_theta - 1e-12)))
        c = int(math.floor((g[1] + 1) / 2 * self.n_phi)) + 1
        c = min(self.ring_sizes[r - 1], max(1, c))
        return self._pos[(r, c)]

    def project(self, tilt: np.ndarray) -> list[float]:
        theta, phi = self.angles(tilt)
        rad = math.sin(theta) if not self.full_sphere else theta / math.pi
        return [rad * math.sin(phi), rad * math.cos(phi)]

    def describe(self) -> dict[str, Any]:
        def pt(theta: float, phi: float) -> list[float]:
            rad = math.sin(theta) if not self.full_sphere else theta / math.pi
            return [rad * math.sin(phi), rad * math.cos(phi)]

        states = []
        for i, (r, c) in enumerate(self.k):
            nr = self.ring_sizes[r - 1]
            t0, t1 = (r - 1) * self.d_theta, r * self.d_theta
            p0, p1 = (c - 1) * 2 * math.pi / nr, c * 2 * math.pi / nr
            arc = np.linspace(p0, p1, 9)
            poly = [pt(t1, p) for p in arc] + [pt(t0, p) for p in arc[::-1]]
            states.append({"index": i, "k": [int(r), int(c)], "g": [float(v) for v in self.g[i]],
                           "layer": 0, "polygon": poly})
        return {"kind": self.kind, "shape": list(self.shape), "n": self.n, "dim_g": 2, "m": self.m,
                "ra": self.ra, "layers": 1, "ring_sizes": self.ring_sizes,
                "projection": "azimuthal" if self.full_sphere else "tilt",
                "states": states, "unreachable": []}


# ---------------------------------------------------------------------------------------------
class GraphSpace(StateSpace):
    """States with an explicit action graph and no global geometry (Algorithm 4's maze).

    ``edges`` lists allowed (i, j) actions; all are initiated at the start.
    """

    kind = "graph"

    def __init__(self, n: int, edges: list[tuple[int, int]], positions: np.ndarray | None = None) -> None:
        if n < 1:
            raise ValueError(f"n must be >= 1, got {n}")
        self.n, self.ra, self.dim_g = int(n), 1, 1
        self.shape = (self.n,)
        self.k = np.asarray(positions if positions is not None else np.arange(n)[:, None], dtype=np.int64)
        self.g = np.arange(n, dtype=float)[:, None]
        self.axis_nb = -np.ones((self.n, self.k.shape[1], 2), dtype=np.int64)
        seen = set()
        pairs = []
        for i, j in edges:
            if not (0 <= i < n and 0 <= j < n):
                raise ValueError(f"edge ({i}, {j}) names a state outside 0..{n - 1}")
            if (i, j) not in seen:
                seen.add((i, j))
                pairs.append((int(i), int(j), True))
        self._finish_edges(pairs)

    def describe(self) -> dict[str, Any]:
        return {"kind": self.kind, "shape": list(self.shape), "n": self.n, "dim_g": 1, "m": self.m,
                "ra": 1, "layers": 1, "projection": "none", "states": [], "unreachable": []}


def tilt_axes_problem(grid: str, axes: int) -> str | None:
    """Why a grid cannot be used with a sensor of ``axes`` tilt axes, or None when it can.

    Up/down sight (docs/algorithm.md L7): a 3-axis reading is only used by a state space over
    the whole sphere (``AxBS``), and that space needs the third axis to tell up from down.
    """
    spec = GridSpec.parse(grid)
    if axes == 3 and not spec.full_sphere:
        return (f"grid {spec} reads 2 tilt axes, the body has 3; with --tilt-axes 3 use a "
                f"full-sphere grid such as --grid 13x6S")
    if axes != 3 and spec.full_sphere:
        return (f"grid {spec} covers the whole sphere and needs a 3-axis tilt (--tilt-axes 3); "
                f"a {axes}-axis body cannot tell up from down")
    return None


def make_space(grid: str, ra: int = 1) -> StateSpace:
    """Build the state space named by a grid string (see ``GridSpec.parse``)."""
    spec = GridSpec.parse(grid)
    if spec.spherical:
        return SphericalGrid(spec.n1, spec.n2, spec.n3, ra=ra, full_sphere=spec.full_sphere)
    return CartesianGrid(spec.n1, spec.n2, spec.n3, ra=ra)
