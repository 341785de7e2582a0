"""Friedman, Kendall's W, Wilcoxon signed rank and Bonferroni: properties and edge cases."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from scipy import stats as sps

from server.analysis import stats


def test_friedman_equals_scipy_with_ties() -> None:
    """scipy's friedmanchisquare (k >= 3) uses the same tie-corrected statistic."""
    rng = np.random.default_rng(3)
    for k in (3, 4, 6):
        data = rng.integers(1, 8, size=(15, k)).astype(float)  # 7-point answers: many ties
        ours = stats.friedman(data)
        ref = sps.friedmanchisquare(*data.T)
        assert ours.statistic == pytest.approx(ref.statistic, rel=1e-12)
        assert ours.p == pytest.approx(ref.pvalue, rel=1e-12)
        assert ours.df == k - 1


def test_friedman_drops_incomplete_participants() -> None:
    data = np.array([[1.0, 2.0, 3.0], [2.0, np.nan, 1.0], [3.0, 1.0, 2.0], [1.0, 3.0, 2.0]])
    res = stats.friedman(data)
    assert res.n == 3
    assert res.statistic == pytest.approx(stats.friedman(data[[0, 2, 3]]).statistic)


def test_friedman_all_equal_is_nan_like_r() -> None:
    res = stats.friedman(np.full((5, 3), 4.0))
    assert math.isnan(res.statistic) and math.isnan(res.p) and math.isnan(res.kendall_w)
    assert res.df == 2 and res.n == 5


def test_friedman_one_participant_by_hand() -> None:
    """R's friedman.test errors for n = 1 (apply() on one row); the formula is defined:
    ranks (3, 1, 2), 12 * ((3-2)^2 + (1-2)^2 + 0) / (1 * 3 * 4) = 2, p = exp(-1)."""
    res = stats.friedman(np.array([[3.0, 1.0, 2.0]]))
    assert res.statistic == pytest.approx(2.0)
    assert res.p == pytest.approx(math.exp(-1.0))
    assert res.kendall_w == pytest.approx(1.0)


def test_kendall_w_is_one_for_perfect_agreement_and_bounded() -> None:
    same = np.tile([1.0, 2.0, 3.0, 4.0], (6, 1))
    assert stats.friedman(same).kendall_w == pytest.approx(1.0)
    rng = np.random.default_rng(1)
    for _ in range(20):
        w = stats.friedman(rng.normal(size=(8, 5))).kendall_w
        assert 0.0 <= w <= 1.0


def test_friedman_needs_two_conditions_and_a_participant() -> None:
    with pytest.raises(ValueError, match="conditions"):
        stats.friedman(np.ones((4, 1)))
    with pytest.raises(ValueError, match="participants"):
        stats.friedman(np.array([[1.0, np.nan]]))


def test_wilcoxon_branches_follow_r() -> None:
    a = np.array([1.2, 2.3, 3.1, 4.6, 5.2, 6.8, 7.7])
    assert stats.wilcoxon_signed_rank(a, a - [0.1, 0.4, -0.2, 0.8, 0.3, 0.6, 0.9]).method == "exact"
    with_zero = stats.wilcoxon_signed_rank(a, a - [0.0, 0.4, -0.2, 0.8, 0.3, 0.6, 0.9])
    assert (with_zero.method, with_zero.n, with_zero.n_zero) == ("normal", 6, 1)
    with_tie = stats.wilcoxon_signed_rank(a, a - np.array([0.5, 0.5, -0.2, 0.8, 0.3, 0.6, 0.9]))
    assert with_tie.method == "normal" and with_tie.ties
    rng = np.random.default_rng(5)
    big = rng.normal(size=(55, 2))
    assert stats.wilcoxon_signed_rank(big[:, 0], big[:, 1]).method == "normal"
    assert stats.wilcoxon_signed_rank(big[:49, 0], big[:49, 1]).method == "exact"


def test_wilcoxon_normal_branch_by_hand() -> None:
    """d = (1, 2, 2, -3, 4): ranks 1, 2.5, 2.5, 4, 5; V = 11; var = 5*6*11/24 - (8-2)/48;
    z = (11 - 7.5 - 0.5) / sqrt(var); p = 2 (1 - Phi(z))."""
    res = stats.wilcoxon_signed_rank(np.array([1.0, 2, 2, -3, 4]), np.zeros(5))
    z = (11 - 7.5 - 0.5) / math.sqrt(5 * 6 * 11 / 24 - 6 / 48)
    assert res.statistic == 11
    assert res.p == pytest.approx(2 * sps.norm.sf(z), rel=1e-12)


def test_wilcoxon_is_symmetric_in_a_and_b() -> None:
    rng = np.random.default_rng(7)
    a, b = rng.integers(1, 8, 12).astype(float), rng.integers(1, 8, 12).astype(float)
    ab, ba = stats.wilcoxon_signed_rank(a, b), stats.wilcoxon_signed_rank(b, a)
    assert ab.p == pytest.approx(ba.p)
    assert ab.statistic + ba.statistic == pytest.approx(ab.n * (ab.n + 1) / 2)


def test_wilcoxon_all_zero_differences_give_nan() -> None:
    res = stats.wilcoxon_signed_rank(np.ones(4), np.ones(4))
    assert (res.n, res.n_zero, res.method) == (0, 4, "none")
    assert math.isnan(res.p)


