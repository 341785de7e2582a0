"""The visual cues in the camera frame: the recorded `cue_visible` (computed from the camera
model, in the shard) agrees with the pixels drawn; paths leaving the view get edge markers;
short paths are drawn longer; the study's palette; people face where they walk."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from camera_helpers import make_decision, make_state
from pydantic import ValidationError

from server.render.camera.params import CameraParams
from server.render.camera.projection import CameraView
from server.render.camera.render import Scene
from server.render.cues import MIN_VISIBLE_PX2, cue_geometry, cue_visible
from server.render.overlay import CUE_PALETTES, draw_overlays
from server.study.config import StudyConfig, load_demo_config
from server.trial.condition import CUE_PALETTE_NAMES, DEFAULT_CONDITIONS
from server.trial.episode import Episode
from sim.layout import load_layout
from sim.state import Command

P = CameraParams()
VT, VB, MC = DEFAULT_CONDITIONS["V-T"], DEFAULT_CONDITIONS["V-B"], DEFAULT_CONDITIONS["MC"]


@pytest.fixture(scope="module")
def hall() -> Scene:
    return Scene(load_layout("hall-a"))


@pytest.fixture(scope="module")
def open_floor() -> Scene:
    return Scene(load_layout("open"))


def _count(img: np.ndarray, bgr: tuple[int, int, int]) -> int:
    return int(np.all(img == np.array(bgr, dtype=np.uint8), axis=2).sum())


def _guidance_px(scene: Scene, cond, decision, state, palette="paper") -> tuple[int, object]:
    img, _ = scene.render(state)
    before = _count(img, CUE_PALETTES[palette].guidance)
    rep = draw_overlays(img, cond, decision, state, scene.params, palette=palette)
    return _count(img, CUE_PALETTES[palette].guidance) - before, rep


def test_recorded_visibility_agrees_with_the_pixels_drawn(hall: Scene) -> None:
    """Random robot poses and commands (ahead, turning hard, backing up, standing): the
    geometric area of the red cue (ribbon + edge marker) inside the frame is the number of
    red pixels drawn, and `cue_visible` (what the shard records) says whether it is there."""
    rng = np.random.default_rng(4)
    checked = hidden = marked = 0
    for _ in range(120):
        pose = (rng.uniform(2.0, 18.0), rng.uniform(2.0, 10.0), rng.uniform(-math.pi, math.pi))
        state = make_state(robot=pose, robot_vel=(0.5, 0.0))
        v_opt = Command(float(rng.choice([0.0, rng.uniform(-0.4, 1.0)])), rng.uniform(-1.5, 1.5))
        dec = make_decision(state, u_op=Command(0.6, 0.0), v_opt=v_opt, horizon_s=3.0)
        px, rep = _guidance_px(hall, VT, dec, state)
        geo = rep.cues.path("guidance_path")
        area = geo.visible_px2
        # The drawn red pixels are the computed area (edges: about one pixel of perimeter).
        assert abs(px - area) <= 0.12 * area + 80, (pose, v_opt, px, area)
        visible = cue_visible(VT, dec, state, P)
        assert visible == rep.cues.visible
        if abs(area - MIN_VISIBLE_PX2) > 30:
            assert visible == (px >= MIN_VISIBLE_PX2)
        checked += 1
        marked += geo.marker is not None
        hidden += geo.ribbon_px2 < MIN_VISIBLE_PX2
    assert checked == 120 and marked >= 20 and hidden >= 10  # the hard cases were there


def test_ribbon_area_without_marker_matches_pixels_on_a_blank_frame() -> None:
    """The ribbon alone (no marker: its end in view) on an empty image: pixels = area."""
    state = make_state(robot=(3.0, 6.0, 0.0))
    for v_opt in (Command(0.8, 0.0), Command(0.8, 0.4), Command(0.6, -0.4)):
        dec = make_decision(state, v_opt=v_opt, horizon_s=3.0)
        geo = cue_geometry(VT, dec, state, P).path("guidance_path")
        assert geo.marker is None and geo.ribbon_px2 > 2000
        img = np.zeros((P.height_px, P.width_px, 3), np.uint8)
        import cv2

        cv2.fillPoly(img, geo.ribbon, (255, 255, 255), cv2.LINE_8, 4)
        px = int((img[:, :, 0] > 0).sum())
        assert px == pytest.approx(geo.ribbon_px2, rel=0.08)


def test_the_old_camera_missed_the_cue_the_new_one_shows(hall: Scene) -> None:
    """Turning at 0.6 rad/s at 0.6 m/s: the arc reaches 1 m ahead, then turns beside the
    robot. The old framing (70 deg, 12 deg down, 1.2 m) drew no pixel of it; the new one
    shows the ribbon."""
    state = make_state(robot=(5.0, 6.0, 0.0), robot_vel=(0.6, 0.6))
    dec = make_decision(state, u_op=Command(0.6, 0.6), v_opt=Command(0.6, 0.6), horizon_s=3.0)
    old = CameraParams(hfov_deg=70.0, height_m=1.2, pitch_down_deg=12.0)
    assert cue_geometry(VT, dec, state, old).path("guidance_path").ribbon_px2 == 0.0
    assert cue_geometry(VT, dec, state, P).path("guidance_path").ribbon_px2 > 500.0


@pytest.mark.parametrize(
    ("v_opt", "where"),
    [
        (Command(0.15, 1.2), "left"),  # a tight left turn under the camera
        (Command(0.0, -1.0), "right"),  # turning right on the spot
        (Command(-0.3, 0.0), "down"),  # backing up
        (Command(0.0, 0.0), "stop"),  # stop
    ],
)
def test_a_path_out_of_view_gets_an_edge_marker_pointing_its_way(v_opt, where) -> None:
    state = make_state(robot=(5.0, 6.0, 0.3))
    dec = make_decision(state, v_opt=v_opt, horizon_s=3.0)
    geo = cue_geometry(VT, dec, state, P)
    cue = geo.path("guidance_path")
    assert cue.marker is not None and geo.visible
    m = cue.marker / 16.0
    centre = m.mean(axis=0)
    tip = m[0]
    assert (m[:, 1] > 0.65 * P.height_px).all()  # near the bottom band (the guidance one row up)
    assert (m[:, 0] > 0).all() and (m[:, 0] < P.width_px).all()
    if where == "left":
        assert centre[0] < P.cx_px - 50 and tip[0] < centre[0]
    elif where == "right":
        assert centre[0] > P.cx_px + 50 and tip[0] > centre[0]
    elif where == "down":  # straight back: at the centre, pointing down
        assert tip[1] > centre[1] and abs(centre[0] - P.cx_px) < 20
    else:  # a bar across the path, at the centre
        assert abs(centre[0] - P.cx_px) < 2 and np.ptp(m[:, 0]) > 3 * np.ptp(m[:, 1])


def test_a_slow_path_is_drawn_at_least_min_path_m_long() -> None:
    state = make_state(robot=(5.0, 6.0, 0.0))
    dec = make_decision(state, v_opt=Command(0.25, 0.0), horizon_s=3.0)  # 0.75 m in 3 s
    geo = cue_geometry(VT, dec, state, P).path("guidance_path")
    assert geo.ribbon_px2 > 1000 and geo.marker is None
    view = CameraView.from_robot(P, state.robot)
    # The 3 s path ends under the camera (below the frame): it alone would show nothing.
    uv, _ = view.project_world(np.array([[5.75, 6.0, 0.0]]))
    assert uv[0, 1] > P.height_px


def test_no_guidance_no_value_and_bars_need_a_length() -> None:
    state = make_state(robot=(5.0, 6.0, 0.0))
    dec = make_decision(state)
    assert cue_visible(MC, dec, state, P) is None
    assert cue_visible(DEFAULT_CONDITIONS["H"], dec, state, P) is None
    assert cue_visible(VT, dataclasses.replace(dec, guidance_visible=False), state, P) is None
    assert cue_visible(VB, dataclasses.replace(dec, steering_bars=(0.3, 0.0)), state, P) is True
    # a speed-only disagreement: the bars draw nothing
    assert cue_visible(VB, dataclasses.replace(dec, steering_bars=(0.0, 0.0)), state, P) is False


def test_the_okabe_ito_palette_draws_no_red_or_green(hall: Scene) -> None:
    state = make_state(robot=(4.0, 6.0, 0.0), robot_vel=(0.8, 0.0))
    dec = make_decision(state, v_opt=Command(0.8, 0.3), horizon_s=3.0)
    for palette in CUE_PALETTE_NAMES:
        img, _ = hall.render(state)
        draw_overlays(img, VT, dec, state, hall.params, palette=palette)
        colours = CUE_PALETTES[palette]
        assert _count(img, colours.guidance) > 500 and _count(img, colours.operator_path) > 500
        other = CUE_PALETTES["okabe-ito" if palette == "paper" else "paper"]
        assert _count(img, other.guidance) == 0 and _count(img, other.operator_path) == 0
    assert tuple(CUE_PALETTES) == CUE_PALETTE_NAMES


def test_the_study_chooses_a_palette_and_a_bad_name_is_named() -> None:
    base = load_demo_config().model_dump(mode="json")
    assert load_demo_config().cue_palette == "paper"
    assert StudyConfig.model_validate({**base, "cue_palette": "okabe-ito"}).cue_palette == (
        "okabe-ito"
    )
    with pytest.raises(ValidationError, match="cue_palette"):
        StudyConfig.model_validate({**base, "cue_palette": "rainbow"})


def test_the_studys_palette_reaches_the_trial_and_the_frame() -> None:
    """StudyConfig.cue_palette -> the trial's spec -> the render job -> the frame's colours."""
    from server.db.models import Trial
    from server.live.messages import RenderJob
    from server.render.frame import FrameRenderer
    from server.study.service import trial_spec

    base = load_demo_config().model_dump(mode="json")
    cfg = StudyConfig.model_validate({**base, "cue_palette": "okabe-ito"})
    t = Trial(uid="u1", phase="testing", index=0, total=18, block=0, condition="V-T",
              layout="hall-a", scenario="crossing", seed=3, attempt=1)  # fmt: skip
    spec = trial_spec(t, cfg)
    assert spec.cue_palette == "okabe-ito"
    state = make_state(robot=(4.0, 6.0, 0.0), robot_vel=(0.8, 0.0))
    dec = make_decision(state, v_opt=Command(0.8, 0.3), horizon_s=3.0)
    job = RenderJob("camera", "s", 1, state, dec, 0, "hall-a", spec.condition, spec.cue_palette)
    img = FrameRenderer().camera_image(
        job.state, job.decision, job.condition, load_layout(job.layout), job.cue_palette
    )
    assert _count(img, CUE_PALETTES["okabe-ito"].guidance) > 500
    assert _count(img, CUE_PALETTES["paper"].guidance) == 0


def test_a_live_trial_records_cue_visible_per_tick() -> None:
    """The per-tick sample carries the shard's answer: None in MC, a bool while V-T shows
    its guidance (and None while it hides it)."""
    from server.live.core import LiveTrial
    from server.trial.spec import TrialSpec

    for cond in (MC, VT):
        spec = TrialSpec("u" + cond.name, "testing", 0, 1, 0, cond, "hall-a", "crossing", 3)
        trial = LiveTrial(spec)
        trial.start()
        seen = set()
        for i in range(240):
            trial.command(i, Command(0.7, 0.4 * math.sin(i / 30)))
            out = trial.tick()
            assert out is not None and out.sample is not None
            s = out.sample
            if cond is MC or not s.guidance_visible:
                assert s.cue_visible is None
            else:
                assert s.cue_visible == cue_visible(cond, out.decision, out.state, P)
                seen.add(s.cue_visible)
            assert s.row()["cue_visible"] == s.cue_visible
        if cond is VT:
            assert True in seen


def _person(vel: tuple[float, float], pos=(8.0, 6.0)):
    return make_state(robot=(4.0, 6.0, 0.0), ped_pos=[list(pos)], ped_vel=[list(vel)], ped_ids=[1])


def test_people_face_where_they_walk(open_floor: Scene) -> None:
    """Walking away shows the back of the head (hair), walking towards the face (skin); side
    on, the feet point the walking way (the body's box reaches further that side)."""
    from server.render.camera.palette import pedestrian_colours

    colours = pedestrian_colours(np.array([1]))[0]  # dark hair
    view = CameraView.from_robot(open_floor.params, _person((0, 0)).robot)
    uv, _ = view.project_world(np.array([[8.0, 6.0, 1.50]]))  # the face (below the hair)
    r, c = round(uv[0, 1]), round(uv[0, 0])
    away, _ = open_floor.render(_person((1.0, 0.0)))
    towards, _ = open_floor.render(_person((-1.0, 0.0)))

    def hair_or_skin(img) -> str:
        px = img[r, c].astype(int)
        d = {k: np.abs(px - np.array(colours[k])).sum() for k in ("hair", "skin")}
        return min(d, key=d.get)

    assert hair_or_skin(away) == "hair"
    assert hair_or_skin(towards) == "skin"
    # Side on, the feet (the trousers' colour below the ankles) point the walking way.
    from server.render.camera.render import haze

    trousers = haze(colours["trousers"], float(view.floor_to_camera(np.array([[8.0, 6.0]]))[0, 2]))
    ankle = view.project_world(np.array([[8.0, 6.0, 0.07]]))[0][0, 1]
    mid = view.project_world(np.array([[8.0, 6.0, 0.0]]))[0][0, 0]

    def feet_column(vel) -> float:
        img, _ = open_floor.render(_person(vel))
        rows, cols = np.nonzero(np.all(img == np.array(trousers, np.uint8), axis=2))
        return float(cols[rows > ankle].mean())

    assert feet_column((0.0, -1.0)) > mid + 3  # walking towards the image's right
    assert feet_column((0.0, 1.0)) < mid - 3


def test_the_gait_follows_the_distance_walked(open_floor: Scene) -> None:
    """Side on, the legs are apart mid-stride and together a quarter stride on; standing
    still, they stay put."""
    from server.render.camera.render import STRIDE_M

    widths = []
    for x in np.linspace(6.0, 6.0 + STRIDE_M, 9):
        _, info = open_floor.render(_person((0.0, -1.2), pos=(8.0, float(x))))
        b = info.ped_bbox_px[1]
        widths.append(b[2] - b[0])
    assert max(widths) - min(widths) > 8
    still = [open_floor.render(_person((0.0, 0.0), pos=(8.0, y)))[1] for y in (6.0, 6.3)]
    still = [s.ped_bbox_px[1] for s in still]
    assert still[0][2] - still[0][0] == pytest.approx(still[1][2] - still[1][0], abs=2)


def test_episode_cues_visible_while_shown_in_most_ticks() -> None:
    """The built-in operator through hall B with SA-RVO deciding: where V-T shows its
    guidance, the red cue is in the frame (the share the pilot's summary reports)."""
    from sim.operators import PathOperator

    layout = load_layout("hall-b")
    ep = Episode(layout, "crossing", 7, operator=PathOperator(layout).command)
    ep.start()
    shown = visible = ribbon = 0
    for _ in range(1200):
        step = ep.step(ep.u_op)
        d = ep.decision
        if d is not None and d.guidance_visible:
            shown += 1
            geo = cue_geometry(VT, d, step.state, P)
            visible += bool(geo.visible)
            ribbon += geo.path("guidance_path").ribbon_px2 >= MIN_VISIBLE_PX2
        if step.ended:
            break
    assert shown > 30
    assert visible / shown >= 0.95
    assert ribbon / shown > 0.5  # mostly the path itself, not only its marker
