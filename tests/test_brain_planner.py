import math

import numpy as np
import pytest

from brain.planner import Planner, kl, kl_of_update
from brain.states import GraphSpace, make_space


def test_kl_is_eq_2_4():
    assert kl(0.5, 2 / 3) == pytest.approx(2 / 3 * math.log(4 / 3) + 1 / 3 * math.log(2 / 3))
    assert kl(0.3, 0.3) == 0.0


def test_initiation_one_success_one_failure_to_self_and_neighbours():
    p = Planner(make_space("5x5"))
    assert np.all(p.succ == 1) and np.all(p.fail == 1) and p.init.all()
    p7 = Planner(make_space("7x7", 2))
    assert p7.init.sum() == 333 and (~p7.init).sum() == 773 - 333


def test_accidental_discovery_within_ra_is_initiated_then_recorded():
    s = make_space("7x7", 2)
    p = Planner(s)
    a, b, far = s.index_of_k((4, 4)), s.index_of_k((5, 4)), s.index_of_k((6, 4))
    e_far = s.edge(a, far)
    assert not p.init[e_far]
    p.observe(a, b, far)  # aimed next door, landed two cells away
    assert p.init[e_far] and (p.succ[e_far], p.fail[e_far]) == (2.0, 1.0)
    e = s.edge(a, b)
    assert (p.succ[e], p.fail[e]) == (1.0, 2.0)


def test_caps_renormalise_and_keep_probabilities_eq_2_9():
    s, f, _ = kl_of_update(15.0, 5.0, True, cap=20)
    assert s + f == pytest.approx(20) and s / (s + f) == pytest.approx(16 / 21)
    p = Planner(make_space("5x5"), max_tsa=20, max_ts=200)
    for _ in range(100):
        p.observe(12, 13, 13)
    e = p.space.edge(12, 13)
    assert p.succ[e] + p.fail[e] == pytest.approx(20)
    assert p.ts_succ[13] + p.ts_fail[13] == pytest.approx(102)


def test_values_solve_eq_2_2_and_2_3():
    p = Planner(make_space("5x5"), vi_tol=1e-12, vi_max_sweeps=2000)
    rng = np.random.default_rng(1)
    for _ in range(300):
        i = int(rng.integers(25))
        acts = p.space.actions(i)
        g = int(p.dst[rng.choice(acts)])
        p.observe(i, g, g if rng.random() < 0.6 else i)
    r = p.edge_rewards()
    q = p.p_success() * (r + p.gamma * p.v[p.dst])
    assert np.allclose(q, p.q, atol=1e-9)
    for s in range(25):
        assert p.v[s] == pytest.approx(p.q[p.space.actions(s)].max())


def test_ac_multiplies_state_and_state_action_gains_eq_2_7():
    for chooser in ("ac", "acw0"):
        p = Planner(make_space("5x5"), chooser=chooser)
        out = p.observe(12, 13, 12)
        expect = out["reward_s"] * out["reward_sa"] if chooser == "ac" else out["reward_sa"]
        assert out["reward"] == pytest.approx(expect) and out["reward_s"] > 0 and out["reward_sa"] > 0


def test_greedy_choice_and_random_actions():
    p = Planner(make_space("5x5"))
    rng = np.random.default_rng(0)
    acts = p.space.actions(12)
    p.q[acts] = 0.0
    p.q[acts[3]] = 1.0
    assert p.choose(12, rng) == int(p.dst[acts[3]])
    ra = Planner(make_space("5x5"), chooser="ra")
    picks = {ra.choose(12, rng) for _ in range(300)}
    assert picks == set(p.dst[acts].tolist())


def test_full_model_values_where_failures_lead():
    # 0 -> 1 fails often but then lands in 2, which is rewarding; only the full model sees it.
    space = GraphSpace(3, [(0, 0), (0, 1), (1, 1), (1, 2), (2, 2), (2, 1), (1, 0)])
    for model in ("success", "full"):
        p = Planner(space, transition_model=model)
        for _ in range(10):
            p.observe(0, 1, 2)
        p.r_sa[:] = 0.01
        p.r_s[:] = 1.0
        p.r_sa[space.edge(2, 2)] = 1.0
        p.update_values()
        q01 = p.q[space.edge(0, 1)]
        if model == "success":
            q_success = q01
        else:
            assert q01 > q_success + 0.1


def test_bad_parameters():
    s = make_space("5x5")
    for kw, name in (({"gamma": 1.0}, "gamma"), ({"chooser": "greedy"}, "chooser"),
                     ({"max_tsa": 1}, "max_tsa"), ({"transition_model": "x"}, "transition_model")):
        with pytest.raises(ValueError, match=name):
            Planner(s, **kw)
    with pytest.raises(ValueError, match="not an allowed action"):
        Planner(s).observe(0, 24, 24)


def _successes(n: int, cap: float = 20.0) -> tuple[float, float]:
    s, f = 1.0, 1.0
    for _ in range(n):
        s, f, _ = kl_of_update(s, f, True, cap)
    return s, f


