"""The world facade: Freight limits, command timeout, contacts, determinism."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim.robot import FREIGHT
from sim.state import DT_S, Command
from sim.world import World

EPS = 1e-9


def test_velocity_and_acceleration_limits_hold_on_every_step():
    world = World()
    state = world.reset("open", "none", seed=0)
    prev_v, prev_w = 0.0, 0.0
    commands = [Command(5.0, 10.0)] * 90 + [Command(-5.0, -10.0)] * 120 + [Command(0.7, 0.2)] * 60
    for cmd in commands:
        state = world.step(cmd)
        r = state.robot
        assert -FREIGHT.v_reverse_max_mps - EPS <= r.v_mps <= FREIGHT.v_forward_max_mps + EPS
        assert abs(r.omega_radps) <= FREIGHT.omega_max_radps + EPS
        assert abs(r.v_mps - prev_v) <= FREIGHT.accel_max_mps2 * DT_S + EPS
        assert abs(r.omega_radps - prev_w) <= FREIGHT.alpha_max_radps2 * DT_S + EPS
        prev_v, prev_w = r.v_mps, r.omega_radps
    # it did reach the caps (so the checks above were not vacuous)
    world.reset("open", "none", seed=0)
    vs = [world.step(Command(5.0, 10.0)).robot for _ in range(90)]
    assert vs[-1].v_mps == pytest.approx(1.0) and vs[-1].omega_radps == pytest.approx(1.5)
    assert vs[29].v_mps == pytest.approx(30 * DT_S)  # 1 m/s^2 ramp


def test_reverse_is_capped_at_half_a_metre_per_second():
    world = World()
    world.reset("open", "none", seed=0)
    for _ in range(120):
        state = world.step(Command(-3.0, 0.0))
    assert state.robot.v_mps == pytest.approx(-0.5)


def test_unicycle_motion_matches_the_commanded_arc():
    world = World()
    s0 = world.reset("open", "none", seed=0)
    for _ in range(120):  # ramp up and hold 0.5 m/s, 0.5 rad/s
        state = world.step(Command(0.5, 0.5))
    # on a circle of radius v / omega = 1 m: speed from positions equals v
    prev = (state.robot.x_m, state.robot.y_m, state.robot.theta_rad)
    state = world.step(Command(0.5, 0.5))
    chord = math.hypot(state.robot.x_m - prev[0], state.robot.y_m - prev[1])
    arc = 0.5 * DT_S
    assert chord == pytest.approx(arc, rel=1e-3)
    dth = (state.robot.theta_rad - prev[2] + math.pi) % (2 * math.pi) - math.pi
    assert dth == pytest.approx(0.5 * DT_S)
    assert s0.robot.radius_m == pytest.approx(0.30)


def test_command_holds_for_a_quarter_second_then_stops():
    world = World()
    world.reset("open", "none", seed=0)
    cmd = Command(0.8, 0.0)
    states = [world.step(cmd)] + [world.step(None) for _ in range(40)]
    held = [s.command == cmd for s in states]
    # the command of tick 0 is 0.25 s old at tick 15: held up to and including it
    assert all(held[:16]) and not any(held[16:])
    assert all(s.command == Command(0.0, 0.0) for s in states[16:])
    v = [s.robot.v_mps for s in states]
    assert v[15] > v[14] > 0 and v[-1] < v[20] < v[16]
    # a fresh command resets the timeout
    assert world.step(cmd).command == cmd


def test_contacts_are_reported_for_walls_and_pedestrians():
    world = World()
    world.reset("open", "none", seed=0)
    # drive west into the west wall (start at x = 1.5 facing east: turn around first)
    seen = set()
    for _ in range(600):
        state = world.step(Command(-0.5, 0.0))
        seen |= {(c.kind, c.other_id) for c in state.contacts}
    assert ("obstacle", "wall-west") in seen
    assert state.robot.x_m == pytest.approx(0.30, abs=0.02)  # pressed against it, not through


def test_robot_pushes_into_a_pedestrian_and_reports_it():
    from sim.pedestrians import CrowdSpec

    crowd = CrowdSpec(
        pos_m=np.array([[4.0, 6.0]]),
        vel_mps=np.zeros((1, 2)),
        radius_m=np.array([0.3]),
        desired_speed_mps=np.array([1.0]),
        group=np.array([-1]),
        routes=(np.array([[4.0, 6.0]]),),
    )
    from sim.pedestrians import SocialForceParams
    from sim.scenario import load_scenario

    ignores_robot = load_scenario("none").model_copy(
        update={"social_force": SocialForceParams(robot_force_factor=0.0)}
    )
    world = World()
    world.reset("open", ignores_robot, seed=0, crowd=crowd)
    kinds = set()
    for _ in range(400):
        kinds |= {(c.kind, c.other_id) for c in world.step(Command(1.0, 0.0)).contacts}
    assert ("pedestrian", "0") in kinds


def _run(seed: int, layout: str = "hall-a", scenario: str = "crossing", ticks: int = 400):
    world = World()
    states = [world.reset(layout, scenario, seed)]
    rng = np.random.default_rng(123)
    for _ in range(ticks):
        states.append(world.step(Command(rng.uniform(-0.5, 1.0), rng.uniform(-1.5, 1.5))))
    return states


def _bytes(states) -> bytes:
    parts = []
    for s in states:
        r = s.robot
        parts.append(np.array([r.x_m, r.y_m, r.theta_rad, r.v_mps, r.omega_radps]).tobytes())
        parts.append(s.ped_pos_m.tobytes() + s.ped_vel_mps.tobytes())
    return b"".join(parts)


def test_same_seed_and_commands_give_bit_identical_states():
    a, b = _run(7), _run(7)
    assert _bytes(a) == _bytes(b)
    assert _bytes(_run(8)) != _bytes(a)


def test_state_snapshots_are_read_only():
    state = World().reset("hall-b", "approach", seed=1)
    with pytest.raises(ValueError):
        state.ped_pos_m[0, 0] = 1.0
    assert state.ped_ids.tolist() == list(range(state.n_pedestrians))


def test_step_before_reset_is_an_error():
    with pytest.raises(RuntimeError):
        World().step(Command())


def test_goal_reached_flag():
    world = World()
    world.reset("open", "none", seed=0)
    state = None
    for _ in range(60 * 25):
        state = world.step(Command(1.0, 0.0))
        if state.goal_reached:
            break
    assert state is not None and state.goal_reached
    assert math.hypot(state.robot.x_m - 18.5, state.robot.y_m - 6.0) <= 0.5
