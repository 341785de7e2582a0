"""The condition's visual cues drawn over the camera image (paper Fig. 2 and section III-C).

    report = draw_overlays(image, condition, decision, state, camera_params, palette="paper")
    report.drawn             # e.g. ["footprint", "operator_path", "guidance_path", "speed"]
    report.steering_bars_px  # (left, right) bar lengths in pixels, when bars were drawn
    report.cues.visible      # the condition's guidance was in the frame (None: none shown)

In the "paper" palette (`CUE_PALETTES`; a study picks one with `cue_palette`):
- green `operator_path` and red `guidance_path`: ribbons painted on the floor in perspective,
  at least `min_path_m` long, with an edge marker where the path's end is not in the image
  (`server.render.cues`, which also says whether they are visible); the red one only while
  `decision.guidance_visible`;
- red `steering_bars`: vertical bars on the left and right edges growing up from a baseline,
  length = steering_bars magnitude x `bar_max_frac` of the image height, over a dark track;
- blue `footprint`: the robot's width (two floor lines at +-radius) up to `footprint_ahead_m`
  and the footprint circle there: where the robot's body will be;
- aqua `speed`: a bar and the speed in m/s at the bottom right, full scale = v_max: the
  camera view's only speed readout (the page shows none, so the number is the one of the
  image's own tick).

Overlays are drawn on top of the scene (a HUD), opaque, with cv2 fills that release the GIL.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache

import cv2
import numpy as np

from assist.decision import Decision
from server.render.camera.params import CameraParams
from server.render.camera.projection import CameraView, clip_polygon_near
from server.render.cues import CueGeometry, OverlayStyle, cue_geometry
from server.trial.condition import CUE_PALETTE_NAMES, Condition, CuePaletteName, OverlayName
from sim.state import WorldState

__all__ = [
    "CUE_PALETTES",
    "GREEN_BGR",
    "RED_BGR",
    "CuePalette",
    "OverlayReport",
    "OverlayStyle",
    "draw_overlays",
]

GREEN_BGR = (40, 200, 40)
RED_BGR = (30, 30, 230)
BLUE_BGR = (230, 120, 20)
AQUA_BGR = (230, 230, 0)
TRACK_BGR = (40, 40, 60)


@dataclass(frozen=True, slots=True)
class CuePalette:
    """The overlays' colours (BGR) of one named palette (`Condition`s' cue_palette names)."""

    operator_path: tuple[int, int, int]
    guidance: tuple[int, int, int]
    """The guidance path and the steering bars."""
    footprint: tuple[int, int, int]
    speed: tuple[int, int, int]


CUE_PALETTES: dict[str, CuePalette] = {
    # The paper's: green operator path, red guidance, blue footprint, aqua speed.
    "paper": CuePalette(GREEN_BGR, RED_BGR, BLUE_BGR, AQUA_BGR),
    # Okabe & Ito's colour-blind safe set: sky blue (86, 180, 233) operator path, orange
    # (230, 159, 0) guidance, reddish purple (204, 121, 167) footprint, yellow (240, 228, 66)
    # speed; blue against orange stays apart under every common colour-vision deficiency.
    "okabe-ito": CuePalette((233, 180, 86), (0, 159, 230), (167, 121, 204), (66, 228, 240)),
}
"""The study's `cue_palette` picks one (server.study.config); names in CUE_PALETTE_NAMES."""
assert tuple(CUE_PALETTES) == CUE_PALETTE_NAMES


@dataclass(slots=True)
class OverlayReport:
    """What `draw_overlays` drew: overlay names in drawing order, bar lengths in pixels, and
    the cues' geometry (`cues.visible`: the condition's guidance was in the frame)."""

    drawn: list[OverlayName] = field(default_factory=list)
    steering_bars_px: tuple[int, int] | None = None
    cues: CueGeometry | None = None


@lru_cache(maxsize=16)
def _footprint_px(params: CameraParams, radius_m: float, ahead_m: float) -> list[np.ndarray]:
    """The footprint overlay's polygons in pixels (4 fractional bits), for a robot at the
    origin heading +x: two lines at +-radius up to `ahead_m` and the circle there."""
    view = CameraView.from_pose(params, 0.0, 0.0, 0.0)
    w = 0.04
    dl_polys = []
    for side in (1.0, -1.0):
        line = np.array([[0.0, side * radius_m], [ahead_m, side * radius_m]])
        dl_polys.append(_ribbon(line, w))
    ang = np.linspace(0.0, 2.0 * math.pi, 33)
    dl_polys.append(
        np.array([ahead_m, 0.0]) + radius_m * np.stack([np.cos(ang), np.sin(ang)], axis=1)
    )
    dl_polys[-1] = _ribbon(dl_polys[-1], w)
    out = []
    for poly in dl_polys:
        cam = clip_polygon_near(view.floor_to_camera(poly), params.near_m)
        if cam.shape[0] >= 3:
            out.append(np.clip(view.project(cam) * 16.0, -(2**26), 2**26).astype(np.int32))
    return out


