"""Williams balanced Latin squares: position balance and first-order carry-over balance."""

from collections import Counter

import pytest

from server.study.williams import first_row, n_rows, row_order, williams_square


def test_first_row_matches_design_rule():
    assert first_row(6) == [0, 1, 5, 2, 4, 3]
    assert first_row(4) == [0, 1, 3, 2]


@pytest.mark.parametrize("n", [2, 4, 6, 8])
def test_even_square_is_balanced(n):
    rows = williams_square(n)
    assert len(rows) == n == n_rows(n)
    for row in rows:
        assert sorted(row) == list(range(n))
    for pos in range(n):
        assert sorted(r[pos] for r in rows) == list(range(n)), f"position {pos}"
    pairs = Counter((r[i], r[i + 1]) for r in rows for i in range(n - 1))
    assert len(pairs) == n * (n - 1)
    assert set(pairs.values()) == {1}


def test_six_conditions_each_once_per_position_and_each_adjacent_pair_once():
    conds = ["MC", "H", "V-T", "V-B", "HV-T", "HV-B"]
    orders = [row_order(r, conds) for r in range(6)]
    for pos in range(6):
        assert Counter(o[pos] for o in orders) == Counter(conds)
    pairs = Counter((o[i], o[i + 1]) for o in orders for i in range(5))
    assert sorted(pairs) == sorted((a, b) for a in conds for b in conds if a != b)
    assert max(pairs.values()) == 1
    assert row_order(6, conds) == orders[0]  # participant i gets row i mod n


@pytest.mark.parametrize("n", [3, 5])
def test_odd_square_uses_mirror_rows(n):
    rows = williams_square(n)
    assert len(rows) == 2 * n
    pairs = Counter((r[i], r[i + 1]) for r in rows for i in range(n - 1))
    assert set(pairs.values()) == {2}
    for pos in range(n):
        assert Counter(r[pos] for r in rows) == Counter({c: 2 for c in range(n)})
