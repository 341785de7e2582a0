"""Long-format measures: rows (participant, condition, measure, value), averaged per cell.

A cell is (participant, condition, measure). Several rows per cell (one per testing trial, or
repeated answers) are averaged; a row whose value is NaN is a missing answer and is skipped;
a cell with no non-missing row is missing. Which conditions a measure applies to is data: the
conditions for which any participant has a value for it, or the config's mapping (then a value
for a condition outside the mapping is an error naming its row).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from fractions import Fraction

import numpy as np

from server.analysis.config import AnalysisConfig


class MeasureError(ValueError):
    """Measures data that contradicts the configuration; the message names the row."""


@dataclass(frozen=True)
class Observation:
    """One row of the long-format measures data; value NaN means missing (not asked)."""

    participant: str
    condition: str
    measure: str
    value: float
    where: str = ""
    """Where the row came from (e.g. 'measures.csv line 12'), for error messages."""


@dataclass(frozen=True)
class MeasureMatrix:
    """One measure as a participants x conditions matrix of cell means (NaN = missing)."""

    measure: str
    conditions: list[str]
    participants: list[str]
    values: np.ndarray

    def complete(self) -> tuple[list[str], np.ndarray]:
        """Participants with a value in every applicable condition, and their rows."""
        keep = ~np.isnan(self.values).any(axis=1)
        return [p for p, k in zip(self.participants, keep, strict=True) if k], self.values[keep]


def ordered_unique(items: Iterable[str], preferred: Sequence[str] | None = None) -> list[str]:
    """`preferred` (those that occur) first, then the rest in order of first appearance."""
    seen = list(dict.fromkeys(items))
    if not preferred:
        return seen
    present = set(seen)
    head = [c for c in preferred if c in present]
    return head + [c for c in seen if c not in set(head)]


def _exact_mean(values: list[float]) -> float:
    """Correctly rounded mean of doubles; NaN for none."""
    if not values:
        return math.nan
    return float(sum((Fraction(v) for v in values), Fraction(0)) / len(values))


def cell_means(observations: Iterable[Observation]) -> dict[tuple[str, str, str], float]:
    """Mean of the non-missing values per (participant, condition, measure).

    The mean is the exact mean of the doubles, rounded once (via fractions.Fraction), which is
    what R's `mean` computes (long double sum, then a correction pass): the cell means then
    equal R's to the last bit, so that ties and zero differences between cells are seen the
    same way (a naive sum/n differs by one ulp often enough to turn a tie into a non-tie).
    """
    values: dict[tuple[str, str, str], list[float]] = {}
    for obs in observations:
        cell = values.setdefault((obs.participant, obs.condition, obs.measure), [])
        if not math.isnan(obs.value):
            cell.append(obs.value)
    return {key: _exact_mean(v) for key, v in values.items()}


def applicable_conditions(
    observations: Sequence[Observation],
    measure: str,
    config: AnalysisConfig | None = None,
    condition_order: Sequence[str] | None = None,
) -> list[str]:
    """Conditions that `measure` is analysed over: the config's list, else those with data
    (in `condition_order`, default the config's order, then first appearance)."""
    spec = config.measures.get(measure) if config else None
    if spec is not None and spec.conditions is not None:
        return list(spec.conditions)
    order = (
        condition_order if condition_order is not None else (config.conditions if config else None)
    )
    present = (
        o.condition for o in observations if o.measure == measure and not math.isnan(o.value)
    )
    return ordered_unique(present, order)


def check_applicability(observations: Sequence[Observation], config: AnalysisConfig) -> None:
    """Raise MeasureError for a value given for a condition the config says does not apply."""
    for obs in observations:
        spec = config.measures.get(obs.measure)
        if spec is None or spec.conditions is None or math.isnan(obs.value):
            continue
        if obs.condition not in spec.conditions:
            raise MeasureError(
                f"{obs.where or 'row'}: measure {obs.measure!r} does not apply to condition "
                f"{obs.condition!r} (config: {', '.join(spec.conditions)}); leave the value "
                "empty for a question that was not asked"
            )


def measure_matrices(
    observations: Sequence[Observation],
    config: AnalysisConfig | None = None,
    condition_order: Sequence[str] | None = None,
) -> list[MeasureMatrix]:
    """One matrix per measure (config order first, then first appearance).

    Rows are every participant with any row for the measure, in first-appearance order.
    """
    if config is not None:
        check_applicability(observations, config)
    means = cell_means(observations)
    measures = ordered_unique(
        (o.measure for o in observations), list(config.measures) if config else None
    )
    matrices = []
    for measure in measures:
        conditions = applicable_conditions(observations, measure, config, condition_order)
        participants = ordered_unique(o.participant for o in observations if o.measure == measure)
        values = np.full((len(participants), len(conditions)), math.nan)
        for i, participant in enumerate(participants):
            for j, condition in enumerate(conditions):
                values[i, j] = means.get((participant, condition, measure), math.nan)
        matrices.append(MeasureMatrix(measure, conditions, participants, values))
    return matrices
