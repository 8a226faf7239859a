"""The planner: a learned Markov model of transitions, curiosity rewards and Q-values.

Section 2.1 of the thesis. The planner sees states and a graph of allowed actions (an action is
"try to reach state s_g"); it knows nothing about postures or robots.

Records (section 2.1.4): for every allowed state-action e = (s_i, s_g) the counts of success
and failure T(s_i, s_g, success/fail), and for every goal state T(s_g, success/fail), both capped
by renormalisation (eq 2.9). With ``transition_model="full"`` the failures also remember where
they ended, T(s_i, s_g, s_f), stored sparsely for goals within r_a only (section 6.2.5).
"""
from __future__ import annotations

import math

import numpy as np

from brain.states import StateSpace

CHOOSERS = ("ac", "acw0", "ra", "mass", "conn")  # mass, conn: section 6.2.3's other ideas
MODELS = ("success", "full")
TS_INITS = ("once", "per_neighbour")  # T(s_g) initiation: choice C6, or section 2.1.6 literally
FAIL_VALUES = ("none", "stay")  # what a failure is worth in the success model: C3, or gamma V(s_i)
CONN_REFRESH = 25  # steps between exact recomputations of the reach matrix (conn chooser)


# The smallest positive double: where an old probability is too small to be represented at all,
# the surprise of eq 2.4 is taken as if it were this, a large finite number (b (ln b + 744)).
_SMALLEST = math.ulp(0.0)


def kl(p_old: float, p_new: float, q_old: float | None = None) -> float:
    """Eq 2.4 for the two-outcome distributions of eq 2.8: sum_i P'_i ln(P'_i / P_i).

    ``q_old`` is 1 - p_old computed from the counts (fail / total), which stays positive where
    ``1.0 - p_old`` rounds to 0. Eq 2.9 shrinks the rarer count a little with every observation
    of the other: after 715 successes in a row of one state-action (cap 20; 6,591 for a state's
    record, cap 200) the failure count is below 1e-15 of the success count, p_old is 1.0 in
    floating point, and the next failure would divide by zero: an infinite reward, NaN values
    and a crash (seen in a 20,000-iteration run; docs/algorithm.md C20). Only that case reads
    ``q_old``; every other is computed as before, bit for bit. A count that underflowed to 0 is
    read as the smallest positive double, and a ratio that would overflow is taken as a
    difference of logs: the reward is large, never inf.
    """
    total = 0.0
    for a, b, exact in ((p_old, p_new, p_old), (1.0 - p_old, 1.0 - p_new, q_old)):
        a, b = float(a), float(b)  # Python floats: an overflow below is inf, with no warning
        if b > 0.0:
            if not a > 0.0:
                a = float(exact) if exact is not None and exact > 0.0 else _SMALLEST
            ratio = b / a
            # b / a overflows only for an a of about 1e-307 or less; then the logs are taken apart
            total += b * (math.log(ratio) if ratio < math.inf else math.log(b) - math.log(a))
    return total


def kl_of_update(succ: float, fail: float, success: bool, cap: float) -> tuple[float, float, float]:
    """Counts after one more observation (with eq 2.9's cap) and the information gained."""
    p_old = succ / (succ + fail)
    s2, f2 = (succ + 1.0, fail) if success else (succ, fail + 1.0)
    tot = s2 + f2
    if tot > cap:  # eq 2.9: T <- T / sum(T) * max_T; probabilities are kept
        s2, f2 = s2 / tot * cap, f2 / tot * cap
    return s2, f2, kl(p_old, s2 / (s2 + f2), fail / (succ + fail))


def _add_pair(succ: float, fail: float, cap: float) -> tuple[float, float, float]:
    """One more success and one more failure, renormalised to the cap (eq 2.9)."""
    s2, f2 = succ + 1.0, fail + 1.0
    if s2 + f2 > cap:
        s2, f2 = s2 / (s2 + f2) * cap, f2 / (s2 + f2) * cap
    return s2, f2, 0.0


def expected_gain(succ: float, fail: float, cap: float) -> float:
    """The information one more observation is expected to bring, under the current estimate."""
    p = succ / (succ + fail)
    return p * kl_of_update(succ, fail, True, cap)[2] + (1 - p) * kl_of_update(succ, fail, False, cap)[2]


