"""Each learner option of issue 12 does what docs/algorithm.md ("Learner options") says."""
from __future__ import annotations

import json

import numpy as np
import pytest

from brain import Agent, AgentConfig, Planner, make_space
from brain.hypersom import HyperSOM
from brain.learner import PRESETS, reconcile
from tests.learner_golden import run, world

ALL_ON = dict(edge_postures=True, edge_threshold=0.5, sa_mass=True, decay_start=True,
              ts_init="per_neighbour", fail_value="stay", chooser="conn", train_x="goal")


def same_runs(a: Agent, b: Agent, steps: int, goto_at: int = 1000) -> dict[str, np.ndarray]:
    """Run both agents on the same world; every output and checkpoint array must be equal."""
    ra, rb = run(a, steps=steps, goto_at=goto_at), run(b, steps=steps, goto_at=goto_at)
    for k in ra:
        assert np.array_equal(ra[k], rb[k]), k
    return ra


def agent_at(cfg: AgentConfig, s: int) -> Agent:
    """An agent whose first observation is in state s (g = the node's own coordinate)."""
    a = Agent(cfg)
    a.step(np.zeros(cfg.dim_x), a.space.g[s])
    return a


# -- L1: per-transition postures -----------------------------------------------------------
def test_edge_posture_is_built_by_its_successes_and_decayed_by_its_failures():
    cfg = AgentConfig(dim_x=3, edge_postures=True, edge_threshold=0.5)
    a = agent_at(cfg, 12)
    sp = a.space
    res = a.step(np.full(3, 0.4), sp.g[a.pending[1]])  # arrive where it aimed: a success
    e = sp.edge(res.prev_state, res.goal)
    assert res.success and a.edges.m[e] == pytest.approx(res.m_prime)
    assert np.allclose(a.edges.x[e], 0.4)
    other = sp.edge(12, 13 if res.goal != 13 else 11)
    assert a.edges.m[other] == 0  # only attempts at that transition build it
    m_before = a.edges.m[e]
    a.edges.record(res.prev_state, res.goal, 0, np.zeros(3), 0.9)  # a failure of e
    assert a.edges.m[e] == pytest.approx(0.8 * m_before) and np.allclose(a.edges.x[e], 0.4)


def test_two_step_execution_settles_on_the_node_posture_and_learns_nothing_from_it():
    cfg = AgentConfig(dim_x=3, edge_postures=True, edge_threshold=0.0)
    a = agent_at(cfg, 12)
    sp = a.space
    # Give every edge out of 12 an earned posture, so the next attempt uses one.
    for e in sp.actions(12):
        a.edges.x[e], a.edges.m[e] = 0.3, 5.0
    a.discard_pending()
    a.pending = None
    res = a.step(np.zeros(3), sp.g[12])
    assert a.pending_kind == "edge"
    e = sp.edge(12, res.next_goal)
    assert np.linalg.norm(res.x_target - 0.3) <= 1.0 / 6.0 * 3 * 5  # GetTarget around x_{12->g}
    goal = res.next_goal
    succ_before, tried_before = a.planner.succ.copy(), a.planner.tried.copy()
    res2 = a.step(res.x_target, sp.g[goal])  # arrived: the next move is the second step
    assert res2.success and res2.settle and res2.next_goal == goal
    assert np.array_equal(res2.x_target, np.clip(a.som.x[goal], -1, 1))  # x_B itself, no noise
    assert a.planner.tried[e] == tried_before[e] + 1
    succ_mid = a.planner.succ.copy()
    res3 = a.step(res2.x_target, sp.g[goal])
    assert res3.prev_state is None and res3.success is None and not res3.settle
    assert np.array_equal(a.planner.succ, succ_mid)  # the settle move is not an attempt
    assert a.settles == 1 and a.metrics()["settle_moves"] == 1
    assert not np.array_equal(succ_before, succ_mid)


def test_edge_posture_is_used_only_once_earned():
    cfg = AgentConfig(dim_x=3, edge_postures=True, edge_threshold=1.0)
    a = agent_at(cfg, 12)
    for e in a.space.actions(12):
        a.edges.x[e], a.edges.m[e] = 0.3, 0.99  # just short of the threshold
    a.pending = None
    a.step(np.zeros(3), a.space.g[12])
    assert a.pending_kind == "node"


def test_goto_uses_the_edge_postures():
    cfg = AgentConfig(dim_x=3, edge_postures=True, edge_threshold=0.0, goto_explore=False)
    a = agent_at(cfg, 12)
    for e in a.space.actions(12):
        a.edges.x[e], a.edges.m[e] = 0.25, 5.0
    a.pending = None
    a.start_goto(13)
    res = a.step(np.zeros(3), a.space.g[12])
    assert res.mode == "goto" and np.allclose(res.x_target, 0.25)


def test_edge_postures_for_goto_only_leave_learning_the_thesiss():
    """edge_use "goto": edges are built while learning, but learning's targets, goals and rng
    draws are the thesis learner's, bit for bit; go-tos use the earned edges and never make the
    second step."""
    thesis = run(Agent(AgentConfig(grid="5x5", chooser="ac")), steps=200, goto_at=-1)
    cfg = AgentConfig(grid="5x5", chooser="ac", edge_postures=True, edge_use="goto", edge_threshold=0.5)
    agent = Agent(cfg)
    now = run(agent, steps=200, goto_at=-1)
    for k in ("states", "goals", "postures"):
        assert np.array_equal(now[k], thesis[k]), k
    assert int(np.count_nonzero(agent.edges.m >= 0.5)) > 10 and agent.settles == 0
    # Go-tos from where learning left the body: each step's posture is an earned edge's when
    # there is one for the chosen transition, and there is no settle move.
    rng = np.random.default_rng(7)
    w = rng.normal(0.0, 0.7, (2, cfg.dim_x))
    x, kinds = np.clip(now["postures"][-1], -1, 1), []
    for target in range(agent.space.n):
        agent.start_goto(target, max_steps=5)
        while agent.goto_state is not None:
            res = agent.step(x, agent.space.global_from_sensors(world(x, w, rng)))
            if res.mode == "goto":
                e = agent.space.edge(res.state, res.next_goal)
                kinds.append(agent.pending_kind)
                assert agent.pending_kind == ("edge" if agent.edges.earned(e) else "node")
                assert not res.settle
            x = res.x_target
    assert "edge" in kinds and agent.settles == 0


def test_edge_use_needs_edge_postures():
    with pytest.raises(ValueError, match="edge_use='goto' needs edge_postures=True"):
        AgentConfig(edge_use="goto")
    with pytest.raises(ValueError, match="edge_use must be one of"):
        AgentConfig(edge_postures=True, edge_use="learn")


# -- L14: an edge holds the last posture sent that made its move ------------------------------
@pytest.mark.parametrize("train_x", ["present", "goal"])
def test_sent_edge_holds_the_posture_sent_that_arrived_and_masses_are_l1s(train_x):
    """With edge_x "sent" an arrival sets x_{i->g} to the posture sent itself (whatever the nodes
    learn), where L1's mean averages it with what the edge held; masses and failures are L1's."""
    base = dict(grid="5x5", chooser="ac", edge_postures=True, edge_use="goto", edge_threshold=0.5, train_x=train_x)
    mean, sent = Agent(AgentConfig(**base)), Agent(AgentConfig(**base, edge_x="sent"))
    rng = np.random.default_rng(3)
    w = rng.normal(0.0, 0.7, (2, 18))
    x = np.zeros(18)
    checked = averaged = 0
    for _ in range(300):
        g = sent.space.global_from_sensors(world(x, w, rng))
        read = np.clip(x + 0.01, -1, 1)  # the posture read back is not the one sent
        sent_before = sent.pending_x.copy() if sent.pending_x is not None else None
        r_mean, r_sent = mean.step(read, g), sent.step(read, g)
        assert r_mean.next_goal == r_sent.next_goal and np.array_equal(r_mean.x_target, r_sent.x_target)
        if r_sent.success and r_sent.prev_state is not None:
            e = sent.space.edge(r_sent.prev_state, r_sent.goal)
            assert np.array_equal(sent.edges.x[e], sent_before)  # the posture sent, not the one read
            checked += 1
            averaged += not np.allclose(mean.edges.x[e], sent_before)
        x = r_sent.x_target
    assert np.array_equal(mean.edges.m, sent.edges.m)  # the same masses, built and decayed alike
    assert checked > 20 and averaged > 5  # L1's mean is another posture on some of those arrivals
    # Learning with edges for go-to only is the thesis learner's (train_x "present"): the same
    # nodes, bit for bit, whether the edges keep means or the postures sent.
    assert np.array_equal(mean.som.x, sent.som.x) and np.array_equal(mean.som.m, sent.som.m)


def test_sent_edge_needs_edges_and_checkpoints_continue_it():
    with pytest.raises(ValueError, match="edge_x='sent' needs edge_postures=True"):
        AgentConfig(edge_x="sent")
    with pytest.raises(ValueError, match="edge_x must be one of"):
        AgentConfig(edge_postures=True, edge_x="median")
    a = Agent(AgentConfig(dim_x=4, edge_postures=True, edge_threshold=0.5, edge_x="sent"))
    run(a, steps=120, goto_at=1000)
    assert a.config.learner == "custom" and a.edges.keep == "sent"
    header, arrays = a.to_state()
    assert "pending_x" in arrays  # the posture in flight is saved, so the edge it makes is the same
    b = Agent.from_state(json.loads(json.dumps(header)), arrays)
    same_runs(a, b, steps=60)
    thesis = Agent(AgentConfig(dim_x=4))
    run(thesis, steps=60, goto_at=1000)
    h, arr = thesis.to_state()
    conv = Agent.from_state(h, arr, expect=AgentConfig(dim_x=4, edge_postures=True, edge_x="sent"))
    assert conv.config.edge_x == "sent" and not conv.edges.m.any()


