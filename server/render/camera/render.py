"""The first-person renderer: a flat-shaded view of the hall from the robot's camera.

`Scene(layout, params)` precomputes everything static (the background with the floor's and
ceiling's depth shading per image row, the walls, the table boxes, the floor grid, the body
template); then `scene.render(state)` draws one frame in a millisecond or two with OpenCV
polygon fills (which release the GIL) and returns the image with a `RenderInfo` of what was
drawn.

Drawing order (painter's algorithm, farther first):
1. background: ceiling and floor, shaded by camera depth (exact per row for a level camera);
2. the floor grid (1 m tiles) up to 10 m depth, fading out, clipped to the near plane;
3. floor decals: the goal disc, shadows of pedestrians (no group marks);
4. the hall's boundary walls with baseboards (nothing stands behind them);
5. standing things sorted by distance, farthest first: tables and interior walls as boxes
   (back faces culled), pedestrians as camera-facing bodies turned towards their walking
   direction (feet, nose, hair) with a gait from the distance walked, the goal flag.

Steps 4-5 are one batch: every polygon of the frame sits in one padded (T, K, 3) array of
camera-space vertices (a polygon with fewer than K vertices repeats its last one), so the
transform, back-face test, projection, culling, ordering (numpy lexsort on object distance,
then part) and depth shading are a few vectorised operations; Python only loops over the
fills. Polygons crossing the near plane are clipped in camera space before projection.
Depth shading blends every colour towards a haze colour with camera depth.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from server.render.camera.palette import pedestrian_colours_cached
from server.render.camera.params import CameraParams
from server.render.camera.projection import CameraView, clip_polygon_near, clip_polygon_rect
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
GOAL_INNER_BGR = (60, 140, 200)
POLE_BGR = (90, 90, 90)
SHADOW_BGR = (80, 88, 95)

CEILING_M = 4.0
"""Height of the hall's ceiling (m)."""
GRID_STEP_M = 1.0
"""Floor tile size (m)."""
GRID_BANDS_M = ((0.0, 4.0), (4.0, 7.0), (7.0, 10.0))
"""Camera-depth bands of the grid, fading into the floor; none beyond (it would alias)."""
BASEBOARD_M = 0.12
SHADOW_M = 0.28
HAZE_MAX = 0.6
HAZE_SCALE_M = 18.0
LIGHT_DIR = np.array([0.45, 0.8])
"""Horizontal direction the light comes from; faces facing it are brighter."""
HEAD_RADIUS_M = 0.11
HEAD_CENTRE_M = 1.57
STRIDE_M = 1.4
"""Walking legs swing once per this distance."""
DETAIL_M = 10.0
"""Beyond this camera depth, small details are skipped (hair)."""
K_MAX = 12
"""Vertices per polygon slot in the batch (shorter polygons repeat their last vertex)."""

WALL_KEY = 1e9
"""Sort key of the boundary walls: drawn before everything standing."""
TAG_NONE, TAG_PANEL, TAG_BOX, TAG_PED, TAG_GOAL = 0, 1, 2, 3, 4


def haze(colour: BGR | np.ndarray, depth_m: float) -> BGR:
    """Blend a colour towards the haze with camera depth (the depth shading)."""
    k = HAZE_MAX * (1.0 - math.exp(-max(depth_m, 0.0) / HAZE_SCALE_M))
    c = np.asarray(colour, dtype=np.float64) * (1.0 - k) + HAZE_BGR * k
    return int(c[0]), int(c[1]), int(c[2])


def haze_many(bgr: np.ndarray, depth_m: np.ndarray) -> np.ndarray:
    """Vectorised `haze`: (P, 3) base colours at (P,) depths -> drawn colours (float)."""
    k = HAZE_MAX * (1.0 - np.exp(-np.maximum(depth_m, 0.0) / HAZE_SCALE_M))
    return bgr * (1.0 - k[:, None]) + HAZE_BGR[None, :] * k[:, None]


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


def _pad(points: np.ndarray, k: int) -> np.ndarray:
    """A polygon (M, D) padded to k rows by repeating its last vertex."""
    m = points.shape[0]
    if m >= k:
        return points
    return np.vstack([points, np.repeat(points[-1:], k - m, axis=0)])


