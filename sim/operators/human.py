"""A simulated participant at the server's participant page: the `Driver` reading telemetry.

The pilots drive a real server; what the person at the monitor would take from the screen
reaches the model as the page's `telemetry` (`Observation`):
- its own pose, extrapolated to "now" along the unicycle arc of the telemetry's (v, omega)
  (telemetry arrives at 30 Hz wall time);
- the people in the camera's view (`in_view`, which the pilot asks the server for): the
  `Driver` (sim.operators.driver) acts on them with its reaction delay, its traits drawn per
  participant from the population;
- visual cues (the red trajectory while `guidance_visible`, or the steering bars), read at
  least the driver's `reaction_s` (sim time) old and turned into a suggested command, blended
  in with its compliance with that cue (`path_compliance` or `bars_compliance`).

Haptic cues act physically: the command becomes the target of the simulated hand on the
bridge's `sim` handle, and `hand_stiffness_npm(haptic_compliance, ...)` makes the hand yield to the
guidance force so that, at equilibrium, the handle sits at the same blend. When it has made
no progress for `stuck_s` (the assistant holding it at a table's corner, say) it backs up and
takes the lead for `override_s`.

Stuck again at about the same spot while something holds the robot (people coming the other
way through a gap between tables, who keep their distance from the robot and so cannot pass
it, or an obstacle it presses against), it backs up for longer each time, and every third
time it takes another way: its route through a point that keeps clear of the spot it could
not get past (`Operator.recovery_level`).

All times are simulation seconds (the telemetry's `t_s`), so the model behaves the same at
any `--speed`.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from sim.geometry import distance_field
from sim.layout import Layout
from sim.operators.cues import Cue, blend, visual_suggestion
from sim.operators.driver import Driver, DriverTraits
from sim.paths import NoPathError, path_length_m, project_on_path, shortest_path
from sim.robot import FREIGHT, RobotLimits, command_to_axes
from sim.state import Command, RobotState, WorldState

BACKUP_MPS = 0.3
"""Reverse speed when backing up out of a stuck spot."""
BACKUP_S = (1.0, 2.0, 3.0)
"""How long it backs up at the first, second and later recoveries at the same spot."""
SAME_SPOT_M = 0.5
"""Stuck again within this distance of where it was last stuck: the same spot."""
PERSON_IN_THE_WAY_M = 1.0
"""Someone within this (edge to edge) of the robot holds it."""
PRESSING_S = 1.0
"""Not moving for this long (telemetry) while driving forward: pressing against something."""
DETOUR_LEVEL = 3
"""Every this many recoveries in a row at the same spot it takes another way round it."""
BLOCKED_AHEAD_M = 1.0
"""The spot it could not get past: this far ahead along its path."""
BLOCKED_RADIUS_M = 0.75
"""A detour keeps its path at least this far from the blocked spots."""
MAX_BLOCKED = 3
"""Blocked spots it remembers in a trial (the oldest is forgotten first)."""
DETOUR_RINGS_M = (1.5, 3.0, 4.5)
"""Distances from the robot of the points a detour may lead through..."""
DETOUR_DIRECTIONS = 12
"""...in this many directions around it."""


@dataclass(frozen=True, slots=True)
class OperatorParams:
    """One simulated participant at the page: its driving traits and how it takes guidance."""

    traits: DriverTraits = field(default_factory=DriverTraits)
    """How it drives (speed, route, reaction, comfort distance, noise): `Driver`."""
    compliance: float | None = None
    """How much it follows every cue, 0..1 (a sensitivity run); None: its own traits'
    `haptic_compliance`, `path_compliance` and `bars_compliance` (`compliance_for`)."""
    stuck_s: float = 6.0
    """No 0.3 m of progress towards the goal for this long: back up briefly, then replan."""
    override_s: float = 5.0
    """After backing up, drive on its own plan for this long (sim s), ignoring the guidance
    and holding the handle firmly: a person stuck with the assistant takes the lead."""

    def __post_init__(self) -> None:
        if self.compliance is not None and not 0.0 <= self.compliance <= 1.0:
            raise ValueError("compliance: must be in [0, 1]")
        if self.stuck_s <= 0 or self.override_s < 0:
            raise ValueError("stuck_s: must be > 0 and override_s >= 0")

    def compliance_for(self, cue: Cue | Literal["haptic"]) -> float:
        """The weight of the assistant's suggestion by this cue (the force, the red
        trajectory or the bars): `compliance` when set, else the traits' for that cue."""
        return self.compliance if self.compliance is not None else self.traits.compliance(cue)


