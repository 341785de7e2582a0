"""The simulated participant (sim/operators/driver.py) and what it sees (perception.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim.datafile import parse_json_model
from sim.layout import load_layout
from sim.operators.driver import Driver, DriverTraits, Population, load_population
from sim.operators.perception import CameraPerception
from sim.state import DT_S, RobotState, WorldState

HFOV_RAD = math.radians(70.0)
ROBOT = RobotState(5.0, 5.0, 0.0, 0.0, 0.0, 0.3)


def _seen(people_xy, robot=ROBOT, **kw) -> list[bool]:
    state = WorldState.of(robot, people_xy, ped_radius_m=0.25)
    return CameraPerception(HFOV_RAD, **kw).visible(state).tolist()


def test_the_camera_sees_people_ahead_within_its_field_of_view_and_range():
    ahead, behind, left_edge, far_left = (8.0, 5.0), (2.0, 5.0), (8.0, 7.0), (6.0, 8.0)
    assert _seen([ahead, behind, left_edge, far_left]) == [True, False, True, False]
    assert _seen([(30.0, 5.0)], range_m=20.0) == [False]
    turned = RobotState(5.0, 5.0, math.pi, 0.0, 0.0, 0.3)  # facing -x: behind is ahead
    assert _seen([ahead, behind], robot=turned) == [False, True]


def test_a_person_partly_in_view_counts_and_one_hidden_behind_another_does_not():
    # bearing 36.5 deg: the centre is outside the 35-degree half-view, the body is not
    edge = (5.0 + 3.0 * math.cos(math.radians(36.5)), 5.0 + 3.0 * math.sin(math.radians(36.5)))
    assert _seen([edge]) == [True]
    near, hidden, beside = (7.0, 5.0), (10.0, 5.0), (10.0, 5.9)
    assert _seen([near, hidden, beside]) == [True, False, True]
    assert _seen([hidden]) == [True]


def test_trait_files_are_validated_with_the_field_named():
    good = load_population()
    assert good.name == "population" and "v_cruise_mps" in good.traits
    bad_trait = '{"name": "p", "traits": {"v_cruise": {"dist": "fixed", "mean": 0.5}}}'
    with pytest.raises(ValueError, match=r"unknown trait.*v_cruise"):
        parse_json_model(Population, bad_trait, "p.json", "population")
    bad_sd = '{"name": "p", "traits": {"v_cruise_mps": {"dist": "normal", "sd": -1}}}'
    with pytest.raises(ValueError, match=r"traits\.v_cruise_mps\.sd"):
        parse_json_model(Population, bad_sd, "p.json", "population")
    bad_mixture = '{"name": "p", "traits": {"comfort_m": {"dist": "mixture"}}}'
    with pytest.raises(ValueError, match="components"):
        parse_json_model(Population, bad_mixture, "p.json", "population")
    out_of_range = '{"name": "p", "traits": {"v_cruise_mps": {"dist": "fixed", "mean": 3}}}'
    with pytest.raises(ValueError, match="v_cruise_mps"):
        parse_json_model(Population, out_of_range, "p.json", "population").draw(
            np.random.default_rng(0)
        )
    with pytest.raises(ValueError, match="unknown population 'nobody'; known: population"):
        load_population("nobody")


def test_participants_differ_and_each_draw_is_reproducible_and_within_bounds():
    population = load_population()
    draws = [population.draw(np.random.default_rng(s)) for s in range(200)]
    assert population.draw(np.random.default_rng(3)) == draws[3]
    speeds = np.array([d.v_cruise_mps for d in draws])
    assert speeds.min() >= 0.25 and speeds.max() <= 1.0 and speeds.std() > 0.05
    detours = np.array([d.route_detour_m for d in draws])
    wide = np.mean(detours >= 2.5)  # the mixture's second component: 30 % of participants
    assert 0.2 < wide < 0.4 and np.all((detours <= 0.8) | (detours >= 2.5))


def test_a_cohort_spans_the_population_and_each_member_still_follows_it():
    from scipy.stats import ks_2samp

    population = load_population()
    cohorts = [population.draw_cohort(15, np.random.default_rng(s)) for s in range(200)]
    # every cohort: one value in each fifteenth of each trait's distribution, so the mixture's
    # 30 % component (wide detours) has 4 or 5 of the 15, never none or many
    wide = [sum(t.route_detour_m >= 2.5 for t in c) for c in cohorts]
    assert set(wide) <= {4, 5}
    speed = population.traits["v_cruise_mps"]
    for c in cohorts[:20]:
        slices = sorted(min(14, int(15 * _cdf(speed, t.v_cruise_mps))) for t in c)
        assert slices == list(range(15))
    # one member, over cohorts, is distributed as a single draw is
    first = [c[0].v_cruise_mps for c in cohorts]
    single = [population.draw(np.random.default_rng(1000 + s)).v_cruise_mps for s in range(200)]
    assert ks_2samp(first, single).pvalue > 0.01
    assert population.draw_cohort(15, np.random.default_rng(3)) == cohorts[3]
    with pytest.raises(ValueError, match="n: a cohort"):
        population.draw_cohort(0, np.random.default_rng(0))


def _cdf(d, x: float) -> float:
    """The clipped normal's cumulative probability at x (inverse of `quantile`)."""
    from statistics import NormalDist

    return NormalDist(d.mean, d.sd).cdf(x) if d.low < x < d.high else float(x >= d.high)


