"""`socnav render` (one frame of a simulated trial) and `socnav bench render` (frame timings)."""

from __future__ import annotations

import statistics
import time
from pathlib import Path
from typing import Any

import typer

from server.cli.app import app, bench_app, print_json


def simulate_to(layout: str, scenario: str, seed: int, at_s: float) -> tuple[Any, Any, Any, Any]:
    """Run a trial with the built-in `sim.operator.PathOperator` (pure pursuit along the
    shortest path) up to `at_s`,
    the assistant deciding every tick; the robot executes the operator's command (the scripted
    operator ignores the cues). Returns (world, state, decision, assistant) at that time (or
    at the goal if it is reached earlier)."""
    from assist.sarvo import Assistant
    from sim.operator import PathOperator
    from sim.world import World

    world = World()
    state = world.reset(layout, scenario, seed)
    assistant = Assistant(world.layout)
    operator = PathOperator(world.layout)
    while state.t_s < at_s - 1e-9 and not state.goal_reached:
        u = operator.command(state)
        assistant.decide(state, u)
        state = world.step(u)
    decision = assistant.decide(state, operator.command(state))
    return world, state, decision, assistant


def write_image(img: Any, out: Path, quality: int) -> int:
    """Write a BGR frame as JPEG (.jpg/.jpeg, simplejpeg 4:2:0) or PNG; returns bytes written."""
    import cv2

    from server.live.jpeg import encode_jpeg

    if out.suffix.lower() in (".jpg", ".jpeg"):
        data = encode_jpeg(img, quality)
    elif out.suffix.lower() == ".png":
        ok, buf = cv2.imencode(".png", img)
        if not ok:
            raise RuntimeError("PNG encoding failed")
        data = buf.tobytes()
    else:
        raise ValueError(f"--out must end in .jpg, .jpeg or .png, got {out.name!r}")
    out.write_bytes(data)
    return len(data)


@app.command("render")
def render(
    layout: str = typer.Option("hall-a", "--layout", help="Hall layout (hall-a, hall-b, open)."),
    scenario: str = typer.Option(
        "crossing", "--scenario", help="Pedestrian scenario (approach, crossing, random, none)."
    ),
    seed: int = typer.Option(7, "--seed", help="Scenario seed."),
    at: float = typer.Option(12.5, "--at", min=0.0, help="Simulated time of the frame (s)."),
    condition: str = typer.Option("HV-T", "--condition", help="MC, H, V-T, V-B, HV-T, HV-B."),
    out: Path = typer.Option(Path("frame.jpg"), "--out", help="Output image (.jpg or .png)."),
    view: str = typer.Option("camera", "--view", help="camera (participant) or map (top-down)."),
    quality: int = typer.Option(80, "--quality", min=1, max=100, help="JPEG quality."),
) -> None:
    """Simulate a trial up to --at with the built-in operator, run the assistant, write the
    participant's camera frame with the condition's overlays (or the experimenter's map)."""
    from assist.conditions import get_condition
    from assist.mapview import draw_map
    from assist.overlay import draw_overlays
    from sim.camera.render import Scene

    if view not in ("camera", "map"):
        typer.echo(f"error: --view must be camera or map, got {view!r}", err=True)
        raise typer.Exit(2)
    try:
        cond = get_condition(condition)
        world, state, decision, _ = simulate_to(layout, scenario, seed, at)
    except ValueError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from exc
    summary: dict[str, Any] = {"out": str(out), "view": view, "t_s": round(state.t_s, 4)}
    if view == "camera":
        scene = Scene(world.layout)
        img, info = scene.render(state)
        report = draw_overlays(img, cond, decision, state, scene.params)
        summary.update(
            condition=cond.name,
            overlays=report.drawn,
            steering_bars_px=report.steering_bars_px,
            pedestrians_in_view=len(info.pedestrians),
        )
    else:
        img = draw_map(world.layout, state, decision)
    summary.update(
        guidance_visible=decision.guidance_visible,
        goal_reached=state.goal_reached,
        width_px=int(img.shape[1]),
        height_px=int(img.shape[0]),
    )
    try:
        summary["bytes"] = write_image(img, out, quality)
    except (OSError, ValueError) as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from exc
    print_json(summary)


SHEET_MOMENTS = (("hall-a", "crossing", 2, 3.75), ("hall-b", "crossing", 7, 3.5))
"""The contact sheet's moments: people in view, the guidance trajectory visible and ahead."""