@dataclass(frozen=True, slots=True)
class Observation:
    """What the operator perceives from one `telemetry` message."""

    t_s: float
    x_m: float
    y_m: float
    theta_rad: float
    v_mps: float
    omega_radps: float
    disagreement: float = 0.0
    guidance_visible: bool = False
    steering_bars: tuple[float, float] = (0.0, 0.0)
    v_opt: tuple[float, float] | None = None
    """(v_mps, omega_radps) of the suggestion when the telemetry carries it."""
    in_view: tuple[tuple[float, float, float, float, float], ...] = ()
    """The people the camera shows: (x_m, y_m, vx_mps, vy_mps, radius_m) each."""

    @classmethod
    def from_telemetry(cls, msg: dict[str, Any]) -> Observation:
        bars = msg.get("steering_bars") or (0.0, 0.0)
        v_opt = msg.get("v_opt")
        return cls(
            t_s=float(msg["t_s"]),
            x_m=float(msg["x_m"]),
            y_m=float(msg["y_m"]),
            theta_rad=float(msg["theta_rad"]),
            v_mps=float(msg.get("v_mps", 0.0)),
            omega_radps=float(msg.get("omega_radps", 0.0)),
            disagreement=float(msg.get("disagreement", 0.0)),
            guidance_visible=bool(msg.get("guidance_visible", False)),
            steering_bars=(float(bars[0]), float(bars[1])),
            v_opt=None if v_opt is None else (float(v_opt[0]), float(v_opt[1])),
            in_view=tuple(
                (float(a), float(b), float(c), float(d), float(e))
                for a, b, c, d, e in msg.get("in_view") or ()
            ),
        )


def hand_stiffness_npm(compliance: float, kp_n: float, workspace_m: float) -> float:
    """The simulated hand's stiffness (N/m) for a given compliance.

    With the force law F = Kp (v_opt - u) (normalised axes) against a hand spring k towards
    the operator's own command u_own, the handle settles at u = (1 - c) u_own + c v_opt with
    c = Kp / (k w + Kp), so k = Kp (1 - c) / (c w). Clamped to a human range.
    """
    c = min(max(compliance, 1e-3), 0.999)
    return float(min(1500.0, max(15.0, kp_n * (1.0 - c) / (c * workspace_m))))


def predict_pose(obs: Observation, now_s: float) -> tuple[float, float, float]:
    """The pose `now_s` under constant (v, omega) from the observation (exact unicycle arc)."""
    dt = min(max(now_s - obs.t_s, 0.0), 1.0)
    v, w, th = obs.v_mps, obs.omega_radps, obs.theta_rad
    if abs(w) < 1e-6:
        return obs.x_m + v * dt * math.cos(th), obs.y_m + v * dt * math.sin(th), th
    th1 = th + w * dt
    x = obs.x_m + (v / w) * (math.sin(th1) - math.sin(th))
    y = obs.y_m - (v / w) * (math.cos(th1) - math.cos(th))
    return x, y, th1


