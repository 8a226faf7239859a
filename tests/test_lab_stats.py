"""lab.stats: the small-sample statistics of the experiment reports, against brute force."""
from __future__ import annotations

import itertools

import numpy as np
import pytest

from lab.stats import bootstrap_ci, cliffs_delta, fisher_exact, mann_whitney, rankdata, wilcoxon, wilson


def brute_force_p(x: list[float], y: list[float]) -> float:
    """Two-sided p of the rank sum over every split of the pooled values (the definition)."""
    pooled = np.array(x + y, dtype=float)
    ranks = rankdata(pooled)
    n1 = len(x)
    mean_w = n1 * (len(pooled) + 1) / 2
    obs = abs(ranks[:n1].sum() - mean_w)
    sums = [abs(ranks[list(c)].sum() - mean_w) for c in itertools.combinations(range(len(pooled)), n1)]
    return sum(s >= obs - 1e-9 for s in sums) / len(sums)


def test_separated_samples_give_the_textbook_exact_p():
    r = mann_whitney([1, 2, 3], [4, 5, 6])
    assert r["u"] == 0 and r["method"] == "exact"
    assert r["p"] == pytest.approx(0.1)  # 2 of the C(6,3) = 20 splits are as extreme
    assert cliffs_delta([1, 2, 3], [4, 5, 6]) == -1.0


@pytest.mark.parametrize("x,y", [
    ([3, 3, 5, 7, 7, 7], [1, 3, 3, 4, 7]),          # ties across the samples
    ([0.2, 0.4, 0.4, 0.6], [0.1, 0.4, 0.9, 0.95, 0.3]),
    ([18, 19, 19, 21, 22, 20, 17], [19, 21, 23, 23, 24, 22]),
])
def test_exact_p_matches_enumeration_with_ties(x, y):
    assert mann_whitney(x, y)["p"] == pytest.approx(brute_force_p(x, y), abs=1e-12)


def test_identical_samples_are_not_separated_and_none_is_dropped():
    assert mann_whitney([4, 4, 4], [4, 4])["p"] == 1.0
    r = mann_whitney([1, None, 2], [3, 4])
    assert r["n1"] == 2 and r["n2"] == 2
    assert mann_whitney([], [1])["p"] is None


def test_large_samples_use_the_normal_approximation_close_to_exact():
    rng = np.random.default_rng(1)
    x, y = list(rng.normal(0, 1, 30)), list(rng.normal(0.8, 1, 30))
    r = mann_whitney(x, y)
    assert r["method"] == "normal"
    assert 0 < r["p"] < 0.05


def test_cliffs_delta_counts_pairs():
    # pairs (a, b): 2>1, 2=2, 2<3, 5>1, 5>2, 5>3 -> (4 - 1) / 6
    assert cliffs_delta([2, 5], [1, 2, 3]) == pytest.approx(3 / 6)


def test_bootstrap_interval_is_reproducible_and_covers_the_mean():
    v = [0.1, 0.5, 0.4, 0.9, 0.3, 0.6]
    lo, hi = bootstrap_ci(v)
    assert (lo, hi) == bootstrap_ci(v)
    assert lo < np.mean(v) < hi
    assert bootstrap_ci([0.5]) == (0.5, 0.5)


def test_wilson_interval():
    lo, hi = wilson(5, 10)
    assert lo == pytest.approx(0.2366, abs=1e-3) and hi == pytest.approx(0.7634, abs=1e-3)
    assert wilson(0, 0) == (0.0, 1.0)


def brute_force_signed_rank_p(d: list[float]) -> float:
    """Two-sided p of the positive rank sum over every sign pattern of |d| (the definition)."""
    nz = [v for v in d if v != 0]
    ranks = rankdata(np.abs(nz))
    mean_w = ranks.sum() / 2
    obs = abs(ranks[np.asarray(nz) > 0].sum() - mean_w)
    sums = [abs(sum(r for r, s in zip(ranks, signs) if s) - mean_w)
            for signs in itertools.product([0, 1], repeat=len(nz))]
    return sum(s >= obs - 1e-9 for s in sums) / len(sums)


