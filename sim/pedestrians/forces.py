"""The social force terms (per unit mass, m/s^2), vectorised over pedestrians and pairs.

Conventions follow lightsfm: the desired force relaxes the velocity to the desired velocity,
the obstacle force pushes away from the nearest obstacle point, and the social force is
Moussaid et al. 2009's anisotropic form with centre-to-centre distances.
"""

from __future__ import annotations

import numpy as np

from sim.pedestrians.params import SocialForceParams


def desired_force(
    pos_m: np.ndarray,
    vel_mps: np.ndarray,
    target_m: np.ndarray,
    desired_speed_mps: np.ndarray,
    p: SocialForceParams,
) -> tuple[np.ndarray, np.ndarray]:
    """(force (N, 2), desired direction (N, 2)): towards each pedestrian's current waypoint."""
    delta = target_m - pos_m
    dist = np.sqrt(delta[:, 0] ** 2 + delta[:, 1] ** 2)
    direction = delta / np.maximum(dist, 1e-9)[:, None]
    desired_vel = direction * desired_speed_mps[:, None]
    force = (p.force_factor_desired / p.relaxation_time_s) * (desired_vel - vel_mps)
    return force, direction


def obstacle_force(
    clearance_m: np.ndarray, away_dir: np.ndarray, p: SocialForceParams
) -> np.ndarray:
    """Repulsion from the nearest wall/table: factor * exp(-clearance / sigma) along away_dir.

    `clearance_m` is the distance from the body's edge (centre distance minus radius).
    """
    mag = p.force_factor_obstacle * np.exp(
        -np.maximum(clearance_m, -1.0) / p.force_sigma_obstacle_m
    )
    return away_dir * mag[:, None]


def social_force(
    pos_m: np.ndarray,
    vel_mps: np.ndarray,
    i: np.ndarray,
    j: np.ndarray,
    weight_j: np.ndarray,
    n_receivers: int,
    p: SocialForceParams,
) -> tuple[np.ndarray, np.ndarray]:
    """Sum over pairs (i <- j) of the Moussaid 2009 interaction; returns (force (n, 2), dist).

    `pos_m`, `vel_mps` hold every agent (pedestrians, then the robot); `weight_j` scales each
    source agent's influence (1 for pedestrians, robot_force_factor for the robot). Pairs at or
    beyond the neighbour cutoff contribute nothing. `dist` is the pairs' centre distance.
    """
    diff = pos_m[j] - pos_m[i]
    dx, dy = diff[:, 0], diff[:, 1]
    dist = np.sqrt(dx * dx + dy * dy)
    inv = 1.0 / np.maximum(dist, 1e-9)
    ex, ey = dx * inv, dy * inv
    vd = vel_mps[i] - vel_mps[j]
    ix = p.lambda_ * vd[:, 0] + ex
    iy = p.lambda_ * vd[:, 1] + ey
    length = np.maximum(np.sqrt(ix * ix + iy * iy), 1e-9)
    ix /= length
    iy /= length
    # theta: signed angle from the interaction direction to the direction towards the other
    theta = np.arctan2(ix * ey - iy * ex, ix * ex + iy * ey)
    b = p.gamma * length
    base = -dist / b
    f_vel = -np.exp(base - (p.n_prime * b * theta) ** 2)
    f_ang = np.where(theta > 0.0, -1.0, 1.0) * np.exp(base - (p.n * b * theta) ** 2)
    w = p.force_factor_social * weight_j[j] * (dist < p.neighbour_cutoff_m)
    fx = w * (f_vel * ix - f_ang * iy)
    fy = w * (f_vel * iy + f_ang * ix)
    force = np.empty((n_receivers, 2))
    force[:, 0] = np.bincount(i, weights=fx, minlength=n_receivers)
    force[:, 1] = np.bincount(i, weights=fy, minlength=n_receivers)
    return force, dist
