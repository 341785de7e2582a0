"""Table I (means, SD, Friedman per measure x condition) and Table II (Borda ranking) as HTML,
CSV and LaTeX, rendered from a summary dict (summary.json), so the dashboard can re-render them.

Marking as in the paper: a Friedman p < 0.05 is bold; a marginal p (0.05 <= p < 0.1) is bold
with an asterisk; for a significant or marginal measure the best condition mean is bold (the
highest, or the lowest for a negative-scale measure, marked with a superscript minus).
Non-applicable conditions show '-'. CSV files carry the full-precision numbers instead.
"""

from __future__ import annotations

import csv
import html
import io
from pathlib import Path
from typing import Any

from server.analysis.summary import MARGINAL_P, SIGNIFICANT_P, significance

DASH = "-"


def ordinal(n: int) -> str:
    """1 -> '1st', 2 -> '2nd', 11 -> '11th'."""
    suffix = "th" if 10 <= n % 100 <= 20 else {1: "st", 2: "nd", 3: "rd"}.get(n % 10, "th")
    return f"{n}{suffix}"


def format_p(p: float | None) -> str:
    """'p = 0.026', 'p < 0.001', or 'p = NA'; 4 decimals when 3 would round p up onto a
    threshold (0.0996 -> 'p = 0.0996', not 'p = 0.100' marked marginal)."""
    if p is None:
        return "p = NA"
    if p < 0.001:
        return "p < 0.001"
    text = f"{p:.3f}"
    if any(p < limit <= float(text) for limit in (SIGNIFICANT_P, MARGINAL_P)):
        text = f"{p:.4f}"
    return f"p = {text}"


def _num(value: float | None, digits: int) -> str:
    return DASH if value is None else f"{value:.{digits}f}"


def _best_condition(m: dict[str, Any]) -> str | None:
    """The condition with the best mean when the Friedman test is (marginally) significant."""
    if not significance(m["friedman"]["p"]):
        return None
    means = {c: v for c, v in m["mean"].items() if v is not None}
    if not means:
        return None
    pick = min if m.get("negative") else max
    return pick(means, key=lambda c: means[c])


def _chi2_text(f: dict[str, Any], chi: str) -> str:
    if f["statistic"] is None:
        return f"{chi}({f['df']}) = NA" if f["df"] is not None else "not tested"
    text = f"{chi}({f['df']}) = {f['statistic']:.2f}"
    if f["kendall_w"] is not None:
        text += f", W = {f['kendall_w']:.2f}"
    return text


def _measure_label(m: dict[str, Any]) -> str:
    unit = f" ({m['unit']})" if m.get("unit") else ""
    return f"{m['label']}{unit}"


# ---------------------------------------------------------------- Table I


def table1_csv(summary: dict[str, Any]) -> str:
    """Table I as CSV: one row per measure and statistic (M or SD), full precision."""
    conditions = summary["conditions"]
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    stats_columns = ["friedman_chi2", "df", "p", "kendall_w", "n", "significance"]
    writer.writerow(["measure", "label", "row", *conditions, *stats_columns])
    for name, m in summary["measures"].items():
        f = m["friedman"]
        for row in ("M", "SD"):
            cells = m["mean"] if row == "M" else m["sd"]
            values = ["" if cells.get(c) is None else repr(cells[c]) for c in conditions]
            tail = ["", "", "", "", "", ""]
            if row == "M":
                tail = [
                    "" if f["statistic"] is None else repr(f["statistic"]),
                    "" if f["df"] is None else f["df"],
                    "" if f["p"] is None else repr(f["p"]),
                    "" if f["kendall_w"] is None else repr(f["kendall_w"]),
                    m["n"],
                    significance(f["p"]),
                ]
            writer.writerow([name, _measure_label(m), row, *values, *tail])
    return out.getvalue()


