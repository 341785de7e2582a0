"""The simulated participant (sim.operators.human.Operator) gets out of a spot that holds it.

Held at the same spot again and again, it backs up for longer each time and then takes
another way round the spot; a robot that merely moves slowly is not taken for held.
"""

from __future__ import annotations

import numpy as np

from server.trial.episode import Episode
from sim.layout import Obstacle, load_layout
from sim.operators.driver import DriverTraits
from sim.operators.human import Observation, Operator, OperatorParams
from sim.paths import path_length_m, point_at
from sim.robot import axes_to_command
from sim.state import Command

QUIET = DriverTraits(noise_v=0.0, noise_omega=0.0)
GAP_BLOCK = Obstacle(
    id="moved-table", polygon=((9.6, 5.3), (10.4, 5.3), (10.4, 6.7), (9.6, 6.7)), height_m=0.75
)
"""A table standing in hall-b's middle gap between the centre tables at x = 10 m."""
AT_THE_GAP = dict(x_m=9.3, y_m=5.93, theta_rad=0.0, omega_radps=0.0)
"""The robot just west of that gap, facing it."""


def _telemetry(ep: Episode) -> dict:
    r = ep.state.robot
    return dict(
        t_s=ep.state.t_s,
        x_m=r.x_m,
        y_m=r.y_m,
        theta_rad=r.theta_rad,
        v_mps=r.v_mps,
        omega_radps=r.omega_radps,
    )


def _backups(op: Operator, v_mps: float, until_s: float, in_view: tuple = ()) -> list[float]:
    """The robot at the gap, its pose never changing while it reports `v_mps` and the
    camera shows `in_view`: the lengths (s) of the operator's spells of backing up."""
    spells, start = [], None
    for i in range(round(until_s * 10)):
        t = i / 10
        obs = Observation(t_s=t, v_mps=v_mps, in_view=in_view, **AT_THE_GAP)
        op.perceive(obs, Command())
        backing = op.command(t).v_mps < 0
        if backing and start is None:
            start = t
        elif not backing and start is not None:
            spells.append(round(t - start, 1))
            start = None
    return spells


def test_an_operator_held_in_a_gap_its_map_shows_open_takes_another_way():
    """hall-b's middle gap is closed in the world and open on the operator's map: it drives
    into the table, backs up, and after a few tries goes round through another gap."""
    hall = load_layout("hall-b")
    world_hall = hall.model_copy(update={"tables": (*hall.tables, GAP_BLOCK)})
    ep = Episode(world_hall, "none", 0, assistant=False)
    op = Operator(hall, OperatorParams(QUIET), seed=1)
    ep.start()
    last = Command()
    for n in range(60 * 150):
        if n % 20 == 0:
            op.perceive(Observation.from_telemetry(_telemetry(ep)), last)
        cmd = None
        if n % 6 == 0:
            last = op.command(ep.state.t_s)
            cmd = axes_to_command(*op.axes(last))
        if ep.step(cmd).ended is not None:
            break
    assert ep.ended == "goal", f"stuck at {ep.state.robot} after {ep.t_s:.0f} s"
    assert op.detours >= 1 and op.recoveries >= 3


def test_held_again_at_the_same_spot_it_backs_up_longer_then_takes_another_way():
    """Pressing against something (forward speed reported, no motion)."""
    op = Operator(load_layout("hall-b"), OperatorParams(QUIET), seed=1)
    spells = _backups(op, v_mps=0.3, until_s=34.0)
    assert spells[:4] == [1.0, 2.0, 3.0, 3.0]
    assert op.detours == 1
    route = op.driver.route
    assert route.via_xy, "no detour point"
    # The new way does not lead through the gap it could not get through.
    path = route.follower.path
    s_m = np.linspace(0.0, path_length_m(path), 400)
    x, y = np.array([point_at(path, s) for s in s_m]).T
    assert not np.any((abs(x - 10.0) < 0.4) & (abs(y - 6.0) < 0.7))


def test_a_slow_robot_is_not_taken_for_held():
    """No speed reported (its commands reach it late) and nobody near: each recovery is the
    brief one, and the route stays."""
    op = Operator(load_layout("hall-b"), OperatorParams(QUIET), seed=1)
    spells = _backups(op, v_mps=0.0, until_s=34.0)
    assert spells[:4] == [1.0, 1.0, 1.0, 1.0]
    assert op.detours == 0 and not op.driver.route.via_xy


def test_someone_standing_in_the_way_holds_it():
    """Nobody can pass (someone coming the other way through the gap keeps their distance
    from the robot, and it gives way to them): held, as against a table."""
    op = Operator(load_layout("hall-b"), OperatorParams(QUIET), seed=1)
    person = ((9.9, 5.93, 0.0, 0.0, 0.3),)
    assert _backups(op, v_mps=0.0, until_s=28.0, in_view=person)[:3] == [1.0, 2.0, 3.0]