class Planner:
    """Curiosity-driven model-based Q-learning over a state space's action graph."""

    def __init__(self, space: StateSpace, chooser: str = "ac", gamma: float = 0.9,
                 max_ts: float = 200, max_tsa: float = 20, transition_model: str = "success",
                 vi_tol: float = 1e-6, vi_max_sweeps: int = 100, ts_init: str = "once",
                 fail_value: str = "none", record_outcomes: bool = False) -> None:
        if chooser not in CHOOSERS:
            raise ValueError(f"chooser must be one of {CHOOSERS}, got {chooser!r}")
        if not 0.0 <= gamma < 1.0:
            raise ValueError(f"gamma must be in [0, 1), got {gamma}")
        if not max_ts >= 2:
            raise ValueError(f"max_ts must be >= 2 (one success and one failure), got {max_ts}")
        if not max_tsa >= 2:
            raise ValueError(f"max_tsa must be >= 2 (one success and one failure), got {max_tsa}")
        if transition_model not in MODELS:
            raise ValueError(f"transition_model must be one of {MODELS}, got {transition_model!r}")
        if ts_init not in TS_INITS:
            raise ValueError(f"ts_init must be one of {TS_INITS}, got {ts_init!r}")
        if fail_value not in FAIL_VALUES:
            raise ValueError(f"fail_value must be one of {FAIL_VALUES}, got {fail_value!r}")
        if fail_value == "stay" and transition_model == "full":
            raise ValueError("fail_value='stay' is for the success model; the full model already "
                             "values where failures lead")
        if record_outcomes and transition_model == "full":
            raise ValueError("record_outcomes is for the success model; the full model records where "
                             "failures lead already")
        if int(vi_max_sweeps) != vi_max_sweeps or vi_max_sweeps < 1:
            raise ValueError(f"vi_max_sweeps must be an integer >= 1, got {vi_max_sweeps}")
        self.space, self.chooser, self.gamma = space, chooser, float(gamma)
        self.max_ts, self.max_tsa, self.model = float(max_ts), float(max_tsa), transition_model
        self.vi_tol, self.vi_max_sweeps = float(vi_tol), int(vi_max_sweeps)
        self.ts_init, self.fail_value = ts_init, fail_value
        # Where failures led, T(s_i, s_g, s_f): the full model's record, learnt by it; with
        # record_outcomes (G4) the success model keeps it too, for go-to only.
        self.outcomes = transition_model == "full" or bool(record_outcomes)
        n, m = space.n, space.m
        self.src, self.dst, self.starts = space.src, space.dst, space.starts
        # Initiation (sections 2.1.6 and 3.2.2): one success and one failure to the state
        # itself and to each direct neighbour; those are the actions allowed at the start.
        self.init = space.initiated0.copy()
        self.succ = np.where(self.init, 1.0, 0.0)
        self.fail = np.where(self.init, 1.0, 0.0)
        self.tried = np.zeros(m, dtype=np.int64)
        self.ts_succ = np.ones(n)
        self.ts_fail = np.ones(n)
        if ts_init == "per_neighbour":
            # Section 2.1.6 read literally: T(s_g) = sum_i T(s_i, s_g), one success and one
            # failure per initiated incoming state-action (the self-action included).
            k = np.bincount(self.dst[self.init], minlength=n).astype(float)
            k = np.minimum(k, self.max_ts / 2.0)
            self.ts_succ, self.ts_fail = k.copy(), k.copy()
        g0 = expected_gain(1.0, 1.0, self.max_tsa)
        # A state-action's reward is the information its last attempt brought (eq 2.7); an
        # untried one is credited with what a first attempt is expected to bring.
        self.r_sa = np.where(self.init, g0, 0.0)
        self.r_s = np.full(n, expected_gain(1.0, 1.0, self.max_ts))
        if ts_init == "per_neighbour":
            self.r_s = np.array([expected_gain(a, b, self.max_ts) for a, b in zip(self.ts_succ, self.ts_fail)])
        # Section 6.2.3's other choosers weigh the curiosity reward by what the last attempt of a
        # state-action changed: the goal's mass ("mass") or the mean reach probability ("conn").
        # An untried state-action keeps the neutral weight 1.
        self.w_sa = np.ones(m) if chooser in ("mass", "conn") else np.zeros(0)
        self.reach = self.reach_matrix() if chooser == "conn" else np.zeros((0, 0))
        self.reach_age = np.zeros(1, dtype=np.int64)  # observations since the exact recomputation
        self.v = np.zeros(n)
        self.q = np.zeros(m)
        # Sparse failure outcomes T(s_i, s_g, s_f), f != g: the full model's, or G4's record.
        self.fo_edge = np.zeros(0, dtype=np.int64)
        self.fo_dst = np.zeros(0, dtype=np.int64)
        self.fo_cnt = np.zeros(0)
        self._fo_index: dict[tuple[int, int], int] = {}
        if self.outcomes:
            for e in np.flatnonzero(self.init):
                self._init_failure_outcomes(int(e))
        self.sweeps_last = 0
        self.update_values()

    # -- records -----------------------------------------------------------------------------
    def _init_failure_outcomes(self, e: int) -> None:
        i, g = int(self.src[e]), int(self.dst[e])
        if i != g:
            self._add_outcome(e, i, 1.0)  # the initial failure stays where it started
        else:
            nbs = [int(self.dst[a]) for a in self.space.actions(i)
                   if self.space.initiated0[a] and int(self.dst[a]) != i]
            for j in nbs:
                self._add_outcome(e, j, 1.0 / len(nbs))

    def _add_outcome(self, e: int, f: int, c: float) -> None:
        key = (e, f)
        idx = self._fo_index.get(key)
        if idx is None:
            self._fo_index[key] = len(self.fo_cnt)
            self.fo_edge = np.append(self.fo_edge, e)
            self.fo_dst = np.append(self.fo_dst, f)
            self.fo_cnt = np.append(self.fo_cnt, c)
        else:
            self.fo_cnt[idx] += c

    def _initiate(self, e: int) -> None:
        self.init[e] = True
        self.succ[e], self.fail[e] = 1.0, 1.0
        if self.ts_init == "per_neighbour":
            g = int(self.dst[e])
            self.ts_succ[g], self.ts_fail[g], _ = _add_pair(self.ts_succ[g], self.ts_fail[g], self.max_ts)
        self.r_sa[e] = expected_gain(1.0, 1.0, self.max_tsa)
        if self.outcomes:
            self._init_failure_outcomes(e)

    def _record(self, e: int, success: bool, f: int) -> float:
        """One observation of state-action e; returns its KL gain."""
        s2, f2, gain = kl_of_update(self.succ[e], self.fail[e], success, self.max_tsa)
        scale = (s2 + f2) / (self.succ[e] + self.fail[e] + 1.0)  # < 1 only when eq 2.9 fired
        if self.outcomes:
            if not success:
                self._add_outcome(e, f, 1.0)
            if scale < 1.0:
                self.fo_cnt[self.fo_edge == e] *= scale
        self.succ[e], self.fail[e] = s2, f2
        self.tried[e] += 1
        self.r_sa[e] = gain
        return gain

    def observe(self, s_i: int, s_g: int, s_f: int, mass_change: float | None = None) -> dict[str, float]:
        """Record that trying s_i -> s_g ended in s_f; returns the KL rewards of eq 2.7.

        ``mass_change`` is what the mass chooser weighs with: the change of the goal's success
        probability under eq 3.9 that this attempt caused (given by the agent, which owns masses).
        """
        e = self.space.edge(s_i, s_g)
        if e is None or not self.init[e]:
            raise ValueError(f"{s_i} -> {s_g} is not an allowed action")
        success = s_f == s_g
        if not success:
            e_new = self.space.edge(s_i, s_f)
            if e_new is not None and not self.init[e_new]:
                # An action discovered by accident within r_a (section 2.1.6): initiated, then
                # updated with the transition that actually happened.
                self._initiate(e_new)
                self._record(e_new, True, s_f)
        p_before = self._p_of(e) if self.chooser == "conn" else 0.0
        r_sa = self._record(e, success, s_f)
        if self.chooser == "mass":
            self.w_sa[e] = 1.0 + abs(float(mass_change or 0.0))
        elif self.chooser == "conn":
            self.w_sa[e] = 1.0 + self.space.n * abs(self._reach_change(e, p_before))
        t_s, t_f, r_s = kl_of_update(self.ts_succ[s_g], self.ts_fail[s_g], success, self.max_ts)
        self.ts_succ[s_g], self.ts_fail[s_g] = t_s, t_f
        self.r_s[s_g] = r_s
        self.update_values()
        return {"reward_s": r_s, "reward_sa": r_sa, "reward": self.reward_of(r_s, r_sa), "success": float(success)}

    def reward_of(self, r_s: float, r_sa: float) -> float:
        if self.chooser == "acw0":
            return r_sa
        return r_s * r_sa  # eq 2.7 (AC)

    # -- the connectivity chooser (section 6.2.3) ---------------------------------------------
    def reach_matrix(self) -> np.ndarray:
        """R[s, t]: the best probability of reaching t from s over paths of allowed actions.

        Max-product closure of P_SA (Floyd-Warshall), diagonal 1. O(N^3), so it is refreshed
        exactly every CONN_REFRESH observations and updated in O(N^2) in between.
        """
        n = self.space.n
        r = np.zeros((n, n))
        p = self.p_success()
        ok = self.init & (self.src != self.dst)
        np.maximum.at(r, (self.src[ok], self.dst[ok]), p[ok])
        np.fill_diagonal(r, 1.0)
        via = np.empty_like(r)
        for k in range(n):
            np.multiply(r[:, k, None], r[None, k, :], out=via)  # np.outer(r[:, k], r[k, :])
            np.maximum(r, via, out=r)
        return r

    def _reach_change(self, e: int, p_before: float) -> float:
        """Change of the mean reach probability C = mean_{s,t} R[s, t] that the update of e caused.

        An increase of P(e) is exact: R' = max(R, R[:, i] P'(e) R[g, :]), since a best path uses
        an action at most once. A decrease is estimated to first order on the pairs whose best
        path runs through e; the matrix is recomputed exactly every CONN_REFRESH observations.
        """
        i, g = int(self.src[e]), int(self.dst[e])
        r = self.reach
        p_after = self._p_of(e)
        if i == g:
            return 0.0
        via = r[:, i, None] * r[None, g, :]  # np.outer(r[:, i], r[g, :])
        self.reach_age[0] += 1
        if p_after >= p_before:
            # r.mean() is sum / size; written so, it skips numpy's mean wrapper (same bits)
            c_before = float(np.add.reduce(r, axis=None)) / r.size
            np.maximum(r, via * p_after, out=r)
            change = float(np.add.reduce(r, axis=None)) / r.size - c_before
        else:
            # np.isclose(r, y, rtol=1e-9, atol=0) written out: every value here is finite
            y = via * p_before
            uses = (np.abs(r - y) <= 1e-9 * np.abs(y)) & (via > 0)
            change = float((np.where(uses, r * (p_after / p_before - 1.0), 0.0)).mean()) if p_before > 0 else 0.0
        if self.reach_age[0] >= CONN_REFRESH:
            self.reach = self.reach_matrix()
            self.reach_age[0] = 0
        return change

    # -- values ------------------------------------------------------------------------------
    def _p_of(self, e: int) -> float:
        """p_success()[e] alone, by the same arithmetic."""
        tot = self.succ[e] + self.fail[e]
        return float(self.succ[e] / tot) if tot > 0 else 0.0

    def p_success(self) -> np.ndarray:
        """P(s_i, s_g) for every state-action (eq 2.6 reduced to success/failure)."""
        tot = self.succ + self.fail
        return np.divide(self.succ, tot, out=np.zeros_like(tot), where=tot > 0)

    def edge_rewards(self) -> np.ndarray:
        if self.chooser == "acw0":
            return self.r_sa
        if self.chooser in ("mass", "conn"):
            return self.r_s[self.dst] * self.r_sa * self.w_sa
        return self.r_s[self.dst] * self.r_sa

    def _fail_term(self, v: np.ndarray) -> np.ndarray:
        """Sum over failure outcomes of P(s_i, s_g, s_f) V(s_f), per state-action (full model)."""
        tot = self.succ + self.fail
        acc = np.bincount(self.fo_edge, weights=self.fo_cnt * v[self.fo_dst], minlength=len(tot))
        return np.divide(acc, tot, out=np.zeros_like(acc), where=tot > 0)

    def solve(self, reward: np.ndarray, v0: np.ndarray, fail_value: str | None = None,
              p: np.ndarray | None = None, full: bool = False) -> tuple[np.ndarray, np.ndarray, int]:
        """Value iteration on eq 2.2, warm-started from v0.

        Q(s_i, s_g) = P(s_i, s_g) (R(s_i, s_g) + gamma V(s_g)): a failure contributes nothing in
        the success/failure model (as in the author's later code); the full model adds
        gamma * sum_f P(s_i, s_g, s_f) V(s_f) over where failures actually led.
        V(s) = max over allowed actions of Q(s, a) (eq 2.3). Each sweep costs O(M).
        ``p`` replaces the learned P(s_i, s_g) (G3's go-to; the success model only). ``full``
        True plans with the recorded failure outcomes on the success model too (G4's go-to).
        """
        p = self.p_success() if p is None else p
        allowed = self.init
        full = full or self.model == "full"
        stay = not full and (fail_value or self.fail_value) == "stay"  # not full: the success model
        gamma, dst, starts, tol = self.gamma, self.dst, self.starts, self.vi_tol
        # The sweep below is q = p (R + gamma V(s_g)), then blocked actions -> -inf and V = the
        # max per state, written in place with buffers made once: M is small (169 on 5x5), so
        # a sweep's cost is numpy's per-call overhead, not arithmetic. Each elementwise
        # operation is the one the plain expression does, so the result is bit-identical.
        blocked = np.flatnonzero(~allowed)
        den = 1.0 - (1.0 - p) * gamma if stay else None  # see below: same fixed point, faster sweeps
        largest, take, mul, add, div, vmax = (np.maximum.reduce, np.ndarray.take, np.multiply, np.add,
                                              np.divide, np.maximum.reduceat)
        sub, absolute = np.subtract, np.abs
        gamma0 = np.array(gamma, dtype=float)  # a 0-d array: numpy converts a Python float on every call
        v = v0.copy()
        q = np.empty_like(p)
        v_new = np.empty_like(v)
        diff = np.empty_like(v)
        # A bound on max |V|, so that most sweeps skip that reduction: max |V_new| <= max |V| +
        # max |V_new - V| (with a margin for rounding). The test "delta <= tol max(max |V|, 1e-12)"
        # can only pass when it passes for the bound, and then the exact max decides, as before.
        bound = float(largest(absolute(v, out=diff)))
        sweeps = 0
        for sweeps in range(1, self.vi_max_sweeps + 1):
            take(v, dst, None, q, "clip")  # dst is in range: the same values as v[dst]
            mul(q, gamma0, out=q)
            add(q, reward, out=q)
            mul(q, p, out=q)
            if full:
                q += gamma * self._fail_term(v)
            elif den is not None:
                div(q, den, out=q)
            if len(blocked):
                q[blocked] = -np.inf
            vmax(q, starts, out=v_new)
            sub(v_new, v, out=diff)
            delta = float(largest(absolute(diff, out=diff)))
            v, v_new = v_new, v
            bound = (bound + delta) * (1.0 + 1e-9)
            if delta > tol * max(bound, 1e-12):
                continue  # the test below cannot pass (NaN or inf in a bound falls through to it)
            bound = float(largest(absolute(v, out=diff)))
            if delta <= tol * max(bound, 1e-12):
                break
        if stay:
            # L6b: Q = P (R + gamma V(s_g)) + (1 - P) gamma V(s_i). Its fixed point in V is that of
            # Q' = P (R + gamma V(s_g)) / (1 - (1 - P) gamma), the value of retrying until success
            # (an action is the max of one iff it is the max of the other), which contracts by
            # gamma P / (1 - (1 - P) gamma) < gamma per sweep; the literal Q is returned.
            q = p * (reward + self.gamma * v[self.dst]) + (1.0 - p) * self.gamma * v[self.src]
            q[~allowed] = -np.inf
        return v, q, sweeps

    def update_values(self) -> None:
        self.v, self.q, self.sweeps_last = self.solve(self.edge_rewards(), self.v)

    # -- choice ------------------------------------------------------------------------------
    def choose(self, s: int, rng: np.random.Generator, q: np.ndarray | None = None) -> int:
        """The next goal state from s: greedy on Q (ties at random), or random for RA."""
        acts = self.space.actions(s)
        acts = acts[self.init[acts]]
        if self.chooser == "ra" and q is None:
            return int(self.dst[acts[rng.integers(len(acts))]])
        qa = (self.q if q is None else q)[acts]
        best = np.flatnonzero(qa >= qa.max() - 1e-12 * max(1.0, abs(qa.max())))
        pick = best[0] if len(best) == 1 else best[rng.integers(len(best))]
        return int(self.dst[acts[pick]])

    def goto_values(self, target: int, retry: bool = False, p: np.ndarray | None = None,
                    full: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Section 3.2.5: the only reward is arriving at the target; P is the learned P_SA.

        ``retry`` (G2): a failed attempt keeps gamma V(s_i), as L6b's ``fail_value="stay"``,
        for this plan only: the go-to values a transition with the retries it may take.
        ``p`` (G3): plan on these success probabilities instead of the learned P_SA.
        ``full`` (G4): value where failed attempts led too, from the recorded outcomes
        (``record_outcomes``), as the full model's go-to does; learning is unchanged.
        """
        if full and not self.outcomes:
            raise ValueError("a go-to on the failure outcomes (goto_full) needs a brain that recorded them "
                             "(record_outcomes, or the full model)")
        reward = (self.dst == target).astype(float)
        v, q, _ = self.solve(reward, np.zeros(self.space.n), fail_value="stay" if retry else None, p=p,
                             full=full)
        return v, q

    def reach_probability(self, target: int, q: np.ndarray, horizon: int,
                          p: np.ndarray | None = None) -> np.ndarray:
        """Probability that the greedy go-to policy succeeds at every step until the target
        (on the success probabilities ``p``, default the learned P_SA)."""
        p = self.p_success() if p is None else p
        n = self.space.n
        qm = np.where(self.init, q, -np.inf)
        choice = np.array([self._greedy_action(qm, s) for s in range(n)], dtype=np.int64)
        reach = np.zeros(n)
        reach[target] = 1.0
        for _ in range(horizon):
            new = p[choice] * reach[self.dst[choice]]
            new[target] = 1.0
            reach = new
        return reach

    def _greedy_action(self, qm: np.ndarray, s: int) -> int:
        """The go-to policy's action in s: the first of s's actions with the largest ``qm`` (Q with
        the actions not allowed at -inf), as reach_probability and greedy_route both follow it."""
        acts = self.space.actions(s)
        return int(acts[int(np.argmax(qm[acts]))])

    def greedy_route(self, target: int, q: np.ndarray, start: int, horizon: int,
                     p: np.ndarray | None = None) -> list[tuple[int, int, float]]:
        """The attempts the greedy go-to policy plans from ``start`` if every one succeeds, as
        reach_probability follows it: (s, g, P(s, g)) per step, up to the target, at most
        ``horizon`` steps. It ends early where no action has any value (no route known) or
        where the next goal is a state already on the route (the plan would circle)."""
        p = self.p_success() if p is None else p
        qm = np.where(self.init, q, -np.inf)
        route: list[tuple[int, int, float]] = []
        s, seen = int(start), {int(start)}
        for _ in range(max(0, int(horizon))):
            if s == target:
                break
            a = self._greedy_action(qm, s)
            if not qm[a] > 0.0:
                break
            g = int(self.dst[a])
            route.append((s, g, float(p[a])))
            if g in seen:
                break
            seen.add(g)
            s = g
        return route

    # -- metrics -----------------------------------------------------------------------------
    @property
    def visited_sa(self) -> int:
        return int(np.count_nonzero(self.tried))

    ARRAYS = ("init", "succ", "fail", "tried", "ts_succ", "ts_fail", "r_sa", "r_s", "v", "q",
              "fo_edge", "fo_dst", "fo_cnt")

    def _array_names(self) -> tuple[str, ...]:
        extra = {"mass": ("w_sa",), "conn": ("w_sa", "reach", "reach_age")}.get(self.chooser, ())
        return self.ARRAYS + extra

    def arrays(self) -> dict[str, np.ndarray]:
        return {f"planner.{k}": np.asarray(getattr(self, k)).copy() for k in self._array_names()}

    def load_arrays(self, arrays: dict[str, np.ndarray]) -> None:
        if "planner.w_sa" not in arrays and self.chooser in ("mass", "conn"):
            arrays = {**arrays, "planner.w_sa": np.ones(self.space.m)}  # from a thesis chooser
        fresh_reach = self.chooser == "conn" and "planner.reach" not in arrays
        if fresh_reach:
            arrays = {**arrays, "planner.reach": self.reach, "planner.reach_age": np.zeros(1, dtype=np.int64)}
        for k in self._array_names():
            a = np.asarray(arrays[f"planner.{k}"])
            cur = np.asarray(getattr(self, k))
            if k not in ("fo_edge", "fo_dst", "fo_cnt") and a.shape != cur.shape:
                raise ValueError(f"checkpoint array planner.{k} has shape {a.shape}, expected {cur.shape}")
            setattr(self, k, a.astype(cur.dtype, copy=True))
        self._fo_index = {(int(e), int(f)): i for i, (e, f) in enumerate(zip(self.fo_edge, self.fo_dst))}
        if fresh_reach:
            self.reach = self.reach_matrix()  # of the loaded counts