def test_exact_conditional_equals_psignrank_without_ties() -> None:
    rng = np.random.default_rng(11)
    for n in (1, 2, 5, 9, 14):
        d = rng.normal(size=n)
        ours = stats.wilcoxon_signed_rank(d, np.zeros(n), exact=True).p
        ref = sps.wilcoxon(d, method="exact").pvalue
        assert ours == pytest.approx(ref, rel=1e-12)


def test_exact_conditional_with_ties_equals_enumeration() -> None:
    d = np.array([1.0, 1.0, -2.0, 3.0, 3.0, 3.0, -1.0, 4.0, 0.0, 2.0])
    res = stats.wilcoxon_signed_rank(d, np.zeros(len(d)), exact=True)
    nz = d[d != 0]
    ranks = sps.rankdata(np.abs(nz))
    v = ranks[nz > 0].sum()
    all_v = [
        sum(r for r, s in zip(ranks, signs, strict=True) if s)
        for signs in itertools.product([0, 1], repeat=len(nz))
    ]
    lower = sum(x <= v + 1e-9 for x in all_v) / len(all_v)
    upper = sum(x >= v - 1e-9 for x in all_v) / len(all_v)
    assert res.method == "exact-conditional"
    assert res.p == pytest.approx(min(1.0, 2 * min(lower, upper)), rel=1e-12)


def test_bonferroni_counts_only_real_p_values() -> None:
    adjusted = stats.bonferroni([0.01, math.nan, 0.2, 0.6])
    assert adjusted[0] == pytest.approx(0.03)
    assert math.isnan(adjusted[1])
    assert adjusted[2] == pytest.approx(0.6)
    assert adjusted[3] == 1.0


def test_pairwise_covers_every_pair_once_in_condition_order() -> None:
    rng = np.random.default_rng(2)
    names = ["MC", "H", "V-T", "V-B", "HV-T", "HV-B"]
    results = stats.pairwise_wilcoxon(rng.normal(size=(15, 6)), names)
    assert [(r.a, r.b) for r in results] == list(itertools.combinations(names, 2))
    for r in results:
        assert r.p_bonferroni == pytest.approx(min(1.0, 15 * r.p))


def test_kendall_w_equals_the_tie_corrected_concordance_formula() -> None:
    """W = Q / (n (k - 1)) is Kendall's tie-corrected W = 12 S / (n^2 (k^3 - k) - n sum T)
    (irr::kendall(correct = TRUE)), S the squared deviations of the rank sums, T = t^3 - t."""
    rng = np.random.default_rng(9)
    data = rng.integers(1, 6, size=(12, 5)).astype(float)
    n, k = data.shape
    ranks = np.vstack([sps.rankdata(row) for row in data])
    s = float(np.sum((ranks.sum(axis=0) - n * (k + 1) / 2) ** 2))
    ties = sum(float(np.sum(c**3 - c)) for c in (np.unique(r, return_counts=True)[1] for r in data))
    w = 12 * s / (n**2 * (k**3 - k) - n * ties)
    assert stats.friedman(data).kendall_w == pytest.approx(w, rel=1e-12)


def test_paired_bootstrap_brackets_the_mean_difference_and_is_reproducible():
    from server.analysis.stats import paired_bootstrap

    rng = np.random.default_rng(1)
    a = rng.normal(2.0, 0.5, 10)
    b = a - 1.0 + rng.normal(0.0, 0.2, 10)
    d = paired_bootstrap(a, b)
    assert d.n == 10 and abs(d.mean - float(np.mean(b - a))) < 1e-12
    assert d.ci_low < d.mean < d.ci_high < 0.0  # clearly lower, and the CI says so
    assert paired_bootstrap(a, b) == d
    same = paired_bootstrap(a, a + rng.normal(0.0, 0.2, 10))
    assert same.ci_low < 0.0 < same.ci_high
    one = paired_bootstrap(np.array([1.0, np.nan]), np.array([2.0, 3.0]))
    assert one.n == 1 and one.mean == 1.0 and np.isnan(one.ci_low)


def test_friedman_power_grows_with_the_study_size_and_knows_no_effect() -> None:
    rng = np.random.default_rng(3)
    people = rng.normal(0.0, 1.0, size=(30, 1))
    effect = people + np.array([0.0, 0.4, 0.8]) + rng.normal(0.0, 1.0, size=(30, 3))
    curve = stats.friedman_power(effect, [5, 15, 40], resamples=400, seed=1)
    assert curve[5] < curve[15] < curve[40] and curve[40] > 0.8
    tied = np.repeat(people, 3, axis=1)  # every participant the same in every condition
    assert stats.friedman_power(tied, [10], resamples=50)[10] == 0.0
    same = people + rng.normal(0.0, 1.0, size=(30, 3))  # no effect: about alpha
    assert stats.friedman_power(same, [15], resamples=400, seed=2)[15] < 0.2
    with pytest.raises(ValueError, match="sizes"):
        stats.friedman_power(effect, [1])


def test_friedman_power_counts_the_studies_friedman_finds_significant() -> None:
    """The vectorised statistic is `friedman`'s: the same rows resampled, the same count."""
    rng = np.random.default_rng(5)
    data = np.round(
        rng.normal(0.0, 1.0, size=(12, 4)) + np.array([0.0, 0.3, 0.6, 0.0]), 1
    )  # with ties
    curve = stats.friedman_power(data, [8], resamples=200, seed=9)
    idx = np.random.default_rng(9).integers(0, 12, size=(200, 8))
    expected = np.mean([stats.friedman(data[i]).p < 0.05 for i in idx])
    assert curve[8] == expected
