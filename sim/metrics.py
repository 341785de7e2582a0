"""Per-trial measures over a recorded trajectory (DESIGN.md "Trial metrics"). Pure functions.

Units: metres, seconds, radians; counts are entry events (not ticks or step x person counts).

- clearance: edge-to-edge distance, centre distance minus both radii (m).
- intrusions: entry events per pedestrian into a band (intimate: clearance < 0.45 m, personal:
  < 1.2 m). A new entry counts only after the clearance went back above threshold + 0.1 m
  (exit hysteresis), so counts do not change with the sample rate. A pedestrian already inside
  at the first sample counts as one entry.
- seconds in band: time (s) during which the nearest pedestrian's clearance lies in the band
  (intimate [0, 0.45), personal [0.45, 1.2), social [1.2, 3.6)); each sample holds until the
  next one.
- collisions: rising edges of contact per pedestrian and per obstacle (counts).
- path length (m): sum of |delta p| of the robot; trial time (s): first sample to the first
  sample inside the goal radius (None if never reached).
- mean disagreement (dimensionless): mean over ticks of |u_op - u_opt| with v divided by
  1.0 m/s and omega by 1.5 rad/s.
- minimum time to collision (s): over ticks and pedestrians, the time until the robot's disc
  and a pedestrian's disc touch if both kept their velocities (None if never on course).
- path irregularity (rad/m): total absolute heading change divided by the path length.
- steering reversal rate (1/min, SAE J2944 style): reversals of the operator's turn command
  larger than a gap of 0.15 rad/s (10 % of omega_max), per minute of trial.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from sim.state import WorldState

INTIMATE_M = 0.45
PERSONAL_M = 1.2
SOCIAL_M = 3.6
HYSTERESIS_M = 0.1
V_NORM_MPS = 1.0
OMEGA_NORM_RADPS = 1.5
CONTACT_TOLERANCE_M = 0.01
"""Geometric contact (when no contact list was recorded): clearance at most this."""
REVERSAL_GAP_RADPS = 0.15


@dataclass(frozen=True, eq=False)
class Trajectory:
    """A recorded trial: T samples (not necessarily every tick), N pedestrians throughout.

    - `t_s` (T,), `robot_xy_m` (T, 2), `robot_theta_rad` (T,), `robot_v_mps` (T,)
    - `ped_pos_m` (T, N, 2), `ped_vel_mps` (T, N, 2) or None, `ped_radius_m` (N,)
    - `contacts` per sample: a frozenset of keys "pedestrian:<id>" / "obstacle:<id>", or None
      to derive robot-pedestrian contacts from the clearance (<= CONTACT_TOLERANCE_M)
    - `u_op` (T, 2) the operator's (v, omega) command, `u_opt` (T, 2) the assistant's, or None
    - `goal_reached` (T,) bool or None
    """

    t_s: np.ndarray
    robot_xy_m: np.ndarray
    robot_theta_rad: np.ndarray
    robot_v_mps: np.ndarray
    robot_radius_m: float
    ped_pos_m: np.ndarray
    ped_radius_m: np.ndarray
    ped_vel_mps: np.ndarray | None = None
    contacts: tuple[frozenset[str], ...] | None = None
    u_op: np.ndarray | None = None
    u_opt: np.ndarray | None = None
    goal_reached: np.ndarray | None = None

    @property
    def n_samples(self) -> int:
        return int(self.t_s.shape[0])

    @classmethod
    def from_states(
        cls,
        states: Sequence[WorldState],
        u_op: np.ndarray | Sequence[tuple[float, float]] | None = None,
        u_opt: np.ndarray | Sequence[tuple[float, float]] | None = None,
    ) -> Trajectory:
        """From World states; `u_op` defaults to each state's executed command."""
        if not states:
            raise ValueError("a trajectory needs at least one state")
        if u_op is None:
            u_op = [(s.command.v_mps, s.command.omega_radps) for s in states]
        return cls(
            t_s=np.array([s.t_s for s in states]),
            robot_xy_m=np.array([(s.robot.x_m, s.robot.y_m) for s in states]),
            robot_theta_rad=np.array([s.robot.theta_rad for s in states]),
            robot_v_mps=np.array([s.robot.v_mps for s in states]),
            robot_radius_m=states[0].robot.radius_m,
            ped_pos_m=np.stack([s.ped_pos_m for s in states]),
            ped_vel_mps=np.stack([s.ped_vel_mps for s in states]),
            ped_radius_m=np.asarray(states[0].ped_radius_m, dtype=float),
            contacts=tuple(frozenset(f"{c.kind}:{c.other_id}" for c in s.contacts) for s in states),
            u_op=np.asarray(u_op, dtype=float).reshape(-1, 2),
            u_opt=None if u_opt is None else np.asarray(u_opt, dtype=float).reshape(-1, 2),
            goal_reached=np.array([s.goal_reached for s in states]),
        )

    @classmethod
    def from_samples(
        cls,
        samples: Sequence[Any],
        ped_radius_m: np.ndarray,
        robot_radius_m: float = 0.30,
        goal_xy_m: tuple[float, float] | None = None,
        goal_radius_m: float | None = None,
    ) -> Trajectory:
        """From recorded tick samples with the fields of server.live.seam.TickSample (t_s,
        x_m, y_m, theta_rad, v_mps, u_v_mps, u_omega_radps, vopt_v_mps, vopt_omega_radps,
        ped_pos_m, ped_vel_mps). Contacts are derived geometrically (pedestrians only)."""
        if not samples:
            raise ValueError("a trajectory needs at least one sample")
        xy = np.array([(s.x_m, s.y_m) for s in samples], dtype=float)
        reached = None
        if goal_xy_m is not None and goal_radius_m is not None:
            reached = np.hypot(xy[:, 0] - goal_xy_m[0], xy[:, 1] - goal_xy_m[1]) <= goal_radius_m
        return cls(
            t_s=np.array([s.t_s for s in samples], dtype=float),
            robot_xy_m=xy,
            robot_theta_rad=np.array([s.theta_rad for s in samples], dtype=float),
            robot_v_mps=np.array([s.v_mps for s in samples], dtype=float),
            robot_radius_m=float(robot_radius_m),
            ped_pos_m=np.stack([np.asarray(s.ped_pos_m, dtype=float) for s in samples]),
            ped_vel_mps=np.stack([np.asarray(s.ped_vel_mps, dtype=float) for s in samples]),
            ped_radius_m=np.asarray(ped_radius_m, dtype=float),
            u_op=np.array([(s.u_v_mps, s.u_omega_radps) for s in samples], dtype=float),
            u_opt=np.array([(s.vopt_v_mps, s.vopt_omega_radps) for s in samples], dtype=float),
            goal_reached=reached,
        )

    def subsample(self, every: int) -> Trajectory:
        """Every `every`-th sample (to compare sample rates)."""
        sl = slice(None, None, every)

        def cut(a: np.ndarray | None) -> np.ndarray | None:
            return None if a is None else a[sl]

        return Trajectory(
            t_s=self.t_s[sl],
            robot_xy_m=self.robot_xy_m[sl],
            robot_theta_rad=self.robot_theta_rad[sl],
            robot_v_mps=self.robot_v_mps[sl],
            robot_radius_m=self.robot_radius_m,
            ped_pos_m=self.ped_pos_m[sl],
            ped_radius_m=self.ped_radius_m,
            ped_vel_mps=cut(self.ped_vel_mps),
            contacts=None if self.contacts is None else self.contacts[sl],
            u_op=cut(self.u_op),
            u_opt=cut(self.u_opt),
            goal_reached=cut(self.goal_reached),
        )


