"""Small-sample statistics for experiment reports, in numpy only.

- ``bootstrap_ci``: percentile bootstrap interval of the mean over seeds (fixed generator, so a
  report rebuilt from the same cells prints the same numbers).
- ``mann_whitney``: two-sided Mann-Whitney U test. Exact for small samples: the null
  distribution of the rank sum is counted over every way of splitting the pooled mid-ranks,
  so ties are handled exactly (a conditional permutation test on ranks). Larger samples use the
  normal approximation with the tie correction.
- ``cliffs_delta``: the effect size P(x > y) - P(x < y), in [-1, 1] (it equals the rank-biserial
  correlation of U).
- ``wilcoxon``: two-sided Wilcoxon signed-rank test of paired values (the same seed's brain
  evaluated two ways). Zero differences are dropped (Wilcoxon's own rule); the null
  distribution of the positive rank sum is counted over every sign assignment of the mid-ranks
  of |d|, so ties are exact. Its effect size is the matched-pairs rank-biserial correlation.
- ``wilson``: the 95 % Wilson score interval of k successes in n trials.
- ``detectable``: the smallest difference of means a two-sided test at 5 % finds with 80 %
  power, given the spread seen: the normal approximation, divided by the rank tests' asymptotic
  efficiency against the t-test under normality (3/pi). A planning figure, not a test.
- ``seeds_needed``: the other way round: how many seeds (pairs, or seeds per setting) the same
  formula needs to find the difference of means seen here, with the spread seen here.
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np

Z95 = 1.959963984540054
EXACT_MAX = 400  # n1 * n2 up to this: exact distribution (a count table of n1 x rank-sum entries)


def bootstrap_ci(values: Any, level: float = 0.95, n_boot: int = 4000, seed: int = 0) -> tuple[float, float]:
    """Percentile bootstrap interval of the mean; (v, v) for one value, (nan, nan) for none."""
    v = np.asarray([x for x in values if x is not None], dtype=float)
    if v.size == 0:
        return (math.nan, math.nan)
    if v.size == 1 or np.all(v == v[0]):
        return (float(v[0]), float(v[0]))
    rng = np.random.default_rng(seed)
    means = v[rng.integers(0, v.size, (n_boot, v.size))].mean(axis=1)
    a = (1.0 - level) / 2.0
    return (float(np.quantile(means, a)), float(np.quantile(means, 1.0 - a)))


def bootstrap_band(curves: np.ndarray, level: float = 0.95, n_boot: int = 2000, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Pointwise bootstrap band of the mean curve; ``curves`` is seeds x points."""
    c = np.asarray(curves, dtype=float)
    if c.shape[0] < 2:
        return c[0].copy(), c[0].copy()
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, c.shape[0], (n_boot, c.shape[0]))
    means = c[idx].mean(axis=1)  # n_boot x points
    a = (1.0 - level) / 2.0
    return np.quantile(means, a, axis=0), np.quantile(means, 1.0 - a, axis=0)


def rankdata(v: np.ndarray) -> np.ndarray:
    """Mid-ranks (1-based), ties sharing the mean of their ranks."""
    v = np.asarray(v, dtype=float)
    order = np.argsort(v, kind="mergesort")
    ranks = np.empty(v.size)
    sv = v[order]
    i = 0
    while i < v.size:
        j = i
        while j + 1 < v.size and sv[j + 1] == sv[i]:
            j += 1
        ranks[order[i:j + 1]] = (i + j) / 2.0 + 1.0
        i = j + 1
    return ranks


def _rank_sum_counts(doubled: np.ndarray, n1: int) -> np.ndarray:
    """counts[s]: subsets of size n1 of the pooled doubled ranks whose sum is s."""
    total = int(doubled.sum())
    table = np.zeros((n1 + 1, total + 1), dtype=float)
    table[0, 0] = 1.0
    for r in doubled.astype(int):
        # take r into the subset: walk k downwards so each rank is used once
        table[1:, r:] += table[:-1, :total + 1 - r].copy()
    return table[n1]


