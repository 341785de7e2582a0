"""Layouts and scenarios: the packaged files, validation errors that name the field."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from sim.geometry import distance_field
from sim.layout import list_layouts, load_layout, parse_layout
from sim.paths import path_length_m, shortest_path
from sim.scenario import list_scenarios, load_scenario, parse_scenario, spawn


def test_packaged_layouts_and_scenarios():
    assert {"hall-a", "hall-b", "open"} <= set(list_layouts())
    assert {"approach", "crossing", "random", "none"} <= set(list_scenarios())


@pytest.mark.parametrize("name", ["hall-a", "hall-b"])
def test_halls_have_tables_between_start_and_goal(name):
    hall = load_layout(name)
    w, h = hall.size_m
    assert 18 <= w <= 22 and 10 <= h <= 14
    start = np.array([hall.start.x_m, hall.start.y_m])
    goal = np.array([hall.goal.x_m, hall.goal.y_m])
    assert 15.0 <= np.linalg.norm(goal - start) <= 18.0
    sdf = distance_field(hall)
    assert sdf.segment_clearance_m(start, goal) < 0.0  # the straight line hits a table
    path = shortest_path(hall, start, goal, clearance_m=0.45)
    assert path.shape[0] > 2  # so the shortest path bends around tables
    assert path_length_m(path) < 1.15 * np.linalg.norm(goal - start)
    assert all(t.height_m == pytest.approx(0.75) for t in hall.tables)


def test_both_halls_share_start_and_goal_but_not_tables():
    a, b = load_layout("hall-a"), load_layout("hall-b")
    assert a.start == b.start and a.goal == b.goal and a.goal_radius_m == b.goal_radius_m
    centres = {
        name: {tuple(np.mean(t.polygon, axis=0)) for t in load_layout(name).tables}
        for name in ("hall-a", "hall-b")
    }
    assert centres["hall-a"] != centres["hall-b"]
    assert load_layout("open").tables == ()


def _layout_doc() -> dict:
    return json.loads(load_layout("hall-a").model_dump_json())


def test_layout_errors_name_the_field():
    doc = _layout_doc()
    doc["goal_radius_m"] = -1
    with pytest.raises(ValueError, match="goal_radius_m"):
        parse_layout(json.dumps(doc), "bad.json")
    doc = _layout_doc()
    doc["tables"][0]["polygon"] = [[0, 0], [1, 1]]
    with pytest.raises(ValueError, match="polygon"):
        parse_layout(json.dumps(doc))
    doc = _layout_doc()
    doc["stat"] = doc.pop("start")
    with pytest.raises(ValueError, match="stat"):
        parse_layout(json.dumps(doc))


def test_scenario_errors_name_the_field():
    good = json.loads(load_scenario("crossing").model_dump_json(by_alias=True))
    bad = dict(good, desired_speed_mps=[1.4, 0.9])
    with pytest.raises(ValueError, match="desired_speed_mps"):
        parse_scenario(json.dumps(bad), "bad.json")
    bad = json.loads(json.dumps(good))
    bad["flows"][0]["units"] = [1, 4]
    with pytest.raises(ValueError, match="units"):
        parse_scenario(json.dumps(bad))
    bad = json.loads(json.dumps(good))
    bad["social_force"] = {"force_factor_socail": 2.0}
    with pytest.raises(ValueError, match="force_factor_socail"):
        parse_scenario(json.dumps(bad))
    with pytest.raises(ValueError, match="unknown scenario"):
        load_scenario("nope")


@pytest.mark.parametrize("layout", ["hall-a", "hall-b"])
@pytest.mark.parametrize("scenario", ["approach", "crossing", "random"])
def test_scenarios_spawn_8_to_14_people_with_groups_clear_of_everything(layout, scenario):
    hall = load_layout(layout)
    crowd = spawn(load_scenario(scenario), hall, seed=5)
    assert 8 <= crowd.n <= 14
    sizes = np.bincount(crowd.group[crowd.group >= 0])
    assert len(sizes) >= 2 and set(sizes.tolist()) <= {2, 3}
    d = distance_field(hall).distance_m(crowd.pos_m) - crowd.radius_m
    assert d.min() > 0.2
    gaps = np.linalg.norm(crowd.pos_m[:, None] - crowd.pos_m[None], axis=2)
    gaps += np.eye(crowd.n) * 9
    assert (gaps - crowd.radius_m[:, None] - crowd.radius_m[None]).min() > 0.1
    start = np.array([hall.start.x_m, hall.start.y_m])
    assert np.linalg.norm(crowd.pos_m - start, axis=1).min() > 1.5
    # everyone starts moving along a route that loops (people keep walking)
    assert np.all(np.linalg.norm(crowd.vel_mps, axis=1) > 0.5)
    assert all(len(r) >= 2 for r in crowd.routes)


def test_same_seed_same_crowd_other_seed_other_crowd():
    sc, hall = load_scenario("random"), load_layout("hall-b")
    a, b, c = spawn(sc, hall, 1), spawn(sc, hall, 1), spawn(sc, hall, 2)
    assert np.array_equal(a.pos_m, b.pos_m) and np.array_equal(
        a.desired_speed_mps, b.desired_speed_mps
    )
    assert all(np.array_equal(x, y) for x, y in zip(a.routes, b.routes, strict=True))
    assert not np.array_equal(a.pos_m, c.pos_m)


def test_approach_walks_towards_the_robot_and_crossing_across_its_route():
    hall = load_layout("hall-a")
    route = np.array([hall.goal.x_m - hall.start.x_m, hall.goal.y_m - hall.start.y_m])
    route /= np.linalg.norm(route)
    approach = spawn(load_scenario("approach"), hall, 3)
    heading = approach.vel_mps / np.linalg.norm(approach.vel_mps, axis=1)[:, None]
    assert np.mean(heading @ route < -0.5) > 0.5  # most walk head-on towards the start
    crossing = spawn(load_scenario("crossing"), hall, 3)
    heading = crossing.vel_mps / np.linalg.norm(crossing.vel_mps, axis=1)[:, None]
    assert np.mean(np.abs(heading @ route) < math.cos(math.radians(45))) > 0.5
