"""The first-person renderer: who is drawn, occlusion, clipping, groups, the goal."""

from __future__ import annotations

import math

import numpy as np
import pytest
from camera_helpers import make_state, with_groups

from server.render.camera.palette import pedestrian_colours
from server.render.camera.params import CameraParams
from server.render.camera.projection import CameraView
from server.render.camera.render import WALL_BGR, Scene
from sim.layout import load_layout


@pytest.fixture(scope="module")
def scene() -> Scene:
    return Scene(load_layout("open"))


@pytest.fixture(scope="module")
def hall() -> Scene:
    return Scene(load_layout("hall-a"))


def test_pedestrian_behind_the_robot_is_not_drawn(scene: Scene) -> None:
    empty, _ = scene.render(make_state(robot=(10.0, 6.0, 0.0)))
    behind = make_state(robot=(10.0, 6.0, 0.0), ped_pos=[[8.0, 6.0], [9.5, 6.2]])
    img, info = scene.render(behind)
    assert info.pedestrians == []
    assert np.array_equal(img, empty)  # not a single pixel of them
    ahead = make_state(robot=(10.0, 6.0, math.pi), ped_pos=[[8.0, 6.0], [9.5, 6.2]])
    _, info = scene.render(ahead)
    assert sorted(info.pedestrians) == [0, 1]


def test_pedestrian_ahead_is_drawn_where_it_projects(scene: Scene) -> None:
    st = make_state(robot=(5.0, 6.0, 0.0), ped_pos=[[9.0, 5.0]])
    img, info = scene.render(st)
    assert info.pedestrians == [0]
    u0, _, u1, v1 = info.ped_bbox_px[0]
    view = CameraView.from_robot(scene.params, st.robot)
    foot_u, foot_v = view.project_world(np.array([[9.0, 5.0, 0.0]]))[0][0]
    assert u0 < foot_u < u1
    assert foot_u > scene.params.cx_px  # 1 m to the right of the heading
    assert abs(v1 - foot_v) <= 2  # feet on the floor
    # The torso's centre pixel has the shirt colour.
    tu, tv = view.project_world(np.array([[9.0, 5.0, 1.15]]))[0][0]
    assert tuple(img[round(tv), round(tu)]) == info.ped_shirt_bgr[0]


def _torso_pixel(scene: Scene, st, xy) -> tuple[int, int]:
    view = CameraView.from_robot(scene.params, st.robot)
    uv, _ = view.project_world(np.array([[xy[0], xy[1], 1.15]]))
    return round(uv[0, 1]), round(uv[0, 0])


@pytest.mark.parametrize("near_first", [True, False])
def test_near_pedestrian_occludes_far_one(scene: Scene, near_first: bool) -> None:
    near, far = [6.0, 6.0], [9.0, 6.1]
    pos = [near, far] if near_first else [far, near]
    near_id, far_id = (100, 200) if near_first else (200, 100)
    st = make_state(robot=(3.0, 6.0, 0.0), ped_pos=pos, ped_ids=[100, 200])
    img, info = scene.render(st)
    assert info.pedestrians == [far_id, near_id]  # painter's order: far first
    r, c = _torso_pixel(scene, st, far)
    assert tuple(img[r, c]) == info.ped_shirt_bgr[near_id]
    # Alone, the far one would show its own colour at that pixel.
    alone = make_state(robot=(3.0, 6.0, 0.0), ped_pos=[far], ped_ids=[far_id])
    img2, info2 = scene.render(alone)
    assert tuple(img2[r, c]) == info2.ped_shirt_bgr[far_id]
    assert info2.ped_shirt_bgr[far_id] != info.ped_shirt_bgr[near_id]


def test_table_occludes_pedestrian_behind_it_but_not_in_front(hall: Scene) -> None:
    table = hall.layout.tables[0].vertices()
    cx, cy = table.mean(axis=0)
    robot = (cx - 4.0, cy, 0.0)
    behind = make_state(robot=robot, ped_pos=[[cx + 1.5, cy]])
    img, info = hall.render(behind)
    view = CameraView.from_robot(hall.params, behind.robot)
    uv, _ = view.project_world(np.array([[cx + 1.5, cy, 0.3]]))  # knee height: behind cloth
    knee = tuple(img[round(uv[0, 1]), round(uv[0, 0])])
    colours = pedestrian_colours(np.array([0]))[0]
    assert 0 in info.pedestrians
    assert knee != colours["trousers"]
    front = make_state(robot=robot, ped_pos=[[cx - 1.5, cy]])
    img, info = hall.render(front)
    assert tuple(img[_torso_pixel(hall, front, (cx - 1.5, cy))]) == info.ped_shirt_bgr[0]


def test_shirts_say_nothing_of_the_groups() -> None:
    """Members of a ground-truth group dress as anyone else: a shirt's colour is a function of
    the person alone, and members' hues are as far apart as strangers'."""
    import colorsys
    import itertools

    def hue(bgr):
        b, g, r = (v / 255 for v in bgr)
        return colorsys.rgb_to_hsv(r, g, b)[0]

    ids = np.arange(40)
    shirts = [c["shirt"] for c in pedestrian_colours(ids)]
    assert len(set(shirts[:12])) == 12  # everyone distinguishable
    # consecutive ids (how a group's members are numbered) get hues far apart
    gaps = [abs(hue(a) - hue(b)) for a, b in itertools.pairwise(shirts)]
    assert min(min(g, 1 - g) for g in gaps) > 0.2