def clearances_m(traj: Trajectory) -> np.ndarray:
    """Edge-to-edge clearance (m) robot to each pedestrian: (T, N)."""
    d = np.linalg.norm(traj.ped_pos_m - traj.robot_xy_m[:, None, :], axis=2)
    return d - traj.robot_radius_m - traj.ped_radius_m[None, :]


class EntryCounter:
    """Entry events into clearance < threshold_m, one sample at a time (the live monitor's
    running count; `entry_events` is the same rule over a whole trajectory)."""

    def __init__(self, threshold_m: float, hysteresis_m: float = HYSTERESIS_M) -> None:
        self.threshold_m = threshold_m
        self.hysteresis_m = hysteresis_m
        self.count: np.ndarray | None = None
        self._inside: np.ndarray | None = None

    def update(self, clearance_m: np.ndarray) -> None:
        """Feed one sample: the (N,) clearances of the pedestrians (m)."""
        row = np.asarray(clearance_m, dtype=float)
        if self.count is None or self._inside is None or self.count.shape != row.shape:
            self.count = np.zeros(row.shape, dtype=np.int64)
            self._inside = np.zeros(row.shape, dtype=bool)
        enter = ~self._inside & (row < self.threshold_m)
        leave = self._inside & (row > self.threshold_m + self.hysteresis_m)
        self.count += enter
        self._inside = (self._inside | enter) & ~leave

    @property
    def total(self) -> int:
        return 0 if self.count is None else int(self.count.sum())


