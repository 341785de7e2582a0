"""Trial metrics on hand-made trajectories (DESIGN.md "Trial metrics")."""

from __future__ import annotations

import itertools
import math
from types import SimpleNamespace

import numpy as np
import pytest

from sim import metrics as m
from sim.metrics import Trajectory

DT = 1.0 / 60.0


def _traj(clearance: np.ndarray, t=None, **kw) -> Trajectory:
    """Robot at the origin, still; pedestrian k on the x axis at the given clearance."""
    c = np.atleast_2d(np.asarray(clearance, dtype=float))
    if c.shape[0] == 1 and c.shape[1] > 1 and np.ndim(clearance) == 1:
        c = c.T
    n_t, n = c.shape
    t = np.arange(n_t) * DT if t is None else np.asarray(t)
    pos = np.zeros((n_t, n, 2))
    pos[:, :, 0] = c + 0.3 + 0.25
    defaults = dict(
        t_s=t,
        robot_xy_m=np.zeros((n_t, 2)),
        robot_theta_rad=np.zeros(n_t),
        robot_v_mps=np.zeros(n_t),
        robot_radius_m=0.3,
        ped_pos_m=pos,
        ped_radius_m=np.full(n, 0.25),
    )
    defaults.update(kw)
    return Trajectory(**defaults)


def test_one_approach_is_one_intrusion_of_each_band():
    c = np.concatenate([np.linspace(3.0, 0.3, 120), np.linspace(0.3, 3.0, 120)])
    traj = _traj(c)
    assert m.intrusions(traj, m.INTIMATE_M) == 1
    assert m.intrusions(traj, m.PERSONAL_M) == 1
    assert m.min_clearance_m(traj) == pytest.approx(0.3)


def test_jitter_at_the_threshold_counts_once_but_a_real_exit_counts_again():
    jitter = 0.45 + 0.04 * np.sin(np.linspace(0, 20 * np.pi, 300))  # within the 0.1 m band
    c = np.concatenate([[2.0], jitter, [2.0], [0.3], [2.0]])
    counts = m.entry_events(c[:, None], m.INTIMATE_M)
    assert counts.tolist() == [2]  # the jittering entry, then one more after leaving


def test_entries_are_counted_per_pedestrian():
    a = np.concatenate([np.full(10, 2.0), np.full(10, 0.2), np.full(10, 2.0), np.full(10, 0.2)])
    b = np.concatenate([np.full(20, 0.2), np.full(20, 2.0)])  # inside from the first sample
    c = np.full(40, 5.0)
    traj = _traj(np.stack([a, b, c], axis=1))
    assert m.entry_events(m.clearances_m(traj), m.INTIMATE_M).tolist() == [2, 1, 0]
    assert m.intrusions(traj, m.INTIMATE_M) == 3


def _wandering(n_peds: int = 6, seconds: float = 60.0) -> Trajectory:
    """A smooth 60 Hz trajectory of pedestrians weaving around a robot."""
    t = np.arange(0, seconds, DT)
    rng = np.random.default_rng(4)
    f = rng.uniform(0.05, 0.3, size=n_peds)
    ph = rng.uniform(0, 2 * np.pi, size=n_peds)
    # clearance oscillating between about 0.1 and 2.5 m at walking speeds
    clear = 1.3 + 1.2 * np.sin(2 * np.pi * f[None] * t[:, None] + ph[None])
    return _traj(clear, t=t)


def test_intrusion_counts_do_not_change_between_60_and_20_hz():
    traj = _wandering()
    for thr in (m.INTIMATE_M, m.PERSONAL_M):
        at60 = m.entry_events(m.clearances_m(traj), thr)
        at20 = m.entry_events(m.clearances_m(traj.subsample(3)), thr)
        assert at60.sum() > 10
        assert at60.tolist() == at20.tolist()
    # seconds in the bands agree to within a sample period or so
    b60, b20 = m.seconds_in_bands(traj), m.seconds_in_bands(traj.subsample(3))
    for key in b60:
        assert b60[key] == pytest.approx(b20[key], abs=0.2)


def test_seconds_in_bands_on_a_staircase():
    # 1 s at 0.2 (intimate), 2 s at 0.8 (personal), 1 s at 2.0 (social), 1 s at 5 (none)
    c = np.repeat([0.2, 0.8, 2.0, 5.0], [60, 120, 60, 61])
    bands = m.seconds_in_bands(_traj(c))
    assert bands["intimate_s"] == pytest.approx(1.0)
    assert bands["personal_s"] == pytest.approx(2.0)
    assert bands["social_s"] == pytest.approx(1.0)


def test_collisions_are_rising_edges_per_pedestrian_and_obstacle():
    seq = [
        set(),
        {"pedestrian:1"},
        {"pedestrian:1"},
        set(),
        {"pedestrian:1", "obstacle:table-2"},
        {"pedestrian:1", "obstacle:table-2", "pedestrian:4"},
        {"obstacle:table-2"},
    ]
    traj = _traj(np.full(len(seq), 5.0), contacts=tuple(frozenset(s) for s in seq))
    assert m.collisions(traj) == {
        "collisions": 4,
        "pedestrian_collisions": 3,
        "obstacle_collisions": 1,
    }


