"""Velocity obstacles: the vectorised test against a brute-force time sampling."""

from __future__ import annotations

import numpy as np

from assist import cones as cn


def _brute_unsafe(v, rel, apex, radius, horizon, steps=1501):
    """Enters |x - p| < R along u t, t in [0, T]; if already inside, only when approaching."""
    t = np.linspace(0.0, horizon, steps)
    out = np.zeros(v.shape[0], bool)
    for m in range(rel.shape[0]):
        u = v - apex[m]
        d = np.linalg.norm(rel[m][None, None, :] - u[:, None, :] * t[None, :, None], axis=2)
        if np.linalg.norm(rel[m]) < radius[m]:
            out |= (u @ rel[m]) > 0
        else:
            out |= (d < radius[m]).any(axis=1)
    return out


def _random_cones(rng, m, alpha=1.0, personal_apex="rvo"):
    rel = rng.uniform(-6, 6, (m, 2))
    vb = rng.uniform(-1.3, 1.3, (m, 2))
    va = rng.uniform(-1, 1, 2)
    rad = rng.uniform(0.3, 0.5, m)
    return cn.build_cones(
        np.zeros(2),
        va,
        rel,
        vb,
        rad,
        np.zeros(m, bool),
        0.3,
        1.2,
        0.45,
        alpha,
        3.0,
        personal_apex=personal_apex,
    )


def test_unsafe_masks_match_brute_force_on_random_scenes():
    rng = np.random.default_rng(3)
    for trial in range(10):
        apex_kind = ["rvo", "own_motion"][trial // 2 % 2]
        cones = _random_cones(rng, 6, alpha=[1.0, 0.5][trial % 2], personal_apex=apex_kind)
        v = rng.uniform(-1.5, 1.5, (300, 2))
        up, ui = cn.unsafe_masks(v[:, 0], v[:, 1], cones)
        bi = _brute_unsafe(v, cones.rel_pos_m, cones.apex_mps, cones.radius_intimate_m, 3.0)
        bp = bi | _brute_unsafe(
            v, cones.rel_pos_m, cones.apex_personal_mps, cones.radius_personal_m, 3.0
        )
        # sampling at 1 ms can miss grazing contacts: allow a handful of boundary cases
        assert np.count_nonzero(up != bp) <= 2
        assert np.count_nonzero(ui != bi) <= 2
        assert np.all(ui <= up)  # the intimate disc lies inside the personal one


def test_head_on_pedestrian_blocks_straight_and_allows_sidestep():
    cones = cn.build_cones(
        np.zeros(2),
        np.zeros(2),
        np.array([[4.0, 0.0]]),
        np.array([[-1.0, 0.0]]),
        np.array([0.35]),
        np.zeros(1, bool),
        0.3,
        1.2,
        0.45,
        1.0,
        3.0,
    )
    up, _ = cn.unsafe_masks(np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0]), cones)
    assert up[0] and up[1]  # driving on, or standing still (it walks into us), is unsafe
    assert not up[2]  # stepping aside at 1 m/s is safe


def test_inside_the_disc_only_approaching_is_unsafe():
    cones = cn.build_cones(
        np.zeros(2),
        np.zeros(2),
        np.array([[1.0, 0.0]]),
        np.zeros((1, 2)),
        np.array([0.35]),
        np.zeros(1, bool),
        0.3,
        1.2,
        0.45,
        1.0,
        3.0,
    )
    up, ui = cn.unsafe_masks(np.array([0.5, -0.5, 0.0]), np.array([0.0, 0.0, 0.5]), cones)
    assert list(up) == [True, False, False]
    assert list(ui) == [True, False, False]


def test_time_to_collision_head_on():
    cones = cn.build_cones(
        np.zeros(2),
        np.zeros(2),
        np.array([[5.0, 0.0]]),
        np.array([[-1.0, 0.0]]),
        np.array([0.35]),
        np.zeros(1, bool),
        0.3,
        1.2,
        0.45,
        1.0,
        3.0,
    )
    ttc = cn.time_to_collision_s(np.array([1.0, 0.0]), np.array([0.0, 2.0]), cones)
    # closing at 2 m/s from 5 m to touching at R = 0.3 + 0.35 = 0.65 m: 2.175 s
    assert abs(ttc[0] - 2.175) < 1e-9
    assert np.isinf(ttc[1])


def test_cone_edges_are_tangent_to_the_disc():
    rng = np.random.default_rng(1)
    cones = _random_cones(rng, 5)
    left, right = cn.cone_edges(cones)
    for m in range(cones.n):
        p, r = cones.rel_pos_m[m], cones.radius_personal_m[m]
        if np.linalg.norm(p) <= r:
            continue
        for e in (left[m], right[m]):
            # distance from p to the edge line through the origin equals R
            assert abs(abs(e[0] * p[1] - e[1] * p[0]) - r) < 1e-9


def test_own_motion_personal_cones_do_not_make_the_robot_flee():
    # someone walks straight at a standing robot from 3 m: with "own_motion" standing still
    # keeps personal space (it is theirs to keep), driving at them does not; with "rvo" even
    # standing still enters their personal space
    args = (
        np.zeros(2),
        np.zeros(2),
        np.array([[3.0, 0.0]]),
        np.array([[-1.0, 0.0]]),
        np.array([0.35]),
        np.zeros(1, bool),
        0.3,
        1.2,
        0.45,
        0.5,
        3.0,
    )
    own = cn.build_cones(*args, personal_apex="own_motion")
    rvo = cn.build_cones(*args, personal_apex="rvo")
    vx, vy = np.array([0.0, 1.0]), np.array([0.0, 0.0])
    assert list(cn.unsafe_masks(vx, vy, own)[0]) == [False, True]
    assert list(cn.unsafe_masks(vx, vy, rvo)[0]) == [True, True]