def entry_events(clearance_m: np.ndarray, threshold_m: float, hysteresis_m: float = HYSTERESIS_M):
    """Entries per pedestrian (N,) into clearance < threshold_m with exit at threshold + hysteresis.

    `clearance_m` is (T, N). A pedestrian inside at the first sample counts as one entry.
    """
    c = np.asarray(clearance_m, dtype=float)
    if c.ndim == 1:
        c = c[:, None]
    counter = EntryCounter(threshold_m, hysteresis_m)
    counter.update(np.full(c.shape[1], np.inf))
    for row in c:
        counter.update(row)
    assert counter.count is not None
    return counter.count


def intrusions(traj: Trajectory, threshold_m: float) -> int:
    """Total entry events (count) of all pedestrians into clearance < threshold_m."""
    if traj.ped_pos_m.shape[1] == 0:
        return 0
    return int(entry_events(clearances_m(traj), threshold_m).sum())


def _hold_durations_s(t_s: np.ndarray) -> np.ndarray:
    """How long each sample holds: until the next sample; the last one holds for nothing."""
    return np.append(np.diff(t_s), 0.0)


def seconds_in_bands(traj: Trajectory) -> dict[str, float]:
    """Seconds (s) with the nearest pedestrian's clearance in intimate/personal/social."""
    out = {"intimate_s": 0.0, "personal_s": 0.0, "social_s": 0.0}
    if traj.ped_pos_m.shape[1] == 0:
        return out
    c = clearances_m(traj).min(axis=1)
    hold = _hold_durations_s(traj.t_s)
    out["intimate_s"] = float(hold[c < INTIMATE_M].sum())
    out["personal_s"] = float(hold[(c >= INTIMATE_M) & (c < PERSONAL_M)].sum())
    out["social_s"] = float(hold[(c >= PERSONAL_M) & (c < SOCIAL_M)].sum())
    return out


def min_clearance_m(traj: Trajectory) -> float | None:
    """The smallest robot-pedestrian clearance (m) of the trial; None without pedestrians."""
    if traj.ped_pos_m.shape[1] == 0:
        return None
    return float(clearances_m(traj).min())


def contact_sets(traj: Trajectory) -> tuple[frozenset[str], ...]:
    """Per sample, the robot's contacts; derived from clearances if none were recorded."""
    if traj.contacts is not None:
        return traj.contacts
    if traj.ped_pos_m.shape[1] == 0:
        return tuple(frozenset() for _ in range(traj.n_samples))
    touching = clearances_m(traj) <= CONTACT_TOLERANCE_M
    return tuple(frozenset(f"pedestrian:{k}" for k in np.nonzero(row)[0]) for row in touching)


def collisions(traj: Trajectory) -> dict[str, int]:
    """Rising edges of contact (counts): per pedestrian and per obstacle, summed by kind."""
    per: dict[str, int] = {}
    previous: frozenset[str] = frozenset()
    for now in contact_sets(traj):
        for key in now - previous:
            per[key] = per.get(key, 0) + 1
        previous = now
    ped = sum(v for k, v in per.items() if k.startswith("pedestrian:"))
    obs = sum(v for k, v in per.items() if k.startswith("obstacle:"))
    return {"collisions": ped + obs, "pedestrian_collisions": ped, "obstacle_collisions": obs}


def path_length_m(traj: Trajectory) -> float:
    """Sum of |delta p| (m) of the robot."""
    return float(np.linalg.norm(np.diff(traj.robot_xy_m, axis=0), axis=1).sum())


def trial_time_s(traj: Trajectory) -> float | None:
    """Seconds from the first sample to the first sample inside the goal radius, or None."""
    if traj.goal_reached is None or not np.any(traj.goal_reached):
        return None
    k = int(np.argmax(traj.goal_reached))
    return float(traj.t_s[k] - traj.t_s[0])


def mean_disagreement(traj: Trajectory) -> float | None:
    """Mean over samples of |u_op - u_opt| with v / 1.0 m/s and omega / 1.5 rad/s; None if
    the assistant's command was not recorded."""
    if traj.u_op is None or traj.u_opt is None or traj.n_samples == 0:
        return None
    d = (traj.u_op - traj.u_opt) / np.array([V_NORM_MPS, OMEGA_NORM_RADPS])
    return float(np.linalg.norm(d, axis=1).mean())


