"""Writing a whole analysis to a directory: summary.json, the tables, the figures, report.html.

The one place that turns a summary into files, used by `socnav analyze` (and by the dashboard,
which can also render the tables from summary.json itself).
"""

from __future__ import annotations

import html
import json
import re
from pathlib import Path
from typing import Any

from server.analysis.figures import rank_distribution_figure
from server.analysis.tables import format_p, table1_html, table2_html, write_tables


def slug(name: str) -> str:
    """A file-name-safe form of a criterion name."""
    return re.sub(r"[^A-Za-z0-9]+", "_", name).strip("_").lower() or "criterion"


def report_html(summary: dict[str, Any], figures: list[str]) -> str:
    """A self-contained page with Table I, Table II and the figures (linked SVG files)."""
    parts = [
        "<!doctype html>",
        '<html lang="en"><head><meta charset="utf-8"><title>socnav analysis</title>',
        "<style>body{font-family:sans-serif;margin:2em}table{border-collapse:collapse;"
        "margin:1em 0}td,th{border-bottom:1px solid #ccc;padding:.2em .6em;text-align:center}"
        "tr.sd td{color:#656565}caption{caption-side:top;text-align:left;margin-bottom:.4em}"
        "</style></head><body>",
        "<h1>Analysis</h1>",
    ]
    if summary["measures"]:
        parts += ["<h2>Table I</h2>", table1_html(summary)]
        parts.append("<h3>Post-hoc Wilcoxon signed-rank tests, Bonferroni p &lt; 0.1</h3><ul>")
        for m in summary["measures"].values():
            for ph in m["posthoc"]:
                if ph["significance"]:
                    pair = f"{m['label']}: {ph['a']} vs {ph['b']}"
                    text = f"{html.escape(pair)}, V = {ph['statistic']:g}, n = {ph['n']}, "
                    text += f"{format_p(ph['p_bonferroni'])} ({ph['significance']})"
                    parts.append(f"<li>{text}</li>")
        parts.append("</ul><p>All comparisons: posthoc.csv.</p>")
    if summary.get("participant_measures"):
        parts.append("<h2>Measures taken once per participant</h2><ul>")
        for m in summary["participant_measures"].values():
            mean = "NA" if m["mean"] is None else f"{m['mean']:.2f}"
            sd = "NA" if m["sd"] is None else f"{m['sd']:.2f}"
            parts.append(
                f"<li>{html.escape(m['label'])}: M = {mean}, SD = {sd} (n = {m['n']})</li>"
            )
        parts.append("</ul>")
    if summary["rankings"]:
        parts += ["<h2>Table II</h2>", table2_html(summary)]
    for name in figures:
        parts.append(f'<figure><img src="{html.escape(name)}" alt="{html.escape(name)}"></figure>')
    parts.append("</body></html>")
    return "\n".join(parts) + "\n"


def write_report(
    summary: dict[str, Any], out_dir: Path, *, all_figures: bool = False
) -> list[Path]:
    """Write every output of an analysis into `out_dir` (created); returns the paths.

    Figures: preference.{png,svg} for summary["preference_criterion"]; ranks_<criterion> for
    every criterion with `all_figures`, or when there is no preference criterion.
    summary["files"] is set to the names written (summary.json last).
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    files = write_tables(summary, out_dir)
    preference = summary["preference_criterion"]
    for criterion, ranking in summary["rankings"].items():
        if all_figures or not preference:
            files += rank_distribution_figure(ranking, out_dir / f"ranks_{slug(criterion)}")
    if preference:
        ranking = summary["rankings"][preference]
        files += rank_distribution_figure(
            ranking, out_dir / "preference", title=f"Distribution of {ranking['label']} ranking"
        )
    svgs = [p.name for p in files if p.suffix == ".svg"]
    report = out_dir / "report.html"
    report.write_text(report_html(summary, svgs), encoding="utf-8")
    files.append(report)
    summary_path = out_dir / "summary.json"
    summary["files"] = [*sorted(p.name for p in files), "summary.json"]
    text = json.dumps(summary, indent=2, allow_nan=False)
    summary_path.write_text(text + "\n", encoding="utf-8")
    return [*files, summary_path]
