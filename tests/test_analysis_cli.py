"""`socnav analyze`: the CLI contract (summary.json keys, tables, figures, errors)."""

from __future__ import annotations

import json
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

from typer.testing import CliRunner

from server.cli import app

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "tests" / "data"
runner = CliRunner()


def analyze(*args: str) -> tuple[int, str, str]:
    result = runner.invoke(app, ["analyze", *args])
    return result.exit_code, result.stdout, result.stderr


def test_from_csv_writes_summary_tables_and_figures(tmp_path: Path) -> None:
    out = tmp_path / "out"
    code, stdout, _ = analyze(
        "--from-csv", str(DATA / "paper_like_measures.csv"),
        "--rankings", str(DATA / "paper_rankings.csv"),
        "--out", str(out),
    )  # fmt: skip
    assert code == 0, stdout
    printed = json.loads(stdout)
    summary = json.loads((out / "summary.json").read_text())
    expected = ["table1.html", "table1.csv", "table1.tex", "table2.html", "table2.csv"]
    expected += ["table2.tex", "posthoc.csv", "preference.png", "preference.svg", "report.html"]
    for name in expected:
        assert (out / name).stat().st_size > 100, name
        assert name in printed["files"]
    assert (out / "preference.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert ET.parse(out / "preference.svg").getroot().tag.endswith("svg")
    report = (out / "report.html").read_text()
    assert "socnav-table1" in report and "socnav-table2" in report
    assert '<img src="preference.svg"' in report
    assert "skill_confidence: M = 5.07" in report
    assert "cooperation: H vs V-T, V = 7.5, n = 14, p = 0.047 (significant)" in report
    for m in summary["measures"].values():
        assert {"conditions", "n", "mean", "sd", "friedman", "posthoc"} <= set(m)
        assert set(m["friedman"]) >= {"statistic", "df", "p", "kendall_w"}
        assert set(m["mean"]) == set(m["sd"]) == set(m["conditions"])
        for ph in m["posthoc"]:
            assert {"a", "b", "statistic", "p", "p_bonferroni"} <= set(ph)
    coop = summary["measures"]["cooperation"]
    assert coop["n"] == 14 and len(coop["posthoc"]) == 10
    overall = summary["rankings"]["overall_preference"]
    assert overall["borda"] == {"MC": 50, "H": 22, "V-T": 66, "V-B": 55, "HV-T": 68, "HV-B": 54}
    assert overall["order"] == ["HV-T", "V-T", "V-B", "HV-B", "MC", "H"]
    assert summary["preference_criterion"] == "overall_preference"
    assert summary["measures"]["all_equal"]["friedman"]["p"] is None  # JSON null, not NaN
    json.loads((out / "summary.json").read_text(), parse_constant=lambda c: 1 / 0)  # no NaN


def test_from_csv_without_config_knows_which_way_the_paper_measures_point(tmp_path: Path) -> None:
    """Without a config, a known measure keeps its direction: fewer intrusions are better, so
    the lowest mean is the one marked best."""
    rows = ["participant,condition,measure,value"]
    for i in range(12):
        rows += [f"p{i},MC,intimate_intrusions,{2.0 + i / 10}", f"p{i},H,intimate_intrusions,0.{i}"]
    data = tmp_path / "m.csv"
    data.write_text("\n".join(rows) + "\n")
    code, stdout, _ = analyze("--from-csv", str(data), "--out", str(tmp_path / "o"))
    assert code == 0, stdout
    m = json.loads((tmp_path / "o" / "summary.json").read_text())["measures"]["intimate_intrusions"]
    assert m["negative"] is True and m["friedman"]["p"] < 0.05
    table = (tmp_path / "o" / "table1.html").read_text()
    assert f'<td class="best"><strong>{m["mean"]["H"]:.2f}</strong></td>' in table
    assert f"<strong>{m['mean']['MC']:.2f}</strong>" not in table


def test_exact_option_changes_the_posthoc_method(tmp_path: Path) -> None:
    code, _, _ = analyze("--from-csv", str(DATA / "small_n_measures.csv"), "--out", str(tmp_path),
                         "--exact")  # fmt: skip
    assert code == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    methods = {ph["method"] for m in summary["measures"].values() for ph in m["posthoc"]}
    assert methods <= {"exact-conditional", "none"} and "exact-conditional" in methods
    assert summary["options"]["exact"] is True


def test_config_orders_conditions_and_labels(tmp_path: Path) -> None:
    config = tmp_path / "analysis.json"
    config.write_text(json.dumps({
        "conditions": ["HV-B", "HV-T", "V-B", "V-T", "H", "MC"],
        "measures": {"path_length_m": {"label": "Path length", "unit": "m", "negative": True}},
        "criteria_labels": {"overall_preference": "Overall Preference"},
    }))  # fmt: skip
    code, stdout, _ = analyze(
        "--from-csv", str(DATA / "paper_like_measures.csv"),
        "--rankings", str(DATA / "paper_rankings.csv"),
        "--config", str(config), "--out", str(tmp_path / "o"),
    )  # fmt: skip
    assert code == 0, stdout
    summary = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert summary["conditions"] == ["HV-B", "HV-T", "V-B", "V-T", "H", "MC"]
    assert next(iter(summary["measures"])) == "path_length_m"
    assert "Path length (m)$^-$" in (tmp_path / "o" / "table1.tex").read_text()
    assert "Overall Preference" in (tmp_path / "o" / "table2.html").read_text()


def test_rankings_only_with_figure_options(tmp_path: Path) -> None:
    rankings = str(DATA / "paper_rankings.csv")
    code, stdout, _ = analyze("--rankings", rankings, "--out", str(tmp_path), "--all-figures",
                              "--preference-criterion", "helpfulness")  # fmt: skip
    assert code == 0, stdout
    assert (tmp_path / "table2.tex").exists() and not (tmp_path / "table1.tex").exists()
    files = json.loads(stdout)["files"]
    assert "preference.svg" in files and "ranks_intent_understanding.png" in files
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["preference_criterion"] == "helpfulness"
    code, _, stderr = analyze("--rankings", rankings, "--out", str(tmp_path),
                              "--preference-criterion", "fun")  # fmt: skip
    assert code == 2 and "'fun' is not a criterion" in stderr


def test_bad_input_fails_with_the_line(tmp_path: Path) -> None:
    bad = tmp_path / "bad.csv"
    bad.write_text("participant,condition,measure,value\np,A,x,1\np,B,x,oops\n")
    code, _, stderr = analyze("--from-csv", str(bad), "--out", str(tmp_path / "o"))
    assert code == 2
    assert "bad.csv line 3, column 'value'" in stderr
    assert not (tmp_path / "o").exists()


def test_sources_are_exclusive(tmp_path: Path) -> None:
    code, _, stderr = analyze("--out", str(tmp_path))
    assert code == 2 and "--from-csv" in stderr
    code, _, stderr = analyze("--study", "demo", "--from-csv", "x.csv", "--out", str(tmp_path))
    assert code == 2 and "not both" in stderr


def test_study_errors_are_clear(tmp_path: Path, monkeypatch) -> None:
    """--study goes through server.analysis.from_db.load_study (the database loader)."""
    from server.db.engine import upgrade

    monkeypatch.setenv("DATABASE_URL", f"sqlite:///{tmp_path / 'empty.db'}")
    code, _, stderr = analyze("--study", "demo", "--out", str(tmp_path / "o"))
    assert code == 2 and "is it migrated" in stderr
    url = f"sqlite:///{tmp_path / 'migrated.db'}"
    upgrade(url)
    monkeypatch.setenv("DATABASE_URL", url)
    code, _, stderr = analyze("--study", "no-such-study", "--out", str(tmp_path / "o"))
    assert code == 2 and "no study named 'no-such-study'" in stderr
    assert not (tmp_path / "o").exists()


def test_socnav_script_runs_analyze(tmp_path: Path) -> None:
    exe = Path(sys.executable).parent / "socnav"
    proc = subprocess.run(
        [str(exe), "analyze", "--from-csv", str(DATA / "r_examples_measures.csv"),
         "--out", str(tmp_path)],
        capture_output=True, text=True, cwd=ROOT, timeout=120,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["measures"]["rounding_times"]["n"] == 22
