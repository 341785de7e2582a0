"""The geometry of the visual cues in the camera image, and whether they are visible in it.

    cues = cue_geometry(condition, decision, state, camera_params)
    cues.visible          # None (no guidance shown), True or False: the recorded `cue_visible`
    cues.paths            # per floor path cue: its ribbon and, when it leaves the view, a marker

One home for where the cues land in the image: the overlay (`server.render.overlay`) fills
exactly these polygons, and the live shard calls `cue_visible` with the tick's state and
decision to record per tick whether the condition's guidance was in the participant's frame
(the frame itself is drawn later, in the render process; `tests/test_render_cues.py` checks
the geometric answer against the pixels drawn).

How a path is drawn (docs/camera.md, "Conditions and overlays"):
- the decision's path (the unicycle arc of the command over the assistant's horizon), drawn at
  least `min_path_m` long along the same arc (a slow command's 3 s end within a metre, under
  the camera), at most half a turn (a tight turn's arc would loop);
- a ribbon of `path_width_m` on the floor in perspective, clipped at the near plane and by
  the image's edges;
- when the path's end is not in the image (it leaves the view, lies under the camera, turns
  in place or backs up) an edge marker: an arrowhead on the bottom band of the image whose
  column and direction follow the bearing of the path's end from the robot (ahead: up, left:
  left, behind: down); a path of no length and no turn (stop) gets a bar. The guidance's
  marker sits one marker row above the operator's, and markers are drawn over both ribbons,
  so a marker is never covered by the other path.

Visibility: the guidance of a condition is its red trajectory (`guidance_path`, shown while
`decision.guidance_visible`) and / or its steering bars (`steering_bars`, shown while
`decision.guidance_visible`). `visible` is None when the condition shows no guidance this
tick; else True when every shown guidance cue has pixels in the image: the trajectory's
ribbon and marker together at least `MIN_VISIBLE_PX2` of area inside the frame, the bars at
least one bar at least 1 pixel long (a speed-only disagreement draws no bar).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from assist.decision import Decision
from assist.guidance import rollout_path
from server.render.camera.params import CameraParams
from server.render.camera.projection import CameraView
from server.trial.condition import Condition
from sim.robot import FREIGHT
from sim.state import Command, RobotState, WorldState

MIN_VISIBLE_PX2 = 40.0
"""Area of a cue inside the frame (px^2) from which it counts as visible (a 4 px wide
ribbon 10 px long)."""
PATH_POINTS = 32
"""Points of a drawn path (the arc is smooth at any length)."""
MAX_TURN_RAD = math.pi
"""A drawn path turns at most this much (a tight turn's arc would loop on itself)."""
STOP_LENGTH_M = 0.05
"""A path shorter than this is a stop (a bar) or, turning at STOP_OMEGA_RADPS or more, a turn
in place (an arrow to that side)."""
STOP_OMEGA_RADPS = 0.1


class OverlayStyle(BaseModel):
    """Sizes of the overlays (configuration is data)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    path_width_m: float = Field(default=0.12, gt=0, description="Floor width of path ribbons.")
    min_path_m: float = Field(
        default=2.5, ge=0, description="A path is drawn at least this long (same arc)."
    )
    marker_px: float = Field(
        default=26.0, gt=0, description="Edge marker half-length (px, at 540 px height)."
    )
    marker_band_frac: float = Field(
        default=0.86, gt=0, lt=1.0, description="Row of the edge markers, of image height."
    )
    marker_span_frac: float = Field(
        default=0.3,
        gt=0,
        lt=0.4,
        description="Marker columns within the centre +- this fraction of the width.",
    )
    footprint_ahead_m: float = Field(
        default=2.2, gt=0, description="Where the footprint circle is drawn ahead of the robot."
    )
    bar_width_frac: float = Field(default=0.03, gt=0, lt=0.2, description="Of image width.")
    bar_max_frac: float = Field(default=0.6, gt=0, le=0.9, description="Of image height.")
    bar_base_frac: float = Field(
        default=0.8, gt=0, le=1.0, description="Bar baseline row, fraction of image height."
    )
    speed_full_scale_mps: float = Field(
        default=FREIGHT.v_forward_max_mps, gt=0, description="Speed of a full speed bar."
    )


@dataclass(slots=True)
class PathCue:
    """One floor path as drawn: `ribbon` pixel polygons (4 fractional bits, int32) or none,
    `marker` (M, 2) int32 pixel polygon (4 fractional bits) or None, and the area of both
    inside the image (px^2)."""

    name: str
    ribbon: list[np.ndarray] = field(default_factory=list)
    marker: np.ndarray | None = None
    ribbon_px2: float = 0.0
    marker_px2: float = 0.0

    @property
    def visible_px2(self) -> float:
        return self.ribbon_px2 + self.marker_px2


@dataclass(slots=True)
class CueGeometry:
    """The path cues of one frame (`operator_path` first, then `guidance_path`), the bar
    lengths (px) when the condition draws bars, and `visible` (see the module docstring)."""

    paths: list[PathCue] = field(default_factory=list)
    bars_px: tuple[int, int] | None = None
    visible: bool | None = None

    def path(self, name: str) -> PathCue | None:
        return next((p for p in self.paths if p.name == name), None)


def display_path(
    robot: RobotState, command: Command, path: np.ndarray, min_length_m: float
) -> np.ndarray:
    """The path as drawn: the decision's `path` when it is at least `min_length_m` long (or
    turns half a turn), else the same arc of `command` from the robot's pose, longer."""
    pts = np.asarray(path, dtype=np.float64).reshape(-1, 2)
    v, w = command.v_mps, command.omega_radps
    if abs(v) < 1e-6:
        return pts
    step = np.diff(pts, axis=0)
    length = float(np.hypot(step[:, 0], step[:, 1]).sum()) if pts.shape[0] > 1 else 0.0
    horizon_s = length / abs(v)
    if length >= min_length_m or abs(w) * horizon_s >= MAX_TURN_RAD:
        return pts
    t_s = min_length_m / abs(v)
    if abs(w) > 1e-9:
        t_s = min(t_s, MAX_TURN_RAD / abs(w))
    t_s = max(t_s, horizon_s)
    pose = (robot.x_m, robot.y_m, robot.theta_rad)
    return rollout_path(pose, command, t_s, t_s / (PATH_POINTS - 1))


