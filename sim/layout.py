"""Hall layouts: validated JSON files in `sim/layouts/` naming walls and tables as polygons.

A file looks like (metres, radians; polygons are lists of [x, y] vertices, either winding):

    {"name": "hall-a", "description": "...", "size_m": [20.0, 12.0],
     "walls":  [{"id": "wall-south", "polygon": [[0, -0.2], [20, -0.2], [20, 0], [0, 0]]}, ...],
     "tables": [{"id": "t1", "polygon": [[...], ...], "height_m": 0.75}, ...],
     "start": {"x_m": 1.5, "y_m": 6.0, "theta_rad": 0.0},
     "goal": {"x_m": 18.5, "y_m": 6.0}, "goal_radius_m": 0.5}
"""

from __future__ import annotations

import math
from functools import cache
from pathlib import Path

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator

from sim.datafile import load_packaged, packaged_names, parse_json_model

LAYOUT_DIR = Path(__file__).parent / "layouts"


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Obstacle(_Strict):
    """A wall segment or a table: a simple polygon with at least 3 vertices."""

    id: str
    polygon: tuple[tuple[float, float], ...] = Field(min_length=3)
    height_m: float = Field(default=2.5, gt=0)

    @field_validator("polygon")
    @classmethod
    def _non_degenerate(
        cls, pts: tuple[tuple[float, float], ...]
    ) -> tuple[tuple[float, float], ...]:
        a = np.asarray(pts, dtype=float)
        area = 0.5 * float(
            np.dot(a[:, 0], np.roll(a[:, 1], -1)) - np.dot(a[:, 1], np.roll(a[:, 0], -1))
        )
        if abs(area) < 1e-6:
            raise ValueError("polygon has zero area")
        return pts

    def vertices(self) -> np.ndarray:
        """Vertices as an (M, 2) float64 array in counter-clockwise order."""
        a = np.asarray(self.polygon, dtype=np.float64)
        area = np.dot(a[:, 0], np.roll(a[:, 1], -1)) - np.dot(a[:, 1], np.roll(a[:, 0], -1))
        return a if area > 0 else a[::-1].copy()


class Pose(_Strict):
    x_m: float
    y_m: float
    theta_rad: float = 0.0


class Point(_Strict):
    x_m: float
    y_m: float


class Layout(_Strict):
    """A hall: its walls, tables, the robot's start pose and the goal."""

    name: str
    description: str = ""
    size_m: tuple[float, float]
    walls: tuple[Obstacle, ...]
    tables: tuple[Obstacle, ...] = ()
    start: Pose
    goal: Point
    goal_radius_m: float = Field(gt=0)

    @property
    def obstacles(self) -> tuple[Obstacle, ...]:
        """Walls then tables: everything static that the robot and people collide with."""
        return self.walls + self.tables

    def at_goal(self, x_m: float, y_m: float) -> bool:
        """The robot's centre at (x_m, y_m) has reached the goal (within `goal_radius_m`)."""
        return math.hypot(x_m - self.goal.x_m, y_m - self.goal.y_m) <= self.goal_radius_m


def list_layouts() -> list[str]:
    """Names of the packaged layouts."""
    return packaged_names(LAYOUT_DIR)


def parse_layout(text: str, source: str = "<layout>") -> Layout:
    """Validate layout JSON; errors name the file and the offending field."""
    return parse_json_model(Layout, text, source, "layout")


@cache
def load_layout(name: str) -> Layout:
    """Load a packaged layout by name (`hall-a`, `hall-b`, `open`)."""
    return load_packaged(Layout, LAYOUT_DIR, name, "layout")
