"""Closed loop (a small subset of `socnav bench assist --closed-loop`): real World, real SA-RVO."""

from __future__ import annotations

import math

import numpy as np
import pytest

from assist.params import AssistParams
from assist.sarvo import Assistant
from server.bench.closed_loop import run_trial, summarise
from server.bench.orca import OrcaController
from server.trial.episode import Episode
from sim.layout import load_layout
from sim.state import DT_S, Command
from tests.assist_helpers import make_state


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
    r = run_trial("hall-a", "crossing", 0, "unassisted", time_limit_s=120.0)
    assert r["success"] and 25.0 < r["time_s"] < 90.0
    with pytest.raises(ValueError, match="controller"):
        run_trial("hall-a", "crossing", 0, "bogus", time_limit_s=1.0)


@pytest.mark.slow
def test_trials_in_two_processes_give_the_same_results():
    from server.bench.closed_loop import run_closed_loop

    kw = dict(seeds=1, time_limit_s=20.0, controllers=("unassisted",), halls=("hall-a",))
    one = run_closed_loop(**kw, scenarios=("crossing", "random"), jobs=1)
    two = run_closed_loop(**kw, scenarios=("crossing", "random"), jobs=2)
    a, b = one["controllers"]["unassisted"], two["controllers"]["unassisted"]
    a.pop("controller_ms_mean"), b.pop("controller_ms_mean")
    assert a == b and one["failures"] == two["failures"]


@pytest.mark.slow
def test_the_standing_reference_holds_the_robot_at_its_start_for_the_given_time():
    from server.bench.closed_loop import standing_reference

    r = standing_reference("hall-a", "approach", 1, 18.0)
    assert abs(r["seconds"] - 18.0) < 1e-9
    assert r["personal_intrusions"] >= r["intimate_intrusions"] >= 0
    none = standing_reference("hall-a", "none", 0, 5.0)
    assert none["intimate_intrusions"] == 0 and none["personal_intrusions"] == 0


@pytest.mark.slow
def test_closed_loop_from_a_first_seed_with_scenarios_and_the_standing_reference():
    from server.bench.closed_loop import run_closed_loop, run_trial

    out = run_closed_loop(
        seeds=1,
        first_seed=3,
        time_limit_s=90.0,
        controllers=("unassisted",),
        halls=("hall-a",),
        scenarios=("approach", "crossing"),
        jobs=1,
    )
    assert out["first_seed"] == 3 and out["seeds"] == 1
    un = out["controllers"]["unassisted"]
    assert set(un["by_scenario"]) == {"approach", "crossing"}
    alone = run_trial("hall-a", "crossing", 3, "unassisted", time_limit_s=90.0)
    assert alone["success"]
    crossing = un["by_scenario"]["crossing"]
    assert crossing["trials"] == 1
    assert crossing["intimate_intrusions_per_trial"] == alone["intimate_intrusions"]
    assert crossing["time_to_goal_s_median"] == alone["time_s"]
    ref = out["standing_reference"]
    assert ref["trials"] == 2 and set(ref["by_scenario"]) == {"approach", "crossing"}
    expected = 1.0 - ref["intimate_intrusions_per_trial"] / un["intimate_intrusions_per_trial"]
    assert abs(ref["intimate_reduction"] - expected) < 1e-12


def test_rates_are_normalised_by_exposure_and_paired_by_seed():
    from server.bench.closed_loop import paired

    def trial(seed: int, intimate: int, robot: int, time_s: float, path_m: float) -> dict:
        return {
            "seed": seed, "intimate_intrusions": intimate, "robot_initiated_intimate": robot,
            "time_s": time_s, "path_length_m": path_m, "personal_intrusions": 0,
            "pedestrian_collisions": 0, "obstacle_collisions": 0, "success": True,
            "controller_ms_mean": 1.0,
        }  # fmt: skip

    # the assisted trials last twice as long with the same counts: half the rate per minute
    base = [trial(s, 2, 1, 60.0, 20.0) for s in range(5)]
    slow = [trial(s, 2, 1, 120.0, 20.0) for s in range(5)]
    s = summarise(slow)
    assert s["intimate_per_min"] == 1.0 and s["robot_initiated_intimate_per_min"] == 0.5
    assert s["intimate_per_10m"] == 1.0 and s["time_s_mean_all_trials"] == 120.0
    p = paired(slow, base)
    assert p["seeds"] == 5
    assert p["intimate_per_min"]["difference"] == -1.0
    assert p["intimate_per_min"]["ci95"] == [-1.0, -1.0]
    assert p["time_s_mean_all_trials"]["difference"] == 60.0


def _orca_reaches_the_goal(params: AssistParams, time_limit_s: float) -> bool:
    """ORCA drives hall-a without people for an operator who steers straight at the goal,
    through the middle row of tables."""
    lay = load_layout("hall-a")

    def at_the_goal(state):
        r = state.robot
        err = math.atan2(lay.goal.y_m - r.y_m, lay.goal.x_m - r.x_m) - r.theta_rad
        return Command(0.8, max(-1.0, min(1.0, 2.0 * math.atan2(math.sin(err), math.cos(err)))))

    ep = Episode(lay, "none", 0, params=params, assistant=False, operator=at_the_goal)
    ep.start(include_current=True)
    orca = OrcaController(Assistant(lay, params), ep.state.n_pedestrians)
    for _ in range(round(time_limit_s / DT_S)):
        if ep.step(orca.command(ep.state, ep.u_op)).ended is not None:
            break
    return bool(ep.state.goal_reached)


@pytest.mark.slow
def test_orca_follows_sarvos_goal_path_around_a_table_the_operator_points_at():
    # the goal path alone (no deadlock escape) takes it round the table
    assert _orca_reaches_the_goal(AssistParams(stuck_after_s=None), 30.0)
    assert _orca_reaches_the_goal(AssistParams(), 30.0)
    # with the operator's command as its only preference it stands at the table
    assert not _orca_reaches_the_goal(AssistParams(w3=0.0, stuck_after_s=None), 30.0)


def test_orca_escapes_a_table_corner_as_sarvo_does():
    # hall-b, at table-1's north-west corner, pushed on into it (tests/test_assist_escape.py)
    pose, push = (4.25, 3.31, 0.396), Command(1.0, -0.05)
    p = AssistParams()
    orca = OrcaController(Assistant(load_layout("hall-b"), p), 0)
    none = np.zeros((0, 2))
    n = round(p.stuck_after_s / DT_S)
    cmds = [
        orca.command(make_state(pose, (0.0, 0.0), none, none, t_s=k * DT_S, tick=k), push)
        for k in range(n + 30)
    ]
    assert all(c.v_mps == 0.0 and c.omega_radps == 0.0 for c in cmds[: n - 1])
    # it turns left, towards the goal path north of the table
    assert all(c.omega_radps > 0.3 for c in cmds[n + 1 :])
