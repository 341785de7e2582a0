"""Rank statistics that reproduce R: friedman.test, wilcox.test(paired = TRUE), Bonferroni.

Pure functions on numpy arrays; no I/O. Every choice that makes the numbers equal to R's
(R 4.2, package `stats`) is documented here and in docs/analysis.md:

- Friedman: mid-ranks within each participant (block), tie-corrected statistic, chi-square p
  with k - 1 df; incomplete blocks (any NaN) dropped, as `friedman.test` on a matrix does.
  An all-tied data set gives 0 / 0: statistic, p and Kendall's W are NaN, as in R.
- Wilcoxon signed rank, paired, two-sided, as called by
  `pairwise.wilcox.test(paired = TRUE, p.adjust.method = "bonferroni")`: differences a - b,
  zero differences dropped; exact p (`psignrank`) only when n < 50 after dropping zeros and
  there are neither ties nor zeros; otherwise the normal approximation with tie-corrected
  variance and continuity correction. scipy.stats.wilcoxon computes both branches when called
  with explicit options (`zero_method="wilcox"`, `method="exact"` or
  `method="asymptotic", correction=True`): its own defaults differ from R (no continuity
  correction; a permutation p for n <= 13 with ties), so we never call it with `method="auto"`.
- Bonferroni: p_adj = min(1, m p), with m the number of p-values that are not NaN (as R's
  `p.adjust`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from itertools import combinations
from typing import Literal

import numpy as np
from scipy import stats as sps

WilcoxonMethod = Literal["exact", "normal", "exact-conditional", "none"]

R_EXACT_MAX_N = 50
"""R's wilcox.test uses the exact distribution only for n < 50 (after dropping zeros)."""


@dataclass(frozen=True)
class FriedmanResult:
    """Friedman rank-sum test over `n` complete participants and `k` conditions."""

    statistic: float
    df: int
    p: float
    kendall_w: float
    n: int
    k: int


@dataclass(frozen=True)
class WilcoxonResult:
    """Paired Wilcoxon signed-rank test of a - b.

    `statistic` is R's V: the sum of the ranks of the positive differences a - b.
    `n` counts the non-zero differences; `n_zero` the dropped zero differences.
    """

    statistic: float
    p: float
    n: int
    n_zero: int
    ties: bool
    method: WilcoxonMethod


@dataclass(frozen=True)
class PosthocResult:
    """One pairwise comparison of conditions a and b, with its Bonferroni-adjusted p."""

    a: str
    b: str
    statistic: float
    p: float
    p_bonferroni: float
    n: int
    method: WilcoxonMethod


def complete_rows(matrix: np.ndarray) -> np.ndarray:
    """Rows of a participants x conditions matrix without any NaN (R's complete.cases)."""
    data = np.asarray(matrix, dtype=float)
    if data.ndim != 2:
        raise ValueError(f"expected a 2-D participants x conditions matrix, got {data.ndim}-D")
    return data[~np.isnan(data).any(axis=1)]


def friedman(matrix: np.ndarray) -> FriedmanResult:
    """R's `friedman.test(matrix)`: rows are participants (blocks), columns conditions.

    Rows with a NaN are dropped first. The statistic is
    12 sum_j (R_j - n (k+1)/2)^2 / (n k (k+1) - sum(t^3 - t) / (k - 1)), R_j the column sums of
    within-row mid-ranks and t the sizes of tie groups within rows. Kendall's W = Q / (n (k-1)).
    Raises ValueError when fewer than 1 complete row or 2 conditions remain (R stops too).
    """
    data = complete_rows(matrix)
    n, k = data.shape
    if k < 2:
        raise ValueError("not enough conditions (need at least 2)")
    if n < 1:
        raise ValueError("not enough complete participants (need at least 1)")
    ranks = np.vstack([sps.rankdata(row, method="average") for row in data])
    ties = 0.0
    for row in data:
        _, counts = np.unique(row, return_counts=True)
        ties += float(np.sum(counts.astype(float) ** 3 - counts))
    numerator = 12.0 * float(np.sum((ranks.sum(axis=0) - n * (k + 1) / 2.0) ** 2))
    denominator = n * k * (k + 1) - ties / (k - 1)
    with np.errstate(invalid="ignore", divide="ignore"):
        statistic = float(np.float64(numerator) / np.float64(denominator))
    df = k - 1
    p = float(sps.chi2.sf(statistic, df)) if not math.isnan(statistic) else math.nan
    return FriedmanResult(
        statistic=statistic, df=df, p=p, kendall_w=kendall_w(statistic, n, k), n=n, k=k
    )


