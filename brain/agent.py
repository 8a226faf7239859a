"""The thesis's Planner plus Interface in one object, stepping as in section 3.2.6."""
from __future__ import annotations

import dataclasses
import heapq
import json
import math
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from brain.hypersom import NODE_XS, NORMS, HyperSOM, search_radius
from brain.metrics import M_PRIME, failure_histogram, failure_probability
from brain.planner import CHOOSERS, FAIL_VALUES, MODELS, TS_INITS, Planner
from brain.states import GridSpec, StateSpace, make_space

EDGE_USES = ("both", "goto", "record")  # "record": kept for G5's replay, used by no other step
EDGE_XS = ("mean", "sent")  # how an edge takes an arrival's posture: eq 2.17's mean, or L14
TRAIN_XS = ("present", "goal")
TRAIN_ONS = ("all", "arrivals")
LANDING_ROUTES = ("hops", "likely", "stable")  # G6's fewest hops, G8's likeliest, G10's through known states
STABLE_WEIGHT = 10.0  # G10: a state on the way with mass m costs 1 + STABLE_WEIGHT / (1 + m) hops
FORMAT = "curiosom-brain"
FORMAT_VERSION = 1


@dataclass(frozen=True)
class AgentConfig:
    """Learner parameters (thesis section 3.2.1; defaults are Experiment 1's cartesian column)."""

    grid: str = "5x5"  # "5x5", "7x7", "5x5x3" (g3 layers), "13x3s" (spherical), "13x6S" (full sphere)
    ra: int = 1  # action radius r_a, max norm over grid positions
    dim_x: int = 18  # dimension of the direct space (number of servos)
    chooser: str = "ac"  # "ac" (eq 2.7), "acw0" (state-action KL only) or "ra" (random actions)
    generalize: bool = True  # GB hyperSOM (eqs 2.21-2.27); False is the NGB variant
    lam: float = 0.8  # mass decay on failure, eq 2.18
    xi: float = math.log(100)  # generalisation decay, eq 2.26
    gamma: float = 0.9  # discount, eq 2.1
    max_ts: float = 200  # cap of T per goal state, eq 2.9
    max_tsa: float = 20  # cap of T per state-action, eq 2.9
    transition_model: str = "success"  # "success" (thesis) or "full" T(s_i, s_g, s_f) (section 6.2.5)
    seed: int = 0
    gen_norm: str = "euclidean"  # the norm of ||delta k|| in eq 2.26
    goto_explore: bool = True  # go-to samples GetTarget around x_i (False: x_i exactly)
    goto_max_steps: int = 30  # step limit of one go-to
    goto_min_p: float = 0.25  # believed reachable when the greedy path succeeds with at least this
    goto_widen: bool = False  # G1: each failed go-to attempt at s->g doubles that attempt's search radius (max 1)
    goto_retry: bool = False  # G2: go-to plans a failed attempt as a retry from s_i (L6b's Q), learning unchanged
    # G3 (beyond the thesis; measured need: `curiosom evaluate --trace` shows a go-to repeating one
    # failing cycle of attempts until its step limit, because its plan is made once on the frozen
    # P_SA): each go-to attempt's outcome is added to that go-to's own copy of the attempt's
    # counts, and the plan is solved again. The brain's planner, hyperSOM and learning are unchanged.
    goto_adapt: bool = False
    # G3w (beyond the thesis): how many learned outcomes one of the go-to's own counts as in G3's
    # P' (1: as one, G3 itself). Chosen only by an experiment's rule (docs/algorithm.md, G3).
    goto_adapt_weight: float = 1.0
    # G4 (beyond the thesis; section 6.2.5 and 7.2's "use the full probability matrix"): the
    # planner also records where each failed attempt led, T(s_i, s_g, s_f), as the full model
    # does, without learning from it (record_outcomes: every learning decision stays the
    # thesis's), and a go-to values where failures lead with it (goto_full), as the full
    # model's go-to does.
    record_outcomes: bool = False
    goto_full: bool = False
    # G5 (beyond the thesis; docs/sim.md, "What one posture move can do": one posture sent that made
    # a move makes it again far more often than GetTarget around x_B does): a go-to attempt s -> g
    # whose edge holds a posture sent that once made that move (L1 + L14's record, edge_x "sent")
    # sends that posture itself, until it fails in this go-to; then GetTarget as before.
    goto_replay: bool = False
    # G6 (beyond the thesis): learning also records, per pair of different states (s_i, s_f) that
    # one move joined, how often and the last posture sent that did it, whether or not s_f was the
    # attempt's goal or within r_a of s_i (record_landings: nothing reads it while learning); a go-to
    # follows the fewest recorded hops to its target, sending each hop's posture, and drops a hop
    # that fails in that go-to; with no recorded route, the go-to without G6 (goto_landings).
    record_landings: bool = False
    goto_landings: bool = False
    # G7 (beyond the thesis; L1's second step, section 6.2.6, in a go-to): a go-to move that lands
    # in the target, with steps left, is followed by one move to the target node's posture x_g
    # itself (a "settle"), and the go-to is done only once a settle leaves the body in the target;
    # if it does not, the go-to goes on from where it is. On the 2-axis sensor one tilt cell holds
    # more than one body (a side and a sitting lean, section 6.1.2), and a G6 hop's posture was
    # sent from another start; x_g is the posture the hyperSOM learnt for the state.
    goto_settle: bool = False
    # G8 (learner-goto-landings' cells, seeds 0-9: a recorded hop made its move 0.34 of the time
    # when learning had recorded it once, 0.89 when 30 times or more): which recorded route G6
    # follows. "hops": the fewest hops (G6 itself); "likely": the route whose hops are likeliest to
    # succeed in turn, a hop recorded c times counting as c / (c + 2). G10 (learner-stable's
    # note: in the rolls that fail, the body mostly sits up on a route through states the hyperSOM
    # barely knows): "stable": the route of the least sum of hop costs 1 + STABLE_WEIGHT r(b), r(b) =
    # 1 / (1 + m_b) eq 2.14's search radius of each state b the route passes through (not the target).
    goto_landings_route: str = "hops"
    # G9 (beyond the thesis; a tilt cell holds more than one body, section 6.1.2): G6's record
    # also keeps, per pair, the last ``landing_keep`` postures sent that joined it, each with the
    # posture the body held when it was sent (its start); a go-to hop sends the kept posture whose
    # start is nearest the posture the body holds now, and one that fails is left out for that
    # go-to, the pair only once every kept one has failed. 1: G6's last posture alone.
    landing_keep: int = 1
    # G7b (learner-goto-settle, seeds 0-9: G7 alone lost 0.73 -> 0.67, a settle on a barely learnt
    # x_g knocking the body out of the target again at every arrival): a settle that leaves the
    # target is not made again in that go-to; its next arrival ends it, as without G7.
    goto_settle_once: bool = False
    vi_tol: float = 1e-6  # relative tolerance of the warm-started value iteration
    vi_max_sweeps: int = 100
    # Learner options beyond the thesis (docs/algorithm.md, "Learner options"); the defaults are
    # the thesis. chooser "mass" / "conn" and transition_model "full" are options too.
    edge_postures: bool = False  # L1: a direct coordinate per state-action, two-step execution
    edge_threshold: float = 1.0  # L1: edge mass needed before its posture replaces the node's
    edge_use: str = "both"  # L1: "both" (learning and go-to) or "goto" (go-to only: learning is the thesis's)
    # L14 (beyond the thesis; docs/sim.md, "What one posture move can do": one posture that made a
    # move makes it again far more often than the mean of several): "sent" makes an edge hold the
    # last posture *sent* that made its move (whatever train_x says the nodes learn), where "mean"
    # keeps L1's mass-weighted mean of the arrivals' datapoints. Masses are L1's either way.
    edge_x: str = "mean"
    # L15 (beyond the thesis; hindsight, as in hindsight experience replay): a learning move from
    # s_i that arrived in another state s_f than its goal also trains the edge s_i -> s_f, when
    # s_f is an action of s_i, as a success of that edge with the datapoint's posture (L14's posture
    # sent with edge_x "sent"). The planner, its T and the nodes are unchanged. Measured cause: in
    # learner-ra2's ra2-keep-edge brains 29 % of the failed back -> right go-to moves were 2 -> 14
    # with the node posture (no earned edge), while 381 of the 637 moves from the back onto the
    # right side in their training arrived in another state than the one aimed at (docs/algorithm.md, L15).
    edge_hindsight: bool = False
    sa_mass: bool = False  # L2: a node's mass is the sum of its incoming state-actions' masses
    decay_start: bool = False  # L3: a failed transition decays the start node too
    ts_init: str = "once"  # L6: "once" (C6) or "per_neighbour" (section 2.1.6 literally)
    fail_value: str = "none"  # L6: "none" (C3) or "stay" (a failure keeps gamma V(s_i))
    train_x: str = "present"  # L8: the datapoint's x is the posture read after the rest (thesis) or the "goal" sent
    # L12 (beyond the thesis; docs/sim.md, "What one posture move can do"): "arrivals" trains a
    # node's posture and mass only on moves that arrived from another state, meant to make x_B a
    # posture that brings the body into B (measured: alone it did not; docs/algorithm.md, L12);
    # a move that stayed still decays a failed goal.
    train_on: str = "all"
    # L13 (beyond the thesis; docs/sim.md: a mean of postures that each made a move mostly does not
    # make it): "last" sets the datapoint's node to the datapoint's posture itself, where eq 2.17
    # takes the mass-weighted mean; masses, and generalisation to the other nodes, are unchanged.
    node_x: str = "mean"
    # L9 (section 6.2.7): of every freeze_every learning steps, the last freeze_for leave the
    # hyperSOM (masses and direct coordinates, edges too) as it is; the planner still learns.
    freeze_every: int = 0
    freeze_for: int = 0
    # L10 (section 6.2.7, "what level of stochasticity should mass lead to"): GetTarget's radius
    # is radius_scale / (1 + m) (eq 2.14), capped at 1, in learning and go-to alike.
    radius_scale: float = 1.0
    # L11 (beyond the thesis; section 6.1.1: a go-to that learns "would when asked restructure its
    # brain in order to be able to perform that task"): of every rehearse_every learning steps, the
    # last rehearse_for aim as a go-to does, greedily on P_SA, at a visited state drawn at random,
    # while the hyperSOM and the planner learn from every attempt as usual.
    rehearse_every: int = 0
    rehearse_for: int = 0

    def __post_init__(self) -> None:
        GridSpec.parse(self.grid)
        for name in _NUMBERS:  # a string from a settings file gets its field's name, not a TypeError
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise ValueError(f"{name} must be a number, got {v!r}")
        checks = [
            ("ra", isinstance(self.ra, int) and self.ra >= 1, "an integer >= 1"),
            ("dim_x", isinstance(self.dim_x, int) and self.dim_x >= 1, "an integer >= 1"),
            ("chooser", self.chooser in CHOOSERS, f"one of {CHOOSERS}"),
            ("lam", 0.0 <= self.lam <= 1.0, "in [0, 1]"),
            ("xi", math.isfinite(self.xi) and self.xi >= 0, "finite and >= 0"),
            ("gamma", 0.0 <= self.gamma < 1.0, "in [0, 1)"),
            ("max_ts", self.max_ts >= 2, ">= 2"),
            ("max_tsa", self.max_tsa >= 2, ">= 2"),
            ("transition_model", self.transition_model in MODELS, f"one of {MODELS}"),
            ("seed", isinstance(self.seed, int) and self.seed >= 0, "an integer >= 0"),
            ("gen_norm", self.gen_norm in NORMS, f"one of {NORMS}"),
            ("goto_max_steps", isinstance(self.goto_max_steps, int) and self.goto_max_steps >= 1, "an integer >= 1"),
            ("goto_min_p", 0.0 <= self.goto_min_p <= 1.0, "in [0, 1]"),
            ("edge_threshold", math.isfinite(self.edge_threshold) and self.edge_threshold >= 0, "finite and >= 0"),
            ("edge_use", self.edge_use in EDGE_USES, f"one of {EDGE_USES}"),
            ("edge_x", self.edge_x in EDGE_XS, f"one of {EDGE_XS}"),
            ("ts_init", self.ts_init in TS_INITS, f"one of {TS_INITS}"),
            ("fail_value", self.fail_value in FAIL_VALUES, f"one of {FAIL_VALUES}"),
            ("train_x", self.train_x in TRAIN_XS, f"one of {TRAIN_XS}"),
            ("train_on", self.train_on in TRAIN_ONS, f"one of {TRAIN_ONS}"),
            ("node_x", self.node_x in NODE_XS, f"one of {NODE_XS}"),
            ("freeze_every", _count(self.freeze_every), "an integer >= 0"),
            ("freeze_for", _count(self.freeze_for), "an integer >= 0"),
            ("rehearse_every", _count(self.rehearse_every), "an integer >= 0"),
            ("rehearse_for", _count(self.rehearse_for), "an integer >= 0"),
            ("radius_scale", math.isfinite(self.radius_scale) and self.radius_scale > 0, "finite and > 0"),
            ("goto_retry", not (self.goto_retry and self.transition_model == "full"),
             "False with transition_model 'full' (the full model plans where failures lead)"),
            ("goto_adapt", not (self.goto_adapt and self.transition_model == "full"),
             "False with transition_model 'full' (G3, in the extended learner, adapts the success model's P_SA)"),
            ("record_outcomes", not (self.record_outcomes and self.transition_model == "full"),
             "False with transition_model 'full' (the full model records where failures lead already)"),
            ("goto_full", not self.goto_full or self.record_outcomes,  # record_outcomes: the success model
             "False without record_outcomes on the success model (G4 plans on the outcomes the brain recorded)"),
            ("goto_full", not (self.goto_full and (self.goto_adapt or self.goto_retry)),
             "False with goto_adapt or goto_retry (G3, which the extended preset has, and G2 plan on the "
             "success model's P_SA)"),
            ("goto_adapt_weight", math.isfinite(self.goto_adapt_weight) and self.goto_adapt_weight > 0,
             "a finite number > 0"),
            ("goto_replay", not self.goto_replay or (self.edge_postures and self.edge_x == "sent"),
             "False without edge_postures and edge_x 'sent' (G5 replays the posture sent that made a move, "
             "which only L14's edges keep; --edge-use record keeps them without using them elsewhere)"),
            ("goto_landings_route", self.goto_landings_route in LANDING_ROUTES, "'hops', 'likely' or 'stable'"),
            ("goto_landings_route", self.goto_landings_route == "hops" or self.goto_landings,
             "'hops' without goto_landings (G8 and G10 say which recorded route G6 follows)"),
            ("landing_keep", _count(self.landing_keep) and self.landing_keep >= 1, "an integer >= 1"),
            ("landing_keep", self.landing_keep == 1 or self.record_landings,
             "1 without record_landings (G9 keeps postures in G6's record)"),
            ("goto_settle_once", not self.goto_settle_once or self.goto_settle,
             "False without goto_settle (G7b says when G7 stops settling)"),
            ("goto_landings", not self.goto_landings or self.record_landings,
             "False without record_landings (G6 follows the landings that learning recorded)"),
            ("goto_adapt_weight", self.goto_adapt or self.goto_adapt_weight == 1.0,
             "1.0 without goto_adapt (it weighs G3's own counts)"),
        ]
        for name, ok, what in checks:
            if not ok:
                raise ValueError(f"{name} must be {what}, got {getattr(self, name)!r}")
        if self.train_on == "arrivals" and self.sa_mass:
            raise ValueError("train_on='arrivals' needs sa_mass=False (L2 builds a node's mass from its "
                             "incoming state-actions itself)")
        if self.edge_use != "both" and not self.edge_postures:
            raise ValueError(f"edge_use={self.edge_use!r} needs edge_postures=True (it says where edge postures are used)")
        if self.edge_x != "mean" and not self.edge_postures:
            raise ValueError(f"edge_x={self.edge_x!r} needs edge_postures=True (it says what an edge posture holds)")
        if self.edge_hindsight and not self.edge_postures:
            raise ValueError("edge_hindsight=True needs edge_postures=True (it trains the edge postures)")
        if self.fail_value == "stay" and self.transition_model == "full":
            raise ValueError("fail_value='stay' needs transition_model='success' "
                             "(the full model already values where failures lead)")
        if (self.freeze_every or self.freeze_for) and not 0 < self.freeze_for < self.freeze_every:
            raise ValueError(f"freeze_for must be in 1..freeze_every - 1 (and both 0 for no freeze), got "
                             f"freeze_every={self.freeze_every}, freeze_for={self.freeze_for}")
        if (self.rehearse_every or self.rehearse_for) and not 0 < self.rehearse_for < self.rehearse_every:
            raise ValueError(f"rehearse_for must be in 1..rehearse_every - 1 (and both 0 for no rehearsal), got "
                             f"rehearse_every={self.rehearse_every}, rehearse_for={self.rehearse_for}")

    @property
    def keeps_sent(self) -> bool:
        """Whether the agent keeps the posture each attempt sent: L8 learns it, L14's edges and
        G6's landings hold it."""
        return self.train_x == "goal" or self.edge_x == "sent" or self.record_landings

    @property
    def learner(self) -> str:
        """Which learner this is: "thesis", "extended", or "custom" (brain.learner)."""
        from brain.learner import learner_name

        return learner_name(self)

    def to_dict(self) -> dict[str, Any]:
        return {**dataclasses.asdict(self), "learner": self.learner}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> AgentConfig:
        d = {k: v for k, v in d.items() if k != "learner"}  # derived from the options
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"unknown agent config field(s): {', '.join(unknown)}")
        return cls(**d)


