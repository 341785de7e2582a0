"""The world facade: `reset(layout, scenario, seed)` and `step(command)` at a fixed dt.

    world = World()
    state = world.reset("hall-a", "crossing", seed=7)
    while not state.goal_reached:
        state = world.step(Command(0.8, 0.0))      # or step(None): no new command this tick

One step: the command (held until it is `command_timeout_s` old, then zero) is clamped to the
Freight's velocity limits and rate-limited by its acceleration limits; pedestrians choose their
velocities by social force (the robot is one of the agents they avoid); pymunk moves every body
and resolves contacts with walls, tables and each other; a read-only WorldState comes back.
The same layout, scenario, seed and command sequence give bit-identical states.
"""

from __future__ import annotations

import math

import numpy as np

from sim.geometry import distance_field, polygon_edges, segments_distance
from sim.layout import Layout, load_layout
from sim.pedestrians import Crowd, CrowdSpec, SocialForceParams
from sim.physics import Physics
from sim.robot import FREIGHT, RobotLimits, limit_command, unicycle_step
from sim.scenario import Scenario, load_scenario, spawn
from sim.state import DT_S, Command, Contact, RobotState, WorldState, frozen_array

_ZERO = Command(0.0, 0.0)
ROBOT_CONTACT_DEPTH_M = 0.004
"""How far the robot may press into a wall or table (so that the contact registers)."""
CONTACT_TOLERANCE_M = 0.005
"""Bodies closer than this (edge to edge) count as touching in `WorldState.contacts`."""
_SDF_MARGIN_M = 0.002
"""Covers the distance field's bilinear error at convex corners (below a millimetre)."""


