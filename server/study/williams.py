"""Williams balanced Latin squares: the testing-block orders of the conditions.

For an even number n of conditions the first row is 0, 1, n-1, 2, n-2, ... and row r adds r to
every entry (mod n): every condition appears once in every position and every ordered pair of
adjacent conditions appears exactly once. For odd n the square and its mirror are used (2n rows)
so that carry-over stays balanced. Participant i takes row i mod (number of rows); a replacement
participant inherits the row of the one replaced.
"""

from __future__ import annotations


def first_row(n: int) -> list[int]:
    """0, 1, n-1, 2, n-2, ... (n >= 1)."""
    if n < 1:
        raise ValueError("n must be at least 1")
    row = [0]
    lo, hi = 1, n - 1
    take_lo = True
    while len(row) < n:
        if take_lo:
            row.append(lo)
            lo += 1
        else:
            row.append(hi)
            hi -= 1
        take_lo = not take_lo
    return row


def williams_square(n: int) -> list[list[int]]:
    """The rows of the Williams design for n conditions: n rows for even n, 2n for odd n."""
    base = first_row(n)
    rows = [[(x + r) % n for x in base] for r in range(n)]
    if n % 2 == 1:
        rows += [list(reversed(row)) for row in rows]
    return rows


def n_rows(n: int) -> int:
    """How many rows the design for n conditions has."""
    return n if n % 2 == 0 else 2 * n


def row_order(row: int, conditions: list[str]) -> list[str]:
    """The condition names in the order of Williams row `row` (taken mod the number of rows)."""
    rows = williams_square(len(conditions))
    return [conditions[i] for i in rows[row % len(rows)]]
