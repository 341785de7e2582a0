"""Long-format measures, CSV loading with errors naming line/column, and the config."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from server.analysis.config import ConfigError, load_config, parse_config
from server.analysis.dataset import (
    DatasetError,
    read_measures_csv,
    read_rankings_csv,
)
from server.analysis.measures import MeasureError, Observation, cell_means, measure_matrices
from server.analysis.summary import build_summary

DATA = Path(__file__).resolve().parent / "data"


def obs(p: str, c: str, m: str, v: float) -> Observation:
    return Observation(p, c, m, v)


def test_cell_means_average_trials_and_skip_missing() -> None:
    rows = [obs("p", "A", "t", 1.0), obs("p", "A", "t", 2.0), obs("p", "A", "t", math.nan)]
    rows += [obs("p", "B", "t", math.nan)]
    means = cell_means(rows)
    assert means[("p", "A", "t")] == 1.5
    assert math.isnan(means[("p", "B", "t")])


@pytest.mark.parametrize(
    ("values", "r_mean"),
    [  # R 4.2.2: sprintf("%.17g", mean(c(...))); a naive sum / 3 differs in the last bit
        ([35.4, 63.9, 60.6], 53.299999999999997),
        ([56.1, 61.5, 33.8], 50.466666666666669),
        ([31.1, 63.4, 47.3], 47.266666666666666),
        ([60.5, 30.1, 47.8], 46.133333333333333),
    ],
)
def test_cell_means_equal_r_mean_to_the_bit(values: list[float], r_mean: float) -> None:
    assert sum(values) / 3 != r_mean
    assert cell_means([obs("p", "A", "t", v) for v in values])[("p", "A", "t")] == r_mean


def test_applicable_conditions_come_from_data() -> None:
    summary = build_summary(read_measures_csv(DATA / "paper_like_measures.csv"))
    m = summary["measures"]
    assert m["helpfulness"]["conditions"] == ["MC", "H", "V-T", "V-B", "HV-T", "HV-B"]
    assert m["intent_understanding"]["conditions"] == ["H", "V-T", "V-B", "HV-T", "HV-B"]
    assert m["force_anticipation"]["conditions"] == ["H", "HV-T", "HV-B"]
    assert m["force_anticipation"]["friedman"]["df"] == 2
    assert m["cooperation"]["n"] == 14 and m["cooperation"]["dropped"] == ["P03"]
    assert m["helpfulness"]["n"] == 15 and m["helpfulness"]["dropped"] == ["P16"]
    assert len(m["helpfulness"]["posthoc"]) == 15
    assert len(m["force_anticipation"]["posthoc"]) == 3
    assert m["all_equal"]["friedman"]["statistic"] is None
    assert "tied" in m["all_equal"]["note"]


def test_means_and_sd_use_the_complete_participants() -> None:
    rows = [obs("p1", "A", "x", 1.0), obs("p1", "B", "x", 3.0), obs("p2", "A", "x", 2.0)]
    rows += [obs("p2", "B", "x", 7.0), obs("p3", "A", "x", 100.0)]  # p3 lacks B: dropped
    m = build_summary(rows)["measures"]["x"]
    assert m["n"] == 2 and m["n_participants"] == 3
    assert m["mean"] == {"A": 1.5, "B": 5.0}
    assert m["sd"]["B"] == pytest.approx(np.std([3.0, 7.0], ddof=1))


def test_single_participant_and_single_condition() -> None:
    one = build_summary([obs("p", c, "x", v) for c, v in zip("ABC", [3.0, 1.0, 2.0], strict=True)])
    m = one["measures"]["x"]
    assert m["n"] == 1 and m["sd"] == {"A": None, "B": None, "C": None}
    assert m["friedman"]["statistic"] == pytest.approx(2.0)
    single = build_summary([obs("p", "A", "y", 1.0), obs("q", "A", "y", 2.0)])["measures"]["y"]
    assert single["friedman"]["p"] is None and single["posthoc"] == []
    assert "2 conditions" in single["note"]


def test_config_mapping_sets_conditions_and_rejects_other_values() -> None:
    config = parse_config(
        {"conditions": ["B", "A", "C"], "measures": {"fa": {"conditions": ["A", "C"]}}}
    )
    rows = [obs("p", c, "fa", 1.0) for c in "AC"] + [obs("p", c, "h", 2.0) for c in "ABC"]
    matrices = {m.measure: m for m in measure_matrices(rows, config)}
    assert matrices["fa"].conditions == ["A", "C"]
    assert build_summary(rows, config=config)["conditions"] == ["B", "A", "C"]
    bad = [*rows, Observation("p", "B", "fa", 3.0, "m.csv line 9")]
    with pytest.raises(MeasureError, match=r"m.csv line 9.*'fa' does not apply to condition 'B'"):
        measure_matrices(bad, config)
    ok = [*rows, Observation("p", "B", "fa", math.nan, "m.csv line 9")]  # missing is fine
    assert measure_matrices(ok, config)
    unseen = parse_config({"measures": {"fa": {"conditions": ["A", "C", "D"]}}})
    summary = build_summary(rows, config=unseen)  # D has no data: every participant dropped
    assert summary["conditions"] == ["A", "C", "B", "D"]
    assert summary["measures"]["fa"]["n"] == 0 and summary["measures"]["fa"]["dropped"] == ["p"]


def write(tmp_path: Path, text: str, name: str = "m.csv") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def test_measures_csv_accepts_bom_extra_columns_and_missing(tmp_path: Path) -> None:
    path = write(
        tmp_path,
        "\ufeffparticipant,trial,condition,measure,value\np1,1,A,x,1.5\n\np1,2,A,x,NA\np1,3,B,x,\n",
    )
    rows = read_measures_csv(path)
    assert [(r.condition, r.value) for r in rows[:1]] == [("A", 1.5)]
    assert math.isnan(rows[1].value) and math.isnan(rows[2].value)
    assert rows[2].where == "m.csv line 5"


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("participant,condition,value\np,A,1\n", r"line 1: missing column\(s\) measure"),
        ("participant,condition,measure,value\np,A,x,1\np,B,x,abc\n", r"line 3, column 'value'"),
        ("participant,condition,measure,value\np,A,,1\n", r"line 2, column 'measure': empty"),
        ("participant,condition,measure,value\n,A,x,1\n", r"line 2, column 'participant'"),
        ("participant,condition,measure,value\np,A,x,inf\n", "not finite"),
        ("participant,condition,measure,value\n", "no data rows"),
        ("participant,condition,measure,value\np,A,x,1,9\n", "more fields"),
    ],
)
def test_measures_csv_errors_name_line_and_column(tmp_path: Path, text: str, message: str) -> None:
    with pytest.raises(DatasetError, match=message):
        read_measures_csv(write(tmp_path, text))


@pytest.mark.parametrize("rank", ["0", "1.5", "first", ""])
def test_rankings_csv_rejects_bad_ranks(tmp_path: Path, rank: str) -> None:
    path = write(tmp_path, f"participant,criterion,condition,rank\np,o,A,1\np,o,B,{rank}\n")
    with pytest.raises(DatasetError, match=r"line 3, column 'rank'"):
        read_rankings_csv(path)


def test_rankings_csv_reads_entries(tmp_path: Path) -> None:
    path = write(tmp_path, "participant,criterion,condition,rank\np,o,A,2\np,o,B,1.0\n")
    assert [(e.condition, e.rank) for e in read_rankings_csv(path)] == [("A", 2), ("B", 1)]


def test_config_errors_name_the_field(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"measures.fa.negative"):
        parse_config({"measures": {"fa": {"negative": "maybe"}}})
    with pytest.raises(ConfigError, match=r"measures.fa.colour.*Extra inputs"):
        parse_config({"measures": {"fa": {"colour": "red"}}})
    with pytest.raises(ConfigError, match="listed twice"):
        parse_config({"conditions": ["A", "A"]})
    toml = write(tmp_path, 'conditions = ["A", "B"]\n[measures.x]\nnegative = true\n', "c.toml")
    assert load_config(toml).measures["x"].negative is True
    with pytest.raises(ConfigError, match="not valid json"):
        load_config(write(tmp_path, "{", "c.json"))


def test_empty_condition_is_a_participant_level_measure() -> None:
    """Skill confidence is asked once per participant: M, SD and n over participants."""
    summary = build_summary(read_measures_csv(DATA / "paper_like_measures.csv"))
    skill = summary["participant_measures"]["skill_confidence"]
    values = [5, 6, 4, 7, 5, 3, 6, 5, 4, 6, 5, 7, 4, 5, 4]
    assert skill["n"] == 15
    assert skill["mean"] == pytest.approx(76 / 15)
    assert skill["sd"] == pytest.approx(np.std(values, ddof=1))
    assert "skill_confidence" not in summary["measures"]
    assert "" not in summary["conditions"]


def test_a_measure_with_and_without_condition_is_an_error() -> None:
    rows = [obs("p", "A", "x", 1.0), obs("p", "B", "x", 2.0)]
    rows.append(Observation("p", "", "x", 3.0, "m.csv line 4"))
    with pytest.raises(MeasureError, match=r"m.csv line 4: measure 'x' has rows with and without"):
        build_summary(rows)