_NUMBERS = ("lam", "xi", "gamma", "max_ts", "max_tsa", "goto_min_p", "vi_tol", "edge_threshold", "radius_scale",
            "goto_adapt_weight")


def _in_last(t: int, every: int, last: int) -> bool:
    """Whether step t is one of the last ``last`` of its period of ``every`` (L9, L11; 0: never)."""
    return bool(every) and t % every >= every - last


def _count(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool) and v >= 0


class Landings:
    """G6's record: per ordered pair of different states (s_i, s_f) that one learning move joined,
    how many moves did and the last posture sent that did it. Sparse (a dict), since a run joins
    few of the N^2 pairs; saved as three arrays, ``land.pairs`` (K, 2), ``land.count`` (K,) and
    ``land.x`` (K, dim_x), in the pairs' sorted order."""

    def __init__(self, dim_x: int, keep: int = 1) -> None:
        self.dim_x, self.keep = dim_x, int(keep)
        self.count: dict[tuple[int, int], int] = {}
        self.x: dict[tuple[int, int], np.ndarray] = {}
        # G9 (keep > 1): per pair the last ``keep`` (start, sent) postures, oldest first
        self.kept: dict[tuple[int, int], list[tuple[np.ndarray, np.ndarray]]] = {}
        self._out: dict[int, list[int]] | None = None  # successors by state, rebuilt when asked after a change

    def record(self, s_i: int, s_f: int, x: np.ndarray, start: np.ndarray | None = None) -> None:
        if s_i == s_f:
            return
        key = (int(s_i), int(s_f))
        self._out = None  # a new pair, or a count that reorders a state's successors
        self.count[key] = self.count.get(key, 0) + 1
        self.x[key] = np.array(x, dtype=float)
        if self.keep > 1 and start is not None:
            kept = self.kept.setdefault(key, [])
            kept.append((np.array(start, dtype=float), self.x[key].copy()))
            del kept[:-self.keep]

    def pick(self, key: tuple[int, int], here: np.ndarray, failed: set[int]) -> tuple[int, np.ndarray] | None:
        """G9: of the pair's kept postures not in ``failed`` (their indices), the one whose start
        is nearest ``here`` (the newer of equally near ones): (index, posture); None if none is
        left. A pair with none kept (recorded before G9, or with keep 1) gives (-1, its last posture)
        unless -1 failed."""
        kept = self.kept.get(key, [])
        if not kept:
            return None if -1 in failed else (-1, self.x[key])
        best = None
        for i, (start, sent) in enumerate(kept):
            if i in failed:
                continue
            d = float(np.sum((start - here) ** 2))
            if best is None or d <= best[0]:
                best = (d, i, sent)
        return None if best is None else (best[1], best[2])

    def spent(self, key: tuple[int, int], failed: set[int]) -> bool:
        """G9: whether every kept posture of the pair (or its last, with none kept) has failed."""
        kept = self.kept.get(key, [])
        return (-1 in failed) if not kept else all(i in failed for i in range(len(kept)))

    def route(self, s: int, target: int, blocked: set[tuple[int, int]]) -> list[int] | None:
        """The fewest recorded hops from s to target, without the blocked pairs: the states after s,
        or None. Breadth first; of equally short routes, the one whose hops were recorded most
        often first (then the lower state index), so the answer is deterministic."""
        out = self._successors()
        parent = {int(s): -1}
        frontier = [int(s)]
        while frontier:
            nxt = []
            for a in frontier:
                for b in out.get(a, ()):
                    if b in parent or (a, b) in blocked:
                        continue
                    parent[b] = a
                    if b == target:
                        path = [b]
                        while parent[path[-1]] != int(s):
                            path.append(parent[path[-1]])
                        return path[::-1]
                    nxt.append(b)
            frontier = nxt
        return None

    def _successors(self) -> dict[int, list[int]]:
        """Each state's recorded successors, the more often recorded first (then the lower state);
        built when asked after any record, for ``route`` and ``likely_route``."""
        if self._out is None:
            out: dict[int, list[int]] = {}
            for (a, b) in self.count:
                out.setdefault(a, []).append(b)
            for a, succ in out.items():
                succ.sort(key=lambda b, a=a: (-self.count[(a, b)], b))
            self._out = out
        return self._out

    def likely_route(self, s: int, target: int, blocked: set[tuple[int, int]]) -> list[int] | None:
        """G8: the recorded route from s to target whose hops are likeliest to succeed in turn,
        each hop recorded c times taken to succeed with c / (c + 2): the states after s, or None.
        Dijkstra on -log of it (``cheapest_route``)."""
        count = self.count
        return self.cheapest_route(s, target, blocked, lambda a, b: -math.log(count[(a, b)] / (count[(a, b)] + 2.0)))

    def stable_route(self, s: int, target: int, blocked: set[tuple[int, int]], mass: np.ndarray,
                     weight: float = 0.0) -> list[int] | None:
        """G10: the recorded route from s to target of the least cost, a hop into a state b on the
        way costing 1 + ``weight`` / (1 + m_b) (eq 2.14's search radius of b: how little the
        hyperSOM knows it), the hop into the target 1: the states after s, or None."""
        return self.cheapest_route(
            s, target, blocked, lambda a, b: 1.0 + (0.0 if b == target else weight / (1.0 + float(mass[b]))))

    def cheapest_route(self, s: int, target: int, blocked: set[tuple[int, int]],
                       cost_of: Callable[[int, int], float]) -> list[int] | None:
        """The recorded route from s to target (the states after s, or None) of the least sum of
        ``cost_of(a, b)`` over its hops, without the blocked pairs. Dijkstra; of equally costly
        routes the one of fewer hops, then of lower states (the heap's order, so the successors'
        order does not matter)."""
        out = self._successors()
        best = {int(s): 0.0}
        heap: list[tuple[float, int, tuple[int, ...]]] = [(0.0, 0, ())]
        done: set[int] = set()
        while heap:
            cost, _, path = heapq.heappop(heap)
            a = path[-1] if path else int(s)
            if a in done:
                continue
            done.add(a)
            if a == target and path:
                return list(path)
            for b in out.get(a, ()):
                if (a, b) in blocked or b in done:
                    continue
                nc = cost + cost_of(a, b)
                if nc < best.get(b, math.inf) - 1e-12:
                    best[b] = nc
                    heapq.heappush(heap, (nc, len(path) + 1, (*path, b)))
        return None

    def arrays(self) -> dict[str, np.ndarray]:
        keys = sorted(self.count)
        out = {"land.pairs": np.array(keys, dtype=np.int64).reshape(-1, 2),
               "land.count": np.array([self.count[k] for k in keys], dtype=np.int64),
               "land.x": np.array([self.x[k] for k in keys], dtype=float).reshape(-1, self.dim_x)}
        if self.keep > 1:  # G9: one row per kept posture, its pair's row in land.pairs, oldest first
            rows = [(i, st, se) for i, k in enumerate(keys) for st, se in self.kept.get(k, [])]
            out["land.kept_pair"] = np.array([r[0] for r in rows], dtype=np.int64)
            out["land.kept_start"] = np.array([r[1] for r in rows], dtype=float).reshape(-1, self.dim_x)
            out["land.kept_x"] = np.array([r[2] for r in rows], dtype=float).reshape(-1, self.dim_x)
        return out

    def load_arrays(self, arrays: dict[str, np.ndarray]) -> None:
        """A checkpoint without the record (another learner's) starts it empty."""
        if "land.pairs" not in arrays:
            return
        pairs, count, x = (np.asarray(arrays[k]) for k in ("land.pairs", "land.count", "land.x"))
        if pairs.ndim != 2 or pairs.shape[1] != 2 or count.shape != (len(pairs),) or x.shape != (len(pairs), self.dim_x):
            raise ValueError(f"checkpoint landing record has shapes {pairs.shape}, {count.shape}, {x.shape}; "
                             f"expected (K, 2), (K,), (K, {self.dim_x})")
        self.count = {(int(a), int(b)): int(c) for (a, b), c in zip(pairs, count)}
        self.x = {(int(a), int(b)): np.array(v, dtype=float) for (a, b), v in zip(pairs, x)}
        self.kept = {}
        if self.keep > 1 and "land.kept_pair" in arrays:  # a record without them (keep 1) keeps none
            idx, st, se = (np.asarray(arrays[k]) for k in ("land.kept_pair", "land.kept_start", "land.kept_x"))
            if (idx.ndim != 1 or st.shape != (len(idx), self.dim_x) or se.shape != st.shape
                    or (len(idx) and (idx.min() < 0 or idx.max() >= len(pairs)))):
                raise ValueError(f"checkpoint kept landings have shapes {idx.shape}, {st.shape}, {se.shape}; "
                                 f"expected (E,) indices into {len(pairs)} pairs, (E, {self.dim_x}) twice")
            for i, a, b in zip(idx, st, se):
                key = (int(pairs[i][0]), int(pairs[i][1]))
                kept = self.kept.setdefault(key, [])
                kept.append((np.array(a, dtype=float), np.array(b, dtype=float)))
                del kept[:-self.keep]
        self._out = None