def mann_whitney(x: Any, y: Any) -> dict[str, Any]:
    """Two-sided Mann-Whitney U: U of x, p-value, method; None values are dropped."""
    a = np.asarray([v for v in x if v is not None], dtype=float)
    b = np.asarray([v for v in y if v is not None], dtype=float)
    n1, n2 = a.size, b.size
    if n1 == 0 or n2 == 0:
        return {"u": None, "p": None, "n1": n1, "n2": n2, "method": "no data"}
    pooled = np.concatenate([a, b])
    ranks = rankdata(pooled)
    w = float(ranks[:n1].sum())
    u = w - n1 * (n1 + 1) / 2.0
    mean_w = n1 * (n1 + n2 + 1) / 2.0
    if np.all(pooled == pooled[0]):
        return {"u": u, "p": 1.0, "n1": n1, "n2": n2, "method": "exact"}
    if n1 * n2 <= EXACT_MAX:
        doubled = np.rint(ranks * 2).astype(int)
        counts = _rank_sum_counts(doubled, n1)
        sums = np.arange(counts.size) / 2.0
        dev = abs(w - mean_w)
        extreme = np.abs(sums - mean_w) >= dev - 1e-9
        p = float(counts[extreme].sum() / counts.sum())
        return {"u": u, "p": min(1.0, p), "n1": n1, "n2": n2, "method": "exact"}
    _, tie_counts = np.unique(pooled, return_counts=True)
    n = n1 + n2
    var = n1 * n2 / 12.0 * ((n + 1) - float(((tie_counts ** 3) - tie_counts).sum()) / (n * (n - 1)))
    z = (abs(w - mean_w) - 0.5) / math.sqrt(var) if var > 0 else 0.0
    p = math.erfc(max(z, 0.0) / math.sqrt(2.0))
    return {"u": u, "p": min(1.0, p), "n1": n1, "n2": n2, "method": "normal"}


def cliffs_delta(x: Any, y: Any) -> float | None:
    """P(x > y) - P(x < y) over all pairs; None without data."""
    a = np.asarray([v for v in x if v is not None], dtype=float)
    b = np.asarray([v for v in y if v is not None], dtype=float)
    if a.size == 0 or b.size == 0:
        return None
    diff = a[:, None] - b[None, :]
    return float((np.count_nonzero(diff > 0) - np.count_nonzero(diff < 0)) / diff.size)


def _subset_sum_counts(doubled: np.ndarray) -> np.ndarray:
    """counts[s]: subsets (of any size) of the doubled ranks whose sum is s: the 2^n sign patterns."""
    counts = np.zeros(int(doubled.sum()) + 1, dtype=float)
    counts[0] = 1.0
    for r in doubled.astype(int):
        counts[r:] = counts[r:] + counts[:counts.size - r].copy()
    return counts


def wilcoxon(x: Any, y: Any) -> dict[str, Any]:
    """Two-sided Wilcoxon signed-rank test of x[i] against y[i]; a pair with a None is dropped.

    Returns the positive rank sum ``w``, p, the pairs used ``n`` (zero differences dropped, as
    ``zeros``), how many went up and down, and the rank-biserial correlation ``r`` in [-1, 1]
    (positive: x above y). Exact for every n up to 60 (the table has 2 * n(n+1)/2 entries).
    """
    if len(x) != len(y):
        raise ValueError(f"paired samples differ in length: {len(x)} and {len(y)}")
    # rounded, so that differences equal but for float noise (means of rates) tie and zeros drop
    d = np.round(np.asarray([a - b for a, b in zip(x, y) if a is not None and b is not None], dtype=float), 12)
    pairs = int(d.size)
    nz = d[d != 0]
    n = int(nz.size)
    base = {"pairs": pairs, "n": n, "zeros": pairs - n, "up": int((nz > 0).sum()), "down": int((nz < 0).sum())}
    if pairs == 0:
        return {**base, "w": None, "p": None, "r": None, "method": "no data"}
    if n == 0:
        return {**base, "w": 0.0, "p": 1.0, "r": 0.0, "method": "exact"}
    ranks = rankdata(np.abs(nz))
    w = float(ranks[nz > 0].sum())
    total = n * (n + 1) / 2.0
    r = (2.0 * w - total) / total
    mean_w = total / 2.0
    if n <= 60:
        counts = _subset_sum_counts(np.rint(ranks * 2))
        sums = np.arange(counts.size) / 2.0
        extreme = np.abs(sums - mean_w) >= abs(w - mean_w) - 1e-9
        p = float(counts[extreme].sum() / counts.sum())
        return {**base, "w": w, "p": min(1.0, p), "r": r, "method": "exact"}
    _, ties = np.unique(ranks, return_counts=True)
    var = n * (n + 1) * (2 * n + 1) / 24.0 - float(((ties ** 3) - ties).sum()) / 48.0
    z = (abs(w - mean_w) - 0.5) / math.sqrt(var) if var > 0 else 0.0
    return {**base, "w": w, "p": min(1.0, math.erfc(max(z, 0.0) / math.sqrt(2.0))), "r": r, "method": "normal"}


