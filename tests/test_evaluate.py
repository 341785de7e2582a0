"""`socnav evaluate` (the CLI contract) and the world's standing reference."""

from __future__ import annotations

import json
from concurrent.futures import ProcessPoolExecutor
from itertools import product

import pytest
from typer.testing import CliRunner

from server.cli import app
from server.pilot.evaluate import paired_against_manual, standing_trial, summarise

MEASURES = {
    "trial_time_s",
    "path_length_m",
    "intimate_intrusions",
    "personal_intrusions",
    "robot_initiated_intimate_per_min",
    "robot_initiated_intimate_per_10m",
    "robot_initiated_personal_per_min",
    "collisions",
}


def test_the_summary_is_over_participants_of_their_trial_means():
    def trial(p: int, t: float, ok: bool = True) -> dict:
        return {
            "participant": p,
            "condition": "MC",
            "success": ok,
            "metrics": {m: t for m in MEASURES},
        }

    out = summarise([trial(0, 10), trial(0, 20), trial(0, 30), trial(1, 40, ok=False)], ("MC",))
    time = out["MC"]["trial_time_s"]
    assert time["mean"] == 30.0 and abs(time["sd"] - 14.142135623730951) < 1e-12
    assert (time["paper_mean"], time["paper_sd"]) == (41.57, 14.73)
    assert "paper_mean" not in out["MC"]["collisions"]
    assert out["MC"]["success_rate"] == 0.75 and out["MC"]["trials"] == 4


def test_the_paired_difference_is_the_condition_minus_manual_control():
    def trial(p: int, condition: str, rate: float, time_s: float) -> dict:
        metrics = {"robot_initiated_intimate_per_min": rate, "trial_time_s": time_s}
        return {"participant": p, "condition": condition, "metrics": metrics}

    # HV-T halves every participant's rate and takes 10 s longer than MC
    trials = [trial(p, "MC", 0.4 + 0.1 * p, 40.0 + p) for p in range(5)]
    trials += [trial(p, "HV-T", 0.2 + 0.05 * p, 50.0 + p) for p in range(5)]
    out = paired_against_manual(trials, ("MC", "HV-T"), seed=1)["HV-T"]
    rate, time_s = out["robot_initiated_intimate_per_min"], out["trial_time_s"]
    assert rate["mean"] == pytest.approx(-0.3) and rate["ci_high"] < 0.0 and rate["n"] == 5
    assert time_s["mean"] == pytest.approx(10.0) and time_s["ci_low"] == pytest.approx(10.0)


def test_unknown_conditions_and_presets_are_refused_by_name():
    result = CliRunner().invoke(app, ["evaluate", "--conditions", "MC,X-Y", "--json"])
    assert result.exit_code == 2
    assert "conditions: unknown condition(s) X-Y (known: MC, H, V-T, V-B, HV-T, HV-B)" in (
        result.output
    )
    result = CliRunner().invoke(app, ["evaluate", "--assistant", "fancy", "--json"])
    assert result.exit_code == 2 and "unknown assistant preset 'fancy'" in result.output
    result = CliRunner().invoke(app, ["evaluate", "--power", "10,x", "--json"])
    assert result.exit_code == 2 and "--power: not a list of whole numbers" in result.output


@pytest.mark.slow
def test_evaluate_prints_the_paper_row_beside_the_simulated_one(tmp_path):
    """Two participants, MC and HV-T: the paper's values beside each measure, the Friedman
    test per measure (with the paper's), the paired difference from MC, and the files."""
    result = CliRunner().invoke(
        app,
        [
            "evaluate",
            "--participants",
            "2",
            "--seed",
            "11",
            "--conditions",
            "MC,HV-T",
            "--json",
            "--out",
            str(tmp_path),
            "--power",
            "5,20",
        ],
    )
    assert result.exit_code == 0, result.output
    out = json.loads(result.stdout)
    assert out["participants"] == 2 and out["seed"] == 11 and out["assistant"] == "default"
    mc, hvt = out["conditions"]["MC"], out["conditions"]["HV-T"]
    assert set(mc) >= MEASURES and mc["trials"] == 6  # 3 testing trials each
    assert mc["path_length_m"]["paper_mean"] == 17.99 and mc["path_length_m"]["paper_sd"] == 1.92
    assert 10.0 < mc["path_length_m"]["mean"] < 40.0 and mc["trial_time_s"]["sd"] is not None
    assert 0.0 <= mc["success_rate"] <= 1.0
    assert "mean_disagreement" not in mc  # no assistant in manual control
    d = hvt["mean_disagreement"]
    assert (d["paper_mean"], d["paper_sd"]) == (0.30, 0.183) and 0.0 < d["mean"] < 1.0
    time_test = out["measures"]["trial_time_s"]
    assert time_test["conditions"] == ["MC", "HV-T"] and time_test["n"] == 2
    assert 0.0 <= time_test["friedman"]["p"] <= 1.0 and time_test["friedman"]["df"] == 1
    assert time_test["paper_friedman"] == {"df": 5.0, "statistic": 7.29, "p": 0.199}
    assert [(r["a"], r["b"]) for r in time_test["posthoc"]] == [("MC", "HV-T")]
    paired = out["paired_against_mc"]["HV-T"]["trial_time_s"]
    assert paired["n"] == 2 and paired["ci_low"] <= paired["mean"] <= paired["ci_high"]
    power = out["power"]
    assert power["sizes"] == [5, 20] and power["resamples"] == 1000
    assert set(power["by_measure"]["trial_time_s"]) == {"5", "20"}
    assert all(0.0 <= p <= 1.0 for p in power["by_measure"]["trial_time_s"].values())
    ref = out["standing_reference"]
    assert ref["trials"] == 12 and ref["intimate_intrusions_per_trial"] >= 0.0
    assert "evaluate [" in result.stderr and "12/24 runs" in result.stderr
    table = (tmp_path / "table1.csv").read_text().splitlines()
    assert table[0] == "measure,source,row,MC,HV-T,friedman_chi2,df,p"
    assert any(r.startswith("trial_time_s,paper,M,41.57,49.68,7.29,5.0,0.199") for r in table)
    assert "simulated participants" in (tmp_path / "table1.html").read_text()
    assert (tmp_path / "table1.png").stat().st_size > 10_000
    assert (tmp_path / "power.png").stat().st_size > 10_000  # with --power, its figure
    assert (tmp_path / "power.svg").read_text().count("<path") > 10
    assert json.loads((tmp_path / "evaluation.json").read_text()) == out


@pytest.mark.slow
def test_people_do_not_walk_into_a_robot_standing_at_its_start():
    """Both halls x 3 scenarios x 10 seeds, the robot held at its start for the paper's mean
    manual trial (41.6 s): at most 0.1 intimate entries per trial."""
    cases = list(product(("hall-a", "hall-b"), ("approach", "crossing", "random"), range(10)))
    halls, scenarios, seeds = zip(*cases, strict=True)
    with ProcessPoolExecutor(2) as pool:
        entries = list(pool.map(standing_trial, halls, scenarios, seeds, [41.6] * len(cases)))
    assert len(entries) == 60
    assert sum(entries) / len(entries) <= 0.1, entries
