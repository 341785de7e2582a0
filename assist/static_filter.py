"""The static pre-filter: roll (v, omega) candidates out against the layout's walls and tables.

Each candidate command is held for the horizon (default 2 s, steps of 0.2 s: DESIGN) while the
robot's velocity ramps towards it at the acceleration limits, from the robot's current velocity,
with unicycle kinematics. The clearance of a candidate is the smallest signed distance of the
rolled-out axle positions (steps 1..K) to the layout, minus the robot's radius, looked up in the
layout's distance field (`sim.geometry`).

Speed: candidates are indices into a few distinct speeds and turn rates (a grid plus extras),
so the ramps and the trigonometry are computed per distinct value and gathered; and since a
signed distance is 1-Lipschitz, a point that has travelled a path length L keeps at least
d0 - L, so only points whose bound comes near the robot's radius are looked up.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

DistanceFn = Callable[[np.ndarray], np.ndarray]
"""(K, 2) floor points -> (K,) signed distance (m) to the nearest wall or table."""


class StaticFilter:
    """Vectorised rollouts of C candidates x K steps."""

    def __init__(
        self,
        distance_fn: DistanceFn,
        robot_radius_m: float,
        horizon_s: float,
        step_s: float,
        accel_mps2: float,
        alpha_accel_radps2: float,
        lookup_slack_m: float = 0.1,
    ) -> None:
        self._distance = distance_fn
        self.robot_radius_m = robot_radius_m
        self.step_s = step_s
        k = max(1, round(horizon_s / step_s))
        self.t_mid_s = (np.arange(k) + 0.5) * step_s
        self._dv_max = accel_mps2 * self.t_mid_s[None, :]
        self._dw_max = alpha_accel_radps2 * self.t_mid_s[None, :]
        self.lookup_slack_m = lookup_slack_m

    def _ramp(self, start: float, targets: np.ndarray, limit: np.ndarray) -> np.ndarray:
        d = np.minimum(targets[:, None] - start, limit)
        np.maximum(d, -limit, out=d)
        d += start
        return d

    def _steps(
        self,
        vel: tuple[float, float],
        speeds: np.ndarray,
        omegas: np.ndarray,
        theta0: float,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per distinct speed: step lengths (V, K); per distinct turn rate: cos, sin (W, K)."""
        ds = self._ramp(vel[0], speeds, self._dv_max) * self.step_s
        dth = self._ramp(vel[1], omegas, self._dw_max) * self.step_s
        th = np.cumsum(dth, axis=1)
        th -= 0.5 * dth
        th += theta0
        return ds, np.cos(th), np.sin(th)

    def rollout(
        self,
        pose: tuple[float, float, float],
        vel: tuple[float, float],
        cmd_v: np.ndarray,
        cmd_omega: np.ndarray,
    ) -> np.ndarray:
        """Axle positions (C, K, 2) after each step for candidate commands (any values)."""
        x0, y0, th0 = pose
        ds, c, s = self._steps(vel, np.asarray(cmd_v, float), np.asarray(cmd_omega, float), th0)
        out = np.empty((*ds.shape, 2))
        out[..., 0] = x0 + np.cumsum(ds * c, axis=1)
        out[..., 1] = y0 + np.cumsum(ds * s, axis=1)
        return out

    def clearance_m(
        self,
        pose: tuple[float, float, float],
        vel: tuple[float, float],
        speeds: np.ndarray,
        omegas: np.ndarray,
        v_idx: np.ndarray,
        w_idx: np.ndarray,
    ) -> np.ndarray:
        """Smallest robot-edge clearance (m) along each rollout (C,).

        Candidate i is the command (speeds[v_idx[i]], omegas[w_idx[i]]). Points that cannot
        come within `lookup_slack_m` of the radius (Lipschitz bound) count as their bound, so
        the result is exact where it is small and a lower bound above radius + slack.
        """
        x0, y0, th0 = pose
        d0 = float(self._distance(np.array([[x0, y0]]))[0])
        ds_u, c_u, s_u = self._steps(vel, speeds, omegas, th0)
        bound_u = d0 - np.cumsum(np.abs(ds_u), axis=1)
        need_u = bound_u < self.robot_radius_m + self.lookup_slack_m
        if not need_u.any():
            return bound_u.min(axis=1)[v_idx] - self.robot_radius_m
        # only the candidates whose speed needs a look-up, and only up to its last step
        k_max = int(np.flatnonzero(need_u.any(axis=0))[-1]) + 1
        rows = np.flatnonzero(need_u.any(axis=1)[v_idx])
        vr, wr = v_idx[rows], w_idx[rows]
        out = bound_u.min(axis=1)[v_idx]
        bound = bound_u[vr, :k_max]
        need = need_u[vr, :k_max]
        ds = ds_u[vr, :k_max]
        sx = ds * c_u[wr, :k_max]
        ds *= s_u[wr, :k_max]
        np.cumsum(sx, axis=1, out=sx)
        np.cumsum(ds, axis=1, out=ds)
        pts = np.empty((int(np.count_nonzero(need)), 2))
        pts[:, 0] = sx[need]
        pts[:, 1] = ds[need]
        pts[:, 0] += x0
        pts[:, 1] += y0
        bound[need] = self._distance(pts)
        low = bound.min(axis=1)
        if k_max < bound_u.shape[1]:
            np.minimum(low, bound_u[vr, k_max:].min(axis=1), out=low)
        out[rows] = low
        return out - self.robot_radius_m

    def safe_mask(self, clearance_m: np.ndarray, margin_m: float) -> np.ndarray:
        """Candidates keeping `margin_m`; if none does, those with the largest clearance.

        The fallback keeps the filter total: when the robot is already too close (or cannot
        brake in time), the commands that get it furthest from the obstacles remain.
        """
        safe = clearance_m >= margin_m
        if safe.any():
            return safe
        return clearance_m >= clearance_m.max() - 1e-6