def _ribbon_px(view: CameraView, pts: np.ndarray, width_m: float) -> tuple[list[np.ndarray], float]:
    """The ribbon of a floor polyline (K, 2): its fill polygon in pixels (4 fractional bits)
    and its area inside the image (px^2): each segment's quad, projected, times the share of
    its centre line inside the image (exact for quads wholly in or out; the fill is their
    union). One transform and one projection for all the points (this runs every tick)."""
    p = view.params
    k = pts.shape[0]
    if k < 2:
        return [], 0.0
    d = pts[1:] - pts[:-1]
    length = np.sqrt(d[:, 0] ** 2 + d[:, 1] ** 2)
    if float(length.sum()) < 1e-9:
        return [], 0.0  # a standing robot's path: a point
    scale = (0.5 * width_m) / np.maximum(length, 1e-12)
    n = np.empty_like(d)
    n[:, 0] = -d[:, 1] * scale
    n[:, 1] = d[:, 0] * scale
    a, b = pts[:-1], pts[1:]
    cam = view.floor_to_camera(np.concatenate([pts, a + n, b + n, b - n, a - n]))
    z = cam[:, 2]
    inside = z[:k] >= p.near_m + width_m
    if not inside.all():  # keep the longest run in front of the camera (paths start there)
        if not inside.any():
            return [], 0.0
        runs = np.flatnonzero(np.diff(np.concatenate([[0], inside.view(np.int8), [0]])))
        starts, ends = runs[::2], runs[1::2]
        j = int(np.argmax(ends - starts))
        return _ribbon_px(view, pts[starts[j] : ends[j]], width_m)
    f = p.focal_px
    inv = f / np.maximum(z, p.near_m)
    u = p.cx_px + cam[:, 0] * inv
    v = p.cy_px + cam[:, 1] * inv
    m = k - 1
    qu = u[k:].reshape(4, m)
    qv = v[k:].reshape(4, m)
    area = 0.5 * np.abs(
        (qu[0] * qv[1] - qu[1] * qv[0])
        + (qu[1] * qv[2] - qu[2] * qv[1])
        + (qu[2] * qv[3] - qu[3] * qv[2])
        + (qu[3] * qv[0] - qu[0] * qv[3])
    )
    cu, cv = u[:k], v[:k]
    share = _inside_share(cu[:-1], cv[:-1], cu[1:], cv[1:], p.width_px - 1.0, p.height_px - 1.0)
    # The fill: the left edge out, the right edge back.
    ou = np.concatenate([qu[0], qu[1, -1:], qu[2, -1:], qu[3, ::-1]])
    ov = np.concatenate([qv[0], qv[1, -1:], qv[2, -1:], qv[3, ::-1]])
    poly = np.empty((ou.shape[0], 2), dtype=np.int32)
    np.multiply(np.clip(ou, -(2.0**22), 2.0**22), 16.0, out=poly[:, 0], casting="unsafe")
    np.multiply(np.clip(ov, -(2.0**22), 2.0**22), 16.0, out=poly[:, 1], casting="unsafe")
    return [poly], float((area * share).sum())