@dataclass(slots=True)
class RenderInfo:
    """What one frame drew, for tests and overlays.

    - `pedestrians`: ids in drawing order (farthest first); a pedestrian behind the camera or
      outside the image is absent.
    - `ped_bbox_px`: id -> (u0, v0, u1, v1) image box of the drawn body.
    - `ped_shirt_bgr`: id -> the shirt colour as drawn (after depth shading).
    - `boxes`: ids of the tables/interior walls drawn (sorted); `panels`: wall faces drawn.
    - `goal_visible`: the goal flag was drawn; `polygons`: fills issued.
    """

    pedestrians: list[int] = field(default_factory=list)
    ped_bbox_px: dict[int, tuple[int, int, int, int]] = field(default_factory=dict)
    ped_shirt_bgr: dict[int, BGR] = field(default_factory=dict)
    boxes: list[str] = field(default_factory=list)
    panels: int = 0
    goal_visible: bool = False
    polygons: int = 0


@dataclass(frozen=True, slots=True)
class _Static:
    """Every wall, baseboard, seam, table face and table top as one padded batch.

    - `pts` (S, K, 3) world vertices, `lens` (S,) real vertex counts;
    - `normal` (S, 2) outward horizontal normal (zero for tops), `top_m` (S,): a top is seen
      only from above this height (+inf for vertical faces: never as a top);
    - `owner` (S,): -1 for boundary walls, else the box index; `sub` (S,) order within owner;
    - `bgr` (S, 3) lit base colours; `tag` (S,) TAG_*; `convex` (S,) bool.
    """

    pts: np.ndarray
    lens: np.ndarray
    normal: np.ndarray
    top_m: np.ndarray
    owner: np.ndarray
    sub: np.ndarray
    bgr: np.ndarray
    tag: np.ndarray
    convex: np.ndarray


def _build_static(layout: Layout) -> tuple[_Static, list[str], np.ndarray]:
    """The static batch, the box ids and the box centres (B, 2)."""
    rows: list[tuple[np.ndarray, np.ndarray, float, int, int, BGR, int, bool]] = []

    def quad(a, b, lo, hi):
        return np.array([[a[0], a[1], lo], [b[0], b[1], lo], [b[0], b[1], hi], [a[0], a[1], hi]])

    inner_walls = [w for w in layout.walls if not _is_boundary(w, layout)]
    for ob in layout.walls:
        if ob in inner_walls:
            continue
        v = ob.vertices()
        nrm = _edge_normals(v)
        for i in range(v.shape[0]):
            a, b = v[i], v[(i + 1) % v.shape[0]]
            rows.append(
                (quad(a, b, 0.0, ob.height_m), nrm[i], np.inf, -1, 0, _lambert(WALL_BGR, nrm[i]),
                 TAG_PANEL, True)
            )  # fmt: skip
            rows.append(
                (quad(a, b, 0.0, BASEBOARD_M), nrm[i], np.inf, -1, 1, BASEBOARD_BGR, TAG_NONE,
                 True)
            )  # fmt: skip
    boxes = [(t, CLOTH_SIDE_BGR, CLOTH_TOP_BGR) for t in layout.tables]
    boxes += [(w, INNER_WALL_BGR, INNER_WALL_BGR) for w in inner_walls]
    ids, centres = [], []
    k_max = K_MAX
    for j, (ob, side, top) in enumerate(boxes):
        v = ob.vertices()
        nrm = _edge_normals(v)
        h = ob.height_m
        for i in range(v.shape[0]):
            a, b = v[i], v[(i + 1) % v.shape[0]]
            rows.append((quad(a, b, 0.0, h), nrm[i], np.inf, j, 0, _lambert(side, nrm[i]),
                         TAG_BOX, True))  # fmt: skip
        top_pts = np.hstack([v, np.full((v.shape[0], 1), h)])
        k_max = max(k_max, v.shape[0])
        rows.append((top_pts, np.zeros(2), h, j, 1, top, TAG_BOX, _convex(v)))
        ids.append(ob.id)
        centres.append(v.mean(axis=0))
    static = _Static(
        pts=np.stack([_pad(r[0], k_max) for r in rows]) if rows else np.zeros((0, k_max, 3)),
        lens=np.array([r[0].shape[0] for r in rows], dtype=np.intp),
        normal=np.array([r[1] for r in rows], dtype=np.float64).reshape(-1, 2),
        top_m=np.array([r[2] for r in rows], dtype=np.float64),
        owner=np.array([r[3] for r in rows], dtype=np.intp),
        sub=np.array([r[4] for r in rows], dtype=np.intp),
        bgr=np.array([r[5] for r in rows], dtype=np.float64).reshape(-1, 3),
        tag=np.array([r[6] for r in rows], dtype=np.intp),
        convex=np.array([r[7] for r in rows], dtype=bool),
    )
    return static, ids, np.array(centres, dtype=np.float64).reshape(-1, 2)