def test_no_group_mark_on_the_floor_in_the_camera(scene: Scene) -> None:
    """Ground-truth groups are not marked in the participant's view (in no condition): the
    floor between a pair is the same whether or not they walk together."""
    pos = [[8.0, 5.6], [8.0, 6.4]]
    solo = make_state(robot=(4.0, 6.0, 0.0), ped_pos=pos)
    grouped = with_groups(solo, [0, 0])
    a, _ = scene.render(solo)
    b, _ = scene.render(grouped)
    view = CameraView.from_robot(scene.params, solo.robot)
    uv, _ = view.project_world(np.array([[7.45, 6.0, 0.0]]))  # floor in front of the pair
    r, c = round(uv[0, 1]), round(uv[0, 0])
    assert tuple(a[r, c]) == tuple(b[r, c])


def test_near_plane_clipping_close_to_walls_and_tables(hall: Scene) -> None:
    # Hugging the south wall, looking along it and into it; standing at a table's edge.
    t = hall.layout.tables[0].vertices()
    poses = [(5.0, 0.31, 0.0), (5.0, 0.31, -math.pi / 2), (0.31, 0.31, -2.4)]
    poses.append((float(t[:, 0].min()) - 0.31, float(t[:, 1].mean()), 0.0))
    for pose in poses:
        img, info = hall.render(make_state(robot=pose, ped_pos=[[pose[0] + 0.7, pose[1]]]))
        assert img.shape == (540, 960, 3)
    # Facing the wall from 0.3 m: the wall fills the image centre.
    img, info = hall.render(make_state(robot=(5.0, 0.31, -math.pi / 2)))
    centre = img[200:340, 380:580].reshape(-1, 3).astype(int)
    wall = np.array(WALL_BGR)
    assert np.abs(centre - wall).max(axis=1).mean() < 60
    assert info.panels >= 1


def test_goal_flag_visible_only_when_facing_it(hall: Scene) -> None:
    g = hall.layout.goal
    _, info = hall.render(make_state(robot=(g.x_m - 6, g.y_m, 0.0)))
    assert info.goal_visible
    _, info = hall.render(make_state(robot=(g.x_m - 6, g.y_m, math.pi)))
    assert not info.goal_visible


def test_random_poses_render_without_errors(hall: Scene) -> None:
    rng = np.random.default_rng(0)
    w, h = hall.layout.size_m
    for _ in range(40):
        pose = (rng.uniform(0.3, w - 0.3), rng.uniform(0.3, h - 0.3), rng.uniform(-4, 4))
        peds = np.column_stack([rng.uniform(0, w, 12), rng.uniform(0, h, 12)])
        img, info = hall.render(make_state(robot=pose, ped_pos=peds, t_s=rng.uniform(0, 60)))
        assert img.dtype == np.uint8
        assert len(info.pedestrians) <= 12


def test_other_resolutions_and_fields_of_view() -> None:
    params = CameraParams(width_px=320, height_px=240, hfov_deg=90.0, pitch_down_deg=5.0)
    sc = Scene(load_layout("hall-b"), params)
    img, info = sc.render(make_state(robot=(2.0, 6.0, 0.0), ped_pos=[[5.0, 6.0]]))
    assert img.shape == (240, 320, 3)
    assert info.pedestrians == [0]


def test_interior_walls_are_boxes_and_occlude() -> None:
    import json

    from sim.layout import parse_layout

    data = json.loads(load_layout("open").model_dump_json())
    data["walls"].append({"id": "partition", "polygon": [[8, 4], [8.2, 4], [8.2, 8], [8, 8]]})
    layout = parse_layout(json.dumps(data))
    sc = Scene(layout)
    st = make_state(robot=(4.0, 6.0, 0.0), ped_pos=[[11.0, 6.0]])
    img, info = sc.render(st)
    assert "partition" in info.boxes
    r, c = _torso_pixel(sc, st, (11.0, 6.0))
    assert tuple(img[r, c]) != info.ped_shirt_bgr.get(0, (-1, -1, -1))  # hidden behind it


@pytest.mark.parametrize(("pose", "faces"), [((2.0, 6.0, 0.0), 2), ((2.0, 3.0, 0.5), 3)])
def test_back_faces_are_culled(pose: tuple[float, float, float], faces: int) -> None:
    import json

    from sim.layout import parse_layout

    data = json.loads(load_layout("open").model_dump_json())
    bare = Scene(parse_layout(json.dumps(data)))
    table = {"id": "t", "polygon": [[6, 5.5], [7, 5.5], [7, 6.5], [6, 6.5]], "height_m": 0.75}
    data["tables"] = [table]
    one = Scene(parse_layout(json.dumps(data)))
    st = make_state(robot=pose)
    _, a = bare.render(st)
    _, b = one.render(st)
    # Head-on: the front face and the top; from a corner: two faces and the top. Never the
    # faces turned away (walls: the inner faces only, the same in both scenes).
    assert b.polygons - a.polygons == faces
    assert a.panels <= 3