# -- L15: hindsight edges -----------------------------------------------------------------------
def test_hindsight_trains_the_edge_of_where_a_move_arrived_and_nothing_else():
    """With edge_hindsight a learning move that arrived in s_f (not its goal, not its start) is a
    success of the edge s_i -> s_f too, with the posture L14 keeps; the goal's edge, the nodes,
    the planner and every choice are L14's, bit for bit."""
    base = dict(grid="5x5", ra=2, chooser="ac", edge_postures=True, edge_use="goto", edge_threshold=0.5,
                edge_x="sent")
    plain, hind = Agent(AgentConfig(**base)), Agent(AgentConfig(**base, edge_hindsight=True))
    rng = np.random.default_rng(5)
    w = rng.normal(0.0, 0.7, (2, 18))
    x = np.zeros(18)
    relabelled = 0
    for _ in range(300):
        g = hind.space.global_from_sensors(world(x, w, rng))
        sent_before = hind.pending_x.copy() if hind.pending_x is not None else None
        m_before = hind.edges.m.copy()
        r_plain, r_hind = plain.step(x, g), hind.step(x, g)
        assert r_plain.next_goal == r_hind.next_goal and np.array_equal(r_plain.x_target, r_hind.x_target)
        s_i, s_g, s_f = r_hind.prev_state, r_hind.goal, r_hind.state
        if s_i is not None and s_f not in (s_g, s_i) and hind.space.edge(s_i, s_f) is not None:
            e = hind.space.edge(s_i, s_f)
            assert hind.edges.m[e] == pytest.approx(m_before[e] + r_hind.m_prime)
            assert np.array_equal(hind.edges.x[e], sent_before)  # the posture sent that got there
            relabelled += 1
        x = r_hind.x_target
    assert relabelled > 20
    changed = hind.edges.m != plain.edges.m
    assert changed.any()  # hindsight added mass somewhere
    assert np.array_equal(plain.som.x, hind.som.x) and np.array_equal(plain.som.m, hind.som.m)
    assert np.array_equal(plain.planner.v, hind.planner.v)  # the planner learns as before


def test_hindsight_records_no_edge_for_a_state_out_of_reach_and_needs_edges():
    a = Agent(AgentConfig(grid="5x5", ra=1, dim_x=3, edge_postures=True, edge_hindsight=True))
    a.step(np.zeros(3), a.space.g[2])  # start on the back, cell 2
    a.pending = (2, 3, "learn")  # aimed at 3, arrived in 14: two cells away, no action 2 -> 14 at r_a = 1
    a.pending_x = np.full(3, 0.3)
    a.step(np.zeros(3), a.space.g[14])
    assert a.space.edge(2, 14) is None and not a.edges.m.any()  # nothing recorded anywhere
    goal = a.pending[1]  # the brain's own next goal from 14; arrive in another action of 14
    s_f = next(int(a.space.dst[e]) for e in a.space.actions(14) if a.space.dst[e] not in (goal, 14))
    a.step(np.zeros(3), a.space.g[s_f])
    e = a.space.edge(14, s_f)
    assert a.edges.m[e] > 0 and np.count_nonzero(a.edges.m) == 1
    with pytest.raises(ValueError, match="edge_hindsight=True needs edge_postures=True"):
        AgentConfig(edge_hindsight=True)
    header, arrays = a.to_state()
    b = Agent.from_state(json.loads(json.dumps(header)), arrays)
    assert b.config.edge_hindsight and b.config.learner == "custom"


class _UnitRng:
    """u = 1 and n = (1, ..., 1): GetTarget's offset from x_g is then exactly its radius."""

    def random(self):
        return 1.0

    def standard_normal(self, n):
        return np.ones(n)

    def integers(self, n):
        return 0


@pytest.mark.parametrize("widen, radii", [(True, [0.25, 0.5, 1.0, 1.0]), (False, [0.25] * 4)])
def test_goto_widen_doubles_the_radius_of_each_retry(widen, radii):
    cfg = AgentConfig(dim_x=3, goto_widen=widen)
    a = agent_at(cfg, 12)
    a.som.x[:], a.som.m[:] = 0.0, 3.0  # radius 1 / (1 + 3) = 0.25 everywhere
    a.rng = _UnitRng()  # type: ignore[assignment]
    a.start_goto(14, max_steps=10)
    a.pending = None
    seen, goals = [], set()
    for _ in range(4):
        res = a.step(np.zeros(3), a.space.g[12])  # the body never leaves 12: every attempt fails
        assert res.mode == "goto"
        goals.add(res.next_goal)
        seen.append(float(res.x_target[0]))
    assert len(goals) == 1  # the same transition is retried (go-to does not learn)
    assert seen == pytest.approx(radii)
    a.stop_goto()
    a.start_goto(14, max_steps=10)
    a.pending = None
    assert a.step(np.zeros(3), a.space.g[12]).x_target[0] == pytest.approx(0.25)  # a new go-to starts afresh


# -- L2: per-state-action mass --------------------------------------------------------------
def test_failure_decays_only_the_failed_state_actions_share():
    sp = make_space("5x5", 1)
    som = HyperSOM(sp, 2, generalize=False, sa_mass=True)
    som.update(np.zeros(2), 0.5, 12, 12, 11)  # arrived in 12 via 11 -> 12
    som.update(np.zeros(2), 0.5, 12, 12, 13)  # and via 13 -> 12
    e11, e13 = sp.edge(11, 12), sp.edge(13, 12)
    assert som.m_sa[e11] == pytest.approx(0.5) and som.m_sa[e13] == pytest.approx(0.5)
    assert np.allclose(som.m, som.m_free + np.bincount(sp.dst, som.m_sa, minlength=sp.n))
    free12 = som.m_free[12]
    som.update(np.zeros(2), 0.3, 7, 12, 11)  # 11 -> 12 failed (ended in 7)
    assert som.m_sa[e11] == pytest.approx(0.4) and som.m_sa[e13] == pytest.approx(0.5)
    assert som.m_free[12] == pytest.approx(0.8 * free12)
    thesis = HyperSOM(sp, 2, generalize=False)
    thesis.m[:] = 1.0
    thesis.update(np.zeros(2), 0.3, 7, 12, 11)
    assert thesis.m[12] == pytest.approx(0.8)  # the thesis decays the whole node


# -- L3: decay the start node ----------------------------------------------------------------
@pytest.mark.parametrize("sa_mass", [False, True])
def test_failure_decays_the_start_node_too(sa_mass):
    sp = make_space("5x5", 1)
    som = HyperSOM(sp, 2, generalize=False, sa_mass=sa_mass, decay_start=True)
    for s in (11, 12, 7):
        som.update(np.zeros(2), 1.0, s, None)
    if sa_mass:
        som.load_sa(None, None)
    som.update(np.zeros(2), 0.5, 7, 12, 11)  # 11 -> 12 failed, ended in 7
    assert som.m[12] == pytest.approx(0.8) and som.m[11] == pytest.approx(0.8)
    assert som.m[7] == pytest.approx(1.5)


# -- L4 and L5: connectivity and mass choosers -------------------------------------------------
def test_reach_matrix_is_the_best_path_probability():
    sp = make_space("5x5", 1)
    p = Planner(sp, chooser="conn")
    rng = np.random.default_rng(0)
    p.succ = np.where(p.init, rng.uniform(0.1, 5, sp.m), 0)
    r = p.reach_matrix()
    ps = p.p_success()
    brute = np.eye(sp.n)
    for _ in range(sp.n):  # Bellman-Ford in max-product
        for e in np.flatnonzero(p.init & (sp.src != sp.dst)):
            i, g = sp.src[e], sp.dst[e]
            brute[i] = np.maximum(brute[i], ps[e] * brute[g])
    assert np.allclose(r, brute)


def test_connectivity_weight_rewards_a_bridge_more_than_a_self_loop():
    sp = make_space("5x5", 1)
    p = Planner(sp, chooser="conn")
    for _ in range(3):
        p.observe(12, 13, 13)
        p.observe(12, 12, 12)
    e_bridge, e_self = sp.edge(12, 13), sp.edge(12, 12)
    assert p.w_sa[e_bridge] > 1.0 and p.w_sa[e_self] == 1.0
    r = p.edge_rewards()
    assert r[e_bridge] == pytest.approx(p.r_s[13] * p.r_sa[e_bridge] * p.w_sa[e_bridge])


def test_mass_chooser_weighs_by_the_goals_change_of_success_probability():
    a = agent_at(AgentConfig(dim_x=2, chooser="mass"), 12)
    goal = a.pending[1]
    before = a._rho(goal)
    a.step(np.zeros(2), a.space.g[goal])
    e = a.space.edge(12, goal)
    assert a.planner.w_sa[e] == pytest.approx(1.0 + abs(a._rho(goal) - before))
    assert a.planner.w_sa[e] > 1.0


# -- L6: literal T(s_g) initiation and the value of a failure --------------------------------
def test_ts_initiated_per_incoming_neighbour():
    sp = make_space("5x5", 1)
    p = Planner(sp, ts_init="per_neighbour")
    k = np.bincount(sp.dst[sp.initiated0], minlength=sp.n)
    assert np.array_equal(p.ts_succ, k) and np.array_equal(p.ts_fail, k)
    assert k[12] == 9 and k[0] == 4  # a centre cell has 8 neighbours and itself, a corner 3
    assert np.array_equal(Planner(sp).ts_succ, np.ones(sp.n))


def test_failure_that_stays_keeps_gamma_v_of_the_start():
    sp = make_space("5x5", 1)
    p = Planner(sp, fail_value="stay")
    reward = np.where(p.init, 0.1, 0.0)
    v, q, _ = p.solve(reward, np.zeros(sp.n))
    ps = p.p_success()
    e = sp.edge(12, 13)
    assert q[e] == pytest.approx(ps[e] * (0.1 + 0.9 * v[13]) + (1 - ps[e]) * 0.9 * v[12], rel=1e-5)
    v0, _, _ = Planner(sp).solve(reward, np.zeros(sp.n))
    assert np.all(v > v0)
    with pytest.raises(ValueError, match="full model already"):
        AgentConfig(fail_value="stay", transition_model="full")


# -- L8: the datapoint is the posture sent --------------------------------------------------
def _replayed_som(cfg: AgentConfig, data: list[tuple[np.ndarray, np.ndarray, int | None]]) -> HyperSOM:
    """A hyperSOM trained directly, as Algorithm 2 does, on (x, g, goal) datapoints."""
    sp = make_space(cfg.grid, cfg.ra)
    som = HyperSOM(sp, cfg.dim_x)
    for x, g, goal in data:
        s_c, m_prime = sp.state_of(g)
        som.update(x, m_prime, s_c, goal)
    return som