def posthoc_csv(summary: dict[str, Any]) -> str:
    """All post-hoc Wilcoxon comparisons as CSV."""
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(["measure", "a", "b", "n", "statistic", "p", "p_bonferroni", "method", "sig"])
    for name, m in summary["measures"].items():
        for ph in m["posthoc"]:
            writer.writerow(
                [name, ph["a"], ph["b"], ph["n"]]
                + ["" if ph[k] is None else repr(ph[k]) for k in ("statistic", "p", "p_bonferroni")]
                + [ph["method"], significance(ph["p_bonferroni"])]
            )
    return out.getvalue()


def table1_html(summary: dict[str, Any]) -> str:
    """Table I as an HTML <table> (classes: significant, marginal, best, sd)."""
    e = html.escape
    conditions = summary["conditions"]
    head = "".join(f"<th>{e(c)}</th>" for c in conditions)
    lines = [
        '<table class="socnav-table socnav-table1">',
        "<caption>Means (M), standard deviations (SD) and Friedman tests across conditions. "
        "<sup>&minus;</sup> marks a negative-scale measure; bold p: p &lt; 0.05; "
        "bold p with *: p &lt; 0.1.</caption>",
        f"<thead><tr><th>Measure</th><th></th>{head}<th>Friedman test</th><th>n</th></tr></thead>",
        "<tbody>",
    ]
    for m in summary["measures"].values():
        f = m["friedman"]
        sig = significance(f["p"])
        best = _best_condition(m)
        label = e(_measure_label(m)) + ("<sup>&minus;</sup>" if m.get("negative") else "")
        cells = []
        for c in conditions:
            text = _num(m["mean"].get(c), 2) if c in m["conditions"] else DASH
            cells.append(
                f'<td class="best"><strong>{text}</strong></td>'
                if c == best
                else f"<td>{text}</td>"
            )
        p_text = e(format_p(f["p"])) + ("*" if sig == "marginal" else "")
        p_cell = (
            f'<td class="{sig}"><strong>{p_text}</strong></td>' if sig else f"<td>{p_text}</td>"
        )
        lines.append(
            f'<tr class="m"><th rowspan="2">{label}</th><td>M</td>{"".join(cells)}'
            f'{p_cell}<td rowspan="2">{m["n"]}</td></tr>'
        )
        sds = "".join(
            f"<td>{_num(m['sd'].get(c), 3) if c in m['conditions'] else DASH}</td>"
            for c in conditions
        )
        chi = e(_chi2_text(f, "χ²"))
        lines.append(f'<tr class="sd"><td>SD</td>{sds}<td>{chi}</td></tr>')
        if m.get("note"):
            span = len(conditions) + 3
            lines.append(f'<tr class="note"><td></td><td colspan="{span}">{e(m["note"])}</td></tr>')
    lines += ["</tbody>", "</table>"]
    return "\n".join(lines) + "\n"


_LATEX_SPECIAL = {
    "\\": r"\textbackslash{}",
    "&": r"\&",
    "%": r"\%",
    "$": r"\$",
    "#": r"\#",
    "_": r"\_",
    "{": r"\{",
    "}": r"\}",
    "~": r"\textasciitilde{}",
    "^": r"\textasciicircum{}",
}


def latex_escape(text: str) -> str:
    """Escape LaTeX's special characters in a name."""
    return "".join(_LATEX_SPECIAL.get(ch, ch) for ch in text)


