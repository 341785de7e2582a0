"""The SA-RVO decision on hand-made and random scenes (the issue's "done when" properties)."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from assist_helpers import make_state, random_crowd

from assist import cones as cn
from assist.params import AssistParams, parse_params
from assist.sarvo import Assistant
from assist.static_filter import StaticFilter
from sim.geometry import union_signed_distance
from sim.layout import load_layout
from sim.robot import unicycle_step
from sim.state import Command


def _cones_for(a: Assistant, state, decision):
    """The cones the decision had to respect, rebuilt from the state and detected groups."""
    p = a.params
    r = state.robot
    d = p.control_point_offset_m
    origin = np.array([r.x_m + d * math.cos(r.theta_rad), r.y_m + d * math.sin(r.theta_rad)])
    g = a.last_groups
    use = g.radius_m <= p.group_max_radius_m  # the group regions (streams are not)
    pos = np.vstack([state.ped_pos_m, g.centre_m[use]])
    vel = np.vstack([state.ped_vel_mps, g.velocity_mps[use]])
    rad = np.concatenate([state.ped_radius_m, g.radius_m[use]])
    vax, vay = a.velocity_map.world(r.v_mps, r.omega_radps, r.theta_rad)
    return cn.build_cones(
        origin,
        np.array([float(vax), float(vay)]),
        pos,
        vel,
        rad,
        np.zeros(pos.shape[0], bool),
        p.robot_radius_m,
        p.personal_margin_m,
        p.intimate_margin_m + p.intimate_buffer_m,
        p.alpha,
        p.cone_horizon_s,
        p.fallback_buffer_m,
        p.personal_horizon_s,
        p.personal_apex,
    )


def test_no_pedestrians_and_no_goal_term_gives_the_operators_command():
    a = Assistant(load_layout("open"), AssistParams(w3=0.0))
    rng = np.random.default_rng(0)
    for _ in range(30):
        u = Command(float(rng.uniform(-0.5, 1.0)), float(rng.uniform(-1.5, 1.5)))
        a.reset()
        d = a.decide(make_state((10.0, 6.0, float(rng.uniform(-3, 3)))), u)
        assert d.v_opt == u
        assert d.force == (0.0, 0.0)
        assert d.tier == "personal" and d.disagreement == 0.0 and not d.guidance_visible
    # a smoothly varying command over consecutive ticks (w2 active) is followed as well
    a.reset()
    for k in range(120):
        u = Command(0.8 + 0.2 * math.sin(k / 20), 1.2 * math.sin(k / 15))
        d = a.decide(make_state((10.0, 6.0, 0.0), t_s=k / 60), u)
        assert (
            abs(d.v_opt.v_mps - u.v_mps) < 1e-9 and abs(d.v_opt.omega_radps - u.omega_radps) < 1e-9
        )
        assert d.force == (0.0, 0.0)


def test_v_opt_is_outside_every_cone_of_its_tier_on_random_scenes():
    layout = load_layout("open")
    rng = np.random.default_rng(42)
    tiers = set()
    for trial in range(60):
        a = Assistant(layout)
        n = int(rng.integers(1, 25))
        pos, vel = random_crowd(rng, n)
        robot = (float(rng.uniform(6, 14)), float(rng.uniform(3, 9)), float(rng.uniform(-3, 3)))
        rv = (float(rng.uniform(0, 1)), float(rng.uniform(-1, 1)))
        state = make_state(robot, rv, pos, vel)
        # keep the robot out of the pedestrians' bodies (a contact is not a scene to judge)
        if np.min(np.linalg.norm(pos - np.array(robot[:2]), axis=1)) < 0.7:
            continue
        u = Command(float(rng.uniform(0, 1)), float(rng.uniform(-1.5, 1.5)))
        d = a.decide(state, u)
        tiers.add(d.tier)
        cones = _cones_for(a, state, d)
        vx, vy = a.velocity_map.world(d.v_opt.v_mps, d.v_opt.omega_radps, robot[2])
        up, ui = cn.unsafe_masks(np.array([float(vx)]), np.array([float(vy)]), cones)
        all_vx, all_vy = a.velocity_map.world(*a.candidate_commands, robot[2])
        any_p, any_i = cn.unsafe_masks(np.asarray(all_vx), np.asarray(all_vy), cones)
        if d.tier == "personal":
            assert not up[0], trial
        elif d.tier == "intimate":
            assert any_p.all(), trial  # no candidate kept personal space
            assert not ui[0], trial
        else:
            assert any_i.all(), trial
    assert {"personal", "intimate"} <= tiers


def test_statically_unsafe_commands_are_never_chosen():
    layout = load_layout("hall-a")
    p = AssistParams()
    a = Assistant(layout, p)
    sf = StaticFilter(
        lambda pts: union_signed_distance(pts, layout.obstacles),
        p.robot_radius_m,
        p.static_horizon_s,
        p.static_step_s,
        p.accel_mps2,
        p.alpha_accel_radps2,
    )
    rng = np.random.default_rng(7)
    checked = 0
    for _ in range(80):
        # poses around the middle row of tables, heading anywhere, driving at them
        x, y = float(rng.uniform(5.0, 15.5)), float(rng.uniform(4.6, 7.4))
        th = float(rng.uniform(-math.pi, math.pi))
        if union_signed_distance(np.array([[x, y]]), layout.obstacles)[0] < 0.45:
            continue
        rv = (float(rng.uniform(0, 1)), 0.0)
        a.reset()
        d = a.decide(make_state((x, y, th), rv), Command(1.0, 0.0))
        exact = sf.clearance_m(
            (x, y, th),
            rv,
            np.array([d.v_opt.v_mps]),
            np.array([d.v_opt.omega_radps]),
            np.array([0]),
            np.array([0]),
        )
        any_safe = sf.clearance_m(
            (x, y, th),
            rv,
            *a.candidate_commands,
            np.arange(a.n_candidates),
            np.arange(a.n_candidates),
        )
        if (any_safe >= p.static_margin_m + 0.01).any():
            assert exact[0] >= p.static_margin_m - 0.01, (x, y, th)
            checked += 1
    assert checked > 40


def test_facing_a_table_up_close_the_assistant_refuses_to_drive_on():
    a = Assistant(load_layout("hall-a"))
    # table-9 spans x 5.6..7.4, y 5.6..6.4; robot 0.5 m west of it, heading east at 0.5 m/s
    d = a.decide(make_state((4.8, 6.0, 0.0), (0.5, 0.0)), Command(1.0, 0.0))
    assert d.v_opt.v_mps < 0.5 or abs(d.v_opt.omega_radps) > 0.5
    assert d.force[0] < 0.0 or abs(d.force[1]) > 0.0


def test_w2_reduces_tick_to_tick_changes_of_v_opt():
    layout = load_layout("open")

    def total_change(w2: float) -> float:
        a = Assistant(layout, AssistParams(w2=w2))
        rng = np.random.default_rng(5)
        base_pos = np.array([[7.0, 6.3], [8.0, 5.2], [9.5, 6.8], [6.5, 7.5]])
        base_vel = np.array([[-0.8, 0.0], [-0.5, 0.3], [-0.3, -0.4], [0.0, -0.6]])
        prev, change = None, 0.0
        for k in range(150):
            pos = base_pos + base_vel * (k / 60 % 1.0) + rng.normal(0, 0.05, base_pos.shape)
            vel = base_vel + rng.normal(0, 0.15, base_vel.shape)  # tracker jitter
            d = a.decide(
                make_state((3.0, 6.0, 0.0), (0.8, 0.0), pos, vel, t_s=k / 60), Command(1.0, 0.0)
            )
            if prev is not None:
                change += math.hypot(
                    d.v_opt.v_mps - prev.v_mps, (d.v_opt.omega_radps - prev.omega_radps) / 1.5
                )
            prev = d.v_opt
        return change

    smooth, rough = total_change(0.5), total_change(0.0)
    assert smooth < 0.8 * rough, (smooth, rough)


def _drive(a: Assistant, ped_pos, ped_vel, goal_xy, seconds=10.0, start=(3.0, 6.0, 0.0)):
    """Integrate the unicycle executing v_opt; the operator heads straight for goal_xy."""
    x, y, th = start
    v = w = 0.0
    pos = np.asarray(ped_pos, float).copy()
    vel = np.asarray(ped_vel, float)
    track = []
    dt = 1 / 60
    for k in range(int(seconds * 60)):
        err = math.atan2(goal_xy[1] - y, goal_xy[0] - x) - th
        err = (err + math.pi) % (2 * math.pi) - math.pi
        u = Command(1.0, max(-1.5, min(1.5, 2.0 * err)))
        d = a.decide(make_state((x, y, th), (v, w), pos, vel, t_s=k * dt, tick=k), u)
        v = v + max(-dt, min(dt, d.v_opt.v_mps - v))
        w = w + max(-3 * dt, min(3 * dt, d.v_opt.omega_radps - w))
        x, y, th = unicycle_step(x, y, th, v, w, dt)
        pos = pos + vel * dt
        track.append((x, y, pos.copy()))
    return track


def _crosses(track, i: int, j: int) -> bool:
    """Did the robot pass between members i and j (cross the segment joining them)?"""
    for (x0, y0, p0), (x1, y1, _p1) in itertools.pairwise(track):
        a, b = p0[i], p0[j]
        ab = b - a
        d1 = ab[0] * (y0 - a[1]) - ab[1] * (x0 - a[0])
        d2 = ab[0] * (y1 - a[1]) - ab[1] * (x1 - a[0])
        if d1 * d2 < 0:
            t = np.dot(np.array([x0, y0]) - a, b - a) / np.dot(b - a, b - a)
            if 0.0 <= t <= 1.0:
                return True
    return False


def _min_disc_clearance(track, i: int, j: int) -> float:
    """Smallest distance (m) from the robot to the segment joining members i and j."""
    best = np.inf
    for x, y, p in track:
        a, b = p[i], p[j]
        t = np.clip(np.dot(np.array([x, y]) - a, b - a) / np.dot(b - a, b - a), 0.0, 1.0)
        best = min(best, float(np.linalg.norm(np.array([x, y]) - (a + t * (b - a)))))
    return best


def test_a_standing_group_is_not_cut_through():
    # two people 2.8 m apart: the gap is wide enough to pass individually at the intimate tier
    # (1.4 m from each centre > 0.3 + 0.35 + 0.45), but they are a group (SPENCER: < 3 m)
    ped = np.array([[8.0, 4.6], [8.0, 7.4]])
    a = Assistant(load_layout("open"))
    track = _drive(a, ped, np.zeros((2, 2)), (16.0, 6.0), seconds=10)
    assert a.last_groups is not None and a.last_groups.n == 1
    assert not _crosses(track, 0, 1)
    assert _min_disc_clearance(track, 0, 1) > 1.0
    # control: with only intimate-space cones around the members and no group detection, the
    # same drive does go through the gap
    loose = Assistant(
        load_layout("open"),
        AssistParams(group_distance_m=0.5, personal_margin_m=0.45, intimate_buffer_m=0.0),
    )
    assert _crosses(_drive(loose, ped, np.zeros((2, 2)), (16.0, 6.0), seconds=10), 0, 1)


def test_a_walking_group_crossing_ahead_is_not_cut_through():
    # a pair walking north across the robot's way, 2.6 m apart: the robot lets them pass
    ped = np.array([[7.5, 1.5], [7.5, 4.1]])
    vel = np.array([[0.0, 0.8], [0.0, 0.8]])
    a = Assistant(load_layout("open"))
    track = _drive(a, ped, vel, (17.0, 6.0), seconds=14)
    assert not _crosses(track, 0, 1)
    assert track[-1][0] > 9.0  # and it got on its way


def test_force_is_clamped_and_points_from_v_pref_to_v_opt():
    a = Assistant(load_layout("open"), AssistParams(kp_n=50.0, force_max_n=3.0))
    rng = np.random.default_rng(11)
    seen = 0
    for _ in range(40):
        pos, vel = random_crowd(rng, 8, centre=(8.0, 6.0), spread=(3, 2))
        a.reset()
        d = a.decide(make_state((4.0, 6.0, 0.0), (0.8, 0.0), pos, vel), Command(1.0, 0.0))
        f = np.array(d.force)
        e = np.array([(d.v_opt.v_mps - 1.0) / 1.0, d.v_opt.omega_radps / 1.5])
        assert np.linalg.norm(f) <= 3.0 + 1e-9
        if np.linalg.norm(e) > 1e-9:
            seen += 1
            assert abs(np.linalg.norm(f) - min(3.0, 50.0 * np.linalg.norm(e))) < 1e-9
            assert (
                np.dot(f, e) > 0 and abs(f[0] * e[1] - f[1] * e[0]) < 1e-9
            )  # parallel, same sense
    assert seen > 5


def test_parameters_are_validated_with_the_field_named():
    with pytest.raises(ValueError, match="w1"):
        parse_params({"w1": -1})
    with pytest.raises(ValueError, match="bogus"):
        parse_params({"bogus": 1})
    with pytest.raises(ValueError, match="intimate_margin_m"):
        parse_params({"intimate_margin_m": 2.0})
    assert AssistParams().n_grid_candidates + 3 >= 600


def test_the_velocity_space_draws_the_cones_of_the_tier_used_with_their_apex():
    """In the personal tier the picture's apexes are the personal cones' (with "own_motion":
    the person's velocity without its approach), not the intimate cones' RVO apex."""
    state = make_state((3.0, 6.0, 0.0), (0.8, 0.0), [[7.0, 6.0]], [[-1.0, 0.0]])
    for apex, expected in (("own_motion", [0.0, 0.0]), ("rvo", [-0.1, 0.0])):
        a = Assistant(load_layout("open"), AssistParams(personal_apex=apex))
        d = a.decide(state, Command(0.8, 0.0))
        assert d.tier == "personal"
        # head-on at -1 m/s straight towards the robot: own_motion removes all of it;
        # rvo: (1 - 0.5) * 0.8 + 0.5 * (-1.0) = -0.1 along x
        assert np.allclose(d.velocity_space.apex_mps[0], expected, atol=0.02), apex


def test_decision_fields_and_velocity_space():
    a = Assistant(load_layout("open"))
    state = make_state((3.0, 6.0, 0.0), (0.8, 0.0), [[6.0, 6.1]], [[-1.0, 0.0]])
    d = a.decide(state, Command(1.0, 0.0))
    assert d.candidates == a.n_candidates >= 600
    assert 0 < d.safe_candidates <= d.candidates
    assert d.operator_path.shape == d.guidance_path.shape == (31, 2)
    assert np.allclose(d.operator_path[0], [3.0, 6.0])
    assert abs(d.operator_path[-1][0] - 6.0) < 1e-9  # 1 m/s straight for 3 s
    vs = d.velocity_space
    assert vs is not None and vs.apex_mps.shape == (1, 2) and vs.safe_mps.shape[1] == 2
    assert d.v_opt != d.u_op and d.guidance_visible