@pytest.mark.parametrize("train_x", ["present", "goal"])
def test_hypersom_learns_the_posture_read_or_the_posture_sent(train_x):
    cfg = AgentConfig(dim_x=3, train_x=train_x)
    a = Agent(cfg)
    sp = a.space
    read = [np.full(3, 0.1), np.array([0.5, -0.2, 0.3]), np.array([-0.4, 0.6, 0.0])]
    tilts = [sp.g[12], sp.g[13], sp.g[7]]
    as_read, as_sent, sent = [], [], None
    for x, g in zip(read, tilts):
        goal = a.pending[1] if a.pending is not None else None
        res = a.step(x, g)
        as_read.append((x, g, goal))
        as_sent.append((x if sent is None else sent, g, goal))  # the first reading has no move before it
        sent = res.x_target
    want, other = (as_read, as_sent) if train_x == "present" else (as_sent, as_read)
    assert np.array_equal(a.som.x, _replayed_som(cfg, want).x)
    assert np.array_equal(a.som.m, _replayed_som(cfg, want).m)
    assert not np.array_equal(a.som.x, _replayed_som(cfg, other).x)  # the two readings differ here


def test_posture_sent_is_forgotten_with_the_attempt_and_kept_in_checkpoints():
    cfg = AgentConfig(dim_x=4, train_x="goal")
    a = Agent(cfg)
    run(a, steps=80, goto_at=1000)
    assert a.pending_x is not None
    h, arr = a.to_state()
    assert np.array_equal(arr["pending_x"], a.pending_x)
    b = Agent.from_state(json.loads(json.dumps(h)), arr)
    same_runs(a, b, steps=40)
    a.discard_pending()  # the robot did not make that move: nothing of it is learnt
    assert a.pending_x is None
    x = np.full(4, 0.25)
    s_c, m_prime = a.space.state_of(a.space.g[3])
    som = HyperSOM(a.space, 4)
    som.x, som.m = a.som.x.copy(), a.som.m.copy()
    som.update(x, m_prime, s_c, None)
    a.step(x, a.space.g[3])
    assert np.array_equal(a.som.x, som.x)  # the posture read, since no attempt was pending


def test_thesis_checkpoint_converts_to_the_posture_sent():
    thesis = Agent(AgentConfig(dim_x=4))
    run(thesis, steps=50, goto_at=1000)
    h, arr = thesis.to_state()
    assert "pending_x" not in arr  # a thesis brain keeps no sent posture: its checkpoints are unchanged
    conv = Agent.from_state(h, arr, expect=AgentConfig(dim_x=4, train_x="goal"))
    assert conv.config.train_x == "goal" and conv.pending_x is None  # the first step learns the posture read
    run(conv, steps=10, goto_at=1000)
    assert conv.pending_x is not None
    with pytest.raises(ValueError, match="train_x must be one of"):
        AgentConfig(train_x="target")


# -- L12: the map trains on arrivals only -----------------------------------------------------
@pytest.mark.parametrize("train_x", ["present", "goal"])
def test_arrivals_train_the_map_and_a_move_that_stays_only_decays_its_goal(train_x):
    cfg = AgentConfig(dim_x=3, train_on="arrivals", train_x=train_x)
    a = Agent(cfg)
    sp = a.space
    # state 12, 12 (stayed), 13 (arrived), 13 (stayed), 7 (arrived)
    read = [np.full(3, 0.1), np.array([0.5, -0.2, 0.3]), np.array([-0.4, 0.6, 0.0]), np.full(3, -0.3),
            np.array([0.2, 0.2, -0.7])]
    states = [12, 12, 13, 13, 7]
    som = HyperSOM(make_space(cfg.grid, cfg.ra), 3)
    thesis_som = HyperSOM(make_space(cfg.grid, cfg.ra), 3)
    prev, sent = None, None
    for x, s in zip(read, states):
        goal = a.pending[1] if a.pending is not None else None
        datum = x if train_x == "present" or sent is None else sent
        res = a.step(x, sp.g[s])
        s_c, m_prime = sp.state_of(sp.g[s])
        thesis_som.update(datum, m_prime, s_c, goal)
        if prev is not None and s_c == prev:
            if goal is not None and goal != s_c:
                som.m[goal] *= cfg.lam  # eq 2.18 all the same
        else:
            som.update(datum, m_prime, s_c, goal)
        prev, sent = s_c, res.x_target
    assert np.array_equal(a.som.x, som.x) and np.array_equal(a.som.m, som.m)
    assert not np.array_equal(a.som.x, thesis_som.x)  # the two stays would have trained the thesis's map


def test_arrivals_is_checked_and_refused_with_state_action_mass_and_checkpoints_continue_it():
    with pytest.raises(ValueError, match="train_on must be one of"):
        AgentConfig(train_on="moves")
    with pytest.raises(ValueError, match="train_on='arrivals' needs sa_mass=False"):
        AgentConfig(train_on="arrivals", sa_mass=True)
    a = Agent(AgentConfig(dim_x=4, train_on="arrivals", train_x="goal", decay_start=True))
    run(a, steps=120, goto_at=1000)
    assert a.config.learner == "custom"
    header, arrays = a.to_state()
    b = Agent.from_state(json.loads(json.dumps(header)), arrays)
    same_runs(a, b, steps=60)
    thesis = Agent(AgentConfig(dim_x=4))
    run(thesis, steps=60, goto_at=1000)
    h, arr = thesis.to_state()
    conv = Agent.from_state(h, arr, expect=AgentConfig(dim_x=4, train_on="arrivals"))
    assert conv.config.train_on == "arrivals" and np.array_equal(conv.som.x, thesis.som.x)


# -- L13: a node keeps its datapoint's posture itself ------------------------------------------
@pytest.mark.parametrize("generalize", [True, False])
def test_last_sets_the_node_to_the_datapoint_and_leaves_masses_and_other_nodes_as_the_mean(generalize):
    sp = make_space("5x5", 1)
    mean, last = HyperSOM(sp, 3, generalize=generalize), HyperSOM(sp, 3, generalize=generalize, node_x="last")
    data = [(np.full(3, 0.4), 12), (np.array([-0.2, 0.5, 0.1]), 12), (np.array([0.3, -0.6, 0.2]), 13)]
    for x, s in data:
        m_prime = 0.5
        mean.update(x, m_prime, s, None)
        last.update(x, m_prime, s, None)
        assert np.array_equal(last.x[s], x)  # the node holds the posture that was sent there
    assert np.array_equal(last.m, mean.m)
    assert not np.array_equal(last.x[12], mean.x[12])  # eq 2.17 averaged the two postures of node 12
    others = [i for i in range(sp.n) if i not in (12, 13)]
    if not generalize:
        assert np.array_equal(last.x[others], mean.x[others])
    with pytest.raises(ValueError, match="node_x must be one of"):
        AgentConfig(node_x="median")


def test_last_runs_in_an_agent_and_checkpoints_continue_it():
    a = Agent(AgentConfig(dim_x=4, train_on="arrivals", train_x="goal", node_x="last"))
    run(a, steps=120, goto_at=1000)
    assert a.config.learner == "custom" and a.som.node_x == "last"
    header, arrays = a.to_state()
    b = Agent.from_state(json.loads(json.dumps(header)), arrays)
    same_runs(a, b, steps=60)


# -- checkpoints: the learner is recorded, converted or refused ------------------------------
def test_every_option_on_saves_and_continues_bit_identically():
    a = Agent(AgentConfig(dim_x=4, **ALL_ON))
    run(a, steps=120, goto_at=1000)
    header, arrays = a.to_state()
    assert header["config"]["learner"] == "custom"
    assert {"edge.x", "edge.m", "som.m_sa", "som.m_free", "planner.w_sa"} <= set(arrays)
    b = Agent.from_state(json.loads(json.dumps(header)), arrays)
    same_runs(a, b, steps=60)


def test_thesis_checkpoint_converts_and_other_learners_are_refused():
    thesis = Agent(AgentConfig(dim_x=4))
    run(thesis, steps=60, goto_at=1000)
    h, arr = thesis.to_state()
    ext = AgentConfig(dim_x=4, **PRESETS["extended"])
    conv = Agent.from_state(h, arr, expect=ext)
    assert conv.config.learner == "extended"
    assert np.array_equal(conv.som.m, thesis.som.m) and np.array_equal(conv.planner.succ, thesis.planner.succ)
    run(conv, steps=30, goto_at=1000)  # it learns on as the extended learner
    h2, arr2 = conv.to_state()
    # extended differs in the go-to only, so it converts back, every learned array as it was
    back = Agent.from_state(h2, arr2, expect=AgentConfig(dim_x=4))
    assert back.config.learner == "thesis" and np.array_equal(back.som.x, conv.som.x)
    assert reconcile(conv.config, conv.config) is conv.config
    # a learner that learns otherwise is refused by another
    l2 = Agent.from_state(h, arr, expect=AgentConfig(dim_x=4, sa_mass=True))
    run(l2, steps=10, goto_at=1000)
    h3, arr3 = l2.to_state()
    for want in (AgentConfig(dim_x=4), ext):
        with pytest.raises(ValueError, match=f"made by the custom learner, this run uses the {want.learner} "
                                             r"learner \(differs in .*sa_mass"):
            Agent.from_state(h3, arr3, expect=want)
    # the go-to options of a custom learner convert too, the rest stays
    g = Agent.from_state(h3, arr3, expect=AgentConfig(dim_x=4, sa_mass=True, goto_widen=True))
    assert g.config.goto_widen and g.config.sa_mass


def test_sa_mass_conversion_keeps_every_node_mass():
    thesis = Agent(AgentConfig(dim_x=4))
    run(thesis, steps=60, goto_at=1000)
    h, arr = thesis.to_state()
    conv = Agent.from_state(h, arr, expect=AgentConfig(dim_x=4, sa_mass=True, edge_postures=True))
    assert np.allclose(conv.som.m, thesis.som.m) and np.array_equal(conv.edges.m, np.zeros(conv.space.m))