def test_signed_rank_all_up_gives_the_textbook_exact_p():
    r = wilcoxon([0.5 + i for i in range(10)], [0.0] * 10)
    assert r["p"] == pytest.approx(2 / 1024) and r["up"] == 10 and r["down"] == 0 and r["r"] == 1.0


@pytest.mark.parametrize("d", [
    [0.1, -0.2, 0.3, 0.3, -0.1, 0.4, 0.0, 0.2],      # ties in |d| and a zero
    [0.0333, 0.0444, -0.0111, 0.0778, 0.0667, 0.0111, 0.0333, 0.1556, 0.0222, 0.0667],
    [-1, -2, -3, 4, -5, -6],
])
def test_signed_rank_exact_p_matches_enumeration_with_ties_and_zeros(d):
    r = wilcoxon(d, [0.0] * len(d))
    assert r["p"] == pytest.approx(brute_force_signed_rank_p(d), abs=1e-12)
    assert r["zeros"] == sum(v == 0 for v in d) and r["n"] + r["zeros"] == len(d)


def test_signed_rank_ties_differences_that_differ_only_by_float_noise():
    # |0.3 - 0.2| and |0.3 - 0.4| differ in floating point, and 0.1 + 0.2 - 0.3 is not 0; as
    # rates they are a tie and no change
    r = wilcoxon([0.3, 0.3, 0.7, 0.1 + 0.2], [0.2, 0.4, 0.5, 0.3])
    assert r["zeros"] == 1 and r["n"] == 3
    assert r["w"] == 1.5 + 3  # the tied pair shares ranks 1 and 2
    assert r["p"] == pytest.approx(brute_force_signed_rank_p([0.1, -0.1, 0.2]), abs=1e-12)


def test_signed_rank_drops_incomplete_pairs_and_refuses_unequal_lengths():
    r = wilcoxon([1.0, None, 3.0, 2.0], [0.0, 1.0, None, 2.5])
    assert r["pairs"] == 2 and r["up"] == 1 and r["down"] == 1
    assert wilcoxon([1.0, 1.0], [1.0, 1.0])["p"] == 1.0
    assert wilcoxon([None], [1.0])["p"] is None
    with pytest.raises(ValueError, match="differ in length"):
        wilcoxon([1.0], [1.0, 2.0])


def test_signed_rank_large_samples_use_the_normal_approximation():
    rng = np.random.default_rng(2)
    x = list(rng.normal(0.3, 1, 80))
    r = wilcoxon(x, [0.0] * 80)
    assert r["method"] == "normal" and 0 < r["p"] < 0.05


def test_detectable_difference_follows_the_textbook_formula():
    from lab.stats import detectable

    a, b = [0.1, 0.3, 0.5, 0.7], [0.2, 0.4, 0.4, 0.6, 0.9]
    pooled = (3 * np.var(a, ddof=1) + 4 * np.var(b, ddof=1)) / 7
    want = (1.959964 + 0.841621) * np.sqrt(pooled * (1 / 4 + 1 / 5)) / np.sqrt(3 / np.pi)
    assert detectable(a, b) == pytest.approx(want, rel=1e-6)
    d = [0.05, -0.02, 0.08, 0.01]
    want = (1.959964 + 0.841621) * np.std(d, ddof=1) / 2 / np.sqrt(3 / np.pi)
    assert detectable([v + 1 for v in d], [1.0] * 4, paired=True) == pytest.approx(want, rel=1e-6)
    # more seeds: a smaller difference is detectable (by sqrt(n), with the same spread)
    assert detectable(a * 4, b * 4) < detectable(a, b)
    assert detectable([0.5], [0.1, 0.2]) is None and detectable([1, 1], [1, 1]) is None


