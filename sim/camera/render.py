"""The first-person renderer: a flat-shaded view of the hall from the robot's camera.

`Scene(layout, params)` precomputes everything static (the background with the floor's and
ceiling's depth shading per image row, wall panels, table boxes, the floor grid); then
`scene.render(state)` draws one frame in about a millisecond with OpenCV polygon fills (which
release the GIL) and returns the image with a `RenderInfo` saying what was drawn.

Drawing order (painter's algorithm, farther first):
1. background: ceiling and floor, shaded by camera depth (exact per row for a level camera);
2. the floor grid (1 m tiles) up to 14 m depth, fading out, clipped to the near plane;
3. floor decals: the goal disc, group rings, shadows of pedestrians;
4. the hall's boundary walls in 2 m panels (nothing stands behind them);
5. standing things sorted by distance, farthest first: tables and interior walls as boxes
   (back faces culled), pedestrians as camera-facing bodies with heads, the goal flag.

Polygons are clipped against the near plane in camera space before projection. Depth shading
blends every colour towards a haze colour with camera depth.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from sim.camera.palette import group_bgr, pedestrian_colours
from sim.camera.params import CameraParams
from sim.camera.projection import CameraView
from sim.camera.raster import DisplayList
from sim.layout import Layout, Obstacle
from sim.state import WorldState

BGR = tuple[int, int, int]

HAZE_BGR = np.array([205.0, 200.0, 195.0])
FLOOR_BGR = (120, 130, 140)
GRID_BGR = (85, 95, 105)
CEILING_BGR = (225, 225, 222)
WALL_BGR = (175, 200, 215)
BASEBOARD_BGR = (60, 70, 80)
CLOTH_SIDE_BGR = (150, 110, 60)
CLOTH_TOP_BGR = (235, 240, 242)
INNER_WALL_BGR = (150, 170, 185)
GOAL_BGR = (0, 190, 255)
POLE_BGR = (90, 90, 90)
GOAL_INNER_BGR = (60, 140, 200)
SHADOW_BGR = (80, 88, 95)
GROUP_RING_M = 0.55
"""A group's floor ring: the convex hull of discs of this radius around its members."""

CEILING_M = 4.0
"""Height of the hall's ceiling (m)."""
GRID_STEP_M = 1.0
"""Floor tile size (m)."""
GRID_BANDS_M = ((0.0, 4.0), (4.0, 7.0), (7.0, 10.0), (10.0, 14.0))
"""Camera-depth bands of the grid, fading into the floor; none beyond (it would alias)."""
PANEL_M = 2.0
"""Walls are drawn in panels of at most this width, each with its own depth shade."""
BASEBOARD_M = 0.12
HAZE_MAX = 0.6
HAZE_SCALE_M = 18.0
LIGHT_DIR = np.array([0.45, 0.8])
"""Horizontal direction the light comes from; faces facing it are brighter."""

HEAD_RADIUS_M = 0.11
HEAD_CENTRE_M = 1.62
STRIDE_M = 1.4


def haze(colour: BGR | np.ndarray, depth_m: float) -> BGR:
    """Blend a colour towards the haze with camera depth (the depth shading)."""
    k = HAZE_MAX * (1.0 - math.exp(-max(depth_m, 0.0) / HAZE_SCALE_M))
    c = np.asarray(colour, dtype=np.float64) * (1.0 - k) + HAZE_BGR * k
    return int(c[0]), int(c[1]), int(c[2])


def _lambert(colour: BGR, normal_xy: np.ndarray) -> BGR:
    n = normal_xy / max(float(np.linalg.norm(normal_xy)), 1e-9)
    light = LIGHT_DIR / np.linalg.norm(LIGHT_DIR)
    f = 0.78 + 0.22 * float(np.dot(n, light))
    c = np.clip(np.asarray(colour, dtype=np.float64) * f, 0, 255)
    return int(c[0]), int(c[1]), int(c[2])


def _edge_normals(v: np.ndarray) -> np.ndarray:
    """Outward normals of a counter-clockwise polygon's edges (M, 2)."""
    d = np.roll(v, -1, axis=0) - v
    return np.stack([d[:, 1], -d[:, 0]], axis=1)


def _is_boundary(ob: Obstacle, layout: Layout) -> bool:
    """A wall on the hall's outline (touching or outside the floor rectangle)."""
    v = ob.vertices()
    w, h = layout.size_m
    eps = 1e-6
    return bool(
        (v[:, 0] <= eps).all()
        or (v[:, 0] >= w - eps).all()
        or (v[:, 1] <= eps).all()
        or (v[:, 1] >= h - eps).all()
    )