@app.command("render-sheet")
def render_sheet(
    out: Path = typer.Option(
        Path("docs/contact-sheet.jpg"), "--out", help="Output image (.jpg or .png)."
    ),
    map_out: Path | None = typer.Option(
        None, "--map-out", help="Also write the two halls' map views side by side here."
    ),
) -> None:
    """The contact sheet of the docs: both halls x all six conditions (camera frames at half
    size, labelled), from the built-in operator's trials at SHEET_MOMENTS."""
    import cv2
    import numpy as np

    from assist.conditions import DEFAULT_CONDITIONS
    from assist.mapview import draw_map
    from assist.overlay import draw_overlays
    from sim.camera.render import Scene

    tiles, maps = [], []
    for layout, scenario, seed, at in SHEET_MOMENTS:
        world, state, decision, _ = simulate_to(layout, scenario, seed, at)
        scene = Scene(world.layout)
        base, _ = scene.render(state)
        for cond in DEFAULT_CONDITIONS.values():
            img = base.copy()
            draw_overlays(img, cond, decision, state, scene.params)
            tile = cv2.resize(img, (480, 270), interpolation=cv2.INTER_AREA)
            label = f"{layout}  {cond.name}"
            cv2.rectangle(tile, (0, 0), (8 + 11 * len(label), 24), (30, 30, 30), -1)
            cv2.putText(
                tile, label, (5, 17), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (255, 255, 255), 1,
                cv2.LINE_AA,
            )  # fmt: skip
            tiles.append(tile)
        maps.append(draw_map(world.layout, state, decision))
    rows = [np.hstack(tiles[i : i + 4]) for i in range(0, len(tiles), 4)]
    sheet = np.vstack(rows)
    n = write_image(sheet, out, 85)
    result: dict[str, Any] = {"out": str(out), "frames": len(tiles), "bytes": n}
    if map_out is not None:
        result["map_bytes"] = write_image(np.hstack(maps), map_out, 85)
    print_json(result)


def bench_states(n_frames: int, n_peds: int = 14, seed: int = 0) -> tuple[Any, list[Any]]:
    """Hall A with `n_peds` pedestrians spread over the camera's view (5-13 m ahead, inside
    +-17 degrees, off the tables), swaying back and forth while the robot drives 1 m towards
    them and yaws a little, for `n_frames` frames at 30 fps: all of them stay in view."""
    import math

    import numpy as np

    from sim.geometry import distance_field
    from sim.layout import load_layout
    from sim.state import Command, RobotState, WorldState, frozen_array

    layout = load_layout("hall-a")
    sdf = distance_field(layout)
    rng = np.random.default_rng(seed)
    x0, y0 = 1.5, 6.0
    pts: list[np.ndarray] = []
    while len(pts) < n_peds:
        d, b = rng.uniform(5.0, 13.0), rng.uniform(-0.3, 0.3)
        p = np.array([x0 + d * math.cos(b), y0 + d * math.sin(b)])
        if sdf.distance_m(p[None])[0] > 0.5 and all(np.hypot(*(p - q)) > 0.8 for q in pts):
            pts.append(p)
    pos0 = np.array(pts)
    amp = rng.normal(0.0, 0.4, (n_peds, 2))  # each sways back and forth by up to ~1 m
    groups = np.full(n_peds, -1)
    groups[:3] = 0
    states = []
    for k in range(n_frames):
        t = k / 30.0
        x = x0 + min(t, 1.0)
        states.append(
            WorldState(
                tick=2 * k,
                t_s=t,
                robot=RobotState(
                    x, y0 + 0.2 * math.sin(t), 0.08 * math.sin(0.7 * t), 1.0, 0.0, 0.3
                ),
                command=Command(1.0, 0.0),
                ped_ids=frozen_array(np.arange(n_peds), np.int64),
                ped_pos_m=frozen_array(pos0 + amp * math.sin(t)),
                ped_vel_mps=frozen_array(amp * math.cos(t)),
                ped_radius_m=frozen_array(np.full(n_peds, 0.3)),
                ped_group=frozen_array(groups, np.int64),
                contacts=(),
                goal_reached=False,
            )
        )
    return layout, states