def _inside_share(
    ax: np.ndarray, ay: np.ndarray, bx: np.ndarray, by: np.ndarray, w: float, h: float
) -> np.ndarray:
    """The share (0..1) of each segment a -> b (pixels) inside [0, w] x [0, h] (Liang-Barsky;
    segments wholly inside skip the clipping)."""
    out = (
        (ax >= 0)
        & (ax <= w)
        & (ay >= 0)
        & (ay <= h)
        & (bx >= 0)
        & (bx <= w)
        & (by >= 0)
        & (by <= h)
    ).astype(np.float64)
    part = np.flatnonzero(out == 0.0)
    if part.shape[0]:
        a = np.stack([ax[part], ay[part]], axis=1)
        b = np.stack([bx[part], by[part]], axis=1)
        length = np.maximum(np.hypot(*(b - a).T), 1e-12)
        out[part] = np.minimum(_clipped_length(a, b, w, h) / length, 1.0)
    return out


def _clipped_length(a: np.ndarray, b: np.ndarray, w: float, h: float) -> np.ndarray:
    """Length of each segment a[i] -> b[i] (pixels) inside [0, w] x [0, h] (Liang-Barsky)."""
    d = b - a
    t0 = np.zeros(a.shape[0])
    t1 = np.ones(a.shape[0])
    with np.errstate(divide="ignore", invalid="ignore"):
        for k, hi in ((0, w), (1, h)):
            dk = d[:, k]
            lo_t = (0.0 - a[:, k]) / dk
            hi_t = (hi - a[:, k]) / dk
            enter = np.where(dk > 0, lo_t, hi_t)
            leave = np.where(dk > 0, hi_t, lo_t)
            flat = dk == 0
            out = flat & ((a[:, k] < 0) | (a[:, k] > hi))
            enter = np.where(flat, 0.0, enter)
            leave = np.where(flat, np.where(out, -1.0, 1.0), leave)
            t0 = np.maximum(t0, enter)
            t1 = np.minimum(t1, leave)
    return np.maximum(t1 - t0, 0.0) * np.hypot(d[:, 0], d[:, 1])


@lru_cache(maxsize=4)
def _arrow(size: float) -> np.ndarray:
    """An arrowhead pointing up (screen -v), centred at the origin, (5, 2) pixels."""
    s = size
    return np.array([[0.0, -s], [0.85 * s, 0.6 * s], [0.0, 0.15 * s], [-0.85 * s, 0.6 * s]])