# -- G2: go-to plans its retries ---------------------------------------------------------------
@pytest.mark.parametrize("retry,first", [(False, "via"), (True, "direct")])
def test_goto_retry_plans_a_failed_attempt_as_a_retry(retry, first):
    """From 12 to a neighbour t: directly at P = 0.5, or through a common neighbour m at P = 1
    then 0.9. The thesis's go-to values a failure at nothing and goes round (0.5 against
    gamma * 0.9); G2 values it as a retry from 12, where 0.5 / (1 - 0.5 gamma) wins."""
    cfg = AgentConfig(dim_x=3, goto_retry=retry)
    a = agent_at(cfg, 12)
    sp, pl = a.space, a.planner
    t = int(pl.dst[sp.actions(12)[0]])
    m = next(int(pl.dst[e]) for e in sp.actions(12) if int(pl.dst[e]) != t
             and any(int(pl.dst[f]) == t for f in sp.actions(int(pl.dst[e]))))
    pl.init[:], pl.succ[:], pl.fail[:] = True, 0.0, 20.0  # every other transition known to fail
    for (s, g), (k, n) in {(12, t): (10, 10), (12, m): (20, 0), (m, t): (18, 2)}.items():
        e = sp.edge(s, g)
        pl.init[e], pl.succ[e], pl.fail[e] = True, float(k), float(n)
    a.visits[t] = 1
    a.pending = None
    a.start_goto(t, max_steps=10)
    res = a.step(np.zeros(3), sp.g[12])
    assert res.next_goal == (t if first == "direct" else m)
    # the learning planner's own values are untouched, and G2's are L6b's solve of the go-to reward
    q_stay = Planner(sp, gamma=cfg.gamma, fail_value="stay")
    for k in ("init", "succ", "fail"):
        setattr(q_stay, k, getattr(pl, k).copy())
    want = q_stay.goto_values(t)[1] if retry else pl.goto_values(t)[1]
    assert np.array_equal(a._goto_q, want)
    # goto_plan (the preview's and /api/skills's) is the plan start_goto makes, retries included
    q, reach = a.goto_plan(t, 10)
    assert np.array_equal(q, want) and reach[12] == pytest.approx(a.goto_info(12)["p_reach"])
    assert np.array_equal(reach, pl.reach_probability(t, want, horizon=10))


def test_goto_retry_is_refused_with_the_full_model():
    with pytest.raises(ValueError, match="goto_retry"):
        AgentConfig(goto_retry=True, transition_model="full")


# -- G3: a go-to that counts its own attempts --------------------------------------------------
def _g3_world(adapt: bool, weight: float = 1.0) -> tuple[Agent, int, int]:
    """From 12 to a neighbour t: directly at P = 3/5, known from few attempts, or through m at
    P = 1 then 0.5 (gamma * 0.5 = 0.45). Every other transition is known to fail."""
    a, t, m = _two_routes(AgentConfig(dim_x=3, goto_adapt=adapt, goto_adapt_weight=weight))
    sp, pl = a.space, a.planner
    for (s, g), (k, n) in {(12, t): (3, 2), (12, m): (20, 0), (m, t): (10, 10)}.items():
        e = sp.edge(s, g)
        pl.succ[e], pl.fail[e] = float(k), float(n)
    return a, t, m


def _two_routes(cfg: AgentConfig) -> tuple[Agent, int, int]:
    """An agent in 12 whose every transition is known to fail (20 failures), with a neighbour t
    of 12 and a neighbour m of both; t counts as visited. The caller sets the routes' counts."""
    a = agent_at(cfg, 12)
    sp, pl = a.space, a.planner
    t = int(pl.dst[sp.actions(12)[0]])
    m = next(int(pl.dst[e]) for e in sp.actions(12) if int(pl.dst[e]) not in (t, 12)
             and any(int(pl.dst[f]) == t for f in sp.actions(int(pl.dst[e]))))
    pl.init[:], pl.succ[:], pl.fail[:] = True, 0.0, 20.0
    a.visits[t] = 1
    a.pending = None
    return a, t, m


@pytest.mark.parametrize("adapt", [False, True])
def test_goto_adapt_counts_the_go_tos_failures_and_plans_again(adapt):
    a, t, m = _g3_world(adapt)
    sp, pl = a.space, a.planner
    before = {k: v.copy() for k, v in pl.arrays().items()}
    a.start_goto(t, max_steps=10)
    res = a.step(np.zeros(3), sp.g[12])
    assert res.next_goal == t  # 0.6 directly beats 0.45 round
    goals = []
    for _ in range(2):  # the body stays in 12: two failures of 12 -> t
        res = a.step(np.zeros(3), sp.g[12])
        goals.append(res.next_goal)
    e = sp.edge(12, t)
    if adapt:
        assert a.goto_state["_fails"] == {f"12>{t}": 2} and "_wins" not in a.goto_state
        assert a.goto_p()[e] == pytest.approx(3 / 7)
        # after one failure 3/6 = 0.5 still beats 0.45; after two 3/7 does not: the plan goes round
        assert goals == [t, m]
        assert np.array_equal(a._goto_q, pl.goto_values(t, p=a.goto_p())[1])
        assert a.goto_info(12)["p_reach"] == pytest.approx(a.goto_plan(t, 8)[1][12])
    else:
        assert "_wins" not in a.goto_state and a.goto_p() is None
        assert goals == [t, t]
    # the brain's own planner learnt nothing from the go-to
    for k, v in pl.arrays().items():
        assert np.array_equal(v, before[k]), k
    header, arrays = a.to_state()  # the go-to's counts are in the checkpoint and continue it
    b = Agent.from_state(json.loads(json.dumps(header)), arrays)
    assert b.goto_state == a.goto_state
    for _ in range(3):
        ra, rb = a.step(np.zeros(3), sp.g[12]), b.step(np.zeros(3), sp.g[12])
        assert ra.next_goal == rb.next_goal and np.array_equal(ra.x_target, rb.x_target)


def test_goto_info_shows_the_plan_and_it_changes_as_g3_counts_failures():
    """goto_info's route is the greedy plan from the current state if each attempt succeeds:
    first 12 -> t directly; with G3 after two failures, 12 -> m -> t."""
    a, t, m = _g3_world(True)
    sp = a.space
    a.start_goto(t, max_steps=10)
    res = a.step(np.zeros(3), sp.g[12])
    e = sp.edge(12, t)
    assert res.goto["route"] == [[12, t, pytest.approx(0.6)]]
    for _ in range(2):
        res = a.step(np.zeros(3), sp.g[12])
    assert [r[:2] for r in res.goto["route"]] == [[12, m], [m, t]]
    assert res.goto["route"][1][2] == pytest.approx(0.5) and a.goto_p()[e] == pytest.approx(3 / 7)
    res = a.step(np.zeros(3), sp.g[m])  # 12 -> m succeeds: G3 counts the success too
    assert a.goto_state["_wins"] == {f"12>{m}": 1} and a.goto_p()[sp.edge(12, m)] == pytest.approx(1.0)
    assert res.goto["route"] == [[m, t, pytest.approx(0.5)]]
    res = a.step(np.zeros(3), sp.g[t])  # m -> t: the go-to is over
    assert res.goto["reached"] and res.goto["route"] == []


def test_greedy_route_stops_where_no_route_is_known_or_it_would_circle():
    space = make_space("5x5", 1)
    pl = Planner(space)
    pl.init[:], pl.succ[:], pl.fail[:] = True, 0.0, 20.0  # nothing ever succeeds: no value anywhere
    _, q = pl.goto_values(24)
    assert pl.greedy_route(24, q, 0, 30) == []
    # a hand-made Q whose greedy choice goes 0 -> 1 -> 0: the route ends where it would circle
    q = np.full(space.m, 0.0)
    q[space.edge(0, 1)], q[space.edge(1, 0)] = 0.5, 0.5
    assert [r[:2] for r in pl.greedy_route(24, q, 0, 30)] == [(0, 1), (1, 0)]
    assert [r[:2] for r in pl.greedy_route(24, q, 0, 1)] == [(0, 1)]  # the horizon


def test_goto_adapt_starts_every_go_to_from_the_learned_p_sa():
    a, t, m = _g3_world(True)
    sp = a.space
    a.start_goto(t, max_steps=3)
    for _ in range(4):  # three failures end the go-to at its limit
        a.step(np.zeros(3), sp.g[12])
    assert a.goto_state is None
    a.pending = None
    a.start_goto(t, max_steps=3)
    assert a.goto_p() is None
    assert a.step(np.zeros(3), sp.g[12]).next_goal == t


def test_goto_adapt_is_refused_with_the_full_model():
    with pytest.raises(ValueError, match="goto_adapt"):
        AgentConfig(goto_adapt=True, transition_model="full")


# -- L9: freeze the hyperSOM in periods (section 6.2.7) --------------------------------------
def _snapshots(agent: Agent, steps: int) -> list[tuple[bool, bool, bool]]:
    """Per step: whether it was in a frozen period, whether the map changed, whether the planner did."""
    rng = np.random.default_rng(1234)
    w = rng.normal(0.0, 0.7, (2, agent.config.dim_x))
    x = np.zeros(agent.config.dim_x)
    out = []
    for _ in range(steps):
        frozen = agent.freeze_phase()
        som_x, som_m, tried = agent.som.x.copy(), agent.som.m.copy(), agent.planner.tried.copy()
        res = agent.step(x, agent.space.global_from_sensors(world(x, w, rng)))
        som_changed = not (np.array_equal(som_x, agent.som.x) and np.array_equal(som_m, agent.som.m))
        out.append((frozen, som_changed, not np.array_equal(tried, agent.planner.tried)))
        x = np.clip(res.x_target + rng.normal(0.0, 0.02, agent.config.dim_x), -1, 1)
    return out


def test_freeze_leaves_the_map_alone_in_its_periods_while_the_planner_learns():
    cfg = AgentConfig(grid="5x5", chooser="ac", freeze_every=20, freeze_for=5)
    snaps = _snapshots(Agent(cfg), 120)
    assert [f for f, _, _ in snaps] == [i % 20 >= 15 for i in range(120)]
    frozen = [s for s in snaps if s[0]]
    assert not any(changed for _, changed, _ in frozen)  # no build, decay or posture change
    assert sum(learnt for _, _, learnt in frozen) >= 20  # attempts are still recorded
    assert all(changed for f, changed, _ in snaps if not f)  # every other step trains the map