class EdgePostures:
    """L1: a direct coordinate x_{i->g} and mass m_{i->g} per state-action (section 6.2.6, 7.2).

    Built only by successful attempts at that state-action (centre of mass of the postures it
    arrived with, eq 2.17) and decayed only by its failures (eq 2.18). Used for an attempt once
    its mass reaches ``threshold``; until then the node posture (GetTarget on x_g) is used.
    """

    def __init__(self, space: StateSpace, dim_x: int, lam: float, threshold: float, keep: str = "mean") -> None:
        self.space, self.lam, self.threshold = space, float(lam), float(threshold)
        self.keep = keep  # L14: "sent" holds the arrival's posture itself (the agent passes the one sent)
        self.x = np.zeros((space.m, dim_x))
        self.m = np.zeros(space.m)

    def record(self, s_i: int, s_g: int, s_f: int, x: np.ndarray, m_prime: float) -> None:
        e = self.space.edge(s_i, s_g)
        if e is None:
            return
        if s_f != s_g:
            self.m[e] *= self.lam
            return
        total = self.m[e] + m_prime
        if self.keep == "sent":
            self.x[e] = x  # L14: the posture that made the move, not a mean with the ones before it
        elif total > 0:
            self.x[e] = (self.m[e] * self.x[e] + m_prime * x) / total
        self.m[e] = total

    def earned(self, e: int) -> bool:
        return bool(self.m[e] > 0 and self.m[e] >= self.threshold)

    def target(self, e: int, rng: np.random.Generator, explore: bool = True, widen: float = 1.0) -> np.ndarray:
        """GetTarget (Algorithm 3) around x_{i->g} with the edge's own search radius."""
        if not explore:
            return np.clip(self.x[e], -1.0, 1.0)
        r = search_radius(self.m[e], widen)
        u = rng.random()
        dx = rng.standard_normal(self.x.shape[1])
        return np.clip(self.x[e] + r * u * dx, -1.0, 1.0)

    def arrays(self) -> dict[str, np.ndarray]:
        return {"edge.x": self.x.copy(), "edge.m": self.m.copy()}

    def load_arrays(self, arrays: dict[str, np.ndarray]) -> None:
        """A checkpoint without edges (a thesis brain) starts every edge empty."""
        if "edge.x" in arrays:
            x, m = np.asarray(arrays["edge.x"], dtype=float), np.asarray(arrays["edge.m"], dtype=float)
            if x.shape != self.x.shape or m.shape != self.m.shape:
                raise ValueError(f"checkpoint array edge.x has shape {x.shape}, expected {self.x.shape}")
            self.x, self.m = x.copy(), m.copy()