def _polygon_area(uv: np.ndarray) -> float:
    x, y = uv[:, 0], uv[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def _end_in_image(view: CameraView, end: np.ndarray) -> bool:
    cam = view.floor_to_camera(end[None])[0]
    if cam[2] < view.params.near_m:
        return False
    u, v = view.project(cam[None])[0]
    p = view.params
    return 0.0 <= u <= p.width_px - 1 and 0.0 <= v <= p.height_px - 1


def _marker(
    robot: RobotState,
    command: Command,
    pts: np.ndarray,
    params: CameraParams,
    style: OverlayStyle,
    lifted: bool = False,
) -> np.ndarray:
    """The edge marker of a path whose end is not in the image: pixel polygon (float). A
    `lifted` marker (the guidance's) sits one row of markers above the band, so that two paths
    ending on the same bearing keep both markers in sight."""
    h, w = params.height_px, params.width_px
    size = style.marker_px * h / 540.0
    row = style.marker_band_frac * (h - 1) - (2.4 * size if lifted else 0.0)
    span = style.marker_span_frac * w
    centre = 0.5 * (w - 1)
    end = pts[-1] - pts[0]
    length = float(np.hypot(*end)) if pts.shape[0] > 1 else 0.0
    if length < STOP_LENGTH_M and abs(command.omega_radps) < STOP_OMEGA_RADPS:  # stop: a bar
        half = np.array([1.1 * size, 0.28 * size])
        return np.array(
            [
                [centre - half[0], row - half[1]],
                [centre + half[0], row - half[1]],
                [centre + half[0], row + half[1]],
                [centre - half[0], row + half[1]],
            ]
        )
    if length < STOP_LENGTH_M:  # turning in place: the side it turns to
        bearing = math.copysign(0.5 * math.pi, command.omega_radps)
    else:
        c, s = math.cos(robot.theta_rad), math.sin(robot.theta_rad)
        fwd = c * end[0] + s * end[1]
        left = -s * end[0] + c * end[1]
        bearing = math.atan2(left, fwd)
    col = centre - span * math.sin(bearing)  # behind (+-180 deg): back at the centre
    # Rotate the up-pointing arrow to the bearing (screen: left bearing points left).
    cb, sb = math.cos(bearing), math.sin(bearing)
    rot = np.array([[cb, sb], [-sb, cb]])
    return _arrow(size) @ rot.T + np.array([col, row])


def _path_cue(
    name: str,
    view: CameraView,
    robot: RobotState,
    command: Command,
    path: np.ndarray,
    style: OverlayStyle,
    ribbon: bool = True,
) -> PathCue:
    pts = display_path(robot, command, path, style.min_path_m)
    cue = PathCue(name)
    if pts.shape[0] == 0 or not _end_in_image(view, pts[-1]):
        end = pts if pts.shape[0] else np.zeros((1, 2))
        uv = _marker(robot, command, end, view.params, style, lifted=name == "guidance_path")
        cue.marker = np.round(uv * 16.0).astype(np.int32)
        cue.marker_px2 = _polygon_area(uv)
        if not ribbon and cue.marker_px2 >= MIN_VISIBLE_PX2:
            return cue  # visible whatever the ribbon adds (the marker lies inside the frame)
    cue.ribbon, cue.ribbon_px2 = _ribbon_px(view, pts, style.path_width_m)
    return cue


def bar_lengths_px(decision: Decision, height_px: int, bar_max_frac: float) -> tuple[int, int]:
    """The steering bars' lengths in pixels: magnitude x `bar_max_frac` of the height."""
    max_len = round(bar_max_frac * height_px)
    left, right = decision.steering_bars
    return (
        round(min(1.0, max(0.0, float(left))) * max_len),
        round(min(1.0, max(0.0, float(right))) * max_len),
    )


def cue_geometry(
    condition: Condition,
    decision: Decision | None,
    state: WorldState,
    params: CameraParams,
    style: OverlayStyle | None = None,
    guidance_only: bool = False,
) -> CueGeometry:
    """Where this tick's path cues land in the image, the bar lengths, and `visible`.
    `guidance_only`: only what `visible` needs (no operator path; no ribbon where the
    guidance's edge marker already makes it visible)."""
    s = style or OverlayStyle()
    out = CueGeometry()
    if decision is None:
        return out
    ov = condition.overlays
    robot = state.robot
    view = CameraView.from_robot(params, robot)
    if "operator_path" in ov and not guidance_only:
        out.paths.append(
            _path_cue("operator_path", view, robot, decision.u_op, decision.operator_path, s)
        )
    shown = bool(decision.guidance_visible)
    guidance = None
    if "guidance_path" in ov and shown:
        guidance = _path_cue(
            "guidance_path", view, robot, decision.v_opt, decision.guidance_path, s,
            ribbon=not guidance_only,
        )  # fmt: skip
        out.paths.append(guidance)
    if "steering_bars" in ov:
        out.bars_px = bar_lengths_px(decision, params.height_px, s.bar_max_frac)
    checks: list[bool] = []
    if guidance is not None:
        checks.append(guidance.visible_px2 >= MIN_VISIBLE_PX2)
    if "steering_bars" in ov and shown:
        assert out.bars_px is not None
        checks.append(max(out.bars_px) >= 1)
    out.visible = all(checks) if checks else None
    return out


def cue_visible(
    condition: Condition, decision: Decision | None, state: WorldState, params: CameraParams
) -> bool | None:
    """Whether the condition's guidance is visible in the participant's frame of this tick
    (None: no guidance shown). What the live shard records as `cue_visible`."""
    if decision is None or not decision.guidance_visible or not condition.visual:
        return None
    return cue_geometry(condition, decision, state, params, guidance_only=True).visible
