"""Accelerometer preprocessing shared by the simulated and the real sensor (section 2.3.2).

The chain is: a closest-of-k peak filter on every new value (the Arduino's step 1), rescaling
to [-1, 1] (step 2), then, when the agent asks for a reading, the exponentially weighted mean
of the stack of values collected since the last reading (eqs 2.29-2.30).
"""
from __future__ import annotations

from collections import deque

import numpy as np


def closest_of_k(candidates: np.ndarray, last: np.ndarray | None) -> np.ndarray:
    """Of k raw measurements (shape (k, axes)), accept the one closest to the last accepted.

    This drops the short, high impulse peaks caused by impacts. With no history the median
    candidate is taken.
    """
    c = np.asarray(candidates, dtype=float)
    if c.ndim == 1:
        c = c[None, :]
    if last is None:
        return np.median(c, axis=0)
    d = np.linalg.norm(c - np.asarray(last, dtype=float), axis=1)
    return c[int(np.argmin(d))]


def rescale(raw: np.ndarray, zero: np.ndarray | float = 0.0, one_g: np.ndarray | float = 1000.0) -> np.ndarray:
    """Raw counts (1000 is about 1 g) -> [-1, 1] per axis."""
    return np.clip((np.asarray(raw, dtype=float) - zero) / one_g, -1.0, 1.0)


def weighted_mean(stack: np.ndarray, lam: float) -> np.ndarray:
    """Eq 2.29 over a stack ordered oldest first: v_{i+1} = lam v_i + (1 - lam) s_{i+1}.

    The k-th newest sample gets weight (1 - lam) lam^(k-1) (eq 2.30); the oldest sample seeds v.
    """
    if not 0.0 <= lam <= 1.0:
        raise ValueError(f"lam must be in [0, 1], got {lam}")
    s = np.asarray(stack, dtype=float)
    if len(s) == 0:
        raise ValueError("weighted_mean of an empty stack")
    # Closed form of the recursion: the oldest sample keeps weight lam^(n-1), the k-th newest
    # (1 - lam) lam^(k-1) (eq 2.30). One dot product instead of a Python loop over the stack.
    n = len(s)
    w = (1.0 - lam) * lam ** np.arange(n - 1, -1, -1, dtype=float)
    w[0] = lam ** (n - 1)
    return np.tensordot(w, s, axes=1)


class TiltFilter:
    """The whole chain for one sensor stream: push groups of k raw samples, read the mean."""

    def __init__(self, axes: int = 2, lam: float = 0.8, stack: int = 100,
                 zero: np.ndarray | float = 0.0, one_g: np.ndarray | float = 1000.0) -> None:
        if axes not in (2, 3):
            raise ValueError(f"axes must be 2 or 3, got {axes}")
        if not 0.0 <= lam <= 1.0:
            raise ValueError(f"lam must be in [0, 1], got {lam}")
        self.axes, self.lam, self.zero, self.one_g = axes, lam, zero, one_g
        self._last_raw: np.ndarray | None = None
        self._stack: deque[np.ndarray] = deque(maxlen=stack)
        self.latest = np.zeros(axes)
        self.last_read_n = 0  # values the last read() averaged (about 100 at 100 Hz and t_rest = 1 s)

    def push(self, candidates: np.ndarray) -> np.ndarray:
        """Feed k raw candidates of one sample period; returns the accepted, rescaled value."""
        raw = closest_of_k(candidates, self._last_raw)
        self._last_raw = raw
        self.latest = rescale(raw, self.zero, self.one_g)
        self._stack.append(self.latest)
        return self.latest

    def push_many(self, candidates: np.ndarray) -> np.ndarray:
        """Feed n sample periods at once, shape (n, k, axes): the same result as n ``push`` calls.

        The closest-of-k choice is sequential, but which candidate of period i wins depends only
        on which candidate of period i-1 won. So the k x k table "previous winner -> winner" is
        computed for all periods at once, and only the walk along it is a loop (over integers).
        This lets the simulator filter a whole iteration of 100 Hz samples in one pass.
        """
        c = np.asarray(candidates, dtype=float)
        if c.ndim != 3 or c.shape[2] != self.axes:
            raise ValueError(f"push_many needs shape (n, k, {self.axes}), got {c.shape}")
        n, k = c.shape[0], c.shape[1]
        if n == 0:
            return self.latest
        # With no history the first value is the median candidate, as in closest_of_k; it then
        # plays the previous winner of period 1. Either way the anchor heads the chain as a
        # pseudo-period whose k "candidates" are all the anchor.
        first = self._last_raw is None
        anchor = np.median(c[0], axis=0) if first else np.asarray(self._last_raw, dtype=float)
        chain = c[1:] if first else c
        p = np.empty((len(chain) + 1, k, self.axes))
        p[0] = anchor
        p[1:] = chain
        dist = np.zeros((len(chain), k, k))  # [period, previous winner, candidate]
        for ax in range(self.axes):  # per axis: cheaper than one 4-d broadcast
            v = p[:, :, ax]
            diff = v[1:, None, :] - v[:-1, :, None]
            dist += diff * diff
        idx, j = [], 0
        for row in dist.argmin(axis=2).tolist():  # row[previous winner] -> winner
            j = row[j]
            idx.append(j)
        chosen = chain[np.arange(len(chain)), idx]
        if first:
            chosen = np.concatenate((anchor[None, :], chosen))
        self._last_raw = chosen[-1].copy()
        values = rescale(chosen[-self._stack.maxlen:] if self._stack.maxlen else chosen, self.zero, self.one_g)
        self._stack.extend(values)  # a bounded deque keeps only the newest anyway
        self.latest = values[-1].copy()
        return self.latest

    def push_value(self, value: np.ndarray) -> np.ndarray:
        """Feed one already peak-filtered and rescaled value (the Arduino did steps 1-2)."""
        self.latest = np.clip(np.asarray(value, dtype=float), -1.0, 1.0)
        self._stack.append(self.latest)
        return self.latest

    def read(self) -> np.ndarray:
        """Weighted mean of the stack (eq 2.29); the stack is then cleared but for the newest."""
        self.last_read_n = len(self._stack)
        if not self._stack:
            return self.latest.copy()
        v = weighted_mean(np.array(self._stack), self.lam)
        newest = self._stack[-1]
        self._stack.clear()
        self._stack.append(newest)
        return v