def table1_latex(summary: dict[str, Any]) -> str:
    """Table I as a LaTeX table* (plain tabular; no packages needed)."""
    conditions = summary["conditions"]
    lines = [
        r"\begin{table*}[t]",
        r"\small",
        r"\centering",
        r"\caption{Means (M), standard deviations (SD) and Friedman tests across conditions. "
        r"The symbol $^-$ denotes a measure of negative scale.}",
        r"\begin{tabular}{cc" + "c" * len(conditions) + "cc}",
        r"\hline",
        r"\textbf{Measures} & & "
        + " & ".join(latex_escape(c) for c in conditions)
        + r" & \textbf{Friedman Test} & $n$ \\ \hline \hline",
    ]
    for m in summary["measures"].values():
        f = m["friedman"]
        sig = significance(f["p"])
        best = _best_condition(m)
        label = latex_escape(_measure_label(m)) + ("$^-$" if m.get("negative") else "")
        means = []
        for c in conditions:
            text = _num(m["mean"].get(c), 2) if c in m["conditions"] else "-"
            means.append(rf"\textbf{{{text}}}" if c == best else text)
        p_text = format_p(f["p"]).replace("<", "$<$") + ("*" if sig == "marginal" else "")
        p_cell = rf"\textit{{\textbf{{{p_text}}}}}" if sig else rf"\textit{{{p_text}}}"
        sds = [_num(m["sd"].get(c), 3) if c in m["conditions"] else "-" for c in conditions]
        chi = _chi2_text(f, r"$\chi^2$")
        lines.append(f"{label} & M & {' & '.join(means)} & {p_cell} & {m['n']} \\\\")
        lines.append(rf" & SD & {' & '.join(sds)} & \textit{{{chi}}} & \\ \hline")
    lines += [r"\end{tabular}", r"\label{tab:stats-results}", r"\end{table*}"]
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------- Table II


def _places(summary: dict[str, Any]) -> int:
    return max((r["k"] for r in summary["rankings"].values()), default=0)


def table2_csv(summary: dict[str, Any]) -> str:
    """Table II as CSV: per criterion the condition and Borda score at each place."""
    k = _places(summary)
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    header = ["criterion", "label", "n", "k"]
    for i in range(1, k + 1):
        header += [f"place_{i}", f"score_{i}"]
    writer.writerow(header)
    for name, r in summary["rankings"].items():
        row: list[Any] = [name, r["label"], r["n"], r["k"]]
        for i in range(k):
            row += [r["order"][i], r["borda"][r["order"][i]]] if i < r["k"] else ["", ""]
        writer.writerow(row)
    return out.getvalue()


def table2_html(summary: dict[str, Any]) -> str:
    """Table II as an HTML <table>: 'condition (score)' per place."""
    e = html.escape
    k = _places(summary)
    head = "".join(f"<th>{ordinal(i)}</th>" for i in range(1, k + 1))
    lines = [
        '<table class="socnav-table socnav-table2">',
        "<caption>Subjective ranking and Borda scores (in parentheses) of the conditions</caption>",
        f"<thead><tr><th>Borda count ranking</th>{head}<th>n</th></tr></thead>",
        "<tbody>",
    ]
    for r in summary["rankings"].values():
        cells = []
        for i in range(k):
            if i < r["k"]:
                c = r["order"][i]
                cells.append(f'<td>{e(c)} <span class="score">({r["borda"][c]})</span></td>')
            else:
                cells.append(f"<td>{DASH}</td>")
        lines.append(f"<tr><th>{e(r['label'])}</th>{''.join(cells)}<td>{r['n']}</td></tr>")
    lines += ["</tbody>", "</table>"]
    return "\n".join(lines) + "\n"


def table2_latex(summary: dict[str, Any]) -> str:
    """Table II as a LaTeX table*."""
    k = _places(summary)
    lines = [
        r"\begin{table*}[t]",
        r"\small",
        r"\centering",
        r"\caption{Subjective ranking and calculated scores (in parentheses) of control "
        r"conditions based on Borda count method}",
        r"\begin{tabular}{" + "c" * (k + 1) + "}",
        r"\hline",
        r"\textbf{Borda Count Ranking} & "
        + " & ".join(rf"\textbf{{{ordinal(i)}}}" for i in range(1, k + 1))
        + r" \\ \hline \hline",
    ]
    for r in summary["rankings"].values():
        cells = [
            f"{latex_escape(r['order'][i])} ({r['borda'][r['order'][i]]})" if i < r["k"] else "-"
            for i in range(k)
        ]
        lines.append(f"{latex_escape(r['label'])} & {' & '.join(cells)} \\\\")
    lines += [r"\hline", r"\end{tabular}", r"\label{tab:rank-results}", r"\end{table*}"]
    return "\n".join(lines) + "\n"


