"""Hard contacts with pymunk: the robot and every pedestrian are circles, walls and tables are
static polygons. Each step the bodies get the velocities the robot model and the social force
chose, pymunk moves them and resolves contacts, and the positions and (contact-corrected)
velocities are read back in one batch.
"""

from __future__ import annotations

import numpy as np
import pymunk
import pymunk.batch as pb

from sim.layout import Layout, Obstacle

ROBOT_MASS_KG = 100.0
PEDESTRIAN_MASS_KG = 70.0
COLLISION_SLOP_M = 0.002
"""Overlap that pymunk tolerates before pushing bodies apart (its default of 0.1 is metres here)."""

_FIELDS = pb.BodyFields.POSITION | pb.BodyFields.VELOCITY


def _is_convex(v: np.ndarray) -> bool:
    e = np.roll(v, -1, axis=0) - v
    cross = e[:, 0] * np.roll(e[:, 1], -1) - e[:, 1] * np.roll(e[:, 0], -1)
    return bool(np.all(cross >= -1e-12) or np.all(cross <= 1e-12))


def _static_shapes(space: pymunk.Space, obstacle: Obstacle) -> list[pymunk.Shape]:
    v = obstacle.vertices()
    if _is_convex(v):
        shapes: list[pymunk.Shape] = [pymunk.Poly(space.static_body, [tuple(p) for p in v])]
    else:  # a concave outline: its edges as thin segments
        shapes = [
            pymunk.Segment(space.static_body, tuple(a), tuple(b), 0.01)
            for a, b in zip(v, np.roll(v, -1, axis=0), strict=True)
        ]
    for s in shapes:
        s.friction = 0.0
        s.elasticity = 0.0
    return shapes


class Physics:
    """The pymunk space of one trial. Body 0 is the robot, bodies 1..N the pedestrians."""

    def __init__(
        self,
        layout: Layout,
        robot_xy_m: np.ndarray,
        robot_radius_m: float,
        ped_pos_m: np.ndarray,
        ped_radius_m: np.ndarray,
    ) -> None:
        space = pymunk.Space()
        space.collision_slop = COLLISION_SLOP_M
        space.iterations = 10
        self.obstacle_of_shape: dict[pymunk.Shape, str] = {}
        for obstacle in layout.obstacles:
            for shape in _static_shapes(space, obstacle):
                space.add(shape)
                self.obstacle_of_shape[shape] = obstacle.id
        self.robot = self._add_circle(space, robot_xy_m, robot_radius_m, ROBOT_MASS_KG)
        self.ped_of_shape: dict[pymunk.Shape, int] = {}
        bodies = [self.robot]
        for k, (xy, r) in enumerate(zip(ped_pos_m, ped_radius_m, strict=True)):
            body = self._add_circle(space, xy, float(r), PEDESTRIAN_MASS_KG)
            self.ped_of_shape[next(iter(body.shapes))] = k
            bodies.append(body)
        self.space = space
        self.bodies = bodies
        self.n = len(ped_radius_m)
        # native iteration: dynamic bodies in insertion order (robot first), then the static
        # body; check it once. The static body's velocity record stays zero.
        ids = pb.Buffer()
        pb.get_space_bodies(space, pb.BodyFields.BODY_ID, ids)
        order = list(memoryview(ids.int_buf()).cast("P"))
        if order[: self.n + 1] != [b.id for b in bodies] or any(
            i != space.static_body.id for i in order[self.n + 1 :]
        ):
            raise RuntimeError("unexpected pymunk body order")
        self._vel = np.zeros((len(order), 2))
        self._vel_buf = pb.Buffer()
        self._vel_buf.set_float_buf(self._vel)
        self._out = pb.Buffer()

    @staticmethod
    def _add_circle(space: pymunk.Space, xy: np.ndarray, r: float, mass: float) -> pymunk.Body:
        body = pymunk.Body(mass, float("inf"))
        body.position = (float(xy[0]), float(xy[1]))
        shape = pymunk.Circle(body, r)
        shape.friction = 0.0
        shape.elasticity = 0.0
        space.add(body, shape)
        return body

    def step(
        self, robot_vel_mps: tuple[float, float], ped_vel_mps: np.ndarray, dt_s: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Move everything for dt_s; returns robot xy, robot velocity, pedestrian pos and vel."""
        v = self._vel
        v[0, 0] = robot_vel_mps[0]
        v[0, 1] = robot_vel_mps[1]
        v[1 : self.n + 1] = ped_vel_mps
        pb.set_space_bodies(self.space, pb.BodyFields.VELOCITY, self._vel_buf)
        self.space.step(dt_s)
        self._out.clear()
        pb.get_space_bodies(self.space, _FIELDS, self._out)
        a = np.frombuffer(self._out.float_buf(), dtype=np.float64).reshape(-1, 4)
        n1 = self.n + 1
        return a[0, 0:2].copy(), a[0, 2:4].copy(), a[1:n1, 0:2].copy(), a[1:n1, 2:4].copy()

    def move_pedestrians(self, index: np.ndarray, pos_m: np.ndarray, vel_mps: np.ndarray) -> None:
        """Place pedestrians `index` at `pos_m` with `vel_mps` (corrections after a step)."""
        for k, xy, v in zip(index, pos_m, vel_mps, strict=True):
            body = self.bodies[int(k) + 1]
            body.position = (float(xy[0]), float(xy[1]))
            body.velocity = (float(v[0]), float(v[1]))

    def robot_contacts(self) -> list[tuple[str, str]]:
        """Touching pairs of the robot after the last step: ("pedestrian", k) / ("obstacle", id)."""
        found: list[tuple[str, str]] = []

        def visit(arbiter: pymunk.Arbiter) -> None:
            for shape in arbiter.shapes:
                if shape.body is self.robot:
                    continue
                if shape in self.ped_of_shape:
                    found.append(("pedestrian", str(self.ped_of_shape[shape])))
                elif shape in self.obstacle_of_shape:
                    found.append(("obstacle", self.obstacle_of_shape[shape]))

        self.robot.each_arbiter(visit)
        return sorted(set(found))
