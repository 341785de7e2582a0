"""Batched polygon filling in camera space: near-plane clipping, projection, culling, fill.

Projecting polygons one by one costs tens of microseconds of numpy overhead each; a
`DisplayList` collects them in painter's order and projects them all at once, so a frame of
~150 polygons costs one projection plus one `cv2.fillConvexPoly` call per visible polygon.
cv2's fills release the GIL. Coordinates go to OpenCV with 4 fractional bits (shift=4).
"""

from __future__ import annotations

from collections.abc import Callable, Hashable
from dataclasses import dataclass, field

import cv2
import numpy as np

from sim.camera.projection import CameraView, clip_polygon_near

SHIFT = 4
SCALE = float(1 << SHIFT)
LIMIT = float(2**26)


@dataclass(slots=True)
class Drawn:
    """What a display list drew: the tags of drawn polygons and their image boxes."""

    polygons: int = 0
    _tags: list[Hashable] = field(default_factory=list)
    _boxes: list[tuple[float, float, float, float]] = field(default_factory=list)

    @property
    def tags(self) -> set[Hashable]:
        """Tags of which at least one polygon was drawn."""
        return set(self._tags)

    @property
    def bbox_px(self) -> dict[Hashable, tuple[int, int, int, int]]:
        """tag -> (u0, v0, u1, v1), the union of its drawn polygons' image boxes."""
        out: dict[Hashable, tuple[int, int, int, int]] = {}
        for tag, bx in zip(self._tags, self._boxes, strict=True):
            b = (int(bx[0]), int(bx[1]), int(bx[2]), int(bx[3]))
            old = out.get(tag)
            if old is not None:
                b = (min(old[0], b[0]), min(old[1], b[1]), max(old[2], b[2]), max(old[3], b[3]))
            out[tag] = b
        return out


class DisplayList:
    """Polygons in camera coordinates, drawn in the order they were added (painter's order)."""

    def __init__(self) -> None:
        self._polys: list[np.ndarray] = []
        self._bgr: list[tuple[float, float, float]] = []
        self._depth: list[float] = []
        self._tags: list[Hashable] = []
        self._convex: list[bool] = []

    def __len__(self) -> int:
        return len(self._polys)

    def add(
        self,
        cam: np.ndarray,
        bgr: tuple[float, float, float],
        depth_m: float,
        tag: Hashable = None,
        convex: bool = True,
    ) -> None:
        """Queue one polygon (K >= 3, 3) in camera coordinates with its base colour."""
        self._polys.append(cam)
        self._bgr.append(bgr)
        self._depth.append(depth_m)
        self._tags.append(tag)
        self._convex.append(convex)

    def draw(
        self,
        img: np.ndarray,
        view: CameraView,
        shade: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None,
    ) -> Drawn:
        """Clip, project, cull and fill everything queued; `shade(bgr (P, 3), depth (P,))`
        may turn base colours into drawn colours (depth shading)."""
        out = Drawn()
        if not self._polys:
            return out
        p = view.params
        near = p.near_m
        w, h = p.width_px, p.height_px
        lens = np.fromiter((a.shape[0] for a in self._polys), dtype=np.intp, count=len(self._polys))
        starts = np.concatenate([[0], np.cumsum(lens)[:-1]])
        allc = np.concatenate(self._polys)
        z = allc[:, 2]
        behind = np.logical_or.reduceat(z < near, starts)
        f = p.focal_px
        inv = 1.0 / np.maximum(z, near)
        u = p.cx_px + f * allc[:, 0] * inv
        v = p.cy_px + f * allc[:, 1] * inv
        umin, umax = np.minimum.reduceat(u, starts), np.maximum.reduceat(u, starts)
        vmin, vmax = np.minimum.reduceat(v, starts), np.maximum.reduceat(v, starts)
        visible = behind | ~((umax < 0) | (umin > w) | (vmax < 0) | (vmin > h))
        pts = np.empty((allc.shape[0], 2), dtype=np.int32)
        pts[:, 0] = np.clip(u * SCALE, -LIMIT, LIMIT)
        pts[:, 1] = np.clip(v * SCALE, -LIMIT, LIMIT)
        bgr = np.asarray(self._bgr, dtype=np.float64)
        if shade is not None:
            bgr = shade(bgr, np.asarray(self._depth, dtype=np.float64))
        colours = np.clip(bgr, 0, 255).astype(np.int32).tolist()
        starts_l, lens_l = starts.tolist(), lens.tolist()
        umin_l, vmin_l, umax_l, vmax_l = umin.tolist(), vmin.tolist(), umax.tolist(), vmax.tolist()
        tags_out, boxes_out = out._tags, out._boxes
        for i in np.flatnonzero(visible).tolist():
            s = starts_l[i]
            colour = colours[i]
            if behind[i]:
                clipped = clip_polygon_near(self._polys[i], near)
                if clipped.shape[0] < 3:
                    continue
                uv = view.project(clipped)
                if (
                    uv[:, 0].max() < 0
                    or uv[:, 0].min() > w
                    or uv[:, 1].max() < 0
                    or uv[:, 1].min() > h
                ):
                    continue
                poly = np.clip(uv * SCALE, -LIMIT, LIMIT).astype(np.int32)
                box = (uv[:, 0].min(), uv[:, 1].min(), uv[:, 0].max(), uv[:, 1].max())
            else:
                poly = pts[s : s + lens_l[i]]
                box = (umin_l[i], vmin_l[i], umax_l[i], vmax_l[i])
            if self._convex[i]:
                cv2.fillConvexPoly(img, poly, colour, cv2.LINE_8, SHIFT)
            else:
                cv2.fillPoly(img, [poly], colour, cv2.LINE_8, SHIFT)
            out.polygons += 1
            tag = self._tags[i]
            if tag is not None:
                tags_out.append(tag)
                boxes_out.append(box)
        return out
