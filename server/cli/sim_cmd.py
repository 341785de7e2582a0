"""`socnav sim ...` and `socnav bench sim`: run the simulated hall and time it."""

from __future__ import annotations

from typing import Any

import typer

from server.cli.app import bench_app, print_json, sim_app


def run_trial(
    layout: str, scenario: str, seed: int, seconds: float, operator: str = "straight"
) -> dict[str, Any]:
    """Run one trial headless and summarise it (the JSON of `socnav sim run`)."""
    import hashlib
    import time

    import numpy as np

    from sim.geometry import union_signed_distance
    from sim.metrics import Trajectory, trial_metrics
    from sim.operator import PathOperator, StraightToGoal
    from sim.state import DT_S
    from sim.world import World

    world = World()
    state = world.reset(layout, scenario, seed)
    driver = (
        PathOperator(world.layout)
        if operator == "path"
        else StraightToGoal.for_layout(world.layout)
    )
    digest = hashlib.sha256()

    def absorb(s: Any) -> None:
        r = s.robot
        digest.update(np.array([r.x_m, r.y_m, r.theta_rad, r.v_mps, r.omega_radps]).tobytes())
        digest.update(np.ascontiguousarray(s.ped_pos_m, dtype=np.float64).tobytes())
        digest.update(np.ascontiguousarray(s.ped_vel_mps, dtype=np.float64).tobytes())

    states = [state]
    absorb(state)
    step_s = []
    ticks = round(seconds / DT_S)
    for _ in range(ticks):
        command = driver.command(state)
        t0 = time.perf_counter()
        state = world.step(command)
        step_s.append(time.perf_counter() - t0)
        absorb(state)
        states.append(state)
    traj = Trajectory.from_states(states)
    n = state.n_pedestrians
    if n:
        pts = traj.ped_pos_m.reshape(-1, 2)
        radius = np.tile(traj.ped_radius_m, traj.n_samples)
        wall = union_signed_distance(pts, world.layout.obstacles) - radius
        min_wall = float(wall.min())
    else:
        min_wall = None
    speed = np.linalg.norm(np.diff(traj.robot_xy_m, axis=0), axis=1) / DT_S
    metrics = trial_metrics(traj)
    out: dict[str, Any] = {
        "layout": world.layout.name,
        "scenario": world.scenario.name,
        "seed": seed,
        "operator": operator,
        "trajectory_sha256": digest.hexdigest(),
        "ticks": ticks,
        "sim_time_s": state.t_s,
        "pedestrians": n,
        "groups": len({int(g) for g in state.ped_group if g >= 0}),
        "min_pedestrian_wall_clearance_m": min_wall,
        "robot_max_speed_mps": float(np.abs(traj.robot_v_mps).max()),
        "robot_max_displacement_speed_mps": float(speed.max()) if speed.size else 0.0,
        "collisions": metrics["collisions"],
        "intimate_intrusions": metrics["intimate_intrusions"],
        "personal_intrusions": metrics["personal_intrusions"],
        "goal_reached": bool(np.any(traj.goal_reached)),
        "step_ms_median": float(np.median(step_s) * 1000.0) if step_s else None,
    }
    out["metrics"] = metrics
    return out


@sim_app.command("run")
def sim_run(
    layout: str = typer.Option("hall-a", help="Layout name (hall-a, hall-b, open)."),
    scenario: str = typer.Option("crossing", help="Scenario (approach, crossing, random, none)."),
    seed: int = typer.Option(0, help="Seed fixing every random choice."),
    seconds: float = typer.Option(30.0, min=0.0, help="Simulated seconds (60 ticks each)."),
    operator: str = typer.Option(
        "straight", help="Built-in operator: 'straight' (drive at the goal) or 'path'."
    ),
    json_out: bool = typer.Option(False, "--json", help="Print one JSON object."),
) -> None:
    """Drive the robot through a hall with a built-in operator and summarise the trial."""
    if operator not in ("straight", "path"):
        raise typer.BadParameter("operator must be 'straight' or 'path'", param_hint="--operator")
    try:
        out = run_trial(layout, scenario, seed, seconds, operator)
    except ValueError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from exc
    if json_out:
        print_json(out)
    else:
        for key, value in out.items():
            if key != "metrics":
                typer.echo(f"{key}: {value}")


@sim_app.command("list")
def sim_list(json_out: bool = typer.Option(False, "--json", help="Print one JSON object.")) -> None:
    """List the packaged layouts and scenarios."""
    from sim.layout import list_layouts
    from sim.scenario import list_scenarios

    out = {"layouts": list_layouts(), "scenarios": list_scenarios()}
    if json_out:
        print_json(out)
    else:
        typer.echo(f"layouts: {', '.join(out['layouts'])}")
        typer.echo(f"scenarios: {', '.join(out['scenarios'])}")


