"""`socnav bench assist --closed-loop`: simulated trials under three controllers.

A simulated participant drives (`sim.operators.driver.Driver`: it knows the hall, sees people
through the robot's camera after its reaction time, slows, waits or turns away when they come
close); its traits are drawn from the population for each seed, so the three controllers of a
seed share one participant. Each trial is an `Episode`; the robot executes:
- `unassisted`: the operator's command as is;
- `sarvo`: SA-RVO's v_opt for that command;
- `orca`: the velocity ORCA chooses for the robot (`server.bench.orca`).
Every trial: the three scenarios x both halls x `seeds` seeds (from `first_seed`); a trial
fails when the goal is not reached within `time_limit_s`. Measures come from `sim.metrics` over
the recorded states, per controller and per scenario: counts per trial, and rates normalised
by exposure (per minute of trial and per 10 m of path, since assisted trials last longer),
with time over all trials (a failure at its limit) beside the median of the successful ones.
Each controller but `unassisted` is also compared with it seed by seed
(`paired_vs_unassisted`: the difference of each seed's rate, mean and 95 % bootstrap CI over
the seeds; the seeds share their participant and crowd).

A reference for the intrusion counts (`standing_reference`): the robot held at its start pose
for as long as the unassisted trial of the same hall, scenario and seed took: what people
alone cause over that time.
"""

from __future__ import annotations

import math
import os
import statistics
import time
from concurrent.futures import ProcessPoolExecutor
from typing import Any

import numpy as np

from assist.params import AssistParams
from assist.sarvo import Assistant
from server.analysis.stats import paired_bootstrap
from server.bench.orca import OrcaController
from server.render.camera.params import CameraParams
from server.trial.episode import Episode
from sim.layout import load_layout
from sim.operators.driver import Driver, load_population
from sim.state import DT_S, Command

CONTROLLERS = ("unassisted", "sarvo", "orca")
SCENARIOS = ("approach", "crossing", "random")
HALLS = ("hall-a", "hall-b")


def run_trial(
    layout: str,
    scenario: str,
    seed: int,
    controller: str,
    time_limit_s: float = 180.0,
    params: AssistParams | None = None,
) -> dict[str, Any]:
    """One closed-loop trial; returns its measures."""
    if controller not in CONTROLLERS:
        raise ValueError(f"unknown controller {controller!r}; known: {', '.join(CONTROLLERS)}")
    p = params if params is not None else AssistParams()
    lay = load_layout(layout)
    traits = load_population().draw(np.random.default_rng(seed))
    operator = Driver(lay, traits, seed=seed, hfov_rad=math.radians(CameraParams().hfov_deg))
    ep = Episode(
        lay, scenario, seed, params=p, assistant=controller == "sarvo", operator=operator.command
    )
    ep.start(include_current=True)
    orca = None
    if controller == "orca":
        orca = OrcaController(Assistant(lay, p), ep.state.n_pedestrians)
    control_s = 0.0
    for _ in range(round(time_limit_s / DT_S)):
        t0 = time.perf_counter()
        if orca is not None:
            cmd = orca.command(ep.state, ep.u_op)
        elif ep.decision is not None:
            cmd = ep.decision.v_opt
        else:
            cmd = ep.u_op
        control_s += time.perf_counter() - t0
        if ep.step(cmd).ended is not None:
            break
    state = ep.state
    assert ep.metrics is not None
    m = ep.metrics.result()
    return {
        "layout": layout,
        "scenario": scenario,
        "seed": seed,
        "controller": controller,
        "success": bool(state.goal_reached),
        "time_s": state.t_s,
        "intimate_intrusions": m["intimate_intrusions"],
        "personal_intrusions": m["personal_intrusions"],
        "pedestrian_collisions": m["pedestrian_collisions"],
        "obstacle_collisions": m["obstacle_collisions"],
        "min_clearance_m": m["min_clearance_m"],
        "path_length_m": m["path_length_m"],
        "robot_initiated_intimate": m["intimate_intrusions_robot_initiated"],
        "controller_ms_mean": 1e3 * (control_s + ep.decide_s) / max(1, state.tick),
    }