def test_freeze_is_the_thesis_learner_until_its_first_period_and_checkpoints_continue_it():
    cfg = AgentConfig(grid="5x5", chooser="ac", freeze_every=20, freeze_for=5)
    same_runs(Agent(AgentConfig(grid="5x5", chooser="ac")), Agent(cfg), steps=15, goto_at=-1)
    a = Agent(cfg)
    run(a, steps=37, goto_at=-1)  # stop inside a frozen period (35..39)
    h, arr = a.to_state()
    b = Agent.from_state(json.loads(json.dumps(h)), arr, expect=cfg)
    assert b.freeze_phase() and h["config"]["learner"] == "custom"
    ra = same_runs(a, b, steps=30, goto_at=-1)
    later = run(a, steps=30, goto_at=-1)
    assert not np.array_equal(later["ckpt.som.x"], ra["ckpt.som.x"])  # it goes on learning after a period


def test_thesis_checkpoint_converts_to_freeze_and_bad_periods_are_refused():
    thesis = Agent(AgentConfig(dim_x=4))
    run(thesis, steps=30, goto_at=1000)
    h, arr = thesis.to_state()
    conv = Agent.from_state(h, arr, expect=AgentConfig(dim_x=4, freeze_every=10, freeze_for=3))
    assert (conv.config.freeze_every, conv.config.freeze_for) == (10, 3) and conv.iteration == 30
    assert np.array_equal(conv.som.x, thesis.som.x)
    for kw in (dict(freeze_for=3), dict(freeze_every=10), dict(freeze_every=10, freeze_for=10)):
        with pytest.raises(ValueError, match="freeze_for must be in 1..freeze_every - 1"):
            AgentConfig(**kw)
    with pytest.raises(ValueError, match="freeze_every must be an integer >= 0"):
        AgentConfig(freeze_every=2.5, freeze_for=1)


# -- L10: the search radius's scale (section 6.2.7) ------------------------------------------
@pytest.mark.parametrize("scale, learn, goto", [(0.5, 0.125, [0.125, 0.25, 0.5]), (2.0, 0.5, [0.5, 1.0, 1.0]),
                                                (1.0, 0.25, [0.25, 0.5, 1.0])])
def test_radius_scale_multiplies_every_search_radius_capped_at_one(scale, learn, goto):
    cfg = AgentConfig(dim_x=3, radius_scale=scale, goto_widen=True)
    a = agent_at(cfg, 12)
    a.som.x[:], a.som.m[:] = 0.0, 3.0  # eq 2.14: 1 / (1 + 3) = 0.25 everywhere
    a.rng = _UnitRng()  # type: ignore[assignment]
    a.pending = None
    res = a.step(np.zeros(3), a.space.g[12])  # a learning step: the map trains on it first
    m = a.som.m[res.next_goal]
    assert res.x_target[0] == pytest.approx(min(1.0, scale / (1.0 + m))) and learn == pytest.approx(scale / 4, rel=0.1)
    a.som.x[:], a.som.m[:] = 0.0, 3.0  # go-to does not train the map: these stay
    a.start_goto(14, max_steps=10)
    a.pending = None
    seen = [float(a.step(np.zeros(3), a.space.g[12]).x_target[0]) for _ in range(3)]
    assert seen == pytest.approx(goto)  # go-to too, and G1 doubles the scaled radius per failure


def test_radius_scale_is_checked_and_reaches_the_edge_postures():
    for bad in (0.0, -1.0, float("inf"), float("nan")):
        with pytest.raises(ValueError, match="radius_scale must be finite and > 0"):
            AgentConfig(radius_scale=bad)
    cfg = AgentConfig(dim_x=3, edge_postures=True, edge_threshold=0.0, radius_scale=0.5)
    a = agent_at(cfg, 12)
    for e in a.space.actions(12):
        a.edges.x[e], a.edges.m[e] = 0.0, 1.0  # an earned edge: 1 / (1 + 1) = 0.5
    a.rng = _UnitRng()  # type: ignore[assignment]
    a.pending = None
    res = a.step(np.zeros(3), a.space.g[12])
    e = a.space.edge(12, res.next_goal)
    assert a.pending_kind == "edge" and res.x_target[0] == pytest.approx(0.5 / (1.0 + a.edges.m[e]))


@pytest.mark.parametrize("name", ["lam", "gamma", "max_tsa", "radius_scale", "edge_threshold"])
def test_a_number_field_given_text_is_named_in_one_line(name):
    with pytest.raises(ValueError, match=f"^{name} must be a number, got 'x'$"):
        AgentConfig(**{name: "x"})


# -- L11: rehearsal, a go-to that learns, in periods ------------------------------------------
def _rehearsal_log(agent: Agent, steps: int) -> list[tuple[bool, int | None, int, int, bool]]:
    """Per step: (rehearsal period, its target, where the step observed, the goal chosen, map changed)."""
    rng = np.random.default_rng(1234)
    w = rng.normal(0.0, 0.7, (2, agent.config.dim_x))
    x = np.zeros(agent.config.dim_x)
    out = []
    for _ in range(steps):
        som_x, som_m = agent.som.x.copy(), agent.som.m.copy()
        res = agent.step(x, agent.space.global_from_sensors(world(x, w, rng)))
        target = agent.rehearsal["target"] if agent.rehearsal else None
        changed = not (np.array_equal(som_x, agent.som.x) and np.array_equal(som_m, agent.som.m))
        out.append((agent.rehearse_phase(), target, res.state, res.next_goal, changed))
        x = np.clip(res.x_target + rng.normal(0.0, 0.02, agent.config.dim_x), -1, 1)
    return out


def test_rehearsal_heads_greedily_for_a_visited_target_and_learns_on_the_way():
    cfg = AgentConfig(grid="5x5", chooser="ac", rehearse_every=40, rehearse_for=10)
    a = Agent(cfg)
    log = _rehearsal_log(a, 200)
    assert [r for r, *_ in log] == [(i + 1) % 40 >= 30 for i in range(200)]  # the attempt chosen at step i
    rehearsing = [row for row in log if row[0]]
    assert all(t is not None for _, t, *_ in rehearsing) and all(t is None for r, t, *_ in log if not r)
    assert all(changed for *_, changed in log)  # the map learns from every attempt, rehearsals too
    targets = {t for _, t, *_ in rehearsing}
    assert len(targets) >= 3  # redrawn once reached or given up on
    # Each rehearsal goal is the greedy go-to choice toward its target on the P_SA of that moment.
    b = Agent(cfg)
    rng = np.random.default_rng(1234)
    w = rng.normal(0.0, 0.7, (2, cfg.dim_x))
    x = np.zeros(cfg.dim_x)
    checked = 0
    for _ in range(80):
        res = b.step(x, b.space.global_from_sensors(world(x, w, rng)))
        if b.rehearsal is not None:
            q = b.planner.goto_values(b.rehearsal["target"])[1]
            acts = b.space.actions(res.state)
            acts = acts[b.planner.init[acts]]
            assert q[b.space.edge(res.state, res.next_goal)] == pytest.approx(q[acts].max())
            assert b.visits[b.rehearsal["target"]] > 0 and b.rehearsal["target"] != res.state
            checked += 1
        x = np.clip(res.x_target + rng.normal(0.0, 0.02, cfg.dim_x), -1, 1)
    assert checked == 20


def test_rehearsal_is_the_thesis_learner_until_its_first_period_and_checkpoints_continue_it():
    cfg = AgentConfig(grid="5x5", chooser="ac", rehearse_every=40, rehearse_for=10)
    # the attempts of datapoints 0..28 are curious ones: the thesis's, bit for bit
    same_runs(Agent(AgentConfig(grid="5x5", chooser="ac")), Agent(cfg), steps=29, goto_at=-1)
    a = Agent(cfg)
    run(a, steps=34, goto_at=-1)  # stop inside a rehearsal, with a target under way
    h, arr = a.to_state()
    assert h["rehearsal"] is not None and h["rehearsal"] == a.rehearsal
    b = Agent.from_state(json.loads(json.dumps(h)), arr, expect=cfg)
    assert b.rehearsal == a.rehearsal and b.metrics()["rehearsal_target"] == a.rehearsal["target"]
    same_runs(a, b, steps=30, goto_at=-1)


def test_thesis_checkpoint_converts_to_rehearsal_and_bad_periods_are_refused():
    thesis = Agent(AgentConfig(dim_x=4))
    run(thesis, steps=30, goto_at=1000)
    h, arr = thesis.to_state()
    assert "rehearsal" not in h  # the thesis's checkpoint is unchanged
    conv = Agent.from_state(h, arr, expect=AgentConfig(dim_x=4, rehearse_every=10, rehearse_for=3))
    assert (conv.config.rehearse_every, conv.config.rehearse_for) == (10, 3) and conv.rehearsal is None
    assert conv.config.learner == "custom"
    for kw in (dict(rehearse_for=3), dict(rehearse_every=10), dict(rehearse_every=10, rehearse_for=10)):
        with pytest.raises(ValueError, match="rehearse_for must be in 1..rehearse_every - 1"):
            AgentConfig(**kw)
    with pytest.raises(ValueError, match="rehearse_every must be an integer >= 0"):
        AgentConfig(rehearse_every=True, rehearse_for=1)


def test_goto_adapt_weight_makes_the_go_tos_own_failures_count_more():
    """G3w: with K = 3 one failure of 12 -> t gives P' = 3 / (5 + 3) = 0.375 < 0.45, so the plan
    goes round through m after one failure, where G3 (K = 1) needs two (test above)."""
    a, t, m = _g3_world(True, weight=3.0)
    sp = a.space
    a.start_goto(t, max_steps=10)
    assert a.step(np.zeros(3), sp.g[12]).next_goal == t
    res = a.step(np.zeros(3), sp.g[12])  # one failure
    assert a.goto_p()[sp.edge(12, t)] == pytest.approx(3 / 8)
    assert res.next_goal == m and [r[:2] for r in res.goto["route"]] == [[12, m], [m, t]]
    # a success counts K times too
    a.step(np.zeros(3), sp.g[m])
    assert a.goto_state["_wins"] == {f"12>{m}": 1}
    assert a.goto_p()[sp.edge(12, m)] == pytest.approx((20 + 3) / (20 + 3))
    # K = 1 is G3 exactly; K without G3, or K <= 0, is refused with its name
    with pytest.raises(ValueError, match="goto_adapt_weight must be 1.0 without goto_adapt"):
        AgentConfig(goto_adapt_weight=3.0)
    for bad in (0.0, -1.0, float("inf"), float("nan")):
        with pytest.raises(ValueError, match="goto_adapt_weight must be a finite number > 0"):
            AgentConfig(goto_adapt=True, goto_adapt_weight=bad)
    for bad in (True, "3"):  # the shared check of every numeric field (_NUMBERS)
        with pytest.raises(ValueError, match="goto_adapt_weight must be a number, got"):
            AgentConfig(goto_adapt=True, goto_adapt_weight=bad)


