"""Borda count of rankings (the paper's Table II) and the distribution of ranks per condition.

With k conditions ranked, first place gets k points and last place 1 (points = k + 1 - rank),
so the scores of one criterion sum to n k (k + 1) / 2 over n complete rankings.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

from server.analysis.measures import ordered_unique


class RankingError(ValueError):
    """Rankings that are not a permutation of 1..k; the message names participant and row."""


@dataclass(frozen=True)
class RankEntry:
    """One row of the rankings data: `participant` put `condition` at `rank` for `criterion`."""

    participant: str
    criterion: str
    condition: str
    rank: int
    where: str = ""


@dataclass(frozen=True)
class BordaResult:
    """Borda scores of one criterion over `n` participants and `k` conditions."""

    criterion: str
    conditions: list[str]
    n: int
    borda: dict[str, int]
    order: list[str]
    rank_counts: dict[str, list[int]]
    """condition -> [times ranked 1st, 2nd, ..., k-th]."""

    @property
    def k(self) -> int:
        """Number of conditions ranked."""
        return len(self.conditions)


def group_rankings(
    entries: Iterable[RankEntry],
) -> dict[str, dict[str, dict[str, int]]]:
    """criterion -> participant -> condition -> rank; a repeated condition is an error."""
    grouped: dict[str, dict[str, dict[str, int]]] = {}
    where: dict[tuple[str, str, str], str] = {}
    for e in entries:
        key = (e.criterion, e.participant, e.condition)
        ranks = grouped.setdefault(e.criterion, {}).setdefault(e.participant, {})
        if e.condition in ranks:
            raise RankingError(
                f"{e.where or 'row'}: participant {e.participant!r} ranks condition "
                f"{e.condition!r} twice for criterion {e.criterion!r} (also {where[key]})"
            )
        ranks[e.condition] = e.rank
        where[key] = e.where or "row"
    return grouped


def borda_count(
    criterion: str,
    rankings: Mapping[str, Mapping[str, int]],
    condition_order: Sequence[str] | None = None,
) -> BordaResult:
    """Borda scores of participant -> condition -> rank for one criterion.

    The criterion's conditions are all those any participant ranked; every participant must
    rank each of them exactly once with ranks 1..k. `order` sorts by score, highest first;
    equal scores keep `condition_order` (then first appearance).
    """
    conditions = ordered_unique((c for r in rankings.values() for c in r), condition_order)
    k = len(conditions)
    expected = set(range(1, k + 1))
    for participant, ranks in rankings.items():
        missing = [c for c in conditions if c not in ranks]
        if missing or set(ranks.values()) != expected:
            got = ", ".join(f"{c}={r}" for c, r in ranks.items())
            hint = f"; missing {', '.join(missing)}" if missing else ""
            raise RankingError(
                f"participant {participant!r}, criterion {criterion!r}: ranks must be 1..{k} "
                f"once each over {', '.join(conditions)}; got {got}{hint}"
            )
    borda = {c: sum(k + 1 - ranks[c] for ranks in rankings.values()) for c in conditions}
    counts = {c: [0] * k for c in conditions}
    for ranks in rankings.values():
        for c, r in ranks.items():
            counts[c][r - 1] += 1
    position = {c: i for i, c in enumerate(conditions)}
    order = sorted(conditions, key=lambda c: (-borda[c], position[c]))
    return BordaResult(criterion, conditions, len(rankings), borda, order, counts)


def borda_all(
    entries: Iterable[RankEntry], condition_order: Sequence[str] | None = None
) -> list[BordaResult]:
    """Borda results per criterion, in order of first appearance."""
    return [
        borda_count(criterion, rankings, condition_order)
        for criterion, rankings in group_rankings(entries).items()
    ]
