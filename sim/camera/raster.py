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
    """What a display list drew: how many polygons, and the tags of those drawn."""

    polygons: int = 0
    tags: set[Hashable] = field(default_factory=set)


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
        """Queue one polygon (K >= 3, 3) in camera coordinates with its base colour; when it
        is drawn, its `tag` is reported."""
        self._polys.append(cam)
        self._bgr.append(bgr)
        self._depth.append(depth_m)
        self._tags.append(tag)
        self._convex.append(convex)

    def extend(
        self,
        polys: list[np.ndarray],
        bgrs: list[tuple[float, float, float]],
        depth_m: float,
        tag: Hashable,
    ) -> None:
        """Queue the (convex) parts of one object, at one depth, with one tag."""
        k = len(polys)
        self._polys.extend(polys)
        self._bgr.extend(bgrs)
        self._depth.extend([depth_m] * k)
        self._tags.extend([tag] * k)
        self._convex.extend([True] * k)

    def add_block(
        self, polys: list[np.ndarray], bgr: tuple[float, float, float], depths_m: list[float]
    ) -> None:
        """Queue many untagged convex polygons of one base colour."""
        k = len(polys)
        self._polys.extend(polys)
        self._bgr.extend([bgr] * k)
        self._depth.extend(depths_m)
        self._tags.extend([None] * k)
        self._convex.extend([True] * k)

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
        # Boxes entirely off the image are culled (a polygon crossing the near plane is
        # clipped first, below).
        vmin, vmax = np.minimum.reduceat(v, starts), np.maximum.reduceat(v, starts)
        gone = np.logical_and.reduceat(z < near, starts)  # wholly behind the near plane
        visible = ~gone & (behind | ~((umax < 0) | (umin > w) | (vmax < 0) | (vmin > h)))
        pts = np.empty((allc.shape[0], 2), dtype=np.int32)
        pts[:, 0] = np.clip(u * SCALE, -LIMIT, LIMIT)
        pts[:, 1] = np.clip(v * SCALE, -LIMIT, LIMIT)
        bgr = np.asarray(self._bgr, dtype=np.float64)
        if shade is not None:
            bgr = shade(bgr, np.asarray(self._depth, dtype=np.float64))
        colours = np.clip(bgr, 0, 255).astype(np.int32).tolist()
        starts_l, ends_l = starts.tolist(), (starts + lens).tolist()
        behind_l = behind.tolist()
        tags, convex, tag_set = self._tags, self._convex, out.tags
        fill_convex, fill = cv2.fillConvexPoly, cv2.fillPoly
        n = 0
        for i in np.flatnonzero(visible).tolist():
            if behind_l[i]:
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
            else:
                poly = pts[starts_l[i] : ends_l[i]]
            if convex[i]:
                fill_convex(img, poly, colours[i], cv2.LINE_8, SHIFT)
            else:
                fill(img, [poly], colours[i], cv2.LINE_8, SHIFT)
            n += 1
            if tags[i] is not None:
                tag_set.add(tags[i])
        out.polygons = n
        return out