def standing_reference(layout: str, scenario: str, seed: int, duration_s: float) -> dict[str, Any]:
    """Intrusions of a robot held at its start pose for `duration_s` (people alone)."""
    ep = Episode(layout, scenario, seed, assistant=False, ends_at_goal=False)
    ep.start(include_current=True)
    stop = Command(0.0, 0.0)
    for _ in range(round(duration_s / DT_S)):
        ep.step(stop)
    assert ep.metrics is not None
    m = ep.metrics.result()
    return {
        "layout": layout,
        "scenario": scenario,
        "seed": seed,
        "seconds": ep.state.t_s,
        "intimate_intrusions": m["intimate_intrusions"],
        "personal_intrusions": m["personal_intrusions"],
    }


def _rates(trials: list[dict[str, Any]]) -> dict[str, float | None]:
    """Counts normalised by exposure: per minute of trial and per 10 m of path (totals over
    the trials, so a long trial weighs as much as its time); time over all trials, a failure
    counted at its end (the time limit)."""
    minutes = sum(t["time_s"] for t in trials) / 60.0
    tens_m = sum(t["path_length_m"] for t in trials) / 10.0
    intimate = sum(t["intimate_intrusions"] for t in trials)
    robot = sum(t["robot_initiated_intimate"] for t in trials)
    return {
        "time_s_mean_all_trials": 60.0 * minutes / len(trials),
        "intimate_per_min": intimate / minutes if minutes > 0 else None,
        "intimate_per_10m": intimate / tens_m if tens_m > 0 else None,
        "robot_initiated_intimate_per_min": robot / minutes if minutes > 0 else None,
        "robot_initiated_intimate_per_10m": robot / tens_m if tens_m > 0 else None,
    }


PAIRED_MEASURES = ("intimate_per_min", "robot_initiated_intimate_per_min", "time_s_mean_all_trials")
"""Compared with `unassisted` seed by seed (`paired`)."""


def paired(trials: list[dict[str, Any]], baseline: list[dict[str, Any]]) -> dict[str, Any]:
    """Each `PAIRED_MEASURES` rate of `trials` minus the baseline's, seed by seed (each seed's
    rate over its halls and scenarios), with the 95 % bootstrap CI over seeds."""
    seeds = sorted({t["seed"] for t in trials} & {t["seed"] for t in baseline})
    out: dict[str, Any] = {"seeds": len(seeds)}
    per_seed = {
        key: [_rates([t for t in group if t["seed"] == s]) for s in seeds]
        for key, group in (("a", baseline), ("b", trials))
    }
    for name in PAIRED_MEASURES:
        a, b = (
            np.array([np.nan if r[name] is None else r[name] for r in per_seed[key]])
            for key in ("a", "b")
        )
        d = paired_bootstrap(a, b)
        out[name] = {"difference": d.mean, "ci95": [d.ci_low, d.ci_high]}
    return out


def summarise(trials: list[dict[str, Any]]) -> dict[str, Any]:
    """Per-controller means per trial, rates per minute and per 10 m, success rate and
    median time to goal (successful trials; `time_s_mean_all_trials` counts them all)."""
    n = len(trials)
    ok = [t["time_s"] for t in trials if t["success"]]
    return {
        "trials": n,
        **_rates(trials),
        "intimate_intrusions_per_trial": sum(t["intimate_intrusions"] for t in trials) / n,
        "personal_intrusions_per_trial": sum(t["personal_intrusions"] for t in trials) / n,
        "collisions_per_trial": sum(t["pedestrian_collisions"] for t in trials) / n,
        "pedestrian_collisions_total": sum(t["pedestrian_collisions"] for t in trials),
        "obstacle_collisions_per_trial": sum(t["obstacle_collisions"] for t in trials) / n,
        "success_rate": len(ok) / n,
        "time_to_goal_s_median": statistics.median(ok) if ok else None,
        "controller_ms_mean": statistics.fmean(t["controller_ms_mean"] for t in trials),
    }


def _call(job: tuple[Any, ...]) -> dict[str, Any]:
    """(function, *args) -> function(*args): one picklable job for the process pool."""
    fn, *args = job
    return fn(*args)


def _by_scenario(trials: list[dict[str, Any]]) -> dict[str, Any]:
    """The headline measures per scenario (both halls together)."""
    out: dict[str, Any] = {}
    for name in dict.fromkeys(t["scenario"] for t in trials):
        s = summarise([t for t in trials if t["scenario"] == name])
        out[name] = {
            k: s[k]
            for k in (
                "trials",
                "intimate_intrusions_per_trial",
                "personal_intrusions_per_trial",
                "pedestrian_collisions_total",
                "success_rate",
                "time_to_goal_s_median",
            )
        }
    return out