QUIET = DriverTraits(noise_v=0.0, noise_omega=0.0, reaction_s=0.4, stick_tau_s=0.0)


def _drive(traits: DriverTraits, people_xy, seconds: float) -> list[float]:
    """Forward speeds the driver commands at the start of hall-a, facing along its route,
    with people standing at `people_xy` (m ahead, m to the left of the robot)."""
    layout = load_layout("hall-a")
    driver = Driver(layout, traits, seed=0, hfov_rad=HFOV_RAD)
    s = layout.start
    theta = s.theta_rad
    for _ in range(20):  # face along its route: pure pursuit then steers straight
        probe = Driver(layout, traits, seed=0, hfov_rad=HFOV_RAD).route
        nominal = probe.command(WorldState.of(RobotState(s.x_m, s.y_m, theta, 0, 0, 0.3)))
        sin_alpha = nominal.omega_radps * traits.lookahead_m / (2 * nominal.v_mps)
        theta += math.asin(max(-1.0, min(1.0, sin_alpha)))
    assert abs(nominal.omega_radps) < 0.05
    robot = RobotState(s.x_m, s.y_m, theta, 0.0, 0.0, 0.3)
    c, si = math.cos(theta), math.sin(theta)
    rel = np.asarray(people_xy, float).reshape(-1, 2)
    pos = rel @ np.array([[c, si], [-si, c]]) + (s.x_m, s.y_m)
    out = []
    for tick in range(round(seconds / DT_S)):
        out.append(driver.command(WorldState.of(robot, pos, tick=tick)).v_mps)
    return out


def test_the_driver_gives_way_to_a_person_in_front_after_its_reaction_time():
    free = _drive(QUIET, [], 1.0)
    blocked = _drive(QUIET, [(1.6, 0.0)], 1.0)
    behind = _drive(QUIET, [(-1.6, 0.0)], 1.0)
    assert free[-1] > 0.2 and behind == free  # nobody in view: nothing changes
    react = round(QUIET.reaction_s / DT_S)
    assert blocked[: react - 1] == free[: react - 1]  # not yet registered
    assert blocked[-1] < 0.5 * free[-1]  # then it slows down or stops
    careless = QUIET.model_copy(update={"comfort_m": 0.0})
    assert _drive(careless, [(1.6, 0.0)], 1.0) == free  # nobody to keep away from


def test_the_driver_pushes_on_after_its_patience_runs_out():
    patient = QUIET.model_copy(update={"patience_s": 2.0})
    v = _drive(patient, [(0.9, 0.0)], 4.0)
    waiting, pushing = v[round(1.5 / DT_S)], v[round(3.5 / DT_S)]
    assert waiting < 0.05 and pushing > 0.2
