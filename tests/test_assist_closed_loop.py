"""Closed loop (a small subset of `socnav bench assist --closed-loop`): real World, real SA-RVO."""

from __future__ import annotations

import pytest

from assist.closed_loop import run_trial, summarise


@pytest.mark.slow
def test_sarvo_reaches_the_goal_without_touching_anyone_in_a_crossing_trial():
    r = run_trial("hall-a", "crossing", 0, "sarvo", time_limit_s=60.0)
    assert r["success"]
    assert r["pedestrian_collisions"] == 0 and r["obstacle_collisions"] == 0
    assert r["min_clearance_m"] > 0.0
    s = summarise([r])
    assert s["success_rate"] == 1.0 and s["collisions_per_trial"] == 0.0


@pytest.mark.slow
def test_unassisted_trial_and_unknown_controller():
    r = run_trial("hall-a", "crossing", 0, "unassisted", time_limit_s=30.0)
    assert r["success"] and 15.0 < r["time_s"] < 25.0
    with pytest.raises(ValueError, match="controller"):
        run_trial("hall-a", "crossing", 0, "bogus", time_limit_s=1.0)


@pytest.mark.slow
def test_trials_in_two_processes_give_the_same_results():
    from assist.closed_loop import run_closed_loop

    kw = dict(seeds=1, time_limit_s=30.0, controllers=("unassisted",), halls=("hall-a",))
    one = run_closed_loop(**kw, scenarios=("crossing", "random"), jobs=1)
    two = run_closed_loop(**kw, scenarios=("crossing", "random"), jobs=2)
    a, b = one["controllers"]["unassisted"], two["controllers"]["unassisted"]
    a.pop("controller_ms_mean"), b.pop("controller_ms_mean")
    assert a == b and one["failures"] == two["failures"]