class World:
    """One simulated trial. Not thread-safe; create one per session."""

    def __init__(self, limits: RobotLimits = FREIGHT) -> None:
        self.limits = limits
        self._state: WorldState | None = None

    # -- reset -----------------------------------------------------------------------------
    def reset(
        self,
        layout: str | Layout,
        scenario: str | Scenario,
        seed: int,
        crowd: CrowdSpec | None = None,
    ) -> WorldState:
        """Start a new trial: robot at the layout's start pose, pedestrians from the scenario.

        `crowd` replaces the scenario's spawned crowd (benchmarks and tests); the scenario's
        social force parameters still apply.
        """
        self.layout = load_layout(layout) if isinstance(layout, str) else layout
        self.scenario = load_scenario(scenario) if isinstance(scenario, str) else scenario
        self.seed = int(seed)
        spec = crowd if crowd is not None else spawn(self.scenario, self.layout, self.seed)
        params: SocialForceParams = self.scenario.social_force
        sdf = distance_field(self.layout)
        self._sdf = sdf
        edges = [polygon_edges(o.vertices()) for o in self.layout.obstacles]
        self._edges = np.vstack(edges) if edges else np.zeros((0, 4))
        self._edge_start = np.cumsum([0] + [len(e) for e in edges[:-1]]).astype(np.intp)
        self._obstacle_ids = [o.id for o in self.layout.obstacles]
        self.crowd = Crowd(spec, params, sdf, self.limits.radius_m)
        start = self.layout.start
        self._pose = (start.x_m, start.y_m, start.theta_rad)
        self._v = 0.0
        self._omega = 0.0
        self._robot_vel = np.zeros(2)
        self._ped_pos = np.array(spec.pos_m, dtype=np.float64)
        self._ped_vel = np.array(spec.vel_mps, dtype=np.float64)
        self.physics = Physics(
            self.layout,
            np.array(self._pose[:2]),
            self.limits.radius_m,
            self._ped_pos,
            spec.radius_m,
        )
        n = spec.n
        self._ids = frozen_array(np.arange(n), np.int64)
        self._radius = frozen_array(spec.radius_m)
        self._group = frozen_array(spec.group, np.int64)
        self._tick = 0
        self._command = _ZERO
        self._command_tick = -(10**9)
        self._timeout_ticks = self.limits.command_timeout_s / DT_S + 1e-9
        self._state = self._snapshot(_ZERO, ())
        return self._state

    # -- step ------------------------------------------------------------------------------
    def step(self, command: Command | None = None) -> WorldState:
        """Advance one tick of DT_S. `None` keeps the last command until it times out."""
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        if command is not None:
            self._command = command
            self._command_tick = self._tick
        active = self._command if self._tick - self._command_tick <= self._timeout_ticks else _ZERO
        v, w = limit_command(active, self._v, self._omega, DT_S, self.limits)
        x, y, th = self._pose
        x1, y1, th1 = unicycle_step(x, y, th, v, w, DT_S)
        chord = self._robot_safe_velocity(x, y, (x1 - x) / DT_S, (y1 - y) / DT_S)
        ped_vel = self.crowd.velocities(
            self._ped_pos, self._ped_vel, np.array((x, y)), self._robot_vel, DT_S
        )
        robot_xy, robot_vel, ped_pos, ped_vel = self.physics.step(chord, ped_vel, DT_S)
        if self.crowd.n:
            self._keep_out_of_obstacles(ped_pos, ped_vel)
        self._pose = (float(robot_xy[0]), float(robot_xy[1]), th1)
        self._robot_vel = robot_vel
        self._v, self._omega = v, w
        self._ped_pos, self._ped_vel = ped_pos, ped_vel
        self._tick += 1
        contacts = tuple(Contact(kind, oid) for kind, oid in self._robot_contacts())
        self._state = self._snapshot(active, contacts)
        return self._state

    def _robot_safe_velocity(self, x: float, y: float, vx: float, vy: float) -> tuple[float, float]:
        """The robot's step velocity, its approach to walls and tables capped so that it
        sinks at most ROBOT_CONTACT_DEPTH_M into them (pymunk then reports the contact and
        pushes back; setting velocities every step would otherwise let the base press in)."""
        d, gx, gy = self._sdf.at(x, y)
        clearance = d - self.limits.radius_m
        if clearance > 0.1:
            return vx, vy
        norm = math.hypot(gx, gy)
        if norm < 1e-9:
            return vx, vy
        nx, ny = gx / norm, gy / norm
        vn = vx * nx + vy * ny
        allowed = -max(clearance + ROBOT_CONTACT_DEPTH_M, 0.0) / DT_S
        if vn < allowed:
            vx -= (vn - allowed) * nx
            vy -= (vn - allowed) * ny
        return vx, vy

    def _robot_contacts(self) -> list[tuple[str, str]]:
        """Everything within CONTACT_TOLERANCE_M of the robot, plus pymunk's arbiters of it
        (asked only when something is that close)."""
        found: set[tuple[str, str]] = set()
        x, y, _ = self._pose
        r = self.limits.radius_m
        if self._sdf.at(x, y)[0] - r <= CONTACT_TOLERANCE_M + 0.02:
            found |= set(self.physics.robot_contacts())
            edge_d = segments_distance(np.array([[x, y]]), self._edges)[0]
            per = np.minimum.reduceat(edge_d, self._edge_start) - r
            found |= {
                ("obstacle", self._obstacle_ids[k])
                for k in np.nonzero(per <= CONTACT_TOLERANCE_M)[0]
            }
        if self.crowd.n:
            gap = np.hypot(self._ped_pos[:, 0] - x, self._ped_pos[:, 1] - y)
            gap -= self.crowd.radius_m + r
            touching = np.nonzero(gap <= CONTACT_TOLERANCE_M)[0]
            if touching.shape[0]:
                found |= set(self.physics.robot_contacts())
                found |= {("pedestrian", str(int(k))) for k in touching}
        return sorted(found)

    def _keep_out_of_obstacles(self, pos: np.ndarray, vel: np.ndarray) -> None:
        """Project pedestrians that pymunk let sink into a wall or table (pushed by others;
        pymunk allows a few millimetres of overlap) back onto its surface, in place."""
        d, grad = self._sdf.distance_and_gradient(pos)
        self.crowd.cache_distances(pos, d, grad)
        depth = self.crowd.radius_m + _SDF_MARGIN_M - d
        bad = np.nonzero(depth > 0.0)[0]
        if bad.shape[0] == 0:
            return
        grad = grad[bad]
        normal = grad / np.maximum(np.linalg.norm(grad, axis=1), 1e-9)[:, None]
        pos[bad] += depth[bad][:, None] * normal
        vn = np.sum(vel[bad] * normal, axis=1)
        vel[bad] -= np.minimum(vn, 0.0)[:, None] * normal
        self.physics.move_pedestrians(bad, pos[bad], vel[bad])
        self.crowd.cache_distances(pos, *self._sdf.distance_and_gradient(pos))

    @property
    def state(self) -> WorldState:
        """The latest snapshot."""
        if self._state is None:
            raise RuntimeError("call reset() first")
        return self._state

    def _snapshot(self, command: Command, contacts: tuple[Contact, ...]) -> WorldState:
        x, y, th = self._pose
        robot = RobotState(x, y, th, self._v, self._omega, self.limits.radius_m)
        pos = self._ped_pos.copy()
        pos.flags.writeable = False
        vel = self._ped_vel.copy()
        vel.flags.writeable = False
        goal_reached = self.layout.at_goal(x, y)
        return WorldState(
            tick=self._tick,
            t_s=self._tick * DT_S,
            robot=robot,
            command=command,
            ped_ids=self._ids,
            ped_pos_m=pos,
            ped_vel_mps=vel,
            ped_radius_m=self._radius,
            ped_group=self._group,
            contacts=contacts,
            goal_reached=goal_reached,
        )