class Operator:
    """The `Driver` on telemetry, with cue compliance and a stuck recovery (module docstring)."""

    def __init__(
        self,
        layout: Layout,
        params: OperatorParams | None = None,
        seed: int = 0,
        hfov_rad: float = math.radians(100.0),
        limits: RobotLimits = FREIGHT,
    ) -> None:
        self.layout = layout
        self.p = params or OperatorParams()
        self.limits = limits
        self.driver = Driver(layout, self.p.traits, seed=seed, hfov_rad=hfov_rad, limits=limits)
        self.goal = np.array([layout.goal.x_m, layout.goal.y_m])
        self._seen: deque[tuple[Observation, Command]] = deque(maxlen=64)
        self.recoveries = 0
        self.recovery_level = 0
        """Recoveries in a row at the same spot (`SAME_SPOT_M`): 1 for the first."""
        self.detours = 0
        """Times it took another way round a blocked spot."""
        self._best_m = math.inf
        self._best_t = 0.0
        self._backup_until = -math.inf
        self._override = (-math.inf, -math.inf)
        """The sim-time window [from, until) in which it takes the lead."""
        self._stuck_xy: np.ndarray | None = None
        self._blocked: deque[np.ndarray] = deque(maxlen=MAX_BLOCKED)

    @property
    def replans(self) -> int:
        """Paths planned to the goal so far (the first one included)."""
        return self.driver.route.replans

    # -- perception ------------------------------------------------------------------------
    def perceive(self, obs: Observation, command_then: Command) -> None:
        """A new telemetry message; `command_then` is what the operator was commanding."""
        self._seen.append((obs, command_then))

    @property
    def latest(self) -> Observation | None:
        return self._seen[-1][0] if self._seen else None

    def world(self, now_s: float) -> WorldState | None:
        """What it believes the world is now: its pose extrapolated, the people it last saw
        carried on at their velocities."""
        obs = self.latest
        if obs is None:
            return None
        x, y, th = predict_pose(obs, now_s)
        robot = RobotState(x, y, th, obs.v_mps, obs.omega_radps, self.limits.radius_m)
        people = np.array(obs.in_view, dtype=np.float64).reshape(-1, 5)
        dt = min(max(now_s - obs.t_s, 0.0), 1.0)
        return WorldState.of(
            robot,
            people[:, 0:2] + people[:, 2:4] * dt,
            people[:, 2:4],
            people[:, 4],
            t_s=now_s,
        )

    # -- acting ----------------------------------------------------------------------------
    def own_command(self, now_s: float) -> Command:
        """What it would do without guidance: the driver's command, or backing up when
        stuck."""
        state = self.world(now_s)
        if state is None:
            return Command()
        if now_s < self._backup_until:
            return Command(-BACKUP_MPS, 0.0)
        r = state.robot
        xy = np.array([r.x_m, r.y_m])
        dist = float(np.hypot(*(self.goal - xy)))
        if dist < self._best_m - 0.3 or not math.isfinite(self._best_m):
            self._best_m, self._best_t = dist, now_s
        elif now_s - self._best_t > self.p.stuck_s:
            return self._recover(now_s, state, dist)
        return self.driver.command(state)

    def _recover(self, now_s: float, state: WorldState, dist_m: float) -> Command:
        """Stuck: back up and take the lead afterwards. Held at the same spot again
        (`_held`), it backs up for longer, and every `DETOUR_LEVEL` times takes another way."""
        r = state.robot
        xy = np.array([r.x_m, r.y_m])
        again = self._stuck_xy is not None and np.hypot(*(xy - self._stuck_xy)) < SAME_SPOT_M
        self.recovery_level = self.recovery_level + 1 if again and self._held(state) else 1
        self._stuck_xy = xy
        if self.recovery_level % DETOUR_LEVEL == 0:
            self._detour(xy)
        backup_s = BACKUP_S[min(self.recovery_level, len(BACKUP_S)) - 1]
        self._backup_until = now_s + backup_s
        self._override = (now_s, self._backup_until + self.p.override_s)
        self._best_m, self._best_t = dist_m, self._backup_until
        self.recoveries += 1
        return Command(-BACKUP_MPS, 0.0)

    def _held(self, state: WorldState) -> bool:
        """Whether it can tell that something holds the robot: someone close in front (as
        it believes them now), or the robot not moving for `PRESSING_S` of telemetry while
        it reports a forward speed (pressing against something). A robot that merely moves
        slowly (its commands reaching it late) is not held."""
        r = state.robot
        if state.n_pedestrians:
            gap_m = np.hypot(*(state.ped_pos_m - (r.x_m, r.y_m)).T) - state.ped_radius_m
            if float(gap_m.min()) - r.radius_m < PERSON_IN_THE_WAY_M:
                return True
        latest = self.latest
        if latest is None:
            return False
        window = [o for o, _ in self._seen if o.t_s >= latest.t_s - PRESSING_S]
        if window[0].t_s > latest.t_s - 0.5 * PRESSING_S:
            return False  # too little telemetry to tell
        moved_m = math.hypot(latest.x_m - window[0].x_m, latest.y_m - window[0].y_m)
        return moved_m < 0.05 and all(o.v_mps > 0.1 for o in window)

    def _detour(self, xy: np.ndarray) -> None:
        """Route the driver round the spot ahead that it could not get past: through the
        point near the robot that gives the shortest way to the goal keeping
        `BLOCKED_RADIUS_M` from the blocked spots. No detour when the goal itself is at the
        spot, or no way avoids them all: it tries again there instead."""
        route = self.driver.route
        if route.follower is None:
            return
        spot = route.follower.point_ahead(BLOCKED_AHEAD_M)
        if np.hypot(*(spot - self.goal)) < BLOCKED_RADIUS_M + self.layout.goal_radius_m:
            return
        self._blocked.append(spot)
        via = self._detour_point(xy, list(self._blocked))
        if via is not None:
            route.via_xy = [via]
            route.plan(xy)
            self.detours += 1

    def _detour_point(self, xy: np.ndarray, blocked: list[np.ndarray]) -> np.ndarray | None:
        """The point (`DETOUR_RINGS_M` x `DETOUR_DIRECTIONS` around `xy`, in free space) of
        the shortest way xy -> point -> goal that keeps clear of `blocked`; None if none."""
        keep = [b for b in blocked if np.hypot(*(b - xy)) >= BLOCKED_RADIUS_M]
        angles = np.linspace(0.0, 2.0 * math.pi, DETOUR_DIRECTIONS, endpoint=False)
        ring = np.stack([np.cos(angles), np.sin(angles)], axis=1)
        points = np.vstack([xy + radius * ring for radius in DETOUR_RINGS_M])
        clearance_m = self.driver.route.clearance_m
        size = np.array(self.layout.size_m, dtype=float)
        inside = np.all((points > clearance_m) & (points < size - clearance_m), axis=1)
        free = distance_field(self.layout).distance_m(points) >= 0.5 * clearance_m
        best, best_m = None, math.inf
        for point in points[inside & free]:
            onward = self._leg(point, self.goal)
            if onward is None or not self._keeps_clear(onward, keep):
                continue
            there = self._leg(xy, point)
            if there is None or not self._keeps_clear(there, keep):
                continue
            length_m = path_length_m(there) + path_length_m(onward)
            if length_m < best_m:
                best, best_m = point, length_m
        return best

    def _leg(self, a: np.ndarray, b: np.ndarray) -> np.ndarray | None:
        """The driver's path from a to b (at half its clearance if need be); None if none."""
        clearance_m = self.driver.route.clearance_m
        for c in (clearance_m, 0.5 * clearance_m):
            try:
                return shortest_path(self.layout, a, b, c)
            except NoPathError:
                continue
        return None

    @staticmethod
    def _keeps_clear(path: np.ndarray, blocked: list[np.ndarray]) -> bool:
        """Whether `path` keeps `BLOCKED_RADIUS_M` from every spot in `blocked`."""
        return all(project_on_path(path, b)[1] >= BLOCKED_RADIUS_M for b in blocked)

    def suggestion(self, now_s: float, cue: Cue | None) -> Command | None:
        """The command the visual cue suggests, as seen `reaction_s` ago (None: no cue shown)."""
        if cue is None:
            return None
        seen = None
        for obs, u in reversed(self._seen):
            if obs.t_s <= now_s - self.p.traits.reaction_s:
                seen = (obs, u)
                break
        if seen is None:
            return None
        obs, u = seen
        v_opt = None if obs.v_opt is None else Command(*obs.v_opt)
        return visual_suggestion(
            cue, u, v_opt, obs.guidance_visible, obs.steering_bars, obs.disagreement, self.limits
        )

    def overriding(self, now_s: float) -> bool:
        """Whether it is taking the lead after being stuck (see `OperatorParams.override_s`)."""
        return self._override[0] <= now_s < self._override[1]

    def command(self, now_s: float, cue: Cue | None = None) -> Command:
        """This instant's command: its own, blended with what the visual cue suggests."""
        own = self.own_command(now_s)
        sug = None if self.overriding(now_s) else self.suggestion(now_s, cue)
        if sug is None:
            return own
        assert cue is not None  # a suggestion comes from a cue
        return blend(own, sug, self.p.compliance_for(cue), self.limits)

    def axes(self, cmd: Command) -> tuple[float, float]:
        """The command as normalised stick axes (x forward, y left), as the page sends them."""
        return command_to_axes(cmd, self.limits)