def write_tables(summary: dict[str, Any], out_dir: Path) -> list[Path]:
    """Write table1.{html,csv,tex}, posthoc.csv and (with rankings) table2.{html,csv,tex}."""
    outputs: dict[str, str] = {}
    if summary["measures"]:
        outputs |= {
            "table1.html": table1_html(summary),
            "table1.csv": table1_csv(summary),
            "table1.tex": table1_latex(summary),
            "posthoc.csv": posthoc_csv(summary),
        }
    if summary["rankings"]:
        outputs |= {
            "table2.html": table2_html(summary),
            "table2.csv": table2_csv(summary),
            "table2.tex": table2_latex(summary),
        }
    paths = []
    for name, text in outputs.items():
        path = out_dir / name
        path.write_text(text, encoding="utf-8")
        paths.append(path)
    return paths


# ---------------------------------------------------------------- simulated Table I


def simulated_table1_csv(evaluation: dict[str, Any]) -> str:
    """A `socnav evaluate` run's Table I beside the paper's: one row per measure, source
    (simulated or paper) and statistic (M or SD), with each source's Friedman p."""
    conditions = list(evaluation["conditions"])
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(["measure", "source", "row", *conditions, "friedman_chi2", "df", "p"])
    for name, tests in evaluation["measures"].items():
        for source, friedman in (
            ("simulated", tests["friedman"]),
            ("paper", tests.get("paper_friedman")),
        ):
            for row, key in (("M", "mean"), ("SD", "sd")):
                cells = []
                for c in conditions:
                    v = evaluation["conditions"][c].get(name)
                    value = (
                        None
                        if v is None
                        else v.get(key if source == "simulated" else f"paper_{key}")
                    )
                    cells.append("" if value is None else repr(value))
                if source == "paper" and not any(cells):
                    continue
                tail = ["", "", ""]
                if row == "M" and friedman is not None:
                    tail = [repr(friedman["statistic"]), friedman["df"], repr(friedman["p"])]
                writer.writerow([name, source, row, *cells, *tail])
    return out.getvalue()


def simulated_table1_html(evaluation: dict[str, Any]) -> str:
    """The simulated Table I as HTML: per measure the simulated M (SD) over the paper's, and
    each one's Friedman p (bold below 0.05)."""
    e = html.escape
    conditions = list(evaluation["conditions"])
    head = "".join(f"<th>{e(c)}</th>" for c in conditions)
    lines = [
        '<table class="socnav-table socnav-table1 simulated">',
        f"<caption>{evaluation['participants']} simulated participants (seed "
        f"{evaluation['seed']}, assistant {e(evaluation.get('assistant', 'default'))}) beside "
        "the paper's 15: mean (SD) over participants of their 3 trials' mean; Friedman test "
        "across the conditions with values.</caption>",
        f"<thead><tr><th>Measure</th><th></th>{head}<th>Friedman p</th></tr></thead>",
        "<tbody>",
    ]
    for name, tests in evaluation["measures"].items():
        for source, friedman in (
            ("simulated", tests["friedman"]),
            ("paper", tests.get("paper_friedman")),
        ):
            cells = []
            for c in conditions:
                v = evaluation["conditions"][c].get(name) or {}
                mean = v.get("mean" if source == "simulated" else "paper_mean")
                sd = v.get("sd" if source == "simulated" else "paper_sd")
                cells.append(
                    f"<td>{_num(mean, 2)} ({_num(sd, 2)})</td>"
                    if mean is not None
                    else f"<td>{DASH}</td>"
                )
            if source == "paper" and all(c == f"<td>{DASH}</td>" for c in cells):
                continue
            p = None if friedman is None else friedman["p"]
            p_text = e(format_p(p))
            p_cell = (
                f"<td><strong>{p_text}</strong></td>"
                if p is not None and p < SIGNIFICANT_P
                else f"<td>{p_text}</td>"
            )
            label = e(name) if source == "simulated" else ""
            lines.append(
                f'<tr class="{source}"><th>{label}</th><td>{source}</td>'
                f"{''.join(cells)}{p_cell}</tr>"
            )
    lines += ["</tbody>", "</table>"]
    return "\n".join(lines) + "\n"