Z80 = 0.8416212335729143
RANK_EFFICIENCY = 3.0 / math.pi  # Pitman efficiency of Mann-Whitney and signed-rank vs t, normal data


def detectable(x: Any, y: Any | None = None, paired: bool = False) -> float | None:
    """Smallest difference of means detectable at alpha 0.05 (two-sided) with 80 % power.

    Unpaired: from the pooled sd of x and y. Paired (y given, same length): from the sd of the
    differences. None with fewer than two values (or pairs), or no spread to scale by.
    """
    if paired:
        d = np.asarray([a - b for a, b in zip(x, y) if a is not None and b is not None], dtype=float)
        if d.size < 2:
            return None
        se = float(np.std(d, ddof=1)) / math.sqrt(d.size)
    else:
        a = np.asarray([v for v in x if v is not None], dtype=float)
        b = np.asarray([v for v in (y or []) if v is not None], dtype=float)
        if a.size < 2 or b.size < 2:
            return None
        pooled = ((a.size - 1) * np.var(a, ddof=1) + (b.size - 1) * np.var(b, ddof=1)) / (a.size + b.size - 2)
        se = math.sqrt(float(pooled) * (1.0 / a.size + 1.0 / b.size))
    if se == 0.0:
        return None
    return (Z95 + Z80) * se / math.sqrt(RANK_EFFICIENCY)


def seeds_needed(x: Any, y: Any, paired: bool = False) -> int | None:
    """Seeds at which the difference of means seen (x against y) is ``detectable`` with the spread
    seen: pairs when ``paired``, else seeds per setting (equal sizes). None where ``detectable``
    is None or the means are equal. A planning figure for the next run's seeds, not a test.
    """
    if paired:
        d = np.asarray([a - b for a, b in zip(x, y) if a is not None and b is not None], dtype=float)
        if d.size < 2 or float(np.std(d, ddof=1)) == 0.0 or float(np.mean(d)) == 0.0:
            return None
        sd, diff, per = float(np.std(d, ddof=1)), abs(float(np.mean(d))), 1.0
    else:
        a = np.asarray([v for v in x if v is not None], dtype=float)
        b = np.asarray([v for v in y if v is not None], dtype=float)
        if a.size < 2 or b.size < 2:
            return None
        pooled = ((a.size - 1) * np.var(a, ddof=1) + (b.size - 1) * np.var(b, ddof=1)) / (a.size + b.size - 2)
        sd, diff, per = math.sqrt(float(pooled)), abs(float(np.mean(a) - np.mean(b))), 2.0
        if sd == 0.0 or diff == 0.0:
            return None
    return max(2, math.ceil(per * ((Z95 + Z80) * sd / diff) ** 2 / RANK_EFFICIENCY))


def wilson(k: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion; (0, 1) for n = 0."""
    if n <= 0:
        return (0.0, 1.0)
    p = k / n
    den = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return (max(0.0, centre - half), min(1.0, centre + half))


def fisher_exact(a: int, b: int, c: int, d: int) -> float:
    """Two-sided Fisher exact test of the 2 x 2 table [[a, b], [c, d]]: the sum of the
    hypergeometric probabilities (margins fixed) of every table no more likely than the one seen."""
    if min(a, b, c, d) < 0:
        raise ValueError("a 2 x 2 table holds counts >= 0")
    row, col, n = a + b, a + c, a + b + c + d
    if n == 0:
        return 1.0
    lo, hi = max(0, col - (n - row)), min(row, col)
    probs = {k: math.comb(col, k) * math.comb(n - col, row - k) / math.comb(n, row) for k in range(lo, hi + 1)}
    seen = probs[a]
    return float(min(1.0, sum(q for q in probs.values() if q <= seen * (1 + 1e-9))))


def effect_words(delta: float | None) -> str:
    """Romano et al.'s customary thresholds for |Cliff's delta|."""
    if delta is None:
        return "n/a"
    d = abs(delta)
    return "negligible" if d < 0.147 else "small" if d < 0.33 else "medium" if d < 0.474 else "large"
