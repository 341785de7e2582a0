"""The haptic force law (paper eq. 3): F = Kp (v_opt - v_pref) in joystick axes.

Axes: [forward, lateral]; forward <-> linear velocity, lateral <-> angular velocity (positive =
turn left = positive omega). Each command error is normalised by its limit (v / v_max,
omega / omega_max) so that Kp (N per normalised unit) means the same on both axes. |F| is
clamped by scaling the vector, so the force keeps pointing from v_pref towards v_opt.
"""

from __future__ import annotations

import math

from sim.state import Command


def normalised_error(
    v_opt: Command, v_pref: Command, v_max_mps: float, omega_max_radps: float
) -> tuple[float, float]:
    """(v_opt - v_pref) per axis, divided by the axis limit."""
    return (
        (v_opt.v_mps - v_pref.v_mps) / v_max_mps,
        (v_opt.omega_radps - v_pref.omega_radps) / omega_max_radps,
    )


def haptic_force(
    v_opt: Command,
    v_pref: Command,
    kp_n: float,
    force_max_n: float,
    v_max_mps: float,
    omega_max_radps: float,
) -> tuple[float, float]:
    """F = Kp e (N), scaled down to |F| <= force_max_n."""
    ex, ey = normalised_error(v_opt, v_pref, v_max_mps, omega_max_radps)
    fx, fy = kp_n * ex, kp_n * ey
    mag = math.hypot(fx, fy)
    if mag > force_max_n:
        k = force_max_n / mag
        fx, fy = fx * k, fy * k
    return (fx + 0.0, fy + 0.0)
