"""Shared builders for the assistant's tests: hand-made WorldState snapshots."""

from __future__ import annotations

import numpy as np

from sim.state import Command, RobotState, WorldState, frozen_array


def make_state(
    robot: tuple[float, float, float] = (3.0, 6.0, 0.0),
    robot_vel: tuple[float, float] = (0.0, 0.0),
    ped_pos: np.ndarray | list | None = None,
    ped_vel: np.ndarray | list | None = None,
    ped_radius: float = 0.35,
    ped_ids: np.ndarray | list | None = None,
    t_s: float = 0.0,
    tick: int = 0,
) -> WorldState:
    """A snapshot with the robot at `robot` (x, y, theta) and pedestrians as given."""
    pos = np.zeros((0, 2)) if ped_pos is None else np.asarray(ped_pos, float).reshape(-1, 2)
    n = pos.shape[0]
    vel = np.zeros((n, 2)) if ped_vel is None else np.asarray(ped_vel, float).reshape(n, 2)
    ids = np.arange(n) if ped_ids is None else np.asarray(ped_ids)
    return WorldState(
        tick=tick,
        t_s=t_s,
        robot=RobotState(robot[0], robot[1], robot[2], robot_vel[0], robot_vel[1], 0.30),
        command=Command(*robot_vel),
        ped_ids=frozen_array(ids, np.int64),
        ped_pos_m=frozen_array(pos),
        ped_vel_mps=frozen_array(vel),
        ped_radius_m=frozen_array(np.full(n, ped_radius)),
        ped_group=frozen_array(np.full(n, -1), np.int64),
        contacts=(),
        goal_reached=False,
    )


def random_crowd(rng: np.random.Generator, n: int, centre=(10.0, 6.0), spread=(4.0, 3.0)):
    """(pos, vel) of n pedestrians scattered around `centre`, walking at up to 1.3 m/s."""
    pos = np.column_stack(
        [
            rng.uniform(centre[0] - spread[0], centre[0] + spread[0], n),
            rng.uniform(centre[1] - spread[1], centre[1] + spread[1], n),
        ]
    )
    ang = rng.uniform(-np.pi, np.pi, n)
    spd = rng.uniform(0.0, 1.3, n)
    return pos, np.column_stack([spd * np.cos(ang), spd * np.sin(ang)])
