"""The hyperspace self-organising map (thesis section 2.2, Algorithms 1-3).

Each node i has a fixed global coordinate g_i and grid position k_i (from the state space),
an evolving direct coordinate x_i and a mass m_i. Training pulls x_i towards observed postures
(eq 2.17), failures decay the goal's mass (eq 2.18), and with generalisation every datapoint is
extrapolated to all nodes with exponentially falling mass (eqs 2.21-2.27).
"""
from __future__ import annotations

import math

import numpy as np

from brain.states import StateSpace

NORMS = ("euclidean", "max", "l1")
NODE_XS = ("mean", "last")  # how a node takes its own datapoint: eq 2.17, or L13
FALLOFF_CACHE_N = 256  # grids up to this many nodes keep eq 2.26's falloff per node (HyperSOM._falloff_of)


def search_radius(m: float, widen: float = 1.0) -> float:
    """Eq 2.14, r = 1 / (1 + m). G1 (a widened go-to retry) and L10 (radius_scale) multiply it,
    capped at 1, the radius of a node without mass."""
    r = 1.0 / (1.0 + m)
    return r if widen == 1.0 else min(1.0, widen * r)


class HyperSOM:
    """Nodes of the hyperSOM over a state space, with direct coordinates of dimension ``dim_x``."""

    def __init__(self, space: StateSpace, dim_x: int, lam: float = 0.8, xi: float = math.log(100),
                 generalize: bool = True, gen_norm: str = "euclidean", clip_approx: bool = True,
                 sa_mass: bool = False, decay_start: bool = False, node_x: str = "mean") -> None:
        if int(dim_x) != dim_x or dim_x < 1:
            raise ValueError(f"dim_x must be an integer >= 1, got {dim_x}")
        if not 0.0 <= lam <= 1.0:
            raise ValueError(f"lam (mass decay) must be in [0, 1], got {lam}")
        if not (math.isfinite(xi) and xi >= 0):
            raise ValueError(f"xi (generalisation decay) must be finite and >= 0, got {xi}")
        if gen_norm not in NORMS:
            raise ValueError(f"gen_norm must be one of {NORMS}, got {gen_norm!r}")
        self.space, self.dim_x, self.lam, self.xi = space, int(dim_x), float(lam), float(xi)
        self.generalize, self.gen_norm, self.clip_approx = bool(generalize), gen_norm, bool(clip_approx)
        if node_x not in NODE_XS:
            raise ValueError(f"node_x must be one of {NODE_XS}, got {node_x!r}")
        self.node_x = node_x  # L13: "last" keeps the datapoint's own posture at its node
        self.frozen = False
        self.x = np.zeros((space.n, self.dim_x))  # eq 3.7
        self.m = np.zeros(space.n)
        k = space.k.astype(float)
        self._k = k
        self._falloff: dict[tuple[int, float, str], tuple[np.ndarray, np.ndarray]] = {}
        # Options beyond the thesis (docs/algorithm.md, "Learner options"); off by default.
        self.decay_start = bool(decay_start)
        self.sa_mass = bool(sa_mass)
        if self.sa_mass:
            # m_i = m_free_i + sum of the masses of the state-actions into i (section 7.2).
            self.m_sa = np.zeros(space.m)
            self.m_free = np.zeros(space.n)

    # -- Algorithm 2 -------------------------------------------------------------------------
    def update(self, x: np.ndarray, m_prime: float, i_c: int, i_g: int | None, i_p: int | None = None) -> None:
        """Train on the datapoint (x, m') observed in state i_c after aiming from i_p for i_g."""
        if self.frozen:
            return
        if self.sa_mass:
            self._update_sa(x, m_prime, i_c, i_g, i_p)
            return
        self.decay(i_c, i_g, i_p)
        self._train(x, m_prime, i_c)

    def decay(self, i_c: int, i_g: int | None, i_p: int | None = None) -> None:
        """Algorithm 2's decay alone: a failed transition (i_c != i_g) decays the goal's mass (eq
        2.18), and with L3 the start node's; no node is trained. (Not for sa_mass maps.)"""
        if self.frozen:
            return
        if i_g is not None and i_c != i_g:
            self.m[i_g] *= self.lam  # eq 2.18: a failed transition decays the goal's mass
            if self.decay_start and i_p is not None and i_p != i_g:
                self.m[i_p] *= self.lam  # section 6.2.7: the start node too

    def _train(self, x: np.ndarray, m_prime: float, i_c: int) -> None:
        if not self.generalize:
            self._merge(i_c, x, m_prime)
            return
        xs, ms = self.approximations(x, m_prime, i_c)
        # Update(x'_j, m'_j, j, j, ..., False) for all j: the centre of mass of eq 2.17, vectorised.
        total = self.m + ms
        w = np.divide(ms, total, out=np.zeros_like(ms), where=total > 0)
        self.x += w[:, None] * (xs - self.x)
        self.m = total
        if self.node_x == "last":
            self.x[i_c] = x  # L13: the node holds the posture itself, not a mean with the old one

    def _update_sa(self, x: np.ndarray, m_prime: float, i_c: int, i_g: int | None, i_p: int | None) -> None:
        """Per-state-action mass (section 7.2, second bullet; docs/algorithm.md L2).

        The datapoint's own mass m' goes to the state-action (i_p, i_c) that brought the body
        here, if it is an allowed one; generalised masses (eq 2.26) go to the nodes' free
        shares. A failure of (i_p, i_g) decays that state-action's share and i_g's free share,
        never the shares of the other state-actions into i_g.
        """
        e_arrive = self.space.edge(i_p, i_c) if i_p is not None else None
        if i_g is not None and i_c != i_g:
            e_fail = self.space.edge(i_p, i_g) if i_p is not None else None
            if e_fail is not None:
                self.m_sa[e_fail] *= self.lam
            self.m_free[i_g] *= self.lam
            if self.decay_start and i_p is not None and i_p != i_g:
                self.m_free[i_p] *= self.lam
                self.m_sa[self.space.dst == i_p] *= self.lam
        self.m = self._node_mass()
        before = self.m.copy()
        self._train(x, m_prime, i_c)
        added = self.m - before
        if e_arrive is not None:
            added[i_c] -= m_prime
            self.m_sa[e_arrive] += m_prime
        self.m_free += added
        self.m = self._node_mass()

    def _node_mass(self) -> np.ndarray:
        return self.m_free + np.bincount(self.space.dst, weights=self.m_sa, minlength=self.space.n)

    def load_sa(self, m_sa: np.ndarray | None, m_free: np.ndarray | None) -> None:
        """Restore the per-state-action shares; a thesis brain's masses all become free shares."""
        if m_sa is None or m_free is None:
            self.m_sa = np.zeros(self.space.m)
            self.m_free = self.m.copy()
        else:
            self.m_sa, self.m_free = np.array(m_sa, dtype=float), np.array(m_free, dtype=float)
        self.m = self._node_mass()

    def _merge(self, i: int, x: np.ndarray, m_prime: float) -> None:
        """Eq 2.17: x_i <- (m_i x_i + m' x') / (m_i + m'), m_i <- m_i + m'."""
        total = self.m[i] + m_prime
        if self.node_x == "last":
            self.x[i] = x  # L13
        elif total > 0:
            self.x[i] = (self.m[i] * self.x[i] + m_prime * x) / total
        self.m[i] = total

    def approximations(self, x: np.ndarray, m_prime: float, i_c: int) -> tuple[np.ndarray, np.ndarray]:
        """The approximation (x'_j, m'_j) of every node from a datapoint in i_c (eqs 2.21-2.27).

        For each grid axis the spanning vector v_d is the mass-weighted mean (eq 2.23) of
        v+ = x_+ - x' and v- = x' - x_- (eq 2.22), over the neighbours that exist. A missing
        neighbour, or two massless ones, gives no direction (v_d = 0).
        """
        nb = self.space.axis_nb[i_c]  # (D, 2): minus / plus neighbour per axis
        d = nb.shape[0]
        v = np.zeros((d, self.dim_x))
        for ax in range(d):
            i_minus, i_plus = int(nb[ax, 0]), int(nb[ax, 1])
            m_minus = self.m[i_minus] if i_minus >= 0 else 0.0
            m_plus = self.m[i_plus] if i_plus >= 0 else 0.0
            if m_minus + m_plus <= 0:
                continue
            acc = np.zeros(self.dim_x)
            if i_plus >= 0:
                acc += m_plus * (self.x[i_plus] - x)
            if i_minus >= 0:
                acc += m_minus * (x - self.x[i_minus])
            v[ax] = acc / (m_minus + m_plus)
        dk, fall = self._falloff_of(i_c)
        xs = x[None, :] + dk @ v  # eq 2.24
        if self.clip_approx:
            np.clip(xs, -1.0, 1.0, out=xs)  # direct space is [-1, 1]^m (section 2.3.1)
        ms = m_prime * fall  # eq 2.26
        xs[i_c] = x  # (x'_i, m'_i) = (x', m') exactly
        ms[i_c] = m_prime
        return xs, ms

    def _falloff_of(self, i_c: int) -> tuple[np.ndarray, np.ndarray]:
        """dk = k - k_c (eq 2.25) and the falloff exp(-xi |dk|) of eq 2.26 for a datapoint in
        node i_c: fixed by the grid, xi and the norm, so kept per node (bench brain) on grids of
        up to FALLOFF_CACHE_N nodes (it grows as N^2: about 2 MB at N = 256)."""
        key = (i_c, self.xi, self.gen_norm)
        hit = self._falloff.get(key)
        if hit is None:
            dk = self._k - self._k[i_c]
            if self.gen_norm == "euclidean":
                dist = np.sqrt((dk * dk).sum(axis=1))
            elif self.gen_norm == "max":
                dist = np.abs(dk).max(axis=1)
            else:
                dist = np.abs(dk).sum(axis=1)
            hit = (dk, np.exp(-self.xi * dist))
            if self.space.n <= FALLOFF_CACHE_N:
                self._falloff[key] = hit
        return hit

    # -- Algorithm 3 -------------------------------------------------------------------------
    def target(self, i: int, rng: np.random.Generator, explore: bool = True, widen: float = 1.0) -> np.ndarray:
        """GetTarget: x_i + (1/(1+m_i)) u n, u ~ U(0,1), n ~ N(0, I), clamped to [-1, 1] (eqs 2.13-2.15).

        ``widen`` (G1, go-to retries only) multiplies the radius, capped at 1, the radius of a
        node without mass."""
        x = self.x[i]
        if not explore:
            return np.clip(x, -1.0, 1.0)
        r = search_radius(self.m[i], widen)  # eq 2.14
        u = rng.random()
        dx = rng.standard_normal(self.dim_x)
        return np.clip(x + r * u * dx, -1.0, 1.0)
