"""How a simulated participant takes the assistant's cues: what a visual cue suggests, and where
the haptic force puts the handle.

Plain commands in, commands out (the simulator knows nothing of the assistant); both the
in-process `GuidedDriver` (sim.operators.guided) and the pilots' `Operator`
(sim.operators.human) use them.

- Visual cue, read at least the driver's reaction time old: the red trajectory is the rollout
  of v_opt, so it suggests v_opt (only while it is drawn, `guidance_visible`); the steering
  bars show how much more to turn (left - right, as a share of omega_max), so they suggest the
  command the participant was giving, turned by that much. The participant's intent becomes
  `(1 - c) own + c suggestion`, `c` its compliance with that cue.
- Haptic cue, physical: the force F = Kp (v_opt - u) (normalised axes, |F| <= F_max) pulls the
  handle from where the hand holds it (`own`) against the hand's stiffness k, so the handle
  settles at `own + c (v_opt - own)` with c = Kp / (k w + Kp) while the force is below its
  clamp, and at `c F_max / ((1 - c) Kp)` (normalised) from `own` towards v_opt once it is
  clamped (`hand_stiffness_npm` in sim.operators.human gives k for a compliance).
"""

from __future__ import annotations

import math
from typing import Literal

from sim.robot import RobotLimits, clamp_command
from sim.state import Command

Cue = Literal["path", "bars"]
"""The visual cue a condition draws: the red guidance trajectory or the steering bars."""

FIRM_COMPLIANCE = 0.1
"""The hand's compliance with the force while the participant takes the lead (stuck)."""

BARS_SHOWN = 0.02
"""A bar shorter than this (share of its full length) is not read as a cue."""


def visual_suggestion(
    cue: Cue,
    u_seen: Command,
    v_opt: Command | None,
    guidance_visible: bool,
    steering_bars: tuple[float, float],
    disagreement: float,
    limits: RobotLimits,
) -> Command | None:
    """The command the cue suggests, read from what it showed when the participant was giving
    `u_seen`; None when the cue showed nothing. Without `v_opt` (a page's telemetry that does
    not carry it) the red trajectory is read from the bars (its turn) and the disagreement
    (its speed, assumed slower: a shorter red path)."""
    if cue == "path" and not guidance_visible:
        return None
    if cue == "bars" and max(steering_bars) <= BARS_SHOWN:
        return None
    if cue == "path" and v_opt is not None:
        return clamp_command(v_opt, limits)
    d_w = (steering_bars[0] - steering_bars[1]) * limits.omega_max_radps
    v = u_seen.v_mps
    if cue == "path":
        dv = math.sqrt(max(0.0, disagreement**2 - (d_w / limits.omega_max_radps) ** 2))
        v = u_seen.v_mps - dv * limits.v_forward_max_mps
    return clamp_command(Command(v, u_seen.omega_radps + d_w), limits)


def blend(own: Command, suggestion: Command, compliance: float, limits: RobotLimits) -> Command:
    """`(1 - c) own + c suggestion`, clamped to the robot's limits."""
    c = compliance
    return clamp_command(
        Command(
            (1 - c) * own.v_mps + c * suggestion.v_mps,
            (1 - c) * own.omega_radps + c * suggestion.omega_radps,
        ),
        limits,
    )


def haptic_handle(
    own: Command,
    v_opt: Command,
    compliance: float,
    force_ratio: float,
    limits: RobotLimits,
) -> Command:
    """Where the handle settles: the hand holding `own`, the force pulling towards `v_opt`.
    `force_ratio` = F_max / Kp (normalised command units), the clamp of the force law."""
    ex = (v_opt.v_mps - own.v_mps) / limits.v_forward_max_mps
    ey = (v_opt.omega_radps - own.omega_radps) / limits.omega_max_radps
    e = math.hypot(ex, ey)
    c = min(max(compliance, 0.0), 0.999)
    if e < 1e-12 or c <= 0.0:
        return own
    shift = c * e
    if (1 - c) * e > force_ratio:  # the force at its clamp
        shift = c * force_ratio / (1 - c)
    k = shift / e
    return clamp_command(
        Command(
            own.v_mps + k * ex * limits.v_forward_max_mps,
            own.omega_radps + k * ey * limits.omega_max_radps,
        ),
        limits,
    )
