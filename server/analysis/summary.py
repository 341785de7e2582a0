"""summary.json: every number of Table I and Table II, built from observations and rankings.

Shape (the `socnav analyze` contract; NaN is written as null)::

    {"conditions": [...],
     "measures": {NAME: {"conditions", "n", "mean": {cond: x}, "sd": {cond: x},
                         "friedman": {"statistic", "df", "p", "kendall_w"},
                         "posthoc": [{"a", "b", "statistic", "p", "p_bonferroni", ...}], ...}},
     "participant_measures": {NAME: {"n", "mean", "sd", ...}},  # empty condition, not tested
     "rankings": {CRITERION: {"borda": {cond: score}, "order": [...], ...}}}
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from server.analysis import stats
from server.analysis.borda import BordaResult, RankEntry, borda_all
from server.analysis.config import OBJECTIVE_SPECS, AnalysisConfig
from server.analysis.measures import (
    MeasureError,
    MeasureMatrix,
    Observation,
    cell_means,
    measure_matrices,
    ordered_unique,
)

SIGNIFICANT_P = 0.05
MARGINAL_P = 0.1
SCHEMA = "socnav-analysis/1"


def finite_or_none(value: float | None) -> float | None:
    """JSON has no NaN: non-finite numbers become null."""
    if value is None or not math.isfinite(value):
        return None
    return float(value)


def significance(p: float | None) -> str:
    """'significant' (p < 0.05), 'marginal' (p < 0.1) or '' (the paper's marking)."""
    if p is None or math.isnan(p):
        return ""
    if p < SIGNIFICANT_P:
        return "significant"
    return "marginal" if p < MARGINAL_P else ""


def _friedman_block(matrix: np.ndarray) -> tuple[dict[str, Any], str | None]:
    empty = {"statistic": None, "df": None, "p": None, "kendall_w": None}
    if matrix.shape[1] < 2:
        return empty, "Friedman test needs at least 2 conditions"
    if matrix.shape[0] < 1:
        return empty, "no participant has a value in every condition"
    res = stats.friedman(matrix)
    block = {
        "statistic": finite_or_none(res.statistic),
        "df": res.df,
        "p": finite_or_none(res.p),
        "kendall_w": finite_or_none(res.kendall_w),
    }
    note = None
    if math.isnan(res.statistic):
        note = "all values tied within every participant: Friedman statistic undefined (NaN in R)"
    return block, note


def summarize_measure(
    m: MeasureMatrix, config: AnalysisConfig | None = None, *, exact: bool = False
) -> dict[str, Any]:
    """The summary of one measure over its complete participants."""
    used, data = m.complete()
    spec = (config.measures.get(m.measure) if config else None) or OBJECTIVE_SPECS.get(m.measure)
    n = len(used)
    mean = {
        c: finite_or_none(float(np.mean(data[:, j]))) if n else None
        for j, c in enumerate(m.conditions)
    }
    sd = {
        c: finite_or_none(float(np.std(data[:, j], ddof=1))) if n > 1 else None
        for j, c in enumerate(m.conditions)
    }
    friedman, note = _friedman_block(data)
    posthoc = []
    if len(m.conditions) >= 2 and n >= 1:
        for r in stats.pairwise_wilcoxon(data, m.conditions, exact=exact):
            posthoc.append(
                {
                    "a": r.a,
                    "b": r.b,
                    "statistic": finite_or_none(r.statistic),
                    "p": finite_or_none(r.p),
                    "p_bonferroni": finite_or_none(r.p_bonferroni),
                    "n": r.n,
                    "method": r.method,
                    "significance": significance(r.p_bonferroni),
                }
            )
    return {
        "label": (spec.label if spec and spec.label else m.measure),
        "unit": spec.unit if spec else None,
        "negative": bool(spec.negative) if spec else False,
        "conditions": list(m.conditions),
        "n": n,
        "n_participants": len(m.participants),
        "dropped": [p for p in m.participants if p not in set(used)],
        "mean": mean,
        "sd": sd,
        "friedman": friedman,
        "significance": significance(friedman["p"]),
        "posthoc": posthoc,
        "note": note,
    }


def summarize_ranking(b: BordaResult, config: AnalysisConfig | None = None) -> dict[str, Any]:
    """The summary of one ranking criterion (Table II row and the rank distribution)."""
    label = config.criteria_labels.get(b.criterion) if config else None
    return {
        "label": label or b.criterion,
        "conditions": list(b.conditions),
        "n": b.n,
        "k": b.k,
        "borda": dict(b.borda),
        "order": list(b.order),
        "rank_counts": {c: list(v) for c, v in b.rank_counts.items()},
        "borda_total": sum(b.borda.values()),
    }


def pick_preference_criterion(criteria: Sequence[str], config: AnalysisConfig | None) -> str | None:
    """The config's preference criterion, else the first named like 'overall' or 'prefer'.

    A configured criterion that nobody has ranked yet but the config names (its
    `criteria_labels`, as a stored study's config names all of its criteria) gives None: a
    study under way has no preference figure yet. Any other unknown name is an error."""
    if config and config.preference_criterion:
        name = config.preference_criterion
        if name in criteria:
            return name
        if name in config.criteria_labels:
            return None
        raise ValueError(
            f"preference_criterion {name!r} is not a criterion in the rankings "
            f"({', '.join(criteria) or 'none'})"
        )
    for name in criteria:
        lowered = name.lower()
        if "overall" in lowered or "prefer" in lowered:
            return name
    return None


def summarize_participant_measures(
    observations: Sequence[Observation], config: AnalysisConfig | None = None
) -> dict[str, dict[str, Any]]:
    """Measures taken once per participant (empty condition, e.g. skill confidence): the
    per-participant mean, then M, SD (n - 1) and n over participants. Not tested."""
    means = cell_means(observations)
    out: dict[str, dict[str, Any]] = {}
    for measure in ordered_unique(o.measure for o in observations):
        values = [v for (_, _, m), v in means.items() if m == measure and not math.isnan(v)]
        spec = (config.measures.get(measure) if config else None) or OBJECTIVE_SPECS.get(measure)
        out[measure] = {
            "label": spec.label if spec and spec.label else measure,
            "unit": spec.unit if spec else None,
            "n": len(values),
            "mean": finite_or_none(float(np.mean(values))) if values else None,
            "sd": finite_or_none(float(np.std(values, ddof=1))) if len(values) > 1 else None,
        }
    return out


def split_participant_level(
    observations: Sequence[Observation],
) -> tuple[list[Observation], list[Observation]]:
    """(per-condition rows, participant-level rows with an empty condition); a measure may not
    be both (MeasureError naming the row)."""
    per_condition = [o for o in observations if o.condition]
    participant_level = [o for o in observations if not o.condition]
    both = {o.measure for o in per_condition} & {o.measure for o in participant_level}
    if both:
        row = next(o for o in participant_level if o.measure in both)
        raise MeasureError(
            f"{row.where or 'row'}: measure {row.measure!r} has rows with and without a "
            "condition; leave the condition empty only for a measure taken once per participant"
        )
    return per_condition, participant_level


def build_summary(
    observations: Sequence[Observation],
    rankings: Sequence[RankEntry] = (),
    config: AnalysisConfig | None = None,
    *,
    exact: bool = False,
) -> dict[str, Any]:
    """summary.json as a dict: per measure and per ranking criterion (see module docstring)."""
    observations, participant_level = split_participant_level(observations)
    mapped = (
        [c for spec in config.measures.values() for c in spec.conditions or []] if config else []
    )
    conditions = ordered_unique(
        [o.condition for o in observations] + [r.condition for r in rankings] + mapped,
        config.conditions if config else None,
    )
    matrices = measure_matrices(observations, config, conditions) if observations else []
    borda = borda_all(rankings, conditions) if rankings else []
    criteria = [b.criterion for b in borda]
    return {
        "schema": SCHEMA,
        "conditions": conditions,
        "options": {
            "exact": exact,
            "significant_p": SIGNIFICANT_P,
            "marginal_p": MARGINAL_P,
            "friedman": "R friedman.test (mid-ranks, tie correction, complete participants)",
            "posthoc": (
                "exact conditional Wilcoxon signed rank, Bonferroni"
                if exact
                else "R pairwise.wilcox.test(paired = TRUE, p.adjust.method = 'bonferroni')"
            ),
        },
        "measures": {m.measure: summarize_measure(m, config, exact=exact) for m in matrices},
        "participant_measures": summarize_participant_measures(participant_level, config),
        "rankings": {b.criterion: summarize_ranking(b, config) for b in borda},
        "preference_criterion": pick_preference_criterion(criteria, config),
    }