def _convex(v: np.ndarray) -> bool:
    d = np.roll(v, -1, axis=0) - v
    cross = d[:, 0] * np.roll(d[:, 1], -1) - d[:, 1] * np.roll(d[:, 0], -1)
    return bool((cross >= -1e-12).all())


@dataclass(frozen=True, slots=True)
class _Box:
    """A prism standing on the floor: a table (with a cloth) or an interior wall."""

    id: str
    base: np.ndarray  # (M, 2) ccw
    height_m: float
    normals: np.ndarray  # (M, 2)
    side_bgr: tuple[BGR, ...]  # per edge, lit
    top_bgr: BGR
    convex: bool
    centre: np.ndarray  # (2,)


@dataclass(frozen=True, slots=True)
class _FacesView:
    """The boxes' side faces seen from one camera: camera points, front-facing, depths."""

    cam: np.ndarray
    facing: list[bool]
    depth: list[float]
    box_cam: np.ndarray


@dataclass(slots=True)
class RenderInfo:
    """What one frame drew, for tests and overlays.

    - `pedestrians`: ids in drawing order (farthest first); a pedestrian behind the camera or
      outside the image is absent.
    - `ped_bbox_px`: id -> (u0, v0, u1, v1) image box of the drawn body.
    - `ped_shirt_bgr`: id -> the shirt colour as drawn (after depth shading).
    - `boxes`: ids of the tables/interior walls drawn; `panels`: wall panels drawn.
    - `goal_visible`: the goal flag was drawn.
    """

    pedestrians: list[int] = field(default_factory=list)
    ped_bbox_px: dict[int, tuple[int, int, int, int]] = field(default_factory=dict)
    ped_shirt_bgr: dict[int, BGR] = field(default_factory=dict)
    boxes: list[str] = field(default_factory=list)
    panels: int = 0
    goal_visible: bool = False
    polygons: int = 0