# -- G4: a go-to that values where failures lead (the full model's record, learning unchanged) --
def test_recorded_outcomes_leave_learning_the_thesiss_and_are_the_full_models_record():
    """record_outcomes: every state, goal, posture and learned array is the thesis learner's bit
    for bit; the failure outcomes kept are the ones the full model keeps on the same moves."""
    thesis = run(Agent(AgentConfig(grid="5x5", chooser="ac")), steps=200, goto_at=-1)
    agent = Agent(AgentConfig(grid="5x5", chooser="ac", record_outcomes=True))
    now = run(agent, steps=200, goto_at=-1)
    for k in thesis:
        if not k.startswith("ckpt.planner.fo_"):
            assert np.array_equal(now[k], thesis[k]), k
    assert len(thesis["ckpt.planner.fo_cnt"]) == 0
    pl = agent.planner
    assert len(pl.fo_cnt) > 20 and np.all(pl.fo_cnt > 0)
    # the full model records the same thing from the same observations
    full = Planner(agent.space, transition_model="full")
    rec = Planner(agent.space, record_outcomes=True)
    for i, g, f in [(12, 13, 12), (12, 13, 7), (12, 13, 13), (12, 12, 17), (7, 12, 12)]:
        for p in (full, rec):
            p.observe(i, g, f)
    for k in ("fo_edge", "fo_dst", "fo_cnt", "succ", "fail"):
        assert np.array_equal(getattr(full, k), getattr(rec, k)), k


def _g4_world(goto_full: bool) -> tuple[Agent, int, int]:
    """From 12 to a neighbour t: directly at P = 0.45, where every failure lands in m, from which
    t is reached at P = 0.9; or through m first (P = 0.6). The success model prefers m first
    (0.6 * gamma * 0.9 = 0.486 against 0.45); counting where failures lead (direct: 0.45 +
    0.55 gamma V(m), about 0.94; through m about 0.87), G4 tries t directly."""
    a, t, m = _two_routes(AgentConfig(dim_x=3, record_outcomes=True, goto_full=goto_full))
    sp, pl = a.space, a.planner
    pl.fo_edge, pl.fo_dst, pl.fo_cnt, pl._fo_index = (np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64),
                                                      np.zeros(0), {})
    for e in range(sp.m):  # every other failure stays where it started
        pl._add_outcome(e, int(pl.src[e]), 20.0)
    for (s, g), (k, n, to) in {(12, t): (9, 11, m), (12, m): (12, 8, 12), (m, t): (18, 2, m)}.items():
        e = sp.edge(s, g)
        pl.succ[e], pl.fail[e] = float(k), float(n)
        pl.fo_cnt[pl.fo_edge == e] = 0.0
        pl._add_outcome(e, to, float(n))
    return a, t, m


@pytest.mark.parametrize("goto_full", [False, True])
def test_goto_full_values_where_a_failed_attempt_leads(goto_full):
    a, t, m = _g4_world(goto_full)
    q = a._goto_q_toward(t)
    sp = a.space
    direct, via = q[sp.edge(12, t)], q[sp.edge(12, m)]
    assert (direct > via) == goto_full
    a.start_goto(t, max_steps=5)
    res = a.step(np.zeros(3), sp.g[12])
    assert res.mode == "goto" and res.next_goal == (t if goto_full else m)


def test_goto_full_needs_the_record_and_is_refused_with_g2_g3_and_the_full_model():
    for kw, field in ((dict(goto_full=True), "goto_full"),
                      (dict(goto_full=True, record_outcomes=True, goto_adapt=True), "goto_full"),
                      (dict(goto_full=True, record_outcomes=True, goto_retry=True), "goto_full"),
                      (dict(record_outcomes=True, transition_model="full"), "record_outcomes")):
        with pytest.raises(ValueError, match=field):
            AgentConfig(**kw)
    with pytest.raises(ValueError, match="recorded"):
        Planner(make_space("5x5")).goto_values(3, full=True)


def test_recorded_outcomes_survive_a_checkpoint_and_a_thesis_brain_converts():
    agent = Agent(AgentConfig(grid="5x5", record_outcomes=True, goto_full=True))
    run(agent, steps=120, goto_at=-1)
    header, arrays = agent.to_state()
    back = Agent.from_state(json.loads(json.dumps(header)), arrays)
    for k in ("fo_edge", "fo_dst", "fo_cnt"):
        assert np.array_equal(getattr(back.planner, k), getattr(agent.planner, k)), k
    assert back.planner._fo_index == agent.planner._fo_index
    t = int(np.argmax(agent.som.m))
    assert np.array_equal(back._goto_q_toward(t), agent._goto_q_toward(t))
    # a thesis checkpoint continues recording from now on
    want = AgentConfig(grid="5x5", record_outcomes=True)
    assert reconcile(AgentConfig(grid="5x5"), want).record_outcomes is True


# -- G5: a go-to replays the posture sent that last made its move ----------------------------
def test_recorded_edges_leave_learning_and_go_to_the_thesiss_and_keep_what_was_sent():
    """edge_use "record" with L14: learning and go-to are the thesis's bit for bit (targets,
    goals, rng draws, go-tos included), while the edges keep the last posture sent that made each
    move."""
    thesis = run(Agent(AgentConfig(grid="5x5", chooser="ac")), steps=300, goto_at=200)
    agent = Agent(AgentConfig(grid="5x5", chooser="ac", edge_postures=True, edge_use="record", edge_x="sent"))
    now = run(agent, steps=300, goto_at=200)
    for k in thesis:
        if not k.startswith("edge."):
            assert np.array_equal(now[k], thesis[k]), k
    assert int(np.count_nonzero(agent.edges.m > 0)) > 10 and agent.settles == 0


def _replay_world(replay: bool) -> tuple[Agent, int, np.ndarray]:
    cfg = AgentConfig(dim_x=3, edge_postures=True, edge_use="record", edge_x="sent", goto_replay=replay,
                      goto_widen=True)
    a = agent_at(cfg, 12)
    a.som.x[:], a.som.m[:] = 0.0, 3.0  # GetTarget: radius 0.25 around 0, then 0.5 after a failure
    e = a.space.edge(12, 13)
    a.edges.x[e], a.edges.m[e] = np.array([0.9, -0.7, 0.3]), 0.05  # made 12 -> 13 once, then decayed
    a.rng = _UnitRng()  # type: ignore[assignment]
    a.start_goto(13, max_steps=10)
    a.pending = None
    return a, e, a.edges.x[e].copy()


@pytest.mark.parametrize("replay", [True, False])
def test_goto_replay_sends_the_recorded_posture_until_it_fails_in_this_go_to(replay):
    a, e, recorded = _replay_world(replay)
    first = a.step(np.zeros(3), a.space.g[12])
    assert first.mode == "goto" and first.next_goal == 13
    if replay:
        assert np.array_equal(first.x_target, recorded) and a.pending_kind == "replay"
        from lab.evaluate import trace_row

        row = trace_row(a, first)  # --trace names the move and gives no search radius
        assert row["sent"] == "replay" and row["radius"] is None and row["m_edge"] == pytest.approx(0.05)
    else:
        assert first.x_target == pytest.approx(np.full(3, 0.25)) and a.pending_kind == "node"
    second = a.step(np.zeros(3), a.space.g[12])  # the body stayed in 12: the attempt failed
    assert second.next_goal == 13 and a.pending_kind == "node"
    assert second.x_target == pytest.approx(np.full(3, 0.5))  # G1's doubled radius around x_13
    a.stop_goto()
    a.start_goto(13, max_steps=10)  # a new go-to replays again: its own failures are its own
    a.pending = None
    third = a.step(np.zeros(3), a.space.g[12])
    assert np.array_equal(third.x_target, recorded) == replay
    assert np.array_equal(a.edges.x[e], recorded)  # go-to records nothing


def test_goto_replay_skips_an_edge_that_never_made_its_move_and_learning_never_replays():
    a, e, _ = _replay_world(True)
    a.edges.m[e] = 0.0  # never made it: the node's GetTarget
    assert a.step(np.zeros(3), a.space.g[12]).x_target == pytest.approx(np.full(3, 0.25))
    a.stop_goto()
    a.edges.m[e] = 0.05
    a.pending = None
    res = a.step(np.zeros(3), a.space.g[12])  # learning: the thesis's GetTarget, whatever the record
    assert res.mode == "learn" and a.pending_kind == "node"


def test_goto_replay_needs_sent_edges_and_a_checkpoint_switches_it():
    for kw in ({}, {"edge_postures": True}):
        with pytest.raises(ValueError, match="goto_replay must be False without edge_postures and edge_x 'sent'"):
            AgentConfig(goto_replay=True, **kw)
    with pytest.raises(ValueError, match="edge_use must be one of"):
        AgentConfig(edge_postures=True, edge_use="keep")
    base = AgentConfig(edge_postures=True, edge_use="record", edge_x="sent")
    assert reconcile(base, AgentConfig(edge_postures=True, edge_use="record", edge_x="sent",
                                       goto_replay=True)).goto_replay is True