def _person_parts() -> tuple[np.ndarray, np.ndarray, list[str]]:
    """A standing person seen from the front, in (lateral_m, height_m) billboard coordinates:
    padded parts (7, K_MAX, 2), their vertex counts, their colour names. In drawing order:
    the arms (behind the torso), the legs with their feet, the torso, the head, the hair.
    `_people` bends this template per person: feet, nose and hair towards the walking
    direction, a narrower torso in profile, legs and arms swinging with the distance walked."""
    a = np.linspace(0.0, 2.0 * math.pi, 12, endpoint=False)
    head = np.stack([HEAD_RADIUS_M * np.cos(a), HEAD_CENTRE_M + HEAD_RADIUS_M * np.sin(a)], 1)
    r = HEAD_RADIUS_M * 1.04
    hair = np.stack([r * np.cos(HAIR_FRONT), HEAD_CENTRE_M + 0.01 + r * np.sin(HAIR_FRONT)], 1)
    torso = [[-0.17, 0.84], [0.17, 0.84], [0.22, 1.36], [0.16, 1.47], [-0.16, 1.47], [-0.22, 1.36]]
    parts = [
        ("skin", np.array([[-0.25, 1.40], [-0.18, 1.40], [-0.20, 0.86], [-0.26, 0.86]])),
        ("skin", np.array([[0.18, 1.40], [0.25, 1.40], [0.26, 0.86], [0.20, 0.86]])),
        ("trousers", np.array(LEG_L)),
        ("trousers", np.array(LEG_R)),
        ("shirt", np.array(torso)),
        ("skin", head),
        ("hair", hair),
    ]
    return (
        np.stack([_pad(p, K_MAX) for _, p in parts]),
        np.array([p.shape[0] for _, p in parts], dtype=np.intp),
        [name for name, _ in parts],
    )


HAIR_FRONT = np.linspace(-0.15, math.pi + 0.15, 12)
"""The hair's arc (rad, counter-clockwise from the right) seen from the front: the top of the
head. Seen from behind it covers the whole head, in profile the back half."""
HAIR_PROFILE = (0.9, 1.5 * math.pi - 0.2)
"""The hair's arc facing right in profile: from the forehead over the top to the nape
(facing left: mirrored)."""
LEG_L = [[-0.15, 0.0], [-0.03, 0.0], [-0.03, 0.07], [-0.02, 0.88], [-0.16, 0.88], [-0.15, 0.07]]
LEG_R = [[0.03, 0.0], [0.15, 0.0], [0.15, 0.07], [0.16, 0.88], [0.02, 0.88], [0.03, 0.07]]
"""A leg with its foot: the sole (vertices 0, 1) reaches forward as the toe (see FOOT_M)."""
ARM_L, ARM_R, LEG_L_PART, LEG_R_PART, TORSO_PART, HEAD_PART, HAIR_PART = range(7)
FOOT_M = 0.13
"""How far a foot reaches ahead of the leg, seen side-on."""
NOSE_M = 0.035
"""How far the nose stands out of the head's outline, seen side-on."""
PERSON_PARTS, PERSON_LENS, PERSON_COLOURS = _person_parts()
PERSON_TOP_M = HEAD_CENTRE_M + HEAD_RADIUS_M + 0.02
FLAG = np.stack(
    [
        _pad(np.array([[-0.03, 0.0], [0.03, 0.0], [0.03, 2.1], [-0.03, 2.1]]), K_MAX),
        _pad(np.array([[0.03, 2.1], [0.6, 1.9], [0.03, 1.7]]), K_MAX),
    ]
)
FLAG_LENS = np.array([4, 3], dtype=np.intp)
FLAG_BGR = np.array([POLE_BGR, GOAL_BGR], dtype=np.float64)
_A = np.linspace(0.0, 2.0 * math.pi, K_MAX, endpoint=False)
CIRCLE = np.stack([np.cos(_A), np.sin(_A)], axis=1)
"""A unit K_MAX-gon (floor discs)."""