def _import_pysocialforce() -> Any:
    """Import PySocialForce without its side effects: on import it sets the root logger to
    DEBUG with a console handler and opens `file.log` in the working directory."""
    import logging
    import os
    import tempfile
    import warnings

    root = logging.getLogger()
    level, handlers = root.level, list(root.handlers)
    mpl = logging.getLogger("matplotlib")
    mpl_level = mpl.level
    mpl.setLevel(logging.WARNING)
    cwd = os.getcwd()
    with tempfile.TemporaryDirectory() as tmp, warnings.catch_warnings():
        warnings.simplefilter("ignore")
        os.chdir(tmp)
        try:
            import pysocialforce
        finally:
            os.chdir(cwd)
            for h in list(root.handlers):
                if h not in handlers:
                    root.removeHandler(h)
                    h.close()
            root.setLevel(level)
            mpl.setLevel(mpl_level)
    return pysocialforce


def pysocialforce_simulator(world: Any) -> Any:
    """A PySocialForce Simulator of the crowd in `world` (positions, velocities, current
    waypoints as goals, groups) in the same hall (inner walls and table outlines)."""
    import numpy as np

    from sim.state import DT_S

    psf = _import_pysocialforce()
    s = world.state
    state = np.hstack([s.ped_pos_m, s.ped_vel_mps, world.crowd.targets()])
    groups: dict[int, list[int]] = {}
    for k, g in enumerate(s.ped_group):
        if g >= 0:
            groups.setdefault(int(g), []).append(k)
    w, h = world.layout.size_m
    lines = [(0.0, w, 0.0, 0.0), (0.0, w, h, h), (0.0, 0.0, 0.0, h), (w, w, 0.0, h)]
    for table in world.layout.tables:
        v = table.vertices()
        for a, b in zip(v, np.roll(v, -1, axis=0), strict=True):
            lines.append((float(a[0]), float(b[0]), float(a[1]), float(b[1])))
    sim = psf.Simulator(state.copy(), groups=list(groups.values()), obstacles=lines)
    sim.peds.step_width = DT_S
    return sim


def bench_case(
    pedestrians: int,
    steps: int = 600,
    pysf_steps: int = 60,
    layout: str = "hall-a",
    seed: int = 0,
    with_pysocialforce: bool = True,
) -> dict[str, Any]:
    """Median step times (ms) of the World and of PySocialForce on the same crowd, timed in
    four alternating blocks so that both see the same load on a shared machine."""
    import time

    import numpy as np

    from sim.operator import PathOperator
    from sim.scenario import crowd_scenario
    from sim.world import World

    world = World()
    state = world.reset(layout, crowd_scenario(pedestrians), seed)
    other = pysocialforce_simulator(world) if with_pysocialforce else None
    if other is not None:
        for _ in range(5):  # numba JIT
            other.step()
    driver = PathOperator(world.layout)
    for _ in range(60):
        state = world.step(driver.command(state))
    ours: list[float] = []
    theirs: list[float] = []
    rounds = 4 if other is not None else 1
    for r in range(rounds):
        for _ in range(steps * (r + 1) // rounds - len(ours)):
            command = driver.command(state)
            t0 = time.perf_counter()
            state = world.step(command)
            ours.append(time.perf_counter() - t0)
        if other is not None:
            for _ in range(pysf_steps * (r + 1) // rounds - len(theirs)):
                t0 = time.perf_counter()
                other.step()
                theirs.append(time.perf_counter() - t0)
    ours_ms = float(np.median(ours) * 1000.0)
    theirs_ms = float(np.median(theirs) * 1000.0) if theirs else None
    return {
        "pedestrians": world.state.n_pedestrians,
        "step_ms_median": round(ours_ms, 4),
        "pysocialforce_step_ms_median": None if theirs_ms is None else round(theirs_ms, 4),
        "speedup": None if theirs_ms is None else round(theirs_ms / ours_ms, 1),
        "steps": len(ours),
        "pysocialforce_steps": len(theirs),
    }


@bench_app.command("sim")
def bench_sim(
    steps: int = typer.Option(600, min=10, help="Timed world steps per case."),
    pysf_steps: int = typer.Option(60, min=5, help="Timed PySocialForce steps per case."),
    json_out: bool = typer.Option(False, "--json", help="Print one JSON object."),
) -> None:
    """Time a whole world step (social forces + physics + snapshot) for 10, 50 and 200
    pedestrians, against PySocialForce stepping the same crowd in the same hall (timed in
    alternating blocks, after a numba warm-up)."""
    import platform

    cases = [bench_case(n, steps=steps, pysf_steps=pysf_steps) for n in (10, 50, 200)]
    out = {"cases": cases, "layout": "hall-a", "machine": platform.machine()}
    if json_out:
        print_json(out)
    else:
        for c in cases:
            typer.echo(
                f"{c['pedestrians']:4d} pedestrians: {c['step_ms_median']:.3f} ms/step "
                f"(PySocialForce {c['pysocialforce_step_ms_median']} ms)"
            )