# -- G6: a go-to over the landings learning recorded ------------------------------------------
def test_recorded_landings_leave_learning_the_thesiss_and_keep_every_move_and_its_posture():
    """record_landings: every state, goal, posture and learned array is the thesis's bit for bit;
    the record holds each pair of different states one learning move joined, how often, and the
    last posture sent that did it; it survives a checkpoint."""
    thesis = run(Agent(AgentConfig(grid="5x5", chooser="ac")), steps=300, goto_at=200)
    agent = Agent(AgentConfig(grid="5x5", chooser="ac", record_landings=True))
    seen: dict[tuple[int, int], tuple[int, np.ndarray]] = {}
    real = agent.step

    def spy(x, g):  # what each learning move sent and where it went
        sent = agent.pending_x if agent.pending is not None and agent.pending[2] == "learn" else None
        start = agent.pending[0] if agent.pending is not None else None
        res = real(x, g)
        if sent is not None and res.state != start:
            n, _ = seen.get((start, res.state), (0, None))
            seen[(start, res.state)] = (n + 1, sent.copy())
        return res

    agent.step = spy  # type: ignore[method-assign]
    now = run(agent, steps=300, goto_at=200)
    for k in thesis:
        assert np.array_equal(now[k], thesis[k]), k
    assert agent.landings.count == {k: n for k, (n, _) in seen.items()} and len(seen) > 10
    assert all(np.array_equal(agent.landings.x[k], x) for k, (_, x) in seen.items())
    assert any(agent.space.edge(a, b) is None for a, b in seen)  # moves beyond r_a are kept too
    header, arrays = agent.to_state()
    back = Agent.from_state(header, arrays)
    assert back.landings.count == agent.landings.count
    assert all(np.array_equal(back.landings.x[k], agent.landings.x[k]) for k in seen)


def _landing_world(on: bool) -> Agent:
    cfg = AgentConfig(dim_x=3, record_landings=True, goto_landings=on)
    a = agent_at(cfg, 0)
    a.som.x[:], a.som.m[:] = 0.0, 3.0
    a.rng = _UnitRng()  # type: ignore[assignment]
    a.landings.record(0, 12, np.array([0.5, 0.5, 0.5]))  # 0 -> 12 and 12 -> 24: two hops, beyond r_a
    a.landings.record(12, 24, np.array([-0.5, 0.2, 0.1]))
    a.landings.record(0, 6, np.array([0.9, 0.9, 0.9]))  # 0 -> 6 -> 12 -> 24 is a hop longer
    a.landings.record(6, 12, np.array([0.9, 0.9, 0.9]))
    a.start_goto(24, max_steps=10)
    a.pending = None
    return a


def test_goto_landings_follows_the_fewest_recorded_hops_and_drops_one_that_fails():
    a = _landing_world(True)
    assert a.goto_info(0)["hops"] == [12, 24]  # what the dashboard shows of the route it will take
    first = a.step(np.zeros(3), a.space.g[0])
    assert (first.next_goal, a.pending_kind) == (12, "landing") and np.allclose(first.x_target, 0.5)
    second = a.step(np.zeros(3), a.space.g[12])  # made it: the next hop
    assert second.next_goal == 24 and np.allclose(second.x_target, [-0.5, 0.2, 0.1])
    third = a.step(np.zeros(3), a.space.g[12])  # 12 -> 24 failed: no other route from 12, so the
    assert a.pending_kind == "node" and a.space.edge(12, third.next_goal) is not None  # P_SA go-to
    assert a.goto_state["_fails"] == {"12>24": 1} and third.goto["hops"] == []
    last = a.step(np.zeros(3), a.space.g[24])
    assert last.goto["reached"] and a.goto_state is None


def test_goto_landings_off_or_without_a_route_is_the_go_to_without_it():
    on, off = _landing_world(True), _landing_world(False)
    on.landings.count.pop((0, 12)), on.landings.x.pop((0, 12))
    on.landings.count.pop((0, 6)), on.landings.x.pop((0, 6))
    on.landings._out = None  # no recorded route from 0 now
    a, b = on.step(np.zeros(3), on.space.g[0]), off.step(np.zeros(3), off.space.g[0])
    assert a.next_goal == b.next_goal and np.array_equal(a.x_target, b.x_target) and on.pending_kind == "node"
    assert "hops" not in off.goto_info(0) and on.goto_info(0)["hops"] == []


def test_goto_landings_needs_the_record_and_a_thesis_checkpoint_converts_to_it():
    with pytest.raises(ValueError, match="goto_landings must be False without record_landings"):
        AgentConfig(goto_landings=True)
    thesis = Agent(AgentConfig(grid="5x5"))
    run(thesis, steps=50, goto_at=-1)
    header, arrays = thesis.to_state()
    conv = Agent.from_state(header, arrays, expect=AgentConfig(grid="5x5", record_landings=True, goto_landings=True))
    assert conv.config.goto_landings and conv.landings.count == {}
    with pytest.raises(ValueError, match="landing record has shapes"):
        Agent(AgentConfig(dim_x=3, record_landings=True)).landings.load_arrays(
            {"land.pairs": np.zeros((2, 2)), "land.count": np.zeros(2), "land.x": np.zeros((2, 4))})


def test_a_checkpoint_converts_to_and_from_the_landing_record_and_the_old_extended_continues():
    """record_landings is read by nothing in learning, so a checkpoint of the extended learner of
    before G6 (G1 + G3 alone) continues as today's with an empty record, and today's continues as
    the thesis's, dropping it; a change of a learning option is still refused."""
    from brain.learner import LearnerMismatchError

    old = Agent(AgentConfig(grid="5x5", goto_widen=True, goto_adapt=True))
    run(old, steps=60, goto_at=-1)
    header, arrays = old.to_state()
    now = Agent.from_state(header, arrays, expect=AgentConfig(grid="5x5", **PRESETS["extended"]))
    assert now.config.learner == "extended" and now.landings is not None and now.landings.count == {}
    assert np.array_equal(now.som.x, old.som.x) and now.iteration == old.iteration
    run(now, steps=40, goto_at=-1)
    h2, a2 = now.to_state()
    assert len(a2["land.pairs"]) > 0
    back = Agent.from_state(h2, a2, expect=AgentConfig(grid="5x5", **PRESETS["thesis"]))
    assert back.config.learner == "thesis" and back.landings is None
    with pytest.raises(LearnerMismatchError, match="records alone"):
        Agent.from_state(h2, a2, expect=AgentConfig(grid="5x5", **{**PRESETS["extended"], "sa_mass": True}))


# -- G7: a go-to settles on the target's node posture -----------------------------------------
def _settle_world(max_steps: int = 10) -> Agent:
    a = _landing_world(True)
    a.config = AgentConfig(dim_x=3, record_landings=True, goto_landings=True, goto_settle=True)
    a.som.x[24] = [0.3, -0.4, 0.7]  # the target's own posture, unlike every hop's
    a.goto_state["max_steps"] = max_steps
    return a


def test_goto_settle_sends_the_targets_posture_on_arrival_and_ends_once_it_holds():
    a = _settle_world()
    a.step(np.zeros(3), a.space.g[0])
    a.step(np.zeros(3), a.space.g[12])
    arrived = a.step(np.zeros(3), a.space.g[24])  # the hop 12 -> 24 made it: not done yet
    assert not arrived.goto["done"] and a.goto_state is not None
    assert (arrived.next_goal, a.pending_kind) == (24, "settle") and np.allclose(arrived.x_target, [0.3, -0.4, 0.7])
    held = a.step(np.zeros(3), a.space.g[24])
    assert held.goto["reached"] and held.goto["steps"] == 3 and a.goto_state is None


def test_goto_settle_that_leaves_the_target_goes_on_and_fails_no_attempt():
    a = _settle_world()
    for s in (0, 12, 24):
        a.step(np.zeros(3), a.space.g[s])
    left = a.step(np.zeros(3), a.space.g[12])  # the settle knocked the body back into 12
    assert not left.goto["done"] and left.goto["steps"] == 3
    assert (left.next_goal, a.pending_kind) == (24, "landing")  # the hop again, from 12
    assert a.goto_state["_fails"] == {}  # a settle is no attempt: nothing failed
    again = a.step(np.zeros(3), a.space.g[24])
    assert a.pending_kind == "settle" and not again.goto["done"]


def test_goto_settle_needs_a_step_left_and_off_ends_on_arrival():
    a = _settle_world(max_steps=2)
    a.step(np.zeros(3), a.space.g[0])
    a.step(np.zeros(3), a.space.g[12])
    last = a.step(np.zeros(3), a.space.g[24])  # arrived with the last step: reached, no settle
    assert last.goto["reached"] and a.goto_state is None
    b = _landing_world(True)
    for s in (0, 12):
        b.step(np.zeros(3), b.space.g[s])
    assert b.step(np.zeros(3), b.space.g[24]).goto["reached"] and b.goto_state is None


def test_goto_settle_once_stops_settling_after_a_settle_that_left():
    a = _settle_world()
    a.config = AgentConfig(dim_x=3, record_landings=True, goto_landings=True, goto_settle=True, goto_settle_once=True)
    for s in (0, 12, 24):
        a.step(np.zeros(3), a.space.g[s])
    a.step(np.zeros(3), a.space.g[12])  # the settle left the target
    again = a.step(np.zeros(3), a.space.g[24])  # the next arrival ends the go-to
    assert again.goto["reached"] and a.goto_state is None
    with pytest.raises(ValueError, match="goto_settle_once must be False without goto_settle"):
        AgentConfig(goto_settle_once=True)


# -- G8: the likeliest recorded route --------------------------------------------------------
def test_likely_route_prefers_often_recorded_hops_to_a_rare_shortcut_and_drops_blocked_ones():
    from brain.agent import Landings

    land = Landings(dim_x=2)
    land.record(0, 24, np.zeros(2))  # once: 1/3 by c / (c + 2)
    for _ in range(10):  # ten times each: (10/12)^2 = 0.69
        land.record(0, 12, np.ones(2))
        land.record(12, 24, np.ones(2))
    assert land.route(0, 24, set()) == [24]  # G6: the fewest hops
    assert land.likely_route(0, 24, set()) == [12, 24]  # G8: the likeliest
    assert land.likely_route(0, 24, {(12, 24)}) == [24]
    assert land.likely_route(0, 24, {(12, 24), (0, 24)}) is None and land.likely_route(24, 0, set()) is None
    for _ in range(10):  # as likely as through 12: the lower state first
        land.record(0, 6, np.zeros(2))
        land.record(6, 24, np.zeros(2))
    assert land.likely_route(0, 24, set()) == [6, 24]
    land.record(12, 24, np.ones(2))  # now through 12 is likelier
    assert land.likely_route(0, 24, set()) == [12, 24]


