"""The signed distance field and exact polygon distances."""

from __future__ import annotations

import numpy as np

from sim.geometry import (
    distance_field,
    points_in_polygon,
    polygon_signed_distance,
    union_signed_distance,
)
from sim.layout import load_layout

SQUARE = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0]])


def test_polygon_signed_distance_exact():
    pts = np.array([[1.0, 1.0], [3.0, 1.0], [3.0, 3.0], [1.0, -0.5], [0.1, 1.0]])
    d = polygon_signed_distance(pts, SQUARE)
    np.testing.assert_allclose(d, [-1.0, 1.0, np.sqrt(2.0), 0.5, -0.1])
    assert points_in_polygon(pts, SQUARE).tolist() == [True, False, False, False, True]
    # either winding
    np.testing.assert_allclose(polygon_signed_distance(pts, SQUARE[::-1]), d)


def test_distance_field_matches_exact_distances_near_obstacles():
    for name in ("hall-a", "hall-b", "open"):
        hall = load_layout(name)
        sdf = distance_field(hall)
        pts = np.random.default_rng(1).uniform([0, 0], hall.size_m, size=(5000, 2))
        exact = union_signed_distance(pts, hall.obstacles)
        err = sdf.distance_m(pts) - exact
        near = (exact > 0.2) & (exact < 1.0)
        # underestimates (safe side) reach 2 cm on ridges between close obstacles;
        # overestimates (the unsafe side, at convex corners) stay tiny
        assert np.abs(err[near]).max() < 0.02
        assert err[near].max() < 0.0015
        assert np.abs(err).max() < 0.03


def test_gradient_points_away_from_obstacles():
    hall = load_layout("hall-a")
    sdf = distance_field(hall)
    # just east of the west wall and just north of table 9's north edge (y = 6.4)
    d, g = sdf.distance_and_gradient(np.array([[0.3, 3.0], [6.5, 6.7]]))
    np.testing.assert_allclose(d, [0.3, 0.3], atol=1e-6)
    np.testing.assert_allclose(g, [[1.0, 0.0], [0.0, 1.0]], atol=1e-6)


def test_distance_field_is_cached_per_layout():
    hall = load_layout("hall-b")
    assert distance_field(hall) is distance_field(hall)
    assert distance_field(hall).values.flags.writeable is False
