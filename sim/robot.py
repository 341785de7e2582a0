"""The Fetch Freight base as a unicycle with velocity and acceleration limits (DESIGN.md).

`limit_command` turns a requested Command into the velocity the base actually reaches in one
step (clamped to the velocity limits, then rate-limited by the acceleration limits);
`unicycle_step` integrates the pose exactly along the arc for one step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from sim.state import Command


@dataclass(frozen=True, slots=True)
class RobotLimits:
    """Limits of the Freight base as the app runs it (DESIGN.md "Robot: Fetch Freight base")."""

    v_forward_max_mps: float = 1.0
    v_reverse_max_mps: float = 0.5
    omega_max_radps: float = 1.5
    accel_max_mps2: float = 1.0
    alpha_max_radps2: float = 3.0
    radius_m: float = 0.30
    command_timeout_s: float = 0.25


FREIGHT = RobotLimits()
"""The default limits."""


def _clamp(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


def clamp_command(command: Command, limits: RobotLimits = FREIGHT) -> Command:
    """The command clamped to the velocity limits (no acceleration limit)."""
    v = _clamp(command.v_mps, -limits.v_reverse_max_mps, limits.v_forward_max_mps)
    w = _clamp(command.omega_radps, -limits.omega_max_radps, limits.omega_max_radps)
    if not (math.isfinite(v) and math.isfinite(w)):
        return Command(0.0, 0.0)
    return Command(v, w)


def limit_command(
    command: Command, v_mps: float, omega_radps: float, dt_s: float, limits: RobotLimits = FREIGHT
) -> tuple[float, float]:
    """The (v, omega) after one step of `dt_s` from (v_mps, omega_radps) towards `command`."""
    target = clamp_command(command, limits)
    dv = limits.accel_max_mps2 * dt_s
    dw = limits.alpha_max_radps2 * dt_s
    v = _clamp(target.v_mps, v_mps - dv, v_mps + dv)
    w = _clamp(target.omega_radps, omega_radps - dw, omega_radps + dw)
    return v, w


def unicycle_step(
    x_m: float, y_m: float, theta_rad: float, v_mps: float, omega_radps: float, dt_s: float
) -> tuple[float, float, float]:
    """The pose after driving (v, omega) for dt_s, integrated exactly along the arc."""
    dth = omega_radps * dt_s
    if abs(dth) < 1e-9:
        c = v_mps * dt_s
        return x_m + c * math.cos(theta_rad), y_m + c * math.sin(theta_rad), theta_rad
    r = v_mps / omega_radps
    th1 = theta_rad + dth
    x1 = x_m + r * (math.sin(th1) - math.sin(theta_rad))
    y1 = y_m - r * (math.cos(th1) - math.cos(theta_rad))
    th1 = (th1 + math.pi) % (2.0 * math.pi) - math.pi
    return x1, y1, th1