@bench_app.command("render")
def bench_render(
    json_out: bool = typer.Option(False, "--json", help="Print one JSON object."),
    frames: int = typer.Option(300, "--frames", min=10, help="Frames to time."),
    condition: str = typer.Option("HV-T", "--condition", help="Condition whose overlays to draw."),
    quality: int = typer.Option(80, "--quality", min=1, max=100, help="JPEG quality."),
) -> None:
    """Time render + overlays + JPEG of 960x540 frames with 14 pedestrians in view, against
    encoding an already finished frame of the same size (the floor of any pipeline)."""
    import dataclasses

    import numpy as np

    from assist.conditions import get_condition
    from assist.overlay import draw_overlays
    from assist.sarvo import Assistant
    from server.live.jpeg import compare_encoders, encode_jpeg
    from sim.camera.render import Scene
    from sim.state import Command

    cond = get_condition(condition)
    layout, states = bench_states(frames)
    scene = Scene(layout)
    assistant = Assistant(layout)
    decisions = [
        dataclasses.replace(assistant.decide(s, Command(1.0, 0.1)), guidance_visible=True)
        for s in states
    ]
    buf = np.empty((scene.params.height_px, scene.params.width_px, 3), np.uint8)
    stored, _ = scene.render(states[len(states) // 2])
    draw_overlays(stored, cond, decisions[len(states) // 2], states[len(states) // 2], scene.params)
    for s, d in zip(states[:10], decisions[:10], strict=True):  # warm-up
        scene.render(s, buf)
        draw_overlays(buf, cond, d, s, scene.params)
        encode_jpeg(buf, quality)
    # Thread CPU time (time.thread_time): on this shared 2-core machine wall-clock spans
    # include other processes' time slices, which hit a 3 ms span far more often than a
    # 1 ms one and so distort the ratio to the bare encode. Wall-clock medians are
    # reported too ("wall").
    clocks = {"cpu": time.thread_time, "wall": time.perf_counter}
    m: dict[str, dict[str, list[float]]] = {
        c: {k: [] for k in ("render", "overlay", "encode", "frame", "bare")} for c in clocks
    }
    kb, in_view = [], []
    for s, d in zip(states, decisions, strict=True):
        for name, clock in clocks.items():
            t0 = clock()
            _, info = scene.render(s, buf)
            t1 = clock()
            draw_overlays(buf, cond, d, s, scene.params)
            t2 = clock()
            data = encode_jpeg(buf, quality)
            t3 = clock()
            encode_jpeg(stored, quality)
            t4 = clock()
            r = m[name]
            r["render"].append((t1 - t0) * 1e3)
            r["overlay"].append((t2 - t1) * 1e3)
            r["encode"].append((t3 - t2) * 1e3)
            r["frame"].append((t3 - t0) * 1e3)
            r["bare"].append((t4 - t3) * 1e3)
        kb.append(len(data) / 1024)
        in_view.append(len(info.pedestrians))

    def med(x: list[float]) -> float:
        return round(statistics.median(x), 3)

    out = {
        "width_px": scene.params.width_px,
        "height_px": scene.params.height_px,
        "condition": cond.name,
        "frames": frames,
        "pedestrians": int(states[0].n_pedestrians),
        "pedestrians_in_view_min": int(min(in_view)),
        "clock": "thread CPU time (wall-clock medians under 'wall')",
        "render_ms_median": med(m["cpu"]["render"]),
        "overlay_ms_median": med(m["cpu"]["overlay"]),
        "encode_ms_median": med(m["cpu"]["encode"]),
        "frame_ms_median": med(m["cpu"]["frame"]),
        "bare_encode_ms_median": med(m["cpu"]["bare"]),
        "jpeg_kb_median": round(statistics.median(kb), 1),
        "frame_ms_p99": round(float(np.percentile(m["cpu"]["frame"], 99)), 3),
        "frame_over_bare": round(
            statistics.median(m["cpu"]["frame"]) / statistics.median(m["cpu"]["bare"]), 2
        ),
        "wall": {
            "render_ms_median": med(m["wall"]["render"]),
            "overlay_ms_median": med(m["wall"]["overlay"]),
            "encode_ms_median": med(m["wall"]["encode"]),
            "frame_ms_median": med(m["wall"]["frame"]),
            "bare_encode_ms_median": med(m["wall"]["bare"]),
            "frame_ms_p99": round(float(np.percentile(m["wall"]["frame"], 99)), 3),
        },
        "encoder": "simplejpeg 4:2:0",
        "quality": quality,
        "encoders": compare_encoders(stored, quality, repeats=60),
    }
    if json_out:
        print_json(out)
    else:
        for k, v in out.items():
            typer.echo(f"{k}: {v}")