def test_a_surprise_after_a_long_streak_is_a_finite_reward():
    # Eq 2.9 shrinks the failure count with every success: after 715 in a row it is below 1e-15
    # of the success count, so p_old = succ / total is 1.0 in floating point. The next failure's
    # gain is eq 2.4 with the exact complement fail / total, not a division by zero.
    s, f = _successes(715)
    assert s / (s + f) == 1.0 and f > 0.0
    s2, f2, gain = kl_of_update(s, f, False, 20.0)
    p_new, q_old = s2 / (s2 + f2), f / (s + f)
    expected = p_new * math.log(p_new / 1.0) + (1.0 - p_new) * math.log((1.0 - p_new) / q_old)
    assert math.isfinite(gain) and gain == pytest.approx(expected, rel=1e-12)
    assert gain > kl_of_update(10.0, 10.0, False, 20.0)[2] * 10  # a large surprise, as it should be
    # After 20,000 the failure count is a denormal: b / q_old would overflow, the logs do not.
    s, f = _successes(20_000)
    assert 0.0 < f < 1e-300
    for gain in (kl_of_update(s, f, False, 20.0)[2], kl_of_update(f, s, True, 20.0)[2],
                 kl_of_update(0.0, 20.0, True, 20.0)[2]):
        assert math.isfinite(gain) and gain > 30.0


def test_the_planner_survives_a_long_streak_then_a_failure():
    # Seen in a 20,000-iteration run: one state-action succeeding for hundreds of attempts, then
    # failing, gave an infinite reward, NaN values and "high <= 0" in choose.
    sp = make_space("5x5")
    p = Planner(sp)
    for _ in range(800):
        p.observe(12, 12, 12)  # staying put, every time
    out = p.observe(12, 12, 13)
    assert all(math.isfinite(v) for v in out.values())
    allowed = p.init
    assert np.isfinite(p.v).all() and np.isfinite(p.q[allowed]).all()
    rng = np.random.default_rng(0)
    assert p.choose(12, rng) in set(int(d) for d in sp.dst[sp.actions(12)])


def _plain_solve(pl: Planner, reward, v0, stay: bool, full: bool, p=None):
    """Value iteration as the plain expressions of eqs 2.2 and 2.3 (with L6b's retry form and the
    full model's failure term), checked for convergence with max |V| every sweep."""
    p = pl.p_success() if p is None else p
    den = 1.0 - (1.0 - p) * pl.gamma
    v = v0.copy()
    for sweeps in range(1, pl.vi_max_sweeps + 1):
        q = v[pl.dst] * pl.gamma + reward
        q = q * p
        if full:
            q = q + pl.gamma * pl._fail_term(v)
        elif stay:
            q = q / den
        q[~pl.init] = -np.inf
        v_new = np.maximum.reduceat(q, pl.starts)
        delta = float(np.abs(v_new - v).max())
        v = v_new
        if delta <= pl.vi_tol * max(float(np.abs(v).max()), 1e-12):
            break
    if stay:
        q = p * (reward + pl.gamma * v[pl.dst]) + (1.0 - p) * pl.gamma * v[pl.src]
        q[~pl.init] = -np.inf
    return v, q, sweeps


@pytest.mark.parametrize("kind", ["none", "stay", "full", "p"])
def test_in_place_value_iteration_is_the_plain_one_bit_for_bit(kind):
    """solve() writes its sweeps in place and skips the max |V| reduction while a bound on it
    shows the test cannot pass (bench brain); every value and the sweep count must stay those of
    the plain expressions, also with blocked actions (7x7, r_a = 2) and a V of -inf."""
    space = make_space("7x7", 2)
    pl = Planner(space, transition_model="full" if kind == "full" else "success",
                 fail_value="stay" if kind == "stay" else "none")
    rng = np.random.default_rng(4)
    for _ in range(400):
        i = int(rng.integers(space.n))
        acts = space.actions(i)
        acts = acts[pl.init[acts]]
        g = int(pl.dst[rng.choice(acts)])
        far = space.actions(i)
        f = g if rng.random() < 0.5 else int(pl.dst[rng.choice(far)])
        pl.observe(i, g, f)
        if _ % 50 == 0:
            p = rng.random(space.m) if kind == "p" else None
            reward = pl.edge_rewards() if _ % 100 else (pl.dst == i).astype(float)
            for v0 in (pl.v, np.zeros(space.n), rng.random(space.n) * 3.0):
                got = pl.solve(reward, v0, p=p)
                want = _plain_solve(pl, reward, v0, kind == "stay", kind == "full", p)
                assert got[2] == want[2]
                assert np.array_equal(got[0], want[0]) and np.array_equal(got[1], want[1])
    assert (~pl.init).any()  # blocked actions were in the sweeps
    # A state with no allowed action has V = -inf. From V = 0 the first sweep's change is inf,
    # as is max |V|, so it stops there; warm-started from that V, inf - inf is NaN and the
    # sweeps run out. Both must do as the plain sweeps do.
    blocked = Planner(make_space("5x5"))
    blocked.init[blocked.space.actions(3)] = False
    v0 = np.zeros(25)
    for expect in (1, blocked.vi_max_sweeps):
        with np.errstate(invalid="ignore"):  # inf - inf
            got = blocked.solve(blocked.edge_rewards(), v0)
            want = _plain_solve(blocked, blocked.edge_rewards(), v0, False, False)
        assert got[2] == want[2] == expect and got[0][3] == -np.inf
        assert np.array_equal(got[0], want[0]) and np.array_equal(got[1], want[1])
        v0 = got[0]
