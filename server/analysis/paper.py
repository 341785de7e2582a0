"""The paper's Table I objective measures as data (`paper_results.json`), for comparisons."""

from __future__ import annotations

import json
from functools import cache
from pathlib import Path

PAPER_RESULTS = Path(__file__).with_name("paper_results.json")


@cache
def paper_table1() -> dict[str, dict[str, tuple[float, float]]]:
    """measure -> condition -> (mean, SD) over the paper's participants."""
    data = json.loads(PAPER_RESULTS.read_text())["measures"]
    return {
        m: {c: (float(v[0]), float(v[1])) for c, v in row.items() if c != "friedman"}
        for m, row in data.items()
    }


def paper_value(measure: str, condition: str) -> tuple[float, float] | None:
    """(mean, SD) of the paper's Table I, None where the paper has none."""
    return paper_table1().get(measure, {}).get(condition)


def paper_friedman(measure: str) -> dict[str, float] | None:
    """The paper's Friedman test of a measure ({"df", "statistic", "p"}), None if none."""
    data = json.loads(PAPER_RESULTS.read_text())["measures"].get(measure, {})
    test = data.get("friedman")
    return None if test is None else {k: float(v) for k, v in test.items()}