def test_collisions_without_a_contact_list_come_from_clearance():
    c = np.array([1.0, 0.0, -0.01, 0.5, 0.005, 1.0])
    assert m.collisions(_traj(c))["pedestrian_collisions"] == 2


def test_path_length_trial_time_and_irregularity():
    square = np.array([[0, 0], [1, 0], [1, 1], [0, 1], [0, 0]], dtype=float)
    theta = np.array([0.0, 0.0, math.pi / 2, math.pi, -math.pi / 2])
    reached = np.array([False, False, False, True, True])
    traj = _traj(
        np.full(5, 5.0),
        t=np.array([0.0, 1.0, 2.0, 3.5, 4.0]),
        robot_xy_m=square,
        robot_theta_rad=theta,
        goal_reached=reached,
    )
    assert m.path_length_m(traj) == pytest.approx(4.0)
    assert m.trial_time_s(traj) == pytest.approx(3.5)
    assert m.path_irregularity_rad_per_m(traj) == pytest.approx(1.5 * math.pi / 4.0)
    assert m.trial_time_s(_traj(np.full(5, 5.0))) is None


def test_mean_disagreement_is_normalised_per_axis():
    u_op = np.array([[1.0, 0.0], [0.5, 1.5]])
    u_opt = np.array([[0.5, 0.75], [0.5, -1.5]])
    traj = _traj(np.full(2, 5.0), u_op=u_op, u_opt=u_opt)
    expected = (math.hypot(0.5, 0.5) + 2.0) / 2
    assert m.mean_disagreement(traj) == pytest.approx(expected)
    assert m.mean_disagreement(_traj(np.full(2, 5.0), u_op=u_op)) is None


def test_min_time_to_collision_head_on():
    # robot at the origin driving +x at 1 m/s; pedestrian at 5.55 m (clearance 5) walking
    # towards it at 1 m/s: they touch after 2.5 s
    traj = _traj(
        np.array([5.0]),
        t=np.array([0.0]),
        robot_v_mps=np.array([1.0]),
        ped_vel_mps=np.array([[[-1.0, 0.0]]]),
    )
    assert m.min_time_to_collision_s(traj) == pytest.approx(2.5)
    moving_away = _traj(np.array([5.0]), t=np.array([0.0]), ped_vel_mps=np.array([[[1.0, 0.0]]]))
    assert m.min_time_to_collision_s(moving_away) is None


def test_steering_reversals():
    t = np.linspace(0, 3, 600)
    sine = 0.5 * np.sin(2 * np.pi * t)  # three periods: six turning points after the first
    assert m.steering_reversals(sine) == 6
    assert m.steering_reversals(0.05 * np.sin(2 * np.pi * t)) == 0  # below the gap
    assert m.steering_reversals(np.linspace(-1, 1, 50)) == 0
    u_op = np.stack([np.zeros_like(t), sine], axis=1)
    traj = _traj(np.full(t.shape[0], 5.0), t=t * 20, u_op=u_op)  # 60 s long
    assert m.steering_reversal_rate_per_min(traj) == pytest.approx(6.0)


def test_from_samples_matches_the_recorded_fields():
    samples = [
        SimpleNamespace(
            t_s=k * DT,
            x_m=0.1 * k,
            y_m=0.0,
            theta_rad=0.0,
            v_mps=0.5,
            u_v_mps=0.5,
            u_omega_radps=0.0,
            vopt_v_mps=0.4,
            vopt_omega_radps=0.0,
            ped_pos_m=np.array([[3.0 - 0.1 * k, 0.0]], dtype=np.float32),
            ped_vel_mps=np.zeros((1, 2), dtype=np.float32),
        )
        for k in range(20)
    ]
    traj = Trajectory.from_samples(
        samples, ped_radius_m=np.array([0.25]), goal_xy_m=(1.5, 0.0), goal_radius_m=0.2
    )
    out = m.trial_metrics(traj)
    assert out["path_length_m"] == pytest.approx(1.9)
    assert out["mean_disagreement"] == pytest.approx(0.1)
    assert out["intimate_intrusions"] == 1 and out["personal_intrusions"] == 1
    assert out["trial_time_s"] == pytest.approx(13 * DT)
    assert out["min_clearance_m"] == pytest.approx(-0.55, abs=1e-6)  # centres meet at k = 15


def test_trajectory_from_world_states():
    from sim.state import Command
    from sim.world import World

    world = World()
    states = [world.reset("hall-a", "crossing", 2)]
    for _ in range(120):
        states.append(world.step(Command(0.8, 0.0)))
    traj = Trajectory.from_states(states, u_opt=[(0.8, 0.0)] * len(states))
    out = m.trial_metrics(traj)
    assert out["path_length_m"] == pytest.approx(
        sum(
            math.dist((a.robot.x_m, a.robot.y_m), (b.robot.x_m, b.robot.y_m))
            for a, b in itertools.pairwise(states)
        )
    )
    assert out["mean_disagreement"] == pytest.approx(
        np.mean([abs(s.command.v_mps - 0.8) for s in states])
    )
