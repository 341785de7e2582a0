"""Validated parameters of the SA-RVO assistant, each default with its source.

Sources: "refs" is docs/references.md (the section named beside it), "paper" the implemented
paper (section III), "RVO" van den Berg et al. 2008 and its original sampling code, "tuned" a
value chosen with `socnav bench assist --closed-loop` (docs/assist.md says why).
"""

from __future__ import annotations

import json
import math
from functools import cache, cached_property
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from sim.robot import FREIGHT, RobotLimits


class AssistParams(BaseModel):
    """Everything the assistant can be configured with. Unknown keys are an error."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    # --- the robot (sim.robot.FREIGHT; refs "Robot: Fetch Freight base") -----------------
    robot_radius_m: float = Field(FREIGHT.radius_m, gt=0, description="Footprint radius (refs).")
    v_max_mps: float = Field(
        FREIGHT.v_forward_max_mps,
        gt=0,
        description="Forward speed limit (refs, the controller default).",
    )
    v_min_mps: float = Field(
        -FREIGHT.v_reverse_max_mps, le=0, description="Reverse speed limit (refs)."
    )
    omega_max_radps: float = Field(
        FREIGHT.omega_max_radps, gt=0, description="Turn-rate limit (refs)."
    )
    accel_mps2: float = Field(
        FREIGHT.accel_max_mps2, gt=0, description="Linear acceleration limit (refs)."
    )
    alpha_accel_radps2: float = Field(
        FREIGHT.alpha_max_radps2, gt=0, description="Angular accel. limit (refs)."
    )
    control_point_offset_m: float = Field(
        0.2,
        gt=0,
        description='Control point ahead of the axle (refs "RVO and SA-RVO", the authors\' code).',
    )

    velocity_lookahead_s: float = Field(
        1.0,
        ge=0,
        description="A command's 2D velocity is its control point's mean velocity over this "
        "much of its arc (0 = the instantaneous control-point map; see assist.velocity_map).",
    )

    # --- candidates (refs "RVO and SA-RVO": the authors' ~600 samples) ---------------------
    n_speeds: int = Field(10, ge=2, description="Forward-speed samples in [v_min, v_max].")
    n_omegas: int = Field(61, ge=3, description="Turn-rate samples in [-omega_max, omega_max].")

    # --- static pre-filter (refs "RVO and SA-RVO": 2 s in 0.2 s steps against the map) ------
    static_horizon_s: float = Field(2.0, gt=0, description="Rollout horizon (refs).")
    static_step_s: float = Field(0.2, gt=0, description="Rollout step (refs).")
    static_margin_m: float = Field(
        0.05, ge=0, description="Clearance kept from walls and tables beyond the radius (tuned)."
    )

    # --- velocity obstacles (refs "RVO and SA-RVO", "Proxemics") -----------------------------
    alpha: float = Field(
        0.5,
        ge=0,
        le=1,
        description="Robot's share of the avoidance: cone apex (1-alpha) v_A + alpha v_B. "
        "0.5 = reciprocal (tuned: the simulated pedestrians avoid the robot; 1, the authors' "
        "value with the robot doing all of it, gave 7 collisions in 12 closed-loop trials, "
        "0.5 none).",
    )
    cone_horizon_s: float = Field(
        3.0, gt=0, description="A candidate is unsafe only if it enters within this (refs)."
    )
    personal_horizon_s: float = Field(
        3.0,
        gt=0,
        description="Horizon of the personal-space cones (<= cone_horizon_s); the personal "
        "tier also keeps the intimate cones over cone_horizon_s.",
    )
    personal_apex: Literal["rvo", "own_motion"] = Field(
        "own_motion",
        description="Apex of the personal-space cones. 'rvo': as the intimate cones. "
        "'own_motion': v_B without its component towards the robot, so only the robot's own "
        "approach counts: it must not drive into personal space, but need not flee from "
        "someone walking up to it (the intimate cones still see the full relative motion).",
    )
    personal_margin_m: float = Field(
        1.2, gt=0, description="Personal-space clearance, edge to edge (Hall 1966; refs)."
    )
    intimate_margin_m: float = Field(
        0.45, gt=0, description="Intimate-space clearance, edge to edge (Hall 1966; refs)."
    )
    intimate_buffer_m: float = Field(
        0.45,
        ge=0,
        description="Added to the intimate cones' clearance (not to the measured band): "
        "pedestrians are predicted to walk straight, but they swerve, so a robot that keeps "
        "exactly 0.45 m from their predicted paths is still walked into (tuned on 2 seeds: "
        "0 -> 0.25 -> 0.45 m took intimate entries per closed-loop trial from about 5 to "
        "3.3 and 2.0, at the price of more waiting).",
    )
    personal_tier_slack: float = Field(
        math.inf,
        ge=0,
        description="inf = strict tiers (personal whenever some candidate keeps it). Finite: "
        "the personal tier is used unless its best cost exceeds the intimate tier's best by "
        "more than this (keeps the robot moving through a dense flow).",
    )
    fallback_buffer_m: float = Field(
        0.2,
        ge=0,
        description="The fallback's time to collision is to this clearance, not to touching, "
        "so that prediction errors of a few cm do not end in contact (tuned).",
    )
    fallback_safety: float = Field(
        7.5, ge=0, description="Penalty factor safety / time_to_collision (RVO code; refs)."
    )

    # --- objective (paper eq. 2) --------------------------------------------------------------
    objective_space: Literal["command", "velocity"] = Field(
        "command",
        description="Where |v - .|^2 is measured: 'velocity' = the 2D velocity of the cones "
        "(paper); 'command' = normalised joystick axes (v/v_max, w/w_max), where near-equal "
        "2D velocities of slow commands with opposite turns are told apart (no chattering) "
        "and G1 is proportional to |F|^2.",
    )
    w1: float = Field(1.0, ge=0, description="Weight of |v - v_pref|^2 (operator intent).")
    w2: float = Field(0.5, ge=0, description="Weight of |v - v_opt(t-1)|^2 (smoothness, tuned).")
    omega_weight: float = Field(
        1.0,
        gt=0,
        description="In command space, the weight of (w / w_max)^2 relative to (v / v_max)^2 "
        "(below 1 steering costs less than braking; 0.25 made the robot race a crossing "
        "group instead of letting it pass).",
    )
    w2_form: Literal["correction", "paper"] = Field(
        "correction",
        description="'paper': G2 = |v - v_opt(t-1)|^2 (eq. 2). 'correction': G2 = |(v - "
        "v_pref) - (v_opt(t-1) - v_pref(t-1))|^2, smoothing the correction that the cues "
        "render; identical while u_op is steady, and no lag (no force) in free space.",
    )
    w3: float = Field(0.3, ge=0, description="Weight of |v - v_goal|^2 (goal, tuned).")
    stuck_after_s: float | None = Field(
        2.0,
        gt=0,
        description="Deadlock escape (beyond the paper; None: none): after this long standing "
        "while the "
        "operator asks to drive, the robot heads back onto the goal path for escape_s "
        "(tuned; VO methods stall in front of a "
        "table corner, where stop is the allowed command nearest to any forward target, or "
        "in front of people).",
    )
    escape_s: float = Field(1.0, gt=0, description="How long an escape lasts (tuned).")
    escape_lookahead_m: float = Field(
        0.3,
        ge=0,
        description="The escape steers for the goal path's point this far beyond the "
        "closest one (back onto the path, which keeps clearance from the tables; tuned).",
    )
    goal_lookahead_m: float = Field(
        1.5, gt=0, description="v_goal points at the shortest path this far ahead (tuned)."
    )
    goal_path_clearance_m: float = Field(
        0.45, ge=0, description="Clearance of the shortest path from walls and tables (tuned)."
    )

    # --- groups (refs "Groups": SPENCER's relation rule) --------------------------------------
    group_distance_m: float = Field(3.0, gt=0, description="Max member distance (SPENCER).")
    group_speed_diff_mps: float = Field(1.0, gt=0, description="Max speed difference (SPENCER).")
    group_heading_diff_rad: float = Field(
        math.pi / 4, gt=0, description="Max heading difference (SPENCER)."
    )
    group_heading_min_speed_mps: float = Field(
        0.1, ge=0, description="Headings only count above this speed (SPENCER)."
    )
    group_max_radius_m: float | None = Field(
        2.0,
        gt=0,
        description="Clusters whose enclosing disc is larger are not group regions (tuned; "
        "None: every cluster is one, as SPENCER's rule alone): "
        "single linkage chains whole streams of people walking the same way; a stream may "
        "be crossed through its gaps, so only its members' own cones apply.",
    )
    group_update_period_s: float = Field(
        0.05,
        ge=0,
        description="Relations are re-evaluated at this period (20 Hz, a people tracker's "
        "rate); discs follow the members every tick.",
    )
    group_smoothing_s: float = Field(
        0.5, gt=0, description="Time constant of the relation smoothing (tuned)."
    )

    # --- the decision rate ------------------------------------------------------------------
    decide_every_ticks: int = Field(
        2,
        ge=1,
        le=6,
        description="Decide at least every this many ticks, and on every tick whose operator "
        "command differs from the last decision's; between, the last decision holds. A "
        "browser's commands come at 30 Hz, so 2 halves the decisions of keyboard and gamepad "
        "trials; a force device's come at 200 Hz, so its trials decide every tick anyway. "
        "Measured (`socnav bench decide-rate`, docs/assist.md): no closed-loop measure moves "
        "beyond its paired CI around 0; 1 decides every tick.",
    )

    # --- haptics (paper eq. 3; refs "Haptics: Novint Falcon") --------------------------------
    kp_n: float = Field(
        6.0, ge=0, description="Kp: N per unit of normalised command error (v/v_max, w/w_max)."
    )
    force_max_n: float = Field(
        3.5, gt=0, description="|F| clamp by scaling (refs: 3-4 N continuous guidance)."
    )

    # --- visual guidance (paper III-C) --------------------------------------------------------
    guidance_threshold: float = Field(
        0.15, ge=0, description="Show guidance above this normalised disagreement (tuned)."
    )
    guidance_hysteresis: float = Field(
        0.05, ge=0, description="Hide only below threshold - hysteresis (tuned)."
    )
    path_horizon_s: float = Field(3.0, gt=0, description="operator/guidance path length (s).")
    path_step_s: float = Field(0.1, gt=0, description="Time between path points (s).")

    @model_validator(mode="after")
    def _consistent(self) -> AssistParams:
        if self.intimate_margin_m + self.intimate_buffer_m > self.personal_margin_m:
            raise ValueError(
                "intimate_margin_m + intimate_buffer_m must not exceed personal_margin_m"
            )
        if self.static_step_s > self.static_horizon_s:
            raise ValueError("static_step_s must not exceed static_horizon_s")
        if self.path_step_s > self.path_horizon_s:
            raise ValueError("path_step_s must not exceed path_horizon_s")
        if self.guidance_hysteresis > self.guidance_threshold:
            raise ValueError("guidance_hysteresis must not exceed guidance_threshold")
        return self

    @cached_property
    def limits(self) -> RobotLimits:
        """The robot's limits these parameters assume (clamping the operator's command)."""
        return RobotLimits(
            v_forward_max_mps=self.v_max_mps,
            v_reverse_max_mps=-self.v_min_mps,
            omega_max_radps=self.omega_max_radps,
            accel_max_mps2=self.accel_mps2,
            alpha_max_radps2=self.alpha_accel_radps2,
            radius_m=self.robot_radius_m,
        )

    @property
    def n_grid_candidates(self) -> int:
        """Samples of the (v, omega) grid; the operator's command and two more are added."""
        return self.n_speeds * self.n_omegas