def _ribbon(path: np.ndarray, width_m: float) -> np.ndarray:
    """A floor polygon (2K, 2) of width `width_m` around a polyline (K, 2) of distinct points."""
    pts = np.asarray(path, dtype=np.float64).reshape(-1, 2)
    d = np.empty_like(pts)
    d[1:-1] = pts[2:] - pts[:-2]
    d[0], d[-1] = pts[1] - pts[0], pts[-1] - pts[-2]
    k = (0.5 * width_m) / np.sqrt(d[:, 0] ** 2 + d[:, 1] ** 2)
    normal = np.stack([-d[:, 1] * k, d[:, 0] * k], axis=1)
    return np.vstack([pts + normal, (pts - normal)[::-1]])


def draw_overlays(
    img: np.ndarray,
    condition: Condition,
    decision: Decision | None,
    state: WorldState,
    params: CameraParams,
    style: OverlayStyle | None = None,
    palette: CuePaletteName = "paper",
) -> OverlayReport:
    """Draw `condition`'s overlays for this tick onto `img` (in place) in `palette`'s colours.
    Cues that need the assistant (paths, bars) are skipped when `decision` is None."""
    s = style or OverlayStyle()
    colours = CUE_PALETTES[palette]
    ov = condition.overlays
    report = OverlayReport()
    robot = state.robot

    if "footprint" in ov:
        # Fixed to the robot, so fixed in the image: projected once per camera and size.
        polys = _footprint_px(params, round(robot.radius_m, 4), s.footprint_ahead_m)
        cv2.fillPoly(img, polys, colours.footprint, cv2.LINE_8, 4)
        report.drawn.append("footprint")
    cues = report.cues = cue_geometry(condition, decision, state, params, s)
    path_bgr = {"operator_path": colours.operator_path, "guidance_path": colours.guidance}
    for cue in cues.paths:  # the operator's path first, the guidance over it
        if cue.ribbon:
            cv2.fillPoly(img, cue.ribbon, path_bgr[cue.name], cv2.LINE_8, 4)
        report.drawn.append(cue.name)  # type: ignore[arg-type]
    for cue in cues.paths:  # edge markers over both ribbons: a tight turn's path is only its
        if cue.marker is not None:  # marker, which the other path's ribbon must not cover
            cv2.fillPoly(img, [cue.marker], path_bgr[cue.name], cv2.LINE_8, 4)

    h, w_px = img.shape[:2]
    if cues.bars_px is not None:
        bw = max(4, round(s.bar_width_frac * w_px))
        max_len = round(s.bar_max_frac * h)
        base = round(s.bar_base_frac * h)
        margin = max(4, bw // 2)
        for x0, length in ((margin, cues.bars_px[0]), (w_px - margin - bw, cues.bars_px[1])):
            cv2.rectangle(img, (x0, base - max_len), (x0 + bw - 1, base), TRACK_BGR, 2)
            if length > 0:
                cv2.rectangle(img, (x0, base - length), (x0 + bw - 1, base), colours.guidance, -1)
        report.steering_bars_px = cues.bars_px
        report.drawn.append("steering_bars")
    if "speed" in ov:
        _speed_indicator(img, robot.v_mps, s.speed_full_scale_mps, colours.speed)
        report.drawn.append("speed")
    return report


def _speed_indicator(img: np.ndarray, v_mps: float, full_mps: float, bgr) -> None:
    """The speed bar and number at the bottom right (the camera view's one speed readout)."""
    h, w = img.shape[:2]
    bw, bh = round(0.16 * w), max(6, round(0.018 * h))
    x1, y1 = w - round(0.02 * w), h - round(0.04 * h)
    x0, y0 = x1 - bw, y1 - bh
    frac = min(1.0, abs(v_mps) / full_mps)
    cv2.rectangle(img, (x0, y0), (x1, y1), bgr, 1)
    if frac > 0:
        cv2.rectangle(img, (x0, y0), (x0 + round(frac * bw), y1), bgr, -1)
    scale = 0.5 * h / 540
    cv2.putText(
        img, f"{v_mps:4.2f} m/s", (x0, y0 - round(0.015 * h)), cv2.FONT_HERSHEY_SIMPLEX,
        max(scale, 0.3) * 1.4, bgr, max(1, round(2 * h / 540)), cv2.LINE_AA,
    )  # fmt: skip