def test_goto_landings_route_likely_steers_the_go_to_and_is_checked():
    a = _landing_world(True)
    a.config = AgentConfig(dim_x=3, record_landings=True, goto_landings=True, goto_landings_route="likely")
    for _ in range(5):  # 0 -> 6 -> 12 -> 24 now recorded often; 0 -> 12 once
        a.landings.record(0, 6, np.full(3, 0.9))
        a.landings.record(6, 12, np.full(3, 0.9))
        a.landings.record(12, 24, np.array([-0.5, 0.2, 0.1]))
    assert a.goto_info(0)["hops"] == [6, 12, 24]
    first = a.step(np.zeros(3), a.space.g[0])
    assert (first.next_goal, a.pending_kind) == (6, "landing") and np.allclose(first.x_target, 0.9)
    with pytest.raises(ValueError, match="goto_landings_route must be 'hops', 'likely' or 'stable'"):
        AgentConfig(record_landings=True, goto_landings=True, goto_landings_route="short")
    with pytest.raises(ValueError, match="goto_landings_route must be 'hops' without goto_landings"):
        AgentConfig(goto_landings_route="likely")


# -- G10: the recorded route through states the hyperSOM knows -------------------------------------
def test_stable_route_goes_round_a_barely_known_state_and_not_round_the_target():
    from brain.agent import Landings

    land = Landings(dim_x=2)
    for a, b in ((0, 12), (12, 24), (0, 5), (5, 10), (10, 24)):
        land.record(a, b, np.zeros(2))
    mass = np.full(25, 9.0)  # every state known: a hop costs 1 + 1 / (1 + 9) = 1.1
    assert land.stable_route(0, 24, set(), mass, 10.0) == [12, 24]  # the fewer hops, as G6
    mass[12] = 0.0  # 12 barely known: through it 1 + 10 + 1 = 12, round it 1.1 + 1.1 + 1 = 3.2
    assert land.route(0, 24, set()) == [12, 24]  # G6 does not look at mass
    assert land.stable_route(0, 24, set(), mass, 10.0) == [5, 10, 24]
    assert land.stable_route(0, 24, set(), mass, 0.0) == [12, 24]  # weight 0: the fewest hops
    assert land.stable_route(0, 24, {(5, 10)}, mass, 10.0) == [12, 24]  # the only route left
    mass[24] = 0.0  # the target's own mass costs nothing: every route ends there
    assert land.stable_route(0, 24, set(), mass, 10.0) == [5, 10, 24]
    assert land.stable_route(0, 24, {(5, 10), (12, 24)}, mass, 10.0) is None
    assert land.stable_route(24, 0, set(), mass, 10.0) is None
    mass[12] = 9.0  # equally costly through 12 or 6: fewer hops, then the lower state
    land.record(0, 6, np.zeros(2))
    land.record(6, 24, np.zeros(2))
    assert land.stable_route(0, 24, set(), mass, 10.0) == [6, 24]


def test_goto_landings_route_stable_steers_the_go_to_by_the_brains_mass():
    a = _landing_world(True)  # 0 -> 12 -> 24 (two hops) and 0 -> 6 -> 12 -> 24; every mass 3
    a.landings.record(0, 18, np.full(3, -0.3))  # a third route, 0 -> 18 -> 24, as short as 12's
    a.landings.record(18, 24, np.full(3, -0.3))
    a.config = AgentConfig(dim_x=3, record_landings=True, goto_landings=True, goto_landings_route="stable")
    assert a.goto_info(0)["hops"] == [12, 24]  # equal cost: the lower state
    a.som.m[12] = 0.0  # 12 now barely known
    assert a.goto_info(0)["hops"] == [18, 24]
    first = a.step(np.zeros(3), a.space.g[0])
    assert (first.next_goal, a.pending_kind) == (18, "landing") and np.allclose(first.x_target, -0.3)
    with pytest.raises(ValueError, match="goto_landings_route must be 'hops' without goto_landings"):
        AgentConfig(goto_landings_route="stable")


# -- G9: several kept postures per recorded pair, picked by where the body is ---------------------
def test_kept_landings_hold_the_last_k_with_their_starts_and_pick_the_nearest_start():
    from brain.agent import Landings

    land = Landings(dim_x=2, keep=2)
    for i in range(3):  # the first falls out: keep 2
        land.record(0, 5, np.full(2, 0.1 * (i + 1)), start=np.full(2, float(i)))
    assert land.count[(0, 5)] == 3 and np.allclose(land.x[(0, 5)], 0.3)
    assert [(st[0], se[0]) for st, se in land.kept[(0, 5)]] == [pytest.approx((1.0, 0.2)), pytest.approx((2.0, 0.3))]
    i, x = land.pick((0, 5), np.array([1.1, 0.9]), set())
    assert i == 0 and np.allclose(x, 0.2)  # sent from (1, 1), the start nearest (1.1, 0.9)
    assert land.pick((0, 5), np.array([1.1, 0.9]), {0})[0] == 1 and land.pick((0, 5), np.zeros(2), {0, 1}) is None
    assert not land.spent((0, 5), {1}) and land.spent((0, 5), {0, 1})
    land.record(3, 4, np.ones(2))  # recorded with no start (before G9, or a checkpoint's first move)
    assert land.pick((3, 4), np.zeros(2), set())[0] == -1 and land.spent((3, 4), {-1})
    back = Landings(dim_x=2, keep=2)
    back.load_arrays(land.arrays())
    assert back.count == land.count and len(back.kept[(0, 5)]) == 2 and (3, 4) not in back.kept
    assert all(np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
               for a, b in zip(back.kept[(0, 5)], land.kept[(0, 5)]))
    bad = dict(land.arrays(), **{"land.kept_pair": np.array([0, 9])})
    with pytest.raises(ValueError, match="kept landings have shapes"):
        Landings(dim_x=2, keep=2).load_arrays(bad)


def test_kept_landings_leave_learning_the_thesiss_and_continue_bit_identically():
    """landing_keep: learning is the thesis's bit for bit and the record's counts and last postures
    are G6's; a checkpoint between any two steps continues as if never stopped."""
    g6 = Agent(AgentConfig(grid="5x5", chooser="ac", record_landings=True))
    ref = run(g6, steps=300, goto_at=-1)
    agent = Agent(AgentConfig(grid="5x5", chooser="ac", record_landings=True, landing_keep=3))
    now = run(agent, steps=300, goto_at=-1)
    for k in ref:
        assert np.array_equal(now[k], ref[k]), k
    assert agent.landings.count == g6.landings.count
    assert all(np.array_equal(agent.landings.x[k], g6.landings.x[k]) for k in g6.landings.count)
    assert all(1 <= len(v) <= min(3, agent.landings.count[k]) for k, v in agent.landings.kept.items())
    assert any(len(v) == 3 for v in agent.landings.kept.values())
    a = Agent(AgentConfig(grid="5x5", chooser="ac", record_landings=True, landing_keep=3))
    run(a, steps=150, goto_at=-1)
    header, arrays = a.to_state()
    assert "pending_start" in arrays
    b = Agent.from_state(header, arrays)
    for ag in (a, b):
        run(ag, steps=100, goto_at=-1)
    ha, aa = a.to_state()
    hb, ab = b.to_state()
    assert set(aa) == set(ab) and all(np.array_equal(aa[k], ab[k]) for k in aa)


def test_goto_hop_sends_the_kept_posture_from_the_nearest_start_then_the_next_then_drops_the_pair():
    cfg = AgentConfig(dim_x=3, record_landings=True, goto_landings=True, landing_keep=3)
    a = agent_at(cfg, 0)
    a.landings.record(0, 24, np.full(3, 0.1), start=np.full(3, -0.5))
    a.landings.record(0, 24, np.full(3, 0.2), start=np.full(3, 0.5))
    a.start_goto(24, max_steps=10)
    a.pending = None
    first = a.step(np.full(3, 0.4), a.space.g[0])  # the body holds (0.4, ...): nearest start 0.5
    assert (first.next_goal, a.pending_kind) == (24, "landing") and np.allclose(first.x_target, 0.2)
    second = a.step(np.full(3, 0.4), a.space.g[0])  # it failed: the other kept posture, same hop
    assert (second.next_goal, a.pending_kind) == (24, "landing") and np.allclose(second.x_target, 0.1)
    assert a.goto_state["_kept_fails"] == {"0>24": [1]}
    third = a.step(np.full(3, 0.4), a.space.g[0])  # both failed: the hop is dropped
    assert a.pending_kind != "landing" and a.goto_state["_kept_fails"] == {"0>24": [1, 0]}
    assert third.goto["hops"] == []


def test_a_g6_checkpoint_converts_to_kept_landings_and_bad_keeps_are_refused():
    g6 = Agent(AgentConfig(grid="5x5", record_landings=True, goto_landings=True))
    run(g6, steps=80, goto_at=-1)
    header, arrays = g6.to_state()
    conv = Agent.from_state(header, arrays, expect=AgentConfig(grid="5x5", record_landings=True, goto_landings=True,
                                                               landing_keep=4))
    assert conv.config.landing_keep == 4 and conv.landings.kept == {} and conv.landings.count == g6.landings.count
    with pytest.raises(ValueError, match="landing_keep must be an integer >= 1"):
        AgentConfig(record_landings=True, landing_keep=0)
    with pytest.raises(ValueError, match="landing_keep must be 1 without record_landings"):
        AgentConfig(landing_keep=2)


def test_recorded_route_prefers_the_hop_recorded_most_often_now_not_when_the_pair_was_new():
    """Of equally short routes G6 takes the one whose hops were recorded most often: counts that
    grow after a route was asked for still count (the successor order is not left stale)."""
    from brain.agent import Landings

    land = Landings(dim_x=2)
    for a, b in ((0, 5), (0, 6), (5, 9), (6, 9)):
        land.record(a, b, np.zeros(2))
    assert land.route(0, 9, set()) == [5, 9]  # a tie: the lower state
    land.record(0, 6, np.zeros(2))  # no new pair, but 0 -> 6 is now the more often recorded
    assert land.route(0, 9, set()) == [6, 9]