PRESETS_DIR = Path(__file__).parent / "presets"
PRESETS = ("default", *sorted(p.stem for p in PRESETS_DIR.glob("*.json")))
"""Named parameter sets: "default" (the fields' defaults) and the files in assist/presets/
("paper": the paper's assistant as literally as it is defined; docs/assist.md)."""


@cache
def preset_overrides(name: str) -> dict[str, Any]:
    """The field values a preset sets (empty for "default"); an unknown name lists the known."""
    if name not in PRESETS:
        raise ValueError(f"unknown assistant preset {name!r}; known: {', '.join(PRESETS)}")
    if name == "default":
        return {}
    data = json.loads((PRESETS_DIR / f"{name}.json").read_text())
    parse_params(data, f"assist/presets/{name}.json")
    return data


def preset_params(name: str, overrides: dict[str, Any] | None = None) -> AssistParams:
    """A preset with `overrides` on top (a study's `assistance`, the haptic gain)."""
    return parse_params({**preset_overrides(name), **(overrides or {})}, f"preset {name!r}")


def parse_params(data: dict[str, Any] | None, source: str = "params") -> AssistParams:
    """Validate a parameter mapping; the error names the source and the offending field."""
    try:
        return AssistParams.model_validate(data or {})
    except ValidationError as exc:
        fields = ", ".join(".".join(str(p) for p in e["loc"]) or "<root>" for e in exc.errors())
        raise ValueError(f"{source}: invalid assistant parameters ({fields}): {exc}") from exc
