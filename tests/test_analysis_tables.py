"""Table I / Table II rendering: the paper's marking, '-' cells, escaping, p formatting."""

from __future__ import annotations

import csv
import io
import math

import numpy as np
import pytest

from server.analysis.borda import RankEntry
from server.analysis.config import parse_config
from server.analysis.measures import Observation
from server.analysis.summary import build_summary
from server.analysis.tables import (
    format_p,
    latex_escape,
    ordinal,
    table1_csv,
    table1_html,
    table1_latex,
    table2_csv,
    table2_html,
    table2_latex,
)


def make_summary(shift: float, negative: bool = False) -> dict:
    """12 participants, a measure over A, B, C where B is higher by `shift`, and one over B, C."""
    rng = np.random.default_rng(4)
    rows = []
    for i in range(12):
        base = rng.normal(size=3)
        for j, c in enumerate("ABC"):
            rows.append(Observation(f"p{i}", c, "x_m", base[j] + (shift if c == "B" else 0.0)))
        for c in "BC":
            rows.append(Observation(f"p{i}", c, "only_bc", float(rng.integers(1, 8))))
    ranks = [
        RankEntry(f"p{i}", "overall", c, r)
        for i in range(3)
        for c, r in zip("ABC", [1, 2, 3], strict=True)
    ]
    ranks += [
        RankEntry(f"p{i}", "intent", c, r)
        for i in range(3)
        for c, r in zip("BC", [2, 1], strict=True)
    ]
    config = parse_config(
        {"measures": {"x_m": {"label": "Path & time", "unit": "m", "negative": negative}}}
    )
    return build_summary(rows, ranks, config)


def test_significant_p_is_bold_and_best_mean_marked() -> None:
    s = make_summary(shift=3.0)
    m = s["measures"]["x_m"]
    assert m["friedman"]["p"] < 0.05 and m["significance"] == "significant"
    html = table1_html(s)
    assert '<td class="significant"><strong>p &lt; 0.001</strong>' in html
    assert '<td class="best"><strong>' + f"{m['mean']['B']:.2f}" in html
    tex = table1_latex(s)
    assert r"\textit{\textbf{p" in tex and r"\textbf{" + f"{m['mean']['B']:.2f}" + "}" in tex
    assert r"Path \& time (m)" in tex


def test_negative_scale_marks_the_lowest_mean() -> None:
    s = make_summary(shift=3.0, negative=True)
    m = s["measures"]["x_m"]
    low = min(m["mean"], key=m["mean"].get)
    assert low != "B"
    assert '<td class="best"><strong>' + f"{m['mean'][low]:.2f}" in table1_html(s)
    assert "$^-$" in table1_latex(s) and "<sup>&minus;</sup>" in table1_html(s)


def test_marginal_p_gets_an_asterisk_and_plain_p_does_not() -> None:
    s = make_summary(shift=0.0)
    m = s["measures"]["x_m"]
    m["friedman"]["p"] = 0.07
    assert '<td class="marginal"><strong>p = 0.070*</strong></td>' in table1_html(s)
    assert r"\textit{\textbf{p = 0.070*}}" in table1_latex(s)
    m["friedman"]["p"] = 0.3
    html = table1_html(s)
    assert "<td>p = 0.300</td>" in html and 'class="best"' not in html.split("only_bc")[0]


def test_non_applicable_conditions_show_dash_and_csv_has_numbers() -> None:
    s = make_summary(shift=1.0)
    html = table1_html(s)
    row = html.split("only_bc")[1].split("</tr>")[0]
    assert row.count("<td>-</td>") == 1
    table = list(csv.DictReader(io.StringIO(table1_csv(s))))
    means = {r["measure"]: r for r in table if r["row"] == "M"}
    assert means["only_bc"]["A"] == ""
    assert float(means["x_m"]["B"]) == s["measures"]["x_m"]["mean"]["B"]
    assert float(means["x_m"]["p"]) == s["measures"]["x_m"]["friedman"]["p"]


def test_table_ii_pads_five_condition_criteria() -> None:
    s = make_summary(shift=1.0)
    assert s["rankings"]["overall"]["borda"] == {"A": 9, "B": 6, "C": 3}
    assert s["rankings"]["intent"]["order"] == ["C", "B"]
    html = table2_html(s)
    cells = '<td>C <span class="score">(6)</span></td><td>B <span class="score">(3)</span></td>'
    assert cells + "<td>-</td>" in html
    assert r"intent & C (6) & B (3) & - \\" in table2_latex(s)
    rows = list(csv.DictReader(io.StringIO(table2_csv(s))))
    assert rows[1]["place_3"] == "" and rows[0]["score_1"] == "9"


