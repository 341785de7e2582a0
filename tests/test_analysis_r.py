"""The analysis against R: tests/r/reference_output.csv was printed by R 4.2.2 running
tests/r/reference.R on the fixtures in tests/data/ (R is not needed to run these tests)."""

from __future__ import annotations

import csv
import math
from functools import cache
from pathlib import Path

import pytest

from server.analysis.dataset import read_measures_csv
from server.analysis.summary import build_summary

HERE = Path(__file__).resolve().parent
DATA = HERE / "data"
REFERENCE = HERE / "r" / "reference_output.csv"


def same_4_significant(ours: float | None, r_text: str) -> bool:
    """Agreement to 4 significant digits (half a unit in the 4th digit); NA <-> None."""
    if r_text == "NA":
        return ours is None
    theirs = float(r_text)
    return ours is not None and math.isclose(ours, theirs, rel_tol=5e-5, abs_tol=1e-12)


@cache
def summary_of(file: str) -> dict:
    return build_summary(read_measures_csv(DATA / file))


def reference_rows() -> list[dict[str, str]]:
    with REFERENCE.open(encoding="utf-8") as handle:
        return list(csv.DictReader(handle))


ROWS = reference_rows()


def test_reference_covers_every_fixture_measure() -> None:
    """Every measure R could test is in the reference (R stops on n = 1: see test below)."""
    covered = {(r["file"], r["measure"]) for r in ROWS}
    for path in sorted(DATA.glob("*_measures.csv")):
        for name, m in summary_of(path.name)["measures"].items():
            if m["n"] >= 2 and len(m["conditions"]) >= 2:
                assert (path.name, name) in covered
    kinds = {r["method"] for r in ROWS if r["kind"] == "posthoc"}
    assert kinds == {"exact", "normal"}
    assert len(ROWS) > 150


@pytest.mark.parametrize(
    "row",
    [r for r in ROWS if r["kind"] == "friedman"],
    ids=lambda r: f"{r['file']}:{r['measure']}",
)
def test_friedman_matches_r(row: dict[str, str]) -> None:
    m = summary_of(row["file"])["measures"][row["measure"]]
    assert m["n"] == int(row["n"])
    assert m["friedman"]["df"] == int(row["df"])
    assert same_4_significant(m["friedman"]["statistic"], row["statistic"])
    assert same_4_significant(m["friedman"]["p"], row["p"])


@pytest.mark.parametrize(
    "row",
    [r for r in ROWS if r["kind"] == "posthoc"],
    ids=lambda r: f"{r['file']}:{r['measure']}:{r['a']}-{r['b']}",
)
def test_pairwise_wilcoxon_matches_r(row: dict[str, str]) -> None:
    m = summary_of(row["file"])["measures"][row["measure"]]
    (ph,) = [p for p in m["posthoc"] if (p["a"], p["b"]) == (row["a"], row["b"])]
    assert ph["n"] == int(row["n"])
    assert same_4_significant(ph["statistic"], row["statistic"])
    assert same_4_significant(ph["p"], row["p"])
    assert same_4_significant(ph["p_bonferroni"], row["p_bonferroni"])
    if ph["method"] != "none":  # n = 0: R reports NaN from its normal branch
        assert ph["method"] == row["method"]


def test_r_documentation_examples() -> None:
    """Hand-copied from R's help pages (independent of the reference file)."""
    s = summary_of("r_examples_measures.csv")["measures"]
    f = s["rounding_times"]["friedman"]  # ?friedman.test: RoundingTimes
    assert round(f["statistic"], 3) == 11.143
    assert f["df"] == 2
    assert round(f["p"], 6) == 0.003805
    (w,) = s["depression"]["posthoc"]  # ?wilcox.test: x, y paired, V = 40, p-value = 0.03906
    assert w["statistic"] == 40
    assert round(w["p"], 5) == 0.03906
    assert w["method"] == "exact"


def test_cell_means_reproduce_r_ties() -> None:
    """Means of several trials per cell must equal R's bit for bit: R sees no tie in these
    trial-time differences (exact p), which a naive sum / n would create."""
    m = summary_of("paper_like_measures.csv")["measures"]["trial_time_s"]
    (ph,) = [p for p in m["posthoc"] if (p["a"], p["b"]) == ("H", "V-B")]
    assert ph["method"] == "exact"
    assert ph["n"] == 15


EXACT_REFERENCE = HERE / "r" / "exact_conditional_output.csv"


@cache
def exact_summary_of(file: str) -> dict:
    return build_summary(read_measures_csv(DATA / file), exact=True)


def exact_rows() -> list[dict[str, str]]:
    with EXACT_REFERENCE.open(encoding="utf-8") as handle:
        return list(csv.DictReader(handle))


@pytest.mark.parametrize(
    "row", exact_rows(), ids=lambda r: f"{r['file']}:{r['measure']}:{r['a']}-{r['b']}"
)
def test_exact_option_matches_coin(row: dict[str, str]) -> None:
    """--exact equals coin::wilcoxsign_test(distribution = "exact", zero.method = "Wilcoxon"),
    also with ties and zeros (tests/r/exact_conditional.R, R 4.2.2 + Debian's r-cran-coin)."""
    m = exact_summary_of(row["file"])["measures"][row["measure"]]
    (ph,) = [p for p in m["posthoc"] if (p["a"], p["b"]) == (row["a"], row["b"])]
    assert ph["method"] == "exact-conditional"
    assert same_4_significant(ph["p"], row["p_exact"])
