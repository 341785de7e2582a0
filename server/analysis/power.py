"""Power of the Friedman test per measure, estimated from the participants in hand.

For each study size n, studies of n participants are drawn with replacement from the complete
participants of a measure's participants x conditions matrix, and the share whose Friedman test
across the conditions has p < 0.05 is that measure's power at n (`stats.friedman_power`). The
participants in hand may be simulated (`socnav evaluate --power`, a `socnav pilot` run into a
study) or the study's first real ones; either way the curve says how many participants the
effect they show needs, not whether the effect is real.
"""

from __future__ import annotations

from collections.abc import Sequence

from server.analysis.measures import MeasureMatrix
from server.analysis.stats import friedman_power
from server.study.protocol import derive_seed

POWER_RESAMPLES = 1000
"""Bootstrap studies per size."""

POWER_ALPHA = 0.05
"""The Friedman test's significance level."""


def power_by_measure(
    matrices: Sequence[MeasureMatrix],
    sizes: Sequence[int],
    *,
    seed: int,
    resamples: int = POWER_RESAMPLES,
) -> dict[str, dict[int, float]]:
    """Per measure with 2 or more conditions and 2 or more complete participants: its power at
    each size in `sizes` (each measure draws from its own stream of `seed`)."""
    out: dict[str, dict[int, float]] = {}
    for m in matrices:
        if len(m.conditions) < 2 or len(m.complete()[0]) < 2:
            continue
        out[m.measure] = friedman_power(
            m.values,
            sizes,
            resamples=resamples,
            alpha=POWER_ALPHA,
            seed=derive_seed(seed, "power", m.measure),
        )
    return out