def test_fisher_exact_gives_the_textbook_values():
    # Fisher's tea-tasting table, and Agresti's 2 x 2 example ([[1, 9], [11, 3]], two-sided 0.002759)
    assert fisher_exact(3, 1, 1, 3) == pytest.approx(34 / 70)
    assert fisher_exact(1, 9, 11, 3) == pytest.approx(0.0027594562, rel=1e-8)
    assert fisher_exact(0, 0, 0, 5) == 1.0 and fisher_exact(0, 0, 0, 0) == 1.0


@pytest.mark.parametrize("t", [(0, 7, 19, 0), (2, 3, 4, 5), (5, 0, 0, 5), (1, 4, 6, 2)])
def test_fisher_exact_matches_enumeration_and_is_symmetric(t):
    a, b, c, d = t
    row, n = a + b, a + b + c + d
    # every table with these margins, by brute force: each choice of which `row` of the n items form row 1
    items = [(1, 1)] * a + [(1, 0)] * b + [(0, 1)] * c + [(0, 0)] * d
    cols = [x[1] for x in items]
    counts: dict[int, int] = {}
    for rows in itertools.combinations(range(n), row):
        k = sum(cols[i] for i in rows)
        counts[k] = counts.get(k, 0) + 1
    total = sum(counts.values())
    seen = counts[a]
    want = sum(v for v in counts.values() if v <= seen) / total
    assert fisher_exact(a, b, c, d) == pytest.approx(want)
    assert fisher_exact(c, d, a, b) == pytest.approx(want) and fisher_exact(a, c, b, d) == pytest.approx(want)


def test_fisher_exact_refuses_negative_counts():
    with pytest.raises(ValueError, match="counts"):
        fisher_exact(-1, 2, 3, 4)


def test_seeds_needed_is_where_the_seen_difference_becomes_detectable():
    from lab.stats import detectable, seeds_needed

    d = [0.05, -0.02, 0.08, 0.01, 0.04, 0.00]
    x, y = [0.5 + v for v in d], [0.5] * len(d)
    n = seeds_needed(x, y, paired=True)
    want = (1.959964 + 0.841621) ** 2 * np.var(d, ddof=1) / np.mean(d) ** 2 / (3 / np.pi)
    assert n == int(np.ceil(want))
    # with n pairs of the same spread, the detectable difference has come down to the one seen
    # (it is still above it with one pair fewer)
    sd = np.std(d, ddof=1)
    at = lambda k: (1.959964 + 0.841621) * sd / np.sqrt(k) / np.sqrt(3 / np.pi)  # noqa: E731
    assert at(n) <= np.mean(d) < at(n - 1)
    assert detectable(x, y, paired=True) == pytest.approx(at(len(d)), rel=1e-6)
    # unpaired: seeds per setting, twice the paired figure for the same sd and difference
    a, b = [0.1, 0.3, 0.5, 0.7], [0.3, 0.5, 0.5, 0.7, 1.0]
    pooled = (3 * np.var(a, ddof=1) + 4 * np.var(b, ddof=1)) / 7
    want = 2 * (1.959964 + 0.841621) ** 2 * pooled / (np.mean(b) - np.mean(a)) ** 2 / (3 / np.pi)
    assert seeds_needed(a, b) == int(np.ceil(want)) == seeds_needed(b, a)
    # a bigger difference with the same spread needs fewer seeds
    assert seeds_needed([v + 0.2 for v in a], [v + 0.2 for v in b]) == seeds_needed(a, b)
    assert seeds_needed(a, [v + 0.5 for v in b]) < seeds_needed(a, b)
    # nothing to plan for: no difference, no spread, too few values
    assert seeds_needed([0.5, 0.6], [0.5, 0.6], paired=True) is None
    assert seeds_needed([0.6, 0.7], [0.5, 0.6], paired=True) is None  # same difference twice: no spread
    assert seeds_needed([0.5], [0.1, 0.2]) is None and seeds_needed([1, 1], [1, 1]) is None