def _ped_velocities(traj: Trajectory) -> np.ndarray:
    if traj.ped_vel_mps is not None:
        return traj.ped_vel_mps
    dt = np.maximum(np.gradient(traj.t_s), 1e-9)
    return np.gradient(traj.ped_pos_m, axis=0) / dt[:, None, None]


def min_time_to_collision_s(traj: Trajectory, horizon_s: float = 10.0) -> float | None:
    """Smallest constant-velocity time (s) until the robot and a pedestrian touch, within
    `horizon_s`; 0 while touching; None if never on a collision course."""
    if traj.ped_pos_m.shape[1] == 0:
        return None
    rv = traj.robot_v_mps[:, None] * np.stack(
        [np.cos(traj.robot_theta_rad), np.sin(traj.robot_theta_rad)], axis=1
    )
    p = traj.ped_pos_m - traj.robot_xy_m[:, None, :]
    v = _ped_velocities(traj) - rv[:, None, :]
    r = traj.robot_radius_m + traj.ped_radius_m[None, :]
    a = np.sum(v * v, axis=2)
    b = 2.0 * np.sum(p * v, axis=2)
    c = np.sum(p * p, axis=2) - r**2
    disc = b * b - 4.0 * a * c
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (-b - np.sqrt(np.maximum(disc, 0.0))) / (2.0 * a)
    t = np.where((disc >= 0) & (a > 1e-12) & (t >= 0), t, np.inf)
    t = np.where(c <= 0, 0.0, t)
    best = float(t.min())
    return best if best <= horizon_s else None


def path_irregularity_rad_per_m(traj: Trajectory) -> float | None:
    """Total absolute heading change (rad) per metre of path; None if the robot did not move."""
    length = path_length_m(traj)
    if length < 1e-6:
        return None
    dth = np.diff(traj.robot_theta_rad)
    dth = (dth + math.pi) % (2 * math.pi) - math.pi
    return float(np.abs(dth).sum() / length)


def steering_reversals(signal: np.ndarray, gap: float = REVERSAL_GAP_RADPS) -> int:
    """Reversals (count) of a steering signal: changes of direction whose swing from the last
    turning point is at least `gap` (the first established direction is not a reversal)."""
    s = np.asarray(signal, dtype=float)
    if s.shape[0] < 2:
        return 0
    count = 0
    direction = 0
    lo = hi = extreme = float(s[0])
    for x in s[1:]:
        x = float(x)
        if direction == 0:
            lo, hi = min(lo, x), max(hi, x)
            if x - lo >= gap:
                direction, extreme = 1, x
            elif hi - x >= gap:
                direction, extreme = -1, x
        elif direction == 1:
            if x > extreme:
                extreme = x
            elif extreme - x >= gap:
                count, direction, extreme = count + 1, -1, x
        else:
            if x < extreme:
                extreme = x
            elif x - extreme >= gap:
                count, direction, extreme = count + 1, 1, x
    return count


def steering_reversal_rate_per_min(traj: Trajectory) -> float | None:
    """Steering reversals of the operator's omega command per minute (1/min)."""
    if traj.u_op is None or traj.n_samples < 2:
        return None
    minutes = (traj.t_s[-1] - traj.t_s[0]) / 60.0
    if minutes <= 0:
        return None
    return steering_reversals(traj.u_op[:, 1]) / minutes


def trial_metrics(traj: Trajectory) -> dict[str, Any]:
    """Every measure above in one JSON-ready dict (keys carry their units)."""
    out: dict[str, Any] = {
        "intimate_intrusions": intrusions(traj, INTIMATE_M),
        "personal_intrusions": intrusions(traj, PERSONAL_M),
    }
    out.update(seconds_in_bands(traj))
    out["min_clearance_m"] = min_clearance_m(traj)
    out.update(collisions(traj))
    out["path_length_m"] = path_length_m(traj)
    out["trial_time_s"] = trial_time_s(traj)
    out["mean_disagreement"] = mean_disagreement(traj)
    out["min_time_to_collision_s"] = min_time_to_collision_s(traj)
    out["path_irregularity_rad_per_m"] = path_irregularity_rad_per_m(traj)
    out["steering_reversal_rate_per_min"] = steering_reversal_rate_per_min(traj)
    return out