class Scene:
    """The static part of the camera's world for one layout; `render` draws a frame."""

    def __init__(self, layout: Layout, params: CameraParams | None = None) -> None:
        self.layout = layout
        self.params = params or CameraParams()
        self._background = self._make_background()
        self._static, self._box_ids, self._box_centres = _build_static(layout)
        self._grid = self._make_grid()
        self._grid_bgr = [
            haze(
                np.asarray(GRID_BGR, float) * (1 - f) + np.asarray(FLOOR_BGR, float) * f,
                0.5 * (lo + hi),
            )
            for (lo, hi), f in zip(GRID_BANDS_M, (0.0, 0.3, 0.6), strict=True)
        ]
        self._grid_cuts = np.array(
            [max(GRID_BANDS_M[0][0], self.params.near_m)] + [hi for _, hi in GRID_BANDS_M]
        )
        self._bgr_cache: dict[tuple, np.ndarray] = {}
        self._shadow_bgr = haze(SHADOW_BGR, 8.0)
        self._grid_ends = np.vstack([self._grid[:, 0], self._grid[:, 1]])
        self._c16 = 16.0 * np.array([self.params.cx_px, self.params.cy_px])
        self._layouts: dict[tuple[int, bool], dict[str, np.ndarray]] = {}
        self._goal = np.array([layout.goal.x_m, layout.goal.y_m])

    # --- static geometry -------------------------------------------------------------------

    def _make_background(self) -> np.ndarray:
        """Ceiling and floor, each row shaded by its camera depth."""
        p = self.params
        pitch = math.radians(p.pitch_down_deg)
        rows = (np.arange(p.height_px) - p.cy_px) / p.focal_px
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

    def _make_grid(self) -> np.ndarray:
        """Grid lines on the floor as segments (L, 2, 2): tile seams every GRID_STEP_M."""
        w, h = self.layout.size_m
        xs = np.arange(GRID_STEP_M, w - 1e-9, GRID_STEP_M)
        ys = np.arange(GRID_STEP_M, h - 1e-9, GRID_STEP_M)
        lines = [[[x, 0.0], [x, h]] for x in xs] + [[[0.0, y], [w, y]] for y in ys]
        return np.asarray(lines, dtype=np.float64).reshape(-1, 2, 2)

    # --- the frame -------------------------------------------------------------------------

    def _draw_grid(self, img: np.ndarray, view: CameraView) -> None:
        """Floor tile seams: each grid line cut at the camera depths of GRID_BANDS_M (camera
        depth is linear along a floor line), each band in its own colour fading into the
        floor, nothing beyond the last band."""
        seg = self._grid
        if seg.shape[0] == 0:
            return
        both = view.floor_to_camera(self._grid_ends)
        n = seg.shape[0]
        a, d = both[:n], both[n:] - both[:n]
        dz = np.where(np.abs(d[:, 2]) < 1e-9, 1e-9, d[:, 2])
        t = np.clip((self._grid_cuts[:, None] - a[None, :, 2]) / dz[None], 0.0, 1.0)  # (B+1, L)
        ends = a[None] + t[..., None] * d[None]  # (B+1, L, 3)
        # Drawn pieces lie between cuts, so z >= near; the clamp only guards unused ends.
        scale = (16.0 * self.params.focal_px) / np.maximum(ends[..., 2:3], self.params.near_m)
        uv = (ends[..., :2] * scale + self._c16).astype(np.int32)
        long = np.abs(np.diff(t, axis=0)) > 1e-6  # (B, L)
        for j, colour in enumerate(self._grid_bgr):
            sel = long[j]
            if sel.any():
                segs = np.stack([uv[j][sel], uv[j + 1][sel]], axis=1)
                cv2.polylines(img, segs, False, colour, 1, cv2.LINE_8, 4)

    def render(
        self, state: WorldState, out: np.ndarray | None = None, with_info: bool = True
    ) -> tuple[np.ndarray, RenderInfo]:
        """Draw the camera image of `state` (into `out` if given). Returns (BGR image, info);
        without `with_info` the info is left empty (the live stream does not need it)."""
        p = self.params
        view = CameraView.from_robot(p, state.robot)
        img = out if out is not None else np.empty_like(self._background)
        np.copyto(img, self._background)
        self._draw_grid(img, view)
        eye = view.eye_m
        n = state.n_pedestrians
        pos = np.asarray(state.ped_pos_m, dtype=np.float64).reshape(-1, 2)

        # Floor decals: the goal disc and the shadows. They are batched before the walls
        # (which never cover the hall's floor) and under everything standing. No mark shows
        # who walks together (the ground-truth groups): the participant reads groups from the
        # people, as in every condition; the experimenter's map outlines them.
        people = self._people(view, state) if n else None
        goal = self._goal
        d_centre = [goal, goal]
        d_radius = [self.layout.goal_radius_m, 0.6 * self.layout.goal_radius_m]
        d_bgr = [GOAL_BGR, GOAL_INNER_BGR]
        centres = np.array(d_centre)
        radii = np.array(d_radius)
        dec_bgr = np.array(d_bgr, dtype=np.float64)
        if people is not None and people["front"].any():
            feet = pos[people["front"]]
            centres = np.vstack([centres, feet])
            radii = np.concatenate([radii, np.full(feet.shape[0], SHADOW_M)])
        self._draw_decals(img, view, centres, radii, dec_bgr, len(d_centre))

        # Walls and everything standing: one batch.
        st = self._static
        s_cam = view.to_camera(st.pts.reshape(-1, 3)).reshape(st.pts.shape)
        s_ok = np.einsum("ij,ij->i", eye[:2] - st.pts[:, 0, :2], st.normal) > 0
        s_ok |= eye[2] > st.top_m
        box_key = np.hypot(*(self._box_centres - eye[:2]).T) if len(self._box_ids) else None
        s_key = np.full(st.owner.shape[0], WALL_KEY)
        if box_key is not None:
            s_key = np.where(st.owner >= 0, box_key[np.maximum(st.owner, 0)], WALL_KEY)
        cams = [s_cam]
        keys = [s_key]
        bgrs = [st.bgr]
        oks = [s_ok]
        depths = [np.full(st.owner.shape[0], np.nan)]
        if people is not None:
            m = people["parts"].shape[0] * people["parts"].shape[1]
            cams.append(people["parts"].reshape(m, K_MAX, 3))
            keys.append(np.repeat(np.hypot(*(pos - eye[:2]).T), len(PERSON_LENS)))
            bgrs.append(people["bgr"].reshape(m, 3))
            ped_ok = np.repeat(people["front"][:, None], len(PERSON_LENS), axis=1)
            ped_ok[:, HAIR_PART] &= people["depth"] < DETAIL_M  # far heads: skin only
            oks.append(ped_ok.ravel())
            depths.append(np.repeat(people["depth"], len(PERSON_LENS)))
        flag = self._flag(view)
        if flag is not None:
            cams.append(flag)
            keys.append(np.full(2, float(np.hypot(*(goal - eye[:2])))))
            bgrs.append(FLAG_BGR)
            oks.append(np.ones(2, dtype=bool))
            depths.append(np.full(2, np.nan))
        lay = self._layout_of(n if people is not None else 0, flag is not None)
        info = RenderInfo()
        drawn, boxes = self._fill_batch(
            img,
            view,
            np.concatenate(cams),
            lay["lens"],
            np.concatenate(keys),
            lay["sub"],
            np.concatenate(bgrs),
            np.concatenate(oks),
            lay["convex"],
            np.concatenate(depths),
            lay["clip"],
        )
        if not with_info:
            return img, info
        tag = lay["tag"][drawn]
        tid = lay["tag_id"][drawn]
        info.polygons = int(drawn.shape[0])
        info.panels = int((tag == TAG_PANEL).sum())
        info.boxes = sorted(self._box_ids[j] for j in set(tid[tag == TAG_BOX].tolist()))
        info.goal_visible = bool((tag == TAG_GOAL).any())
        if people is not None:
            rows = slice(st.owner.shape[0], st.owner.shape[0] + n * len(PERSON_LENS))
            ped_box = [
                tuple(b)
                for b in np.stack(
                    [
                        boxes[0][rows].reshape(n, -1).min(axis=1),
                        boxes[1][rows].reshape(n, -1).min(axis=1),
                        boxes[2][rows].reshape(n, -1).max(axis=1),
                        boxes[3][rows].reshape(n, -1).max(axis=1),
                    ],
                    axis=1,
                )
                .astype(int)
                .tolist()
            ]
            ids = np.asarray(state.ped_ids).reshape(-1)
            shirt_i = PERSON_COLOURS.index("shirt")
            shirts = [
                tuple(c)
                for c in np.clip(haze_many(people["bgr"][:, shirt_i], people["depth"]), 0, 255)
                .astype(int)
                .tolist()
            ]
            seen: set[int] = set()
            for i in tid[tag == TAG_PED].tolist():  # drawing order: farthest first
                if i in seen:
                    continue
                seen.add(i)
                pid = int(ids[i])
                info.pedestrians.append(pid)
                info.ped_bbox_px[pid] = ped_box[i]
                info.ped_shirt_bgr[pid] = shirts[i]
        return img, info

    def _draw_decals(
        self,
        img: np.ndarray,
        view: CameraView,
        centres: np.ndarray,
        radii: np.ndarray,
        bgr: np.ndarray,
        n_solid: int,
    ) -> None:
        """Floor discs (D, K-gons): the first `n_solid` one by one in `bgr`, the rest (the
        shadows, which never overlap) in one call."""
        p = self.params
        nd = centres.shape[0]
        cam = view.floor_to_camera(
            (centres[:, None, :] + radii[:, None, None] * CIRCLE[None]).reshape(-1, 2)
        ).reshape(nd, K_MAX, 3)
        z = cam[:, :, 2]
        scale = (16.0 * p.focal_px) / np.maximum(z, p.near_m)[:, :, None]
        pts = (cam[:, :, :2] * scale + self._c16).astype(np.int32)
        behind = (z < p.near_m).any(axis=1).tolist()
        colours = np.clip(haze_many(bgr, z[:n_solid].mean(axis=1)), 0, 255)
        for i, colour in enumerate(colours.astype(np.int32).tolist()):
            poly = pts[i]
            if behind[i]:
                clipped = clip_polygon_near(cam[i], p.near_m)
                if clipped.shape[0] < 3:
                    continue
                poly = (view.project(clipped) * 16.0).astype(np.int32)
            cv2.fillPoly(img, [poly], colour, cv2.LINE_8, 4)
        if nd > n_solid:  # shadows: their people are wholly beyond the near plane
            cv2.fillPoly(img, list(pts[n_solid:]), self._shadow_bgr, cv2.LINE_8, 4)

    def _layout_of(self, n_people: int, flag: bool) -> dict[str, np.ndarray]:
        """The per-polygon arrays of a batch that depend only on how many people are in it
        and whether the flag is (cached): lens, sub, tag, tag_id, convex, clip."""
        ck = (n_people, flag)
        got = self._layouts.get(ck)
        if got is not None:
            return got
        st, n, k = self._static, n_people, len(PERSON_LENS)
        parts = [
            (st.lens, st.sub, st.tag, st.owner, st.convex, np.ones(st.owner.shape[0], bool)),
            (np.tile(PERSON_LENS, n), np.tile(np.arange(k), n), np.full(n * k, TAG_PED),
             np.repeat(np.arange(n), k), np.ones(n * k, bool), np.ones(n * k, bool)),
        ]  # fmt: skip
        if flag:
            parts.append(
                (FLAG_LENS, np.arange(2), np.full(2, TAG_GOAL), np.zeros(2, np.intp),
                 np.ones(2, bool), np.ones(2, bool))
            )  # fmt: skip
        names = ("lens", "sub", "tag", "tag_id", "convex", "clip")
        got = {name: np.concatenate([p[i] for p in parts]) for i, name in enumerate(names)}
        if len(self._layouts) > 64:
            self._layouts.clear()
        self._layouts[ck] = got
        return got

    def _fill_batch(
        self,
        img: np.ndarray,
        view: CameraView,
        cam: np.ndarray,
        lens: np.ndarray,
        key: np.ndarray,
        sub: np.ndarray,
        bgr: np.ndarray,
        ok: np.ndarray,
        convex: np.ndarray,
        depth: np.ndarray,
        clip: np.ndarray,
    ) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
        """Fill padded camera-space polygons (T, K, 3) in painter's order (key descending,
        then sub ascending), skipping back faces (~ok), polygons wholly behind the near plane
        and those off the image; shaded at `depth` (NaN: their mean vertex depth). Polygons
        crossing the near plane are clipped, or dropped where `clip` is false (thin details
        beside the camera). Returns the indices filled, in order, and every polygon's image
        box (u_min, v_min, u_max, v_max) as (T,) arrays."""
        p = self.params
        near = p.near_m
        z = cam[:, :, 2]
        behind = z < near
        crossing = behind.any(axis=1)
        ok = ok & ~behind.all(axis=1) & ~(crossing & ~clip)
        f = p.focal_px
        inv = 1.0 / np.maximum(z, near)
        u = p.cx_px + f * cam[:, :, 0] * inv
        v = p.cy_px + f * cam[:, :, 1] * inv
        umin, umax, vmin, vmax = u.min(axis=1), u.max(axis=1), v.min(axis=1), v.max(axis=1)
        off = (umax < 0) | (umin > p.width_px) | (vmax < 0) | (vmin > p.height_px)
        ok &= crossing | ~off
        idx = np.flatnonzero(ok)  # sort only what may be drawn (most of the hall is not)
        order = idx[np.lexsort((sub[idx], -key[idx]))]
        pts = np.empty((*u.shape, 2), dtype=np.int32)  # 4 fractional bits; z >= near
        np.multiply(u, 16.0, out=pts[:, :, 0], casting="unsafe")
        np.multiply(v, 16.0, out=pts[:, :, 1], casting="unsafe")
        depth = np.where(np.isnan(depth), np.maximum(z, 0.0).mean(axis=1), depth)
        colours = np.clip(haze_many(bgr, depth), 0, 255).astype(np.int32).tolist()
        crossing_l, convex_l, lens_l = crossing.tolist(), convex.tolist(), lens.tolist()
        fill_convex, fill = cv2.fillConvexPoly, cv2.fillPoly
        skipped: list[int] = []
        for i in order.tolist():
            if crossing_l[i]:
                clipped = clip_polygon_near(cam[i, : lens_l[i]], near)
                if clipped.shape[0] < 3:
                    skipped.append(i)
                    continue
                uvl = view.project_few(clipped.tolist())
                us, vs = [q[0] for q in uvl], [q[1] for q in uvl]
                if max(us) < 0 or min(us) > p.width_px or max(vs) < 0 or min(vs) > p.height_px:
                    skipped.append(i)
                    continue
                # Near-plane vertices project far outside the image: cut to the image.
                rect = clip_polygon_rect(uvl, -2.0, -2.0, p.width_px + 2, p.height_px + 2)
                if len(rect) < 3:
                    skipped.append(i)
                    continue
                poly = (np.array(rect) * 16.0).astype(np.int32)
            else:
                poly = pts[i, : lens_l[i]]
            if convex_l[i]:
                fill_convex(img, poly, colours[i], cv2.LINE_8, 4)
            else:
                fill(img, [poly], colours[i], cv2.LINE_8, 4)
        if skipped:
            keep = np.ones(ok.shape[0], dtype=bool)
            keep[skipped] = False
            order = order[keep[order]]
        return order, (umin, vmin, umax, vmax)

    def _people(self, view: CameraView, state: WorldState) -> dict[str, np.ndarray | list]:
        """All pedestrians' body parts at once: "parts" (N, 7, K, 3) camera points, "front"
        (N,) those entirely beyond the near plane, "depth" (N,), "bgr" (N, 7, 3) base
        colours."""
        p = self.params
        pitch = math.radians(p.pitch_down_deg)
        pos = np.asarray(state.ped_pos_m, dtype=np.float64).reshape(-1, 2)
        n = pos.shape[0]
        c0 = view.floor_to_camera(pos)
        front = c0[:, 2] - PERSON_TOP_M * math.sin(pitch) >= p.near_m + 0.05
        scale = np.clip(np.asarray(state.ped_radius_m, dtype=np.float64) / 0.3, 0.85, 1.2)
        # Facing: the walking direction in the camera's axes: `side` towards the image's
        # right, `away` from the camera; a person standing still faces the camera.
        vel = np.asarray(state.ped_vel_mps, dtype=np.float64).reshape(-1, 2)
        speed = np.hypot(vel[:, 0], vel[:, 1])
        moving = speed > 0.05
        unit = np.where(moving[:, None], vel / np.maximum(speed, 1e-9)[:, None], 0.0)
        right = view.rot[0, :2]
        ahead = np.array([-right[1], right[0]])  # the camera's forward, horizontal
        side = unit @ right
        away = np.where(moving, unit @ ahead, -1.0)
        # Gait: the phase from the distance walked along the walking direction (straight
        # walking: exactly the distance walked), so feet do not slide over the floor.
        ids = np.asarray(state.ped_ids, dtype=np.float64).reshape(-1)
        walked = pos[:, 0] * unit[:, 0] + pos[:, 1] * unit[:, 1]
        amp = np.minimum(speed / 0.8, 1.0) * moving
        wave = np.sin(2.0 * math.pi * walked / STRIDE_M + 1.7 * ids)
        swing = 0.16 * amp * wave  # fore-aft reach of the left foot (m); the right one: -
        t = PERSON_PARTS
        lat = t[None, :, :, 0] * scale[:, None, None]
        hgt = np.repeat(t[None, :, :, 1], n, axis=0)
        front_on = np.abs(away)[:, None]  # 1 seen from the front or back, 0 in profile
        lat[:, TORSO_PART] *= 0.6 + 0.4 * front_on  # in profile: narrower, the arms and legs
        lat[:, [ARM_L, ARM_R]] *= (0.3 + 0.7 * front_on)[:, :, None]  # one behind the other
        lat[:, [LEG_L_PART, LEG_R_PART]] *= (0.4 + 0.6 * front_on)[:, :, None]
        fwd_l = (swing * side)[:, None]
        lift = (0.06 * amp * np.abs(away))[:, None]
        toe = FOOT_M * np.maximum(side, 0.0)[:, None]
        heel = FOOT_M * np.minimum(side, 0.0)[:, None]
        for leg, sign in ((LEG_L_PART, 1.0), (LEG_R_PART, -1.0)):
            lat[:, leg, [0, 1, 2, 5]] += sign * fwd_l  # the foot swings fore and aft
            lat[:, leg, 0] += heel[:, 0]  # the toe points where the person walks
            lat[:, leg, 1] += toe[:, 0]
            hgt[:, leg, [0, 1, 2, 5]] += lift * np.maximum(sign * wave, 0.0)[:, None]
        lat[:, ARM_L, 2:4] -= fwd_l  # arms swing against the legs
        lat[:, ARM_R, 2:4] += fwd_l
        lat[:, HEAD_PART, 0] += NOSE_M * np.maximum(side, 0.0)  # the nose, in profile
        lat[:, HEAD_PART, 6] -= NOSE_M * np.maximum(-side, 0.0)
        # Hair: the top of the head from the front, all of it from behind; in profile from
        # the forehead over the top to the nape (the face, towards the walking side, shows).
        back = np.clip(away, 0.0, 1.0)
        to_r, to_l = np.maximum(side, 0.0), np.maximum(-side, 0.0)
        f0, f1 = HAIR_FRONT[0], HAIR_FRONT[-1]
        p0, p1 = HAIR_PROFILE
        a0 = f0 + to_r * (p0 - f0) + to_l * (math.pi - p1 - f0)
        a1 = f1 + to_r * (p1 - f1) + to_l * (math.pi - p0 - f1)
        a0 = a0 * (1.0 - back) - 0.5 * math.pi * back
        a1 = a1 * (1.0 - back) + 1.5 * math.pi * back
        ang = a0[:, None] + np.linspace(0.0, 1.0, K_MAX)[None, :] * (a1 - a0)[:, None]
        r_hair = HEAD_RADIUS_M * 1.04
        lat[:, HAIR_PART] = r_hair * np.cos(ang) * scale[:, None]
        hgt[:, HAIR_PART] = HEAD_CENTRE_M + 0.01 + r_hair * np.sin(ang)
        for part, m in enumerate(PERSON_LENS.tolist()):  # padding repeats the last vertex
            if m < K_MAX:
                lat[:, part, m:] = lat[:, part, m - 1 : m]
                hgt[:, part, m:] = hgt[:, part, m - 1 : m]
        out = np.empty((n, *t.shape[:2], 3))
        out[..., 0] = c0[:, None, None, 0] + lat
        out[..., 1] = c0[:, None, None, 1] - hgt * math.cos(pitch)
        out[..., 2] = c0[:, None, None, 2] - hgt * math.sin(pitch)
        ck = tuple(np.asarray(state.ped_ids).tolist())
        bgr = self._bgr_cache.get(ck)
        if bgr is None:
            palette = pedestrian_colours_cached(ck)
            bgr = np.array([[c[k] for k in PERSON_COLOURS] for c in palette], dtype=np.float64)
            if len(self._bgr_cache) > 64:
                self._bgr_cache.clear()
            self._bgr_cache[ck] = bgr
        return {
            "parts": out,
            "front": front,
            "depth": c0[:, 2],
            "bgr": bgr,
        }

    def _flag(self, view: CameraView) -> np.ndarray | None:
        """The goal flag's pole and cloth (2, K, 3) in camera coordinates, or None if the
        flag is not wholly beyond the near plane."""
        p = self.params
        pitch = math.radians(p.pitch_down_deg)
        c0 = view.floor_to_camera(self._goal[None])[0]
        if c0[2] - 2.2 * math.sin(pitch) < p.near_m + 0.05:
            return None
        out = np.empty((*FLAG.shape[:2], 3))
        out[..., 0] = c0[0] + FLAG[..., 0]
        out[..., 1] = c0[1] - FLAG[..., 1] * math.cos(pitch)
        out[..., 2] = c0[2] - FLAG[..., 1] * math.sin(pitch)
        return out