@dataclass
class StepResult:
    iteration: int
    state: int  # s_c, the state just observed
    m_prime: float
    prev_state: int | None  # s_p, where the last attempt started
    goal: int | None  # s_g, what the last attempt aimed for
    success: bool | None  # whether it got there
    next_goal: int  # the state to try now
    x_target: np.ndarray  # the posture to try now
    reward_s: float
    reward_sa: float
    reward: float
    mode: str  # "learn" or "goto": the mode of the next attempt
    goto: dict[str, Any] | None = None
    settle: bool = False  # L1: the next move is the second step, to the node posture x_B

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["x_target"] = [float(v) for v in self.x_target]
        return d


class Agent:
    """Turns (x, g) into the next goal state and target posture. Deterministic given the seed."""

    def __init__(self, config: AgentConfig | None = None, space: StateSpace | None = None) -> None:
        self.config = cfg = config or AgentConfig()
        self.space = space or make_space(cfg.grid, cfg.ra)
        self.som = HyperSOM(self.space, cfg.dim_x, lam=cfg.lam, xi=cfg.xi,
                            generalize=cfg.generalize, gen_norm=cfg.gen_norm,
                            sa_mass=cfg.sa_mass, decay_start=cfg.decay_start, node_x=cfg.node_x)
        self.planner = Planner(self.space, chooser=cfg.chooser, gamma=cfg.gamma, max_ts=cfg.max_ts,
                               max_tsa=cfg.max_tsa, transition_model=cfg.transition_model,
                               vi_tol=cfg.vi_tol, vi_max_sweeps=cfg.vi_max_sweeps,
                               ts_init=cfg.ts_init, fail_value=cfg.fail_value,
                               record_outcomes=cfg.record_outcomes)
        self.edges = (EdgePostures(self.space, cfg.dim_x, cfg.lam, cfg.edge_threshold, cfg.edge_x)
                      if cfg.edge_postures else None)
        self.landings = Landings(cfg.dim_x, cfg.landing_keep) if cfg.record_landings else None  # G6, G9
        # What the pending move is (L1 only): "node" (GetTarget around x_g), "edge" (around
        # x_{i->g}) or "settle" (the second step, to x_i itself).
        self.pending_kind = "node"
        self.settles = 0
        self.rng = np.random.default_rng(cfg.seed)
        self.iteration = 0
        self.visits = np.zeros(self.space.n, dtype=np.int64)
        self.pending: tuple[int, int, str] | None = None  # (s_p, s_g, mode of that attempt)
        self.pending_x: np.ndarray | None = None  # L8, L14: the posture that attempt sent
        self.pending_start: np.ndarray | None = None  # G9: the posture read when it was sent
        self.goto_state: dict[str, Any] | None = None
        self._goto_q: np.ndarray | None = None
        self.last: dict[str, float] = {"reward_s": 0.0, "reward_sa": 0.0, "reward": 0.0}
        self.last_state: int | None = None
        self.rehearsal: dict[str, int] | None = None  # L11: {"target", "steps"} of the rehearsal under way

    # -- the loop of section 3.2.6 ------------------------------------------------------------
    def step(self, x: np.ndarray, g: np.ndarray) -> StepResult:
        x = self._check_x(x)
        here = x  # the posture read back (G9's start of the next move), whatever L8 learns
        sent = self.pending_x if self.pending is not None else None
        if sent is not None and self.config.train_x == "goal":
            x = sent  # L8: learn the posture that was sent, not the one read back
        s_c, m_prime = self.space.state_of(g)  # 3. conclude the current state (eq 2.11, 2.16)
        prev = goal = None
        success: bool | None = None
        rewards = {"reward_s": 0.0, "reward_sa": 0.0, "reward": 0.0}
        kind = self.pending_kind
        train = not self.freeze_phase()  # L9: False while the hyperSOM is frozen for the planner
        if self.pending is not None:
            prev, goal, attempt_mode = self.pending
            success = s_c == goal
            if attempt_mode == "goto" and kind != "settle" and self.goto_state is not None:
                # This go-to's outcomes per attempt s->g: its failures (G1 widens on them, G3
                # counts them) and, with G3, its successes.
                key = f"{prev}>{goal}"  # a string: the go-to state is saved as JSON
                name = "_fails" if not success else "_wins" if self.config.goto_adapt else None
                if name is not None:
                    counts = self.goto_state.setdefault(name, {})  # a checkpoint from before G1 has no _fails
                    counts[key] = counts.get(key, 0) + 1
                if kind == "landing" and not success and self.config.landing_keep > 1:
                    # G9: which kept posture of the pair failed (-1: the pair's last, none kept)
                    self.goto_state.setdefault("_kept_fails", {}).setdefault(key, []).append(
                        int(self.goto_state.get("_hop_pick", -1)))
        else:
            attempt_mode = "learn"
        if kind == "settle":
            # L1's second step is a move, but no attempt: train the map on where it left the
            # body, with no goal to decay and nothing for the planner to learn.
            if attempt_mode == "learn":
                if train:
                    self.som.update(x, m_prime, s_c, None)
                self.visits[s_c] += 1
            prev = goal = success = None
        elif attempt_mode == "learn":
            # 2. + 5. train the hyperSOM; a failed attempt decays the goal (Algorithm 2).
            rho_before = self._rho(goal) if self.config.chooser == "mass" and goal is not None else 0.0
            if not train:
                pass  # L9: masses, postures and edges stay as they are; the planner learns below
            elif self.config.train_on == "arrivals" and prev is not None and s_c == prev:
                self.som.decay(s_c, goal, prev)  # L12: a move that stayed trains no node
            elif self.config.sa_mass or self.config.decay_start:
                self.som.update(x, m_prime, s_c, goal, prev)
            else:
                self.som.update(x, m_prime, s_c, goal)
            self.visits[s_c] += 1
            if prev is not None:
                if self.edges is not None and train:
                    x_edge = sent if sent is not None and self.config.edge_x == "sent" else x
                    self.edges.record(prev, goal, s_c, x_edge, m_prime)
                    if self.config.edge_hindsight and s_c not in (goal, prev):
                        self.edges.record(prev, s_c, s_c, x_edge, m_prime)  # L15: a success of prev -> s_c
                if self.landings is not None and sent is not None:
                    self.landings.record(prev, s_c, sent, self.pending_start)  # G6: wherever the move went
                change = self._rho(goal) - rho_before if self.config.chooser == "mass" else None
                r = self.planner.observe(prev, goal, s_c, change)  # 4. train the RL on s_p -> s_g ended in s_c
                rewards = {k: r[k] for k in ("reward_s", "reward_sa", "reward")}
        self.last = rewards
        self.iteration += 1
        self.last_state = s_c
        goto_info = None
        if self.goto_state is not None:
            replan = self.config.goto_adapt and attempt_mode == "goto" and kind != "settle"
            goto_info = self._goto_progress(s_c, attempt_mode, replan, kind)
        mode = "goto" if self.goto_state is not None else "learn"
        # With edge_use "goto" a go-to arrival is left from x_{A->B} itself: that posture is one
        # the body arrived in B with, and learning (the thesis's) never settles either.
        settle = kind == "edge" and bool(success) and self.config.edge_use == "both"
        arrived = mode == "goto" and bool(self.goto_state.pop("_settle", False))  # G7
        if settle or arrived:
            # L1: arrived in B with x_{A->B}; the second step goes to x_B, so that B is always
            # left from the same posture (section 6.2.6). G7: a go-to's arrival in its target.
            next_goal, x_t, self.pending_kind = s_c, np.clip(self.som.x[s_c], -1.0, 1.0), "settle"
            self.settles += int(settle)
        elif mode == "goto":
            hop = self._landing_hop(s_c, here) if self.config.goto_landings else None
            if hop is not None:  # G6: the next recorded hop toward the target, its posture itself
                next_goal, x_t = hop
                self.pending_kind = "landing"
            else:
                next_goal = self.planner.choose(s_c, self.rng, q=self._goto_q)  # greedy on P_SA
                x_t = self._target(s_c, next_goal, explore=self.config.goto_explore, goto=True)
        else:
            q = self._rehearsal_q(s_c) if self.config.rehearse_every else None  # L11; None: the chooser's Q
            next_goal = self.planner.choose(s_c, self.rng, q=q)  # 6. ask the RL for the next goal
            x_t = self._target(s_c, next_goal)  # 7. GetTarget (Algorithm 3)
        self.pending = (s_c, next_goal, mode)
        if self.config.keeps_sent:
            self.pending_x = np.array(x_t, dtype=float)
        if self.config.landing_keep > 1:
            self.pending_start = np.array(here, dtype=float)
        return StepResult(self.iteration, s_c, m_prime, prev, goal, success, next_goal, x_t,
                          rewards["reward_s"], rewards["reward_sa"], rewards["reward"], mode, goto_info,
                          settle)

    def _target(self, s: int, goal: int, explore: bool = True, goto: bool = False) -> np.ndarray:
        """GetTarget around the node posture x_g, or around x_{s->g} once that edge earned it (L1;
        with edge_use "goto", in go-to only; "record", never). In a go-to with G5, x_{s->g} itself
        when that edge made its move and has not failed in this go-to. G1 widens a go-to retry's
        radius, L10 every radius."""
        widen = self.radius_widen(s, goal, goto)
        if self.edges is not None and goto and self.config.goto_replay:
            e = self.space.edge(s, goal)
            if e is not None and self.edges.m[e] > 0 and (s, goal) not in self._goto_failed():
                self.pending_kind = "replay"  # G5: the posture sent that last made s -> goal, itself
                return np.clip(self.edges.x[e], -1.0, 1.0)
        if self.edges is not None:
            use = self.config.edge_use == "both" or (goto and self.config.edge_use == "goto")
            e = self.space.edge(s, goal) if use else None
            if e is not None and self.edges.earned(e):
                self.pending_kind = "edge"
                return self.edges.target(e, self.rng, explore, widen)
        self.pending_kind = "node"  # also after a G6 hop, on a brain without edges
        return self.som.target(goal, self.rng, explore=explore, widen=widen)

    def _goto_failed(self) -> set[tuple[int, int]]:
        """The attempts (s, g) that failed in the go-to under way (G1's ``_fails``); empty if none."""
        fails = (self.goto_state or {}).get("_fails", {})
        return {(int(a), int(b)) for a, b in (k.split(">") for k, n in fails.items() if n)}

    def _kept_failed(self, pair: tuple[int, int]) -> set[int]:
        """G9: the kept postures of a recorded pair that failed in the go-to under way."""
        return set((self.goto_state or {}).get("_kept_fails", {}).get(f"{pair[0]}>{pair[1]}", []))

    def _landing_blocked(self) -> set[tuple[int, int]]:
        """The recorded hops a go-to's route leaves out: G6, every pair that failed once in it; G9,
        a pair that failed as an attempt of its own only once every kept posture of it has."""
        failed = self._goto_failed()
        if self.config.landing_keep == 1:
            return failed
        kf = (self.goto_state or {}).get("_kept_fails", {})
        assert self.landings is not None
        return {p for p in failed if (k := f"{p[0]}>{p[1]}") not in kf or self.landings.spent(p, set(kf[k]))}

    def recorded_route(self, s: int, target: int) -> list[int] | None:
        """G6: the recorded hops a go-to from s to target would start on (the states after s, [] when
        s is the target), as ``_landing_route`` finds them before any hop has failed; None without
        ``goto_landings`` or with no recorded route. Changes nothing."""
        if not self.config.goto_landings or self.landings is None:
            return None
        return [] if int(s) == int(target) else self._find_route(int(s), int(target), set())

    def _find_route(self, s: int, target: int, blocked: set[tuple[int, int]]) -> list[int] | None:
        """G6's route, G8's likeliest with goto_landings_route "likely", G10's through known states
        with "stable"."""
        assert self.landings is not None
        kind = self.config.goto_landings_route
        if kind == "stable":
            return self.landings.stable_route(s, target, blocked, self.som.m, STABLE_WEIGHT)
        find = self.landings.likely_route if kind == "likely" else self.landings.route
        return find(s, target, blocked)

    def _landing_route(self, s: int) -> list[int] | None:
        """G6: the fewest recorded hops from s to the go-to's target (the states after s), leaving
        out the hops that failed in this go-to; None if there is none."""
        assert self.landings is not None and self.goto_state is not None
        return self._find_route(int(s), int(self.goto_state["target"]), self._landing_blocked())

    def _landing_hop(self, s: int, here: np.ndarray) -> tuple[int, np.ndarray] | None:
        """G6: the first hop of ``_landing_route`` from s and the posture recorded for it; None if
        there is no route. G9: of the hop's kept postures that have not failed in this go-to, the
        one sent from the start nearest ``here``, the posture the body holds."""
        route = self._landing_route(s)
        if not route:
            return None
        assert self.landings is not None and self.goto_state is not None
        key = (int(s), route[0])
        if self.config.landing_keep == 1:
            return route[0], np.clip(self.landings.x[key], -1.0, 1.0)
        picked = self.landings.pick(key, here, self._kept_failed(key))
        # the route leaves out spent pairs, and a pair failed as a node attempt only: its last posture
        i, x = picked if picked is not None else (-1, self.landings.x[key])
        self.goto_state["_hop_pick"] = int(i)
        return route[0], np.clip(x, -1.0, 1.0)

    def radius_widen(self, s: int, goal: int, goto: bool = False) -> float:
        """The factor on eq 2.14's search radius for an attempt at s -> goal: L10's radius_scale
        (1.0 is eq 2.14 itself), doubled in a go-to for each failed try at it with G1."""
        widen = self.config.radius_scale
        if goto and self.config.goto_widen and self.goto_state is not None:
            widen = widen * 2.0 ** self.goto_state.get("_fails", {}).get(f"{s}>{goal}", 0)
        return widen

    def freeze_phase(self, iteration: int | None = None) -> bool:
        """L9: whether the datapoint of step ``iteration`` (default: the next step's, the agent's
        iteration, 0 before the first step) is in a frozen period: the last ``freeze_for`` of every
        ``freeze_every`` steps."""
        return _in_last(self.iteration if iteration is None else iteration,
                        self.config.freeze_every, self.config.freeze_for)

    def rehearse_phase(self, iteration: int | None = None) -> bool:
        """L11: whether the attempt whose datapoint is step ``iteration`` (default: the attempt
        chosen next) is a rehearsal: the last ``rehearse_for`` of every ``rehearse_every`` steps."""
        return _in_last(self.iteration if iteration is None else iteration,
                        self.config.rehearse_every, self.config.rehearse_for)

    def _rehearsal_q(self, s: int) -> np.ndarray | None:
        """L11: the go-to Q (section 3.2.5, on today's P_SA) toward the rehearsal's target, or None
        outside a rehearsal period. A target is drawn uniformly from the visited states other than
        s, and redrawn once reached or after goto_max_steps attempts at it."""
        if not self.rehearse_phase():
            self.rehearsal = None
            return None
        r = self.rehearsal
        if r is None or r["target"] == s or r["steps"] >= self.config.goto_max_steps:
            cand = np.flatnonzero(self.visits > 0)
            cand = cand[cand != s]
            if len(cand) == 0:
                self.rehearsal = None
                return None
            r = self.rehearsal = {"target": int(cand[self.rng.integers(len(cand))]), "steps": 0}
        r["steps"] += 1
        return self._goto_q_toward(r["target"])

    def _rho(self, s: int) -> float:
        """The success probability 1 - rho of eq 3.9 for one node (the mass chooser's measure)."""
        return float(1.0 - failure_probability(self.som.m[s], self.config.lam, M_PRIME))

    def discard_pending(self) -> None:
        """Forget the planned attempt (the robot did not carry it out: pause, e-stop, restart)."""
        self.pending = None
        self.pending_x = None
        self.pending_start = None
        self.pending_kind = "node"

    def _check_x(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=float).reshape(-1)
        if x.shape != (self.config.dim_x,):
            raise ValueError(f"x must have dim_x={self.config.dim_x} values, got {x.shape[0]}")
        if not np.all(np.isfinite(x)):
            raise ValueError("x contains NaN or infinite values")
        return np.clip(x, -1.0, 1.0)

    # -- go-to (section 3.2.5) ------------------------------------------------------------------
    def start_goto(self, target: int, max_steps: int | None = None) -> dict[str, Any]:
        """Stop learning, freeze the hyperSOM and head for ``target`` from the next step on."""
        if not isinstance(target, (int, np.integer)) or not 0 <= int(target) < self.space.n:
            raise ValueError(f"target must be a state index in 0..{self.space.n - 1}, got {target!r}")
        steps = self.config.goto_max_steps if max_steps is None else max_steps
        if not isinstance(steps, int) or steps < 1:
            raise ValueError(f"max_steps must be an integer >= 1, got {max_steps!r}")
        target = int(target)
        q, reach = self.goto_plan(target, steps)
        self._goto_q = q
        visited = bool(self.visits[target] > 0)
        self.goto_state = {"target": target, "max_steps": steps, "steps": 0, "reached": False,
                           "done": False, "visited": visited, "_reach": reach.tolist(), "_fails": {}}
        self.som.frozen = True
        return self.goto_info()

    def goto_plan(self, target: int, steps: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The go-to policy's Q toward ``target`` (section 3.2.5, with G2's retries if on) and, per
        state, the probability that following it greedily reaches the target within ``steps``
        attempts (default ``goto_max_steps``) on the P_SA of now. Changes nothing."""
        p = self.goto_p()
        q = self._goto_q_toward(int(target), p)
        horizon = self.config.goto_max_steps if steps is None else steps
        return q, self.planner.reach_probability(int(target), q, horizon=horizon, p=p)

    def goto_p(self) -> np.ndarray | None:
        """G3: P_SA with the go-to under way's own attempts added to each attempt's counts,
        (succ + k wins) / (succ + fail + k (wins + losses)) with k = goto_adapt_weight (1 for G3
        itself); None (the learned P_SA) otherwise."""
        gs = self.goto_state if self.config.goto_adapt else None
        wins, losses = (gs.get("_wins", {}), gs.get("_fails", {})) if gs else ({}, {})
        if not wins and not losses:
            return None
        pl = self.planner
        p = pl.p_success()
        k = self.config.goto_adapt_weight
        for key in {**wins, **losses}:
            s, g = (int(v) for v in key.split(">"))
            e = self.space.edge(s, g)
            if e is not None:
                w, lo = wins.get(key, 0), losses.get(key, 0)
                if k != 1.0:  # K = 1 keeps G3's sums exactly as they were (bit for bit)
                    w, lo = k * w, k * lo
                p[e] = (pl.succ[e] + w) / (pl.succ[e] + pl.fail[e] + w + lo)
        return p

    def _goto_q_toward(self, target: int, p: np.ndarray | None = None) -> np.ndarray:
        """Q of the go-to reward toward ``target`` (section 3.2.5; G2's retries if on; on P_SA
        ``p`` instead of the learned one if given, as G3 does)."""
        return self.planner.goto_values(target, retry=self.config.goto_retry, p=p, full=self.config.goto_full)[1]

    def stop_goto(self) -> None:
        """Cancel a go-to; learning resumes with the next step."""
        self.goto_state = None
        self._goto_q = None
        self.som.frozen = False

    def goto_info(self, state: int | None = None) -> dict[str, Any] | None:
        if self.goto_state is None:
            return None
        gs = self.goto_state
        s = self.last_state if state is None else state
        p = float(gs["_reach"][s]) if s is not None else 0.0
        # The plan from here if every attempt succeeds: [[s, g, P_SA], ...] (the dashboard draws it)
        route = [] if s is None or self._goto_q is None or gs["done"] else [
            [a, b, pr] for a, b, pr in self.planner.greedy_route(
                gs["target"], self._goto_q, int(s), gs["max_steps"] - gs["steps"], p=self.goto_p())]
        info = {"target": gs["target"], "steps": gs["steps"], "max_steps": gs["max_steps"],
                "reached": gs["reached"], "done": gs["done"], "p_reach": p,
                "reachable": bool(gs["visited"] and p >= self.config.goto_min_p), "route": route}
        if self.config.goto_landings and self.landings is not None:
            # G6: the recorded hops the go-to will follow from here (states after s), [] if none;
            # "route" stays the plan on P_SA, which it falls back to.
            info["hops"] = [] if s is None or gs["done"] else list(self._landing_route(s) or [])
        return info

    def _goto_progress(self, s_c: int, attempt_mode: str, replan: bool = False,
                       kind: str = "node") -> dict[str, Any] | None:
        gs = self.goto_state
        assert gs is not None
        if attempt_mode == "goto":
            gs["steps"] += 1
        if kind == "settle" and s_c != gs["target"] and attempt_mode == "goto":
            gs["_settled_out"] = True  # G7b: this go-to settles no more
        once = self.config.goto_settle_once and gs.get("_settled_out", False)
        if (s_c == gs["target"] and self.config.goto_settle and attempt_mode == "goto" and kind != "settle"
                and gs["steps"] < gs["max_steps"] and not once):
            gs["_settle"] = True  # G7: arrived by a go-to move; the next move goes to x_g itself
        elif s_c == gs["target"]:
            gs["reached"] = gs["done"] = True
        elif gs["steps"] >= gs["max_steps"]:
            gs["done"] = True
        elif replan:  # G3: plan the rest of this go-to on P_SA with its own attempts counted
            self._goto_q, reach = self.goto_plan(gs["target"], gs["max_steps"] - gs["steps"])
            gs["_reach"] = reach.tolist()
        info = self.goto_info(s_c)
        if gs["done"]:
            self.stop_goto()
        return info

    @property
    def mode(self) -> str:
        return "goto" if self.goto_state is not None else "learn"

    # -- monitor tools and metrics ----------------------------------------------------------
    def p_fail(self) -> np.ndarray:
        return failure_probability(self.som.m, self.config.lam, M_PRIME)

    def maps(self) -> dict[str, list[float]]:
        """The mass map and V_S map of section 3.2.3, plus failure probabilities (eq 3.9)."""
        return {"mass": self.som.m.tolist(), "v_s": self.planner.v.tolist(), "p_fail": self.p_fail().tolist()}

    def metrics(self) -> dict[str, Any]:
        pf = self.p_fail()
        visited = int(np.count_nonzero(self.visits))
        vsa = self.planner.visited_sa
        return {
            "iteration": self.iteration, "visited_states": visited, "visited_sa": vsa,
            "n_states": self.space.n, "n_sa": self.space.m,
            "unvisited_states": self.space.n - visited, "unvisited_sa": self.space.m - vsa,
            "mean_p_fail": float(pf.mean()), "p_fail_hist": failure_histogram(pf),
            **{k: float(v) for k, v in self.last.items()},
            "learner": self.config.learner, "settle_moves": self.settles,
            # L9 only: whether the last step left the hyperSOM frozen
            **({"som_frozen": self.freeze_phase(self.iteration - 1)} if self.config.freeze_every else {}),
            # L11 only: the state the attempt under way rehearses reaching (None: a curious attempt)
            **({"rehearsal_target": self.rehearsal["target"] if self.rehearsal else None}
               if self.config.rehearse_every else {}),
        }

    # -- serialisation ------------------------------------------------------------------------
    def to_state(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        """The whole state as a JSON-able header plus plain arrays."""
        header = {
            "format": FORMAT, "version": FORMAT_VERSION, "config": self.config.to_dict(),
            "space": self.space.signature(), "iteration": self.iteration,
            "pending": list(self.pending) if self.pending is not None else None,
            "goto": self.goto_state, "last": self.last, "last_state": self.last_state,
            "rng": self.rng.bit_generator.state, "frozen": self.som.frozen,
        }
        arrays = {"som.x": self.som.x.copy(), "som.m": self.som.m.copy(), "visits": self.visits.copy()}
        arrays.update(self.planner.arrays())
        if self.config.sa_mass:
            arrays["som.m_sa"], arrays["som.m_free"] = self.som.m_sa.copy(), self.som.m_free.copy()
        if self.edges is not None:
            arrays.update(self.edges.arrays())
            header["edges"] = {"pending_kind": self.pending_kind, "settles": self.settles}
        if self.landings is not None:
            arrays.update(self.landings.arrays())
        if self._goto_q is not None:
            arrays["goto.q"] = self._goto_q.copy()
        if self.pending_x is not None:
            arrays["pending_x"] = self.pending_x.copy()
        if self.pending_start is not None:
            arrays["pending_start"] = self.pending_start.copy()
        if self.config.rehearse_every:
            header["rehearsal"] = dict(self.rehearsal) if self.rehearsal else None
        json.dumps(header)  # fail here, not at write time, if something is not JSON-able
        return header, arrays

    @classmethod
    def from_state(cls, header: dict[str, Any], arrays: dict[str, np.ndarray],
                   expect: AgentConfig | None = None) -> Agent:
        """Rebuild an agent; ``expect`` refuses a checkpoint of another grid or body."""
        if header.get("format") != FORMAT:
            raise ValueError(f"not a curiosom brain checkpoint (format {header.get('format')!r})")
        if header.get("version") != FORMAT_VERSION:
            raise ValueError(f"checkpoint format version {header.get('version')} is not supported "
                             f"(this curiosom reads version {FORMAT_VERSION})")
        cfg = AgentConfig.from_dict(header["config"])
        if expect is not None:
            for name in ("grid", "ra", "dim_x"):
                a, b = getattr(cfg, name), getattr(expect, name)
                if a != b:
                    raise ValueError(f"checkpoint was made with {name}={a!r} but this run uses {name}={b!r}")
            from brain.learner import reconcile

            cfg = reconcile(cfg, expect)
        agent = cls(cfg)
        if header["space"] != agent.space.signature():
            raise ValueError(f"checkpoint state space {header['space']} differs from {agent.space.signature()}")
        for key, cur in (("som.x", agent.som.x), ("som.m", agent.som.m), ("visits", agent.visits)):
            if np.asarray(arrays[key]).shape != cur.shape:
                raise ValueError(f"checkpoint array {key} has shape {np.asarray(arrays[key]).shape}, expected {cur.shape}")
        agent.som.x = np.array(arrays["som.x"], dtype=float)
        agent.som.m = np.array(arrays["som.m"], dtype=float)
        agent.visits = np.array(arrays["visits"], dtype=np.int64)
        agent.planner.load_arrays(arrays)
        if cfg.sa_mass:
            agent.som.load_sa(arrays.get("som.m_sa"), arrays.get("som.m_free"))
        if agent.edges is not None:
            agent.edges.load_arrays(arrays)
            extra = header.get("edges") or {}
            agent.pending_kind = str(extra.get("pending_kind", "node"))
            agent.settles = int(extra.get("settles", 0))
        if agent.landings is not None:
            agent.landings.load_arrays(arrays)
        agent.iteration = int(header["iteration"])
        agent.pending = tuple(header["pending"]) if header["pending"] is not None else None  # type: ignore[assignment]
        # L8: a checkpoint of another learner (or one between attempts) has no sent posture;
        # its next step then learns the posture read back, as the thesis does.
        if cfg.keeps_sent and agent.pending is not None and "pending_x" in arrays:
            agent.pending_x = agent._check_x(arrays["pending_x"])
        if cfg.landing_keep > 1 and agent.pending is not None and "pending_start" in arrays:
            agent.pending_start = agent._check_x(arrays["pending_start"])  # G9; without it, nothing kept
        agent.goto_state = header["goto"]
        agent._goto_q = np.array(arrays["goto.q"]) if "goto.q" in arrays else None
        agent.last = dict(header["last"])
        agent.last_state = header["last_state"]
        agent.rng.bit_generator.state = header["rng"]
        agent.som.frozen = bool(header["frozen"])
        r = header.get("rehearsal") if cfg.rehearse_every else None  # another learner's has none
        agent.rehearsal = {"target": int(r["target"]), "steps": int(r["steps"])} if r else None
        return agent
