"""Borda count: the paper's Table II, 5 vs 6 conditions, invariants and bad rankings."""

from __future__ import annotations

from pathlib import Path

import pytest

from server.analysis.borda import RankEntry, RankingError, borda_all, borda_count
from server.analysis.dataset import read_rankings_csv

DATA = Path(__file__).resolve().parent / "data"
PAPER_TABLE_II = {  # criterion: [(condition, score)] in the paper's order
    "helpfulness": [("HV-T", 73), ("V-T", 63), ("HV-B", 58), ("V-B", 51), ("MC", 49), ("H", 21)],
    "intent_understanding": [("HV-T", 63), ("V-T", 58), ("HV-B", 45), ("V-B", 40), ("H", 19)],
    "cooperation": [("HV-T", 57), ("V-T", 55), ("V-B", 48), ("HV-B", 42), ("H", 23)],
    "overall_preference": [
        ("HV-T", 68),
        ("V-T", 66),
        ("V-B", 55),
        ("HV-B", 54),
        ("MC", 50),
        ("H", 22),
    ],
}


def test_paper_table_ii_totals_are_consistent() -> None:
    """15 complete rankings of k conditions sum to 15 k (k + 1) / 2: the paper's totals do."""
    for row in PAPER_TABLE_II.values():
        k = len(row)
        assert sum(score for _, score in row) == 15 * k * (k + 1) // 2


def test_fixture_rankings_reproduce_paper_table_ii() -> None:
    results = {b.criterion: b for b in borda_all(read_rankings_csv(DATA / "paper_rankings.csv"))}
    assert set(results) == set(PAPER_TABLE_II)
    for criterion, row in PAPER_TABLE_II.items():
        b = results[criterion]
        assert b.n == 15 and b.k == len(row)
        assert b.order == [c for c, _ in row]
        assert [b.borda[c] for c, _ in row] == [s for _, s in row]
        for c, counts in b.rank_counts.items():
            assert sum(counts) == 15
            assert b.borda[c] == sum((b.k - i) * n for i, n in enumerate(counts))
    pref = results["overall_preference"].rank_counts  # the paper's text about its figure
    assert {c: v[0] for c, v in pref.items() if v[0]} == {"HV-T": 6, "V-T": 3, "HV-B": 3, "MC": 3}
    assert pref["H"][5] == 11


def test_first_place_gets_k_points_last_gets_one() -> None:
    b = borda_count("c", {"p1": {"A": 1, "B": 2, "C": 3}})
    assert b.borda == {"A": 3, "B": 2, "C": 1}
    b5 = borda_count("c", {"p1": {c: i + 1 for i, c in enumerate("ABCDE")}})
    assert b5.borda["A"] == 5 and b5.borda["E"] == 1 and b5.k == 5


def test_equal_scores_keep_condition_order() -> None:
    rankings = {"p1": {"A": 1, "B": 2}, "p2": {"A": 2, "B": 1}}
    assert borda_count("c", rankings, ["B", "A"]).order == ["B", "A"]
    assert borda_count("c", rankings).order == ["A", "B"]


@pytest.mark.parametrize(
    ("ranks", "message"),
    [
        ({"p1": {"A": 1, "B": 2, "C": 3}, "p2": {"A": 1, "B": 2}}, "missing C"),
        ({"p1": {"A": 1, "B": 1, "C": 3}}, "ranks must be 1..3"),
        ({"p1": {"A": 1, "B": 2, "C": 4}}, "p1"),
    ],
)
def test_incomplete_or_tied_rankings_are_errors(ranks: dict, message: str) -> None:
    with pytest.raises(RankingError, match=message):
        borda_count("overall", ranks)


def test_condition_ranked_twice_names_both_rows() -> None:
    entries = [
        RankEntry("p1", "overall", "A", 1, "r.csv line 2"),
        RankEntry("p1", "overall", "A", 2, "r.csv line 3"),
    ]
    with pytest.raises(RankingError, match=r"r.csv line 3.*twice.*line 2"):
        borda_all(entries)