def run_closed_loop(
    seeds: int = 10,
    time_limit_s: float = 180.0,
    params: AssistParams | None = None,
    controllers: tuple[str, ...] = CONTROLLERS,
    halls: tuple[str, ...] = HALLS,
    scenarios: tuple[str, ...] = SCENARIOS,
    jobs: int | None = None,
    first_seed: int = 0,
) -> dict[str, Any]:
    """All trials; the JSON object that `socnav bench assist --closed-loop` prints.

    Seeds `first_seed` .. `first_seed + seeds - 1` (other seeds give held-out runs: the
    defaults were tuned on seeds 0-9). Trials are independent (each builds its own world and
    assistant from the seed), so they run in `jobs` processes (default: the machine's cores,
    at most 2); results are the same as one after the other, in the same order. With the
    unassisted controller among `controllers`, `standing_reference` is added (module notes)."""
    t0 = time.perf_counter()
    out: dict[str, Any] = {"controllers": {}, "failures": []}
    n_jobs = jobs if jobs is not None else min(2, os.cpu_count() or 1)
    work = [
        (run_trial, h, s, seed, c, time_limit_s, params)
        for c in controllers
        for h in halls
        for s in scenarios
        for seed in range(first_seed, first_seed + seeds)
    ]
    pool = ProcessPoolExecutor(n_jobs) if n_jobs > 1 else None
    run = pool.map if pool is not None else map
    try:
        results = list(run(_call, work))
        unassisted = [t for t in results if t["controller"] == "unassisted"]
        standing = list(
            run(
                _call,
                [
                    (standing_reference, t["layout"], t["scenario"], t["seed"], t["time_s"])
                    for t in unassisted
                ],
            )
        )
    finally:
        if pool is not None:
            pool.shutdown()
    for c in controllers:
        trials = [t for t in results if t["controller"] == c]
        out["controllers"][c] = summarise(trials)
        out["controllers"][c]["by_scenario"] = _by_scenario(trials)
        out["failures"] += [
            {k: t[k] for k in ("controller", "layout", "scenario", "seed")}
            for t in trials
            if not t["success"]
        ]
    base = [t for t in results if t["controller"] == "unassisted"]
    for c in controllers:
        if c != "unassisted" and base and seeds > 1:
            out["controllers"][c]["paired_vs_unassisted"] = paired(
                [t for t in results if t["controller"] == c], base
            )
    un = out["controllers"].get("unassisted")
    sa = out["controllers"].get("sarvo")
    if un and sa and un["intimate_intrusions_per_trial"] > 0:
        out["sarvo_intimate_reduction"] = 1.0 - (
            sa["intimate_intrusions_per_trial"] / un["intimate_intrusions_per_trial"]
        )
    if un and sa and un["time_to_goal_s_median"] and sa["time_to_goal_s_median"]:
        out["sarvo_time_ratio"] = sa["time_to_goal_s_median"] / un["time_to_goal_s_median"]
    if standing:
        n = len(standing)
        ref: dict[str, Any] = {
            "what": "robot held at its start pose for the unassisted trial's time",
            "trials": n,
            "intimate_intrusions_per_trial": sum(t["intimate_intrusions"] for t in standing) / n,
            "personal_intrusions_per_trial": sum(t["personal_intrusions"] for t in standing) / n,
        }
        if un and un["intimate_intrusions_per_trial"] > 0:
            ref["intimate_reduction"] = 1.0 - (
                ref["intimate_intrusions_per_trial"] / un["intimate_intrusions_per_trial"]
            )
        ref["by_scenario"] = {}
        for name in dict.fromkeys(t["scenario"] for t in standing):
            group = [t["intimate_intrusions"] for t in standing if t["scenario"] == name]
            ref["by_scenario"][name] = {"intimate_intrusions_per_trial": sum(group) / len(group)}
        out["standing_reference"] = ref
    out["seeds"] = seeds
    out["first_seed"] = first_seed
    out["time_limit_s"] = time_limit_s
    out["metrics"] = "sim.metrics (entry events with 0.1 m exit hysteresis; contact edges)"
    out["wall_s"] = time.perf_counter() - t0
    return out