def test_nan_statistic_renders_as_na() -> None:
    rows = [Observation(f"p{i}", c, "flat", 4.0) for i in range(4) for c in "AB"]
    s = build_summary(rows)
    assert "p = NA" in table1_html(s) and "NA" in table1_latex(s)
    assert s["measures"]["flat"]["friedman"]["statistic"] is None


@pytest.mark.parametrize(
    ("p", "text"),
    [
        (0.0996, "p = 0.0996"),
        (0.0496, "p = 0.0496"),
        (0.026, "p = 0.026"),
        (0.0004, "p < 0.001"),
        (None, "p = NA"),
        (1.0, "p = 1.000"),
    ],
)
def test_format_p(p: float | None, text: str) -> None:
    assert format_p(p) == text


def test_ordinal_and_latex_escape() -> None:
    assert [ordinal(i) for i in (1, 2, 3, 4, 11, 12, 13, 21, 22)] == [
        "1st",
        "2nd",
        "3rd",
        "4th",
        "11th",
        "12th",
        "13th",
        "21st",
        "22nd",
    ]
    assert latex_escape("a_b & 50% #1 {x} ~ ^ \\") == (
        r"a\_b \& 50\% \#1 \{x\} \textasciitilde{} \textasciicircum{} \textbackslash{}"
    )


PAPER_TABLE_I = [  # measure, chi-square, df, printed p, the paper's marking
    ("Intimate intrusions", 6.741, 5, 0.240, ""),
    ("Personal intrusions", 10.279, 5, 0.067, "marginal"),
    ("Path length", 3.914, 5, 0.561, ""),
    ("Trial time", 7.29, 5, 0.199, ""),
    ("Mean disagreement", 2.000, 4, 0.735, ""),
    ("Interface helpfulness", 12.68, 5, 0.026, "significant"),
    ("Interface ease of use", 14.51, 5, 0.012, "significant"),
    ("Intent understanding", 13.72, 4, 0.008, "significant"),
    ("Force anticipation", 6.00, 2, 0.049, "significant"),
    ("Cooperation", 11.76, 4, 0.019, "significant"),
    ("Sense of control", 27.89, 5, 0.000, "significant"),
]


@pytest.mark.parametrize(("name", "chi2", "df", "printed", "marking"), PAPER_TABLE_I)
def test_paper_table_i_p_values_and_marking(
    name: str, chi2: float, df: int, printed: float, marking: str
) -> None:
    """The paper's p-values are chi2.sf of its statistics, truncated (not rounded) to 3
    decimals (10.279 on 5 df: 0.0677 printed 0.067); our marking classifies them as it does."""
    from scipy.stats import chi2 as chi2_dist

    from server.analysis.summary import significance

    p = float(chi2_dist.sf(chi2, df))
    assert math.floor(p * 1000 + 1e-9) / 1000 == pytest.approx(printed, abs=1e-9), name
    assert significance(p) == marking


def test_latex_and_html_are_well_formed() -> None:
    """Balanced braces, the same number of cells on every LaTeX row, balanced HTML tags."""
    from html.parser import HTMLParser

    s = make_summary(shift=3.0)
    for tex, columns in ((table1_latex(s), 2 + 3 + 2), (table2_latex(s), 1 + 3)):
        body = tex.replace(r"\{", "").replace(r"\}", "")
        depth = 0
        for ch in body:
            depth += (ch == "{") - (ch == "}")
            assert depth >= 0
        assert depth == 0
        rows = [line for line in tex.splitlines() if line.rstrip().endswith(("\\\\", r"\hline"))]
        cells = {line.replace(r"\&", "").count("&") for line in rows if "&" in line}
        assert cells == {columns - 1}

    class Balance(HTMLParser):
        def __init__(self) -> None:
            super().__init__()
            self.stack: list[str] = []

        def handle_starttag(self, tag: str, attrs: list) -> None:
            self.stack.append(tag)

        def handle_endtag(self, tag: str) -> None:
            assert self.stack.pop() == tag

    for fragment in (table1_html(s), table2_html(s)):
        parser = Balance()
        parser.feed(fragment)
        assert parser.stack == []