def kendall_w(statistic: float, n: int, k: int) -> float:
    """Kendall's coefficient of concordance from the Friedman statistic: Q / (n (k - 1))."""
    if n < 1 or k < 2 or math.isnan(statistic):
        return math.nan
    return statistic / (n * (k - 1))


def _signed_rank_parts(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """Non-zero differences a - b, their mid-ranks of |d|, and the number of zeros dropped."""
    x = np.asarray(a, dtype=float)
    y = np.asarray(b, dtype=float)
    if x.shape != y.shape or x.ndim != 1:
        raise ValueError("paired samples must be 1-D and of equal length")
    keep = ~(np.isnan(x) | np.isnan(y))
    d = x[keep] - y[keep]
    n_zero = int(np.count_nonzero(d == 0))
    d = d[d != 0]
    return d, sps.rankdata(np.abs(d), method="average"), n_zero


def signed_rank_exact_conditional_p(d: np.ndarray, ranks: np.ndarray) -> float:
    """Two-sided exact p of V given the observed mid-ranks (all 2^n sign patterns equally likely).

    Valid with ties (mid-ranks) and after dropping zeros, like coin's
    `wilcoxsign_test(distribution = "exact", zero.method = "Wilcoxon")`; equals R's exact
    `psignrank` p when there are no ties. p = min(1, 2 min(P(V <= v), P(V >= v))).
    """
    n = len(d)
    if n == 0:
        return math.nan
    doubled = np.rint(2.0 * ranks).astype(np.int64)  # mid-ranks are multiples of 1/2
    total = int(doubled.sum())
    counts = np.zeros(total + 1, dtype=object)  # exact integer counts (2^n can exceed int64)
    counts[0] = 1
    for r in doubled:
        shifted = np.zeros_like(counts)
        shifted[r:] = counts[: total + 1 - r]
        counts = counts + shifted
    v2 = int(doubled[d > 0].sum())
    lower = sum(counts[: v2 + 1])
    upper = sum(counts[v2:])
    num = 2 * min(lower, upper)
    return min(1.0, float(num) / float(2**n))


def wilcoxon_signed_rank(a: np.ndarray, b: np.ndarray, *, exact: bool = False) -> WilcoxonResult:
    """R's `wilcox.test(a, b, paired = TRUE)` (two-sided): V and p.

    Pairs with a NaN are dropped (R's complete.cases), then zero differences. Branches:
    n = 0 -> p NaN (R: NaN); no ties, no zeros and n < 50 -> exact (`method="exact"`);
    otherwise normal approximation with tie-corrected variance and continuity correction
    (`method="normal"`). With `exact=True` the p is the exact conditional p given the mid-ranks
    for every n (`method="exact-conditional"`; beyond R's default, see
    `signed_rank_exact_conditional_p`).
    """
    d, ranks, n_zero = _signed_rank_parts(a, b)
    n = len(d)
    ties = len(np.unique(ranks)) != n
    statistic = float(ranks[d > 0].sum())
    if n == 0:
        return WilcoxonResult(statistic, math.nan, 0, n_zero, False, "none")
    if exact:
        p = signed_rank_exact_conditional_p(d, ranks)
        return WilcoxonResult(statistic, p, n, n_zero, ties, "exact-conditional")
    if n < R_EXACT_MAX_N and not ties and n_zero == 0:
        res = sps.wilcoxon(d, zero_method="wilcox", method="exact", alternative="two-sided")
        return WilcoxonResult(statistic, float(res.pvalue), n, n_zero, ties, "exact")
    res = sps.wilcoxon(
        d, zero_method="wilcox", correction=True, method="asymptotic", alternative="two-sided"
    )
    return WilcoxonResult(statistic, float(res.pvalue), n, n_zero, ties, "normal")


def bonferroni(p_values: list[float]) -> list[float]:
    """R's `p.adjust(p, "bonferroni")`: min(1, m p), m = number of non-NaN p-values."""
    m = sum(1 for p in p_values if not math.isnan(p))
    return [p if math.isnan(p) else min(1.0, m * p) for p in p_values]


def pairwise_wilcoxon(
    matrix: np.ndarray, conditions: list[str], *, exact: bool = False
) -> list[PosthocResult]:
    """All pairs (a before b in `conditions`), like `pairwise.wilcox.test(paired = TRUE,
    p.adjust.method = "bonferroni")` on the complete rows of `matrix`.

    Rows with any NaN are dropped for every pair (the same participants as the Friedman test);
    R's pairwise.wilcox.test on data with NAs would instead drop per pair.
    """
    data = complete_rows(matrix)
    if data.shape[1] != len(conditions):
        raise ValueError(f"{len(conditions)} condition names for {data.shape[1]} columns")
    pairs = list(combinations(range(len(conditions)), 2))
    tests = [wilcoxon_signed_rank(data[:, i], data[:, j], exact=exact) for i, j in pairs]
    adjusted = bonferroni([t.p for t in tests])
    return [
        PosthocResult(
            a=conditions[i],
            b=conditions[j],
            statistic=t.statistic,
            p=t.p,
            p_bonferroni=q,
            n=t.n,
            method=t.method,
        )
        for (i, j), t, q in zip(pairs, tests, adjusted, strict=True)
    ]


@dataclass(frozen=True)
class PairedDifference:
    """Mean of paired differences with a percentile bootstrap CI over the pairs."""

    mean: float
    ci_low: float
    ci_high: float
    n: int


def paired_bootstrap(
    a: np.ndarray, b: np.ndarray, *, level: float = 0.95, resamples: int = 5000, seed: int = 0
) -> PairedDifference:
    """b - a over pairs (e.g. seeds): the mean difference and its percentile bootstrap CI
    (pairs resampled with replacement; a fixed `seed`, so the same data give the same CI).
    Pairs with a NaN on either side are dropped; fewer than 2 pairs give a NaN CI."""
    d = np.asarray(b, dtype=float) - np.asarray(a, dtype=float)
    d = d[~np.isnan(d)]
    if d.size == 0:
        return PairedDifference(math.nan, math.nan, math.nan, 0)
    if d.size < 2:
        return PairedDifference(float(d.mean()), math.nan, math.nan, 1)
    rng = np.random.default_rng(seed)
    means = d[rng.integers(0, d.size, (resamples, d.size))].mean(axis=1)
    tail = 100.0 * (1.0 - level) / 2.0
    lo, hi = np.percentile(means, [tail, 100.0 - tail])
    return PairedDifference(float(d.mean()), float(lo), float(hi), int(d.size))


def friedman_power(
    matrix: np.ndarray,
    sizes: Sequence[int],
    *,
    resamples: int = 1000,
    alpha: float = 0.05,
    seed: int = 0,
) -> dict[int, float]:
    """Bootstrap power of the Friedman test: for each study size n in `sizes`, the share of
    `resamples` studies of n participants drawn with replacement from the complete rows of
    `matrix` (participants x conditions) whose Friedman p is below `alpha`. A resample whose
    statistic is undefined (all tied) counts as not significant.

    The statistic is `friedman`'s: within-row ranks and tie terms do not change when rows are
    resampled, so they are computed once and each study sums its rows' (vectorised)."""
    data = complete_rows(matrix)
    if data.shape[0] < 2 or data.shape[1] < 2:
        raise ValueError("power needs at least 2 complete participants and 2 conditions")
    k = data.shape[1]
    ranks = np.vstack([sps.rankdata(row, method="average") for row in data])
    ties = np.array(
        [
            float(np.sum(c.astype(float) ** 3 - c))
            for c in (np.unique(r, return_counts=True)[1] for r in data)
        ]
    )
    rng = np.random.default_rng(seed)
    out: dict[int, float] = {}
    for n in sizes:
        if n < 2:
            raise ValueError(f"sizes: a study needs at least 2 participants, got {n}")
        idx = rng.integers(0, data.shape[0], size=(resamples, n))
        rank_sums = ranks[idx].sum(axis=1)  # (R, k)
        numerator = 12.0 * np.sum((rank_sums - n * (k + 1) / 2.0) ** 2, axis=1)
        denominator = n * k * (k + 1) - ties[idx].sum(axis=1) / (k - 1)
        with np.errstate(invalid="ignore", divide="ignore"):
            statistic = numerator / denominator
        p = sps.chi2.sf(statistic, k - 1)
        out[int(n)] = float(np.mean(p < alpha))  # NaN compares False
    return out