class Scene:
    """The static part of the camera's world for one layout; `render` draws a frame."""

    def __init__(self, layout: Layout, params: CameraParams | None = None) -> None:
        self.layout = layout
        self.params = params or CameraParams()
        self._background = self._make_background()
        self._panels, self._panel_normals, self._panel_bgr = self._make_panels()
        self._boxes = self._make_boxes()
        self._grid = self._make_grid()
        self._grid_bgr = [
            haze(
                np.asarray(GRID_BGR, float) * (1 - f) + np.asarray(FLOOR_BGR, float) * f,
                0.5 * (lo + hi),
            )
            for (lo, hi), f in zip(GRID_BANDS_M, (0.0, 0.2, 0.45, 0.7), strict=True)
        ]
        self._baseboards = self._panels.copy()
        if self._baseboards.shape[0]:
            self._baseboards[:, 2:4, 2] = BASEBOARD_M
        self._box_centres = np.array([b.centre for b in self._boxes]).reshape(-1, 2)
        pts, starts, s = [], [], 0
        for b in self._boxes:
            m = b.base.shape[0]
            pts.append(np.hstack([b.base, np.zeros((m, 1))]))
            pts.append(np.hstack([b.base, np.full((m, 1), b.height_m)]))
            starts.append(s)
            s += 2 * m
        self._box_pts = np.vstack(pts) if pts else np.zeros((0, 3))
        self._box_start = starts
        faces, fnorm, fowner, fbgr = [], [], [], []
        for j, b in enumerate(self._boxes):
            m = b.base.shape[0]
            for i in range(m):
                k = (i + 1) % m
                x0, y0 = b.base[i]
                x1, y1 = b.base[k]
                hb = b.height_m
                faces.append([[x0, y0, 0.0], [x1, y1, 0.0], [x1, y1, hb], [x0, y0, hb]])
                fnorm.append(b.normals[i])
                fowner.append(j)
                fbgr.append(b.side_bgr[i])
        self._face_pts = np.asarray(faces, dtype=np.float64).reshape(-1, 4, 3)
        self._face_normals = np.asarray(fnorm, dtype=np.float64).reshape(-1, 2)
        self._face_bgr = fbgr
        self._box_faces = [
            [f for f, o in enumerate(fowner) if o == j] for j in range(len(self._boxes))
        ]
        ang = np.linspace(0.0, 2.0 * math.pi, 16, endpoint=False)
        self._unit_circle = np.stack([np.cos(ang), np.sin(ang)], axis=1)

    # --- static geometry -------------------------------------------------------------------

    def _make_background(self) -> np.ndarray:
        """Ceiling and floor, each row shaded by its camera depth."""
        p = self.params
        f = p.focal_px
        pitch = math.radians(p.pitch_down_deg)
        rows = (np.arange(p.height_px) - p.cy_px) / f
        dz = -math.cos(pitch) * rows - math.sin(pitch)  # world z of the ray (cam z = 1)
        bg = np.empty((p.height_px, p.width_px, 3), dtype=np.uint8)
        for r in range(p.height_px):
            if dz[r] < -1e-6:
                depth, base = p.height_m / -dz[r], FLOOR_BGR
            elif dz[r] > 1e-6:
                depth, base = (CEILING_M - p.height_m) / dz[r], CEILING_BGR
            else:
                depth, base = 1e6, FLOOR_BGR
            bg[r, :, :] = haze(base, min(depth, 200.0))
        return bg

    def _make_panels(self) -> tuple[np.ndarray, np.ndarray, list[tuple[BGR, BGR]]]:
        """Boundary walls' faces split into panels: quads (P, 4, 3), normals, colours."""
        quads, normals, colours = [], [], []
        for ob in self.layout.walls:
            if not _is_boundary(ob, self.layout):
                continue
            v = ob.vertices()
            nrm = _edge_normals(v)
            for i in range(v.shape[0]):
                a, b = v[i], v[(i + 1) % v.shape[0]]
                length = float(np.linalg.norm(b - a))
                k = max(1, math.ceil(length / PANEL_M - 1e-9))
                for j in range(k):
                    pa = a + (b - a) * (j / k)
                    pb = a + (b - a) * ((j + 1) / k)
                    hgt = ob.height_m
                    quads.append(
                        [[pa[0], pa[1], 0.0], [pb[0], pb[1], 0.0], [pb[0], pb[1], hgt],
                         [pa[0], pa[1], hgt]]
                    )  # fmt: skip
                    normals.append(nrm[i])
                    tone = 1.0 if j % 2 == 0 else 0.95
                    wall = tuple(int(c * tone) for c in WALL_BGR)
                    colours.append((_lambert(wall, nrm[i]), BASEBOARD_BGR))
        return np.asarray(quads, dtype=np.float64), np.asarray(normals), colours

    def _make_boxes(self) -> list[_Box]:
        boxes = []
        inner_walls = [w for w in self.layout.walls if not _is_boundary(w, self.layout)]
        for ob, side, top in [(t, CLOTH_SIDE_BGR, CLOTH_TOP_BGR) for t in self.layout.tables] + [
            (w, INNER_WALL_BGR, INNER_WALL_BGR) for w in inner_walls
        ]:
            v = ob.vertices()
            nrm = _edge_normals(v)
            boxes.append(
                _Box(
                    id=ob.id,
                    base=v,
                    height_m=ob.height_m,
                    normals=nrm,
                    side_bgr=tuple(_lambert(side, n) for n in nrm),
                    top_bgr=top,
                    convex=_convex(v),
                    centre=v.mean(axis=0),
                )
            )
        return boxes

    def _make_grid(self) -> np.ndarray:
        """Grid lines on the floor as segments (L, 2, 2): tile seams every GRID_STEP_M."""
        w, h = self.layout.size_m
        xs = np.arange(GRID_STEP_M, w - 1e-9, GRID_STEP_M)
        ys = np.arange(GRID_STEP_M, h - 1e-9, GRID_STEP_M)
        lines = [[[x, 0.0], [x, h]] for x in xs] + [[[0.0, y], [w, y]] for y in ys]
        return np.asarray(lines, dtype=np.float64).reshape(-1, 2, 2)

    # --- the frame -------------------------------------------------------------------------

    def _draw_grid(self, img: np.ndarray, view: CameraView) -> None:
        """Floor tile seams: each grid line cut at camera depths GRID_BANDS_M, each band in
        its own colour fading into the floor, nothing beyond the last band."""
        p = self.params
        seg = self._grid
        a = view.floor_to_camera(seg[:, 0])
        b = view.floor_to_camera(seg[:, 1])
        za, zb = a[:, 2], b[:, 2]
        dz = zb - za
        dz = np.where(np.abs(dz) < 1e-9, 1e-9, dz)
        bands = np.asarray(GRID_BANDS_M)
        lo = np.maximum(bands[:, 0], p.near_m)[:, None]
        t0 = np.clip((lo - za[None]) / dz[None], 0.0, 1.0)
        t1 = np.clip((bands[:, 1:2] - za[None]) / dz[None], 0.0, 1.0)
        ta, tb = np.minimum(t0, t1).ravel(), np.maximum(t0, t1).ravel()
        keep = (tb - ta) > 1e-6
        band = np.repeat(np.arange(bands.shape[0]), za.shape[0])[keep]
        aa = np.tile(a, (bands.shape[0], 1))[keep]
        bb = np.tile(b, (bands.shape[0], 1))[keep]
        ta, tb = ta[keep], tb[keep]
        ends = np.concatenate([aa + ta[:, None] * (bb - aa), aa + tb[:, None] * (bb - aa)])
        uv = np.clip(view.project(ends) * 16.0, -(2**26), 2**26).astype(np.int32)
        k = aa.shape[0]
        segs = np.stack([uv[:k], uv[k:]], axis=1)
        for j, colour in enumerate(self._grid_bgr):
            sel = band == j
            if sel.any():
                cv2.polylines(img, segs[sel], False, colour, 1, cv2.LINE_8, 4)

    def render(
        self, state: WorldState, out: np.ndarray | None = None
    ) -> tuple[np.ndarray, RenderInfo]:
        """Draw the camera image of `state` (into `out` if given). Returns (BGR image, info)."""
        p = self.params
        view = CameraView.from_robot(p, state.robot)
        img = out if out is not None else np.empty_like(self._background)
        np.copyto(img, self._background)
        self._draw_grid(img, view)
        dl = DisplayList()
        eye = view.eye_m[:2]
        n = state.n_pedestrians
        pos = np.asarray(state.ped_pos_m, dtype=np.float64).reshape(-1, 2)

        # Floor decals: goal disc, group rings, shadows (they never hide anything standing).
        goal = np.array([self.layout.goal.x_m, self.layout.goal.y_m])
        gcam = view.floor_to_camera(goal + self.layout.goal_radius_m * self._unit_circle)
        gdepth = float(gcam[:, 2].mean())
        dl.add(gcam, GOAL_BGR, gdepth)
        dl.add(
            view.floor_to_camera(goal + 0.6 * self.layout.goal_radius_m * self._unit_circle),
            GOAL_INNER_BGR,
            gdepth,
        )
        groups = np.asarray(state.ped_group).reshape(-1)
        for gid in np.unique(groups[groups >= 0]).tolist():
            members = pos[groups == gid]
            if members.shape[0] < 2:
                continue
            ring = (members[:, None, :] + GROUP_RING_M * self._unit_circle[None]).reshape(-1, 2)
            hull = cv2.convexHull(ring.astype(np.float32)).reshape(-1, 2).astype(np.float64)
            hcam = view.floor_to_camera(hull)
            colour = np.asarray(group_bgr(gid), float) * 0.55 + np.asarray(FLOOR_BGR) * 0.45
            dl.add(hcam, tuple(colour.tolist()), float(hcam[:, 2].mean()))
        if n:
            shadows = view.floor_to_camera(
                (pos[:, None, :] + 0.28 * self._unit_circle[None]).reshape(-1, 2)
            ).reshape(n, -1, 3)
            for i in range(n):
                dl.add(shadows[i], SHADOW_BGR, float(shadows[i, 0, 2]))

        # Boundary walls, panel by panel, each with its baseboard.
        if self._panels.shape[0]:
            facing = np.einsum("ij,ij->i", eye - self._panels[:, 0, :2], self._panel_normals) > 0
            idx = np.flatnonzero(facing)
            quads = view.to_camera(self._panels[idx].reshape(-1, 3)).reshape(-1, 4, 3)
            bases = view.to_camera(self._baseboards[idx].reshape(-1, 3)).reshape(-1, 4, 3)
            depth = quads[:, :, 2].mean(axis=1)
            for j, k in enumerate(idx.tolist()):
                if quads[j, :, 2].max() < p.near_m:
                    continue
                dl.add(quads[j], self._panel_bgr[k][0], float(depth[j]), ("panel", k))
                dl.add(bases[j], BASEBOARD_BGR, float(depth[j]))

        # Standing things, farthest first.
        keys: list[tuple[float, int]] = []
        if self._boxes:
            bd = np.linalg.norm(self._box_centres - eye, axis=1)
            keys += [(float(d), j) for j, d in enumerate(bd.tolist())]
        if n:
            pd = np.linalg.norm(pos - eye, axis=1)
            keys += [(float(d), -1 - i) for i, d in enumerate(pd.tolist())]
        keys.append((float(np.linalg.norm(goal - eye)), GOAL_KEY))
        keys.sort(key=lambda k: -k[0])
        people = self._people(view, state) if n else None
        colours = pedestrian_colours(np.asarray(state.ped_ids), groups) if n else []
        faces = self._faces_view(view) if self._boxes else None
        for _, k in keys:
            if k == GOAL_KEY:
                self._queue_goal_flag(dl, view, goal)
            elif k >= 0:
                self._queue_box(dl, view, k, faces)
            elif people is not None:
                i = -1 - k
                if people[1][i]:
                    c = colours[i]
                    parts = people[0][i]
                    depth = float(people[2][i])
                    tag = ("ped", i)
                    for (a, b), colour in zip(PERSON_SLICES, PERSON_COLOURS, strict=True):
                        dl.add(parts[a:b], c[colour], depth, tag)

        drawn = dl.draw(img, view, shade=haze_many)
        info = RenderInfo(polygons=drawn.polygons)
        ids = np.asarray(state.ped_ids).reshape(-1)
        bbox = drawn.bbox_px
        for tag, box in bbox.items():
            kind, j = tag
            if kind == "ped":
                info.pedestrians.append(int(ids[j]))
                info.ped_bbox_px[int(ids[j])] = box
                info.ped_shirt_bgr[int(ids[j])] = haze(colours[j]["shirt"], float(people[2][j]))
            elif kind == "box":
                info.boxes.append(self._boxes[j].id)
            elif kind == "panel":
                info.panels += 1
            elif kind == "goal":
                info.goal_visible = True
        return img, info

    def _queue_box(self, dl: DisplayList, view: CameraView, j: int, faces: _FacesView) -> None:
        """A box's front faces and (seen from above) its top, in camera coordinates."""
        box = self._boxes[j]
        tag = ("box", j)
        for f in self._box_faces[j]:
            if faces.facing[f]:
                dl.add(faces.cam[f], self._face_bgr[f], faces.depth[f], tag)
        if view.eye_m[2] > box.height_m:
            m = box.base.shape[0]
            s = self._box_start[j] + m
            top = faces.box_cam[s : s + m]
            dl.add(top, box.top_bgr, float(top[:, 2].mean()), tag, box.convex)

    def _faces_view(self, view: CameraView) -> _FacesView:
        cam = view.to_camera(self._face_pts.reshape(-1, 3)).reshape(-1, 4, 3)
        facing = (
            np.einsum("ij,ij->i", view.eye_m[:2] - self._face_pts[:, 0, :2], self._face_normals) > 0
        )
        return _FacesView(
            cam=cam,
            facing=facing.tolist(),
            depth=cam[:, :, 2].mean(axis=1).tolist(),
            box_cam=view.to_camera(self._box_pts),
        )

    def _people(
        self, view: CameraView, state: WorldState
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """All pedestrians' body polygons at once: (N, K, 3) camera points, a (N,) mask of
        those entirely beyond the near plane, and their depths (N,)."""
        p = self.params
        pitch = math.radians(p.pitch_down_deg)
        pos = np.asarray(state.ped_pos_m, dtype=np.float64).reshape(-1, 2)
        n = pos.shape[0]
        c0 = view.floor_to_camera(pos)
        front = c0[:, 2] - PERSON_TOP_M * math.sin(pitch) >= p.near_m + 0.05
        scale = np.clip(np.asarray(state.ped_radius_m, dtype=np.float64) / 0.3, 0.85, 1.2)
        # Legs scissor with walking: the stride phase from the distance walked, seen side-on.
        vel = np.asarray(state.ped_vel_mps, dtype=np.float64).reshape(-1, 2)
        speed = np.hypot(vel[:, 0], vel[:, 1])
        lateral = np.abs(vel @ view.rot[0, :2])
        across = np.where(speed > 0.05, lateral / np.maximum(speed, 1e-9), 0.0)
        ids = np.asarray(state.ped_ids, dtype=np.float64).reshape(-1)
        phase = 2.0 * math.pi * speed * state.t_s / STRIDE_M + 1.7 * ids
        swing = 0.13 * across * np.sin(phase) * np.minimum(speed / 0.8, 1.0)
        t = PERSON_TEMPLATE
        lat = t[None, :, 0] * scale[:, None]
        lat[:, SWING_PLUS] += swing[:, None]
        lat[:, SWING_MINUS] -= swing[:, None]
        out = np.empty((n, t.shape[0], 3))
        out[:, :, 0] = c0[:, None, 0] + lat
        out[:, :, 1] = c0[:, None, 1] - t[None, :, 1] * math.cos(pitch)
        out[:, :, 2] = c0[:, None, 2] - t[None, :, 1] * math.sin(pitch)
        return out, front, c0[:, 2]

    def _queue_goal_flag(self, dl: DisplayList, view: CameraView, goal: np.ndarray) -> None:
        p = self.params
        pitch = math.radians(p.pitch_down_deg)
        c0 = view.floor_to_camera(goal[None])[0]
        if c0[2] - 2.2 * math.sin(pitch) < p.near_m + 0.05:
            return
        for shape, colour in ((FLAG_POLE, POLE_BGR), (FLAG_CLOTH, GOAL_BGR)):
            cam = np.empty((shape.shape[0], 3))
            cam[:, 0] = c0[0] + shape[:, 0]
            cam[:, 1] = c0[1] - shape[:, 1] * math.cos(pitch)
            cam[:, 2] = c0[2] - shape[:, 1] * math.sin(pitch)
            dl.add(cam, colour, float(c0[2]), ("goal", 0))


def haze_many(bgr: np.ndarray, depth_m: np.ndarray) -> np.ndarray:
    """Vectorised `haze`: (P, 3) base colours at (P,) depths -> drawn colours."""
    k = HAZE_MAX * (1.0 - np.exp(-np.maximum(depth_m, 0.0) / HAZE_SCALE_M))
    return bgr * (1.0 - k[:, None]) + HAZE_BGR[None, :] * k[:, None]


def _person_parts() -> tuple[np.ndarray, list[tuple[int, int]], list[str]]:
    """A standing person seen from the front, in (lateral_m, height_m) billboard coordinates:
    the template points, each part's slice, each part's colour name."""
    a = np.linspace(0.0, 2.0 * math.pi, 12, endpoint=False)
    head = np.stack([HEAD_RADIUS_M * np.cos(a), HEAD_CENTRE_M + HEAD_RADIUS_M * np.sin(a)], 1)
    ha = np.linspace(-0.15, math.pi + 0.15, 8)
    r = HEAD_RADIUS_M * 1.04
    hair = np.stack([r * np.cos(ha), HEAD_CENTRE_M + 0.01 + r * np.sin(ha)], 1)
    parts = [
        ("trousers", np.array([[-0.15, 0.0], [-0.03, 0.0], [-0.02, 0.88], [-0.16, 0.88]])),
        ("trousers", np.array([[0.03, 0.0], [0.15, 0.0], [0.16, 0.88], [0.02, 0.88]])),
        (
            "shirt",
            np.array(
                [
                    [-0.17, 0.84],
                    [0.17, 0.84],
                    [0.22, 1.36],
                    [0.16, 1.47],
                    [-0.16, 1.47],
                    [-0.22, 1.36],
                ]
            ),
        ),
        ("skin", np.array([[-0.04, 1.44], [0.04, 1.44], [0.04, 1.54], [-0.04, 1.54]])),
        ("skin", head),
        ("hair", hair),
    ]
    pts, slices, names, s = [], [], [], 0
    for name, arr in parts:
        pts.append(arr)
        slices.append((s, s + arr.shape[0]))
        names.append(name)
        s += arr.shape[0]
    return np.vstack(pts), slices, names


PERSON_TEMPLATE, PERSON_SLICES, PERSON_COLOURS = _person_parts()
PERSON_TOP_M = HEAD_CENTRE_M + HEAD_RADIUS_M + 0.02
SWING_PLUS = [0, 1]
"""Template indices of the left foot (swings +) and the right foot (swings -)."""
SWING_MINUS = [4, 5]
FLAG_POLE = np.array([[-0.03, 0.0], [0.03, 0.0], [0.03, 2.1], [-0.03, 2.1]])
FLAG_CLOTH = np.array([[0.03, 2.1], [0.6, 1.9], [0.03, 1.7]])
GOAL_KEY = 1 << 30
