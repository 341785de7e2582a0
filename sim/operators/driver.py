"""A simulated participant driving the robot as a person at the study's monitor would.

    population = load_population()                      # trait distributions (data)
    traits = population.draw(np.random.default_rng(7))  # one participant
    cohort = population.draw_cohort(15, np.random.default_rng(7))  # a study's participants
    driver = Driver(layout, traits, seed=7, hfov_rad=math.radians(70))
    command = driver.command(state)                     # every tick

What it knows and sees:
- the hall's layout (it has driven there during familiarization): it follows the shortest
  path to the goal at its own clearance from tables, re-planned when it has been moved off
  it (`sim.operators.ReplanningOperator`);
- people only through the robot's camera (`CameraPerception`: its field of view, people
  hidden behind nearer people), and only as they were `reaction_s` ago: it acts on that
  picture, extrapolated to now at the velocities it saw.

How it drives:
- at its preferred speed, slower in turns, with Ornstein-Uhlenbeck noise on both stick axes
  and a first-order lag on the stick (`stick_tau_s`);
- when the people it sees would come closer than its `comfort_m` within `look_ahead_s`
  (people walking straight, the robot holding a command), it picks among slowing down,
  waiting and turning away the one that keeps most of its comfort distance at the least
  detour; if it has made no progress for `patience_s`, it drives on regardless for a while
  (a person stuck behind someone takes the lead).

Traits differ between participants: each draws them from `Population` (a JSON file,
`sim/operators/population.json`), calibrated to the paper's manual-control trials
(docs/calibration.md). Pure computation; all randomness from the given seed.
"""

from __future__ import annotations

import math
from collections import deque
from functools import cache
from pathlib import Path
from statistics import NormalDist
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from sim.datafile import load_packaged
from sim.geometry import distance_field
from sim.layout import Layout
from sim.operators.perception import CameraPerception
from sim.operators.scripted import ReplanningOperator
from sim.robot import FREIGHT, RobotLimits, clamp_command
from sim.state import DT_S, Command, WorldState

POPULATION_DIR = Path(__file__).parent


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class DriverTraits(_Strict):
    """One simulated participant (units in the names)."""

    v_cruise_mps: float = Field(0.6, gt=0, le=1.0, description="preferred forward speed")
    turn_slowdown: float = Field(
        0.5, ge=0, le=1, description="share of speed given up at a 90-degree heading error"
    )
    lookahead_m: float = Field(1.0, gt=0, description="pure-pursuit lookahead along the path")
    path_clearance_m: float = Field(
        0.6, gt=0, description="clearance from walls and tables it plans its path with"
    )
    route_detour_m: float = Field(
        0.0,
        ge=0,
        description="how far its route strays sideways from the shortest one: the sideways "
        "offset (m) of its via points, to one side or the other, 25 % more or less per trial",
    )
    route_via_points: int = Field(
        2, ge=1, le=5, description="points along the way its route strays through"
    )
    reaction_s: float = Field(0.4, ge=0, le=2, description="seeing to acting delay")
    comfort_m: float = Field(0.8, ge=0, description="clearance it wants to keep from people")
    look_ahead_s: float = Field(2.5, gt=0, description="how far ahead it predicts encounters")
    yield_weight: float = Field(
        1.0, ge=0, description="how much comfort distance is worth against lost progress"
    )
    noise_v: float = Field(0.04, ge=0, description="stick noise, forward (fraction of v_max)")
    noise_omega: float = Field(0.06, ge=0, description="stick noise, turn (fraction of omega_max)")
    noise_tau_s: float = Field(0.8, gt=0, description="correlation time of the stick noise")
    stick_tau_s: float = Field(0.25, ge=0, description="time constant of the hand on the stick")
    patience_s: float = Field(8.0, gt=0, description="waiting without progress before pushing on")
    decision_period_s: float = Field(
        0.05, gt=0, le=0.5, description="how often it looks and decides (its hand moves on between)"
    )
    haptic_compliance: float = Field(
        0.5,
        ge=0,
        le=1,
        description="how far its hand yields to the guidance force: the share of the way from "
        "its own command to v_opt at which the handle settles (sim.operators.cues)",
    )
    path_compliance: float = Field(
        0.5, ge=0, le=1, description="the weight of the red trajectory's suggestion in its intent"
    )
    bars_compliance: float = Field(
        0.5, ge=0, le=1, description="the weight of the steering bars' suggested turn in its intent"
    )

    def compliance(self, cue: Literal["haptic", "path", "bars"]) -> float:
        """Its compliance with one cue: the guidance force, the red trajectory or the bars."""
        return {
            "haptic": self.haptic_compliance,
            "path": self.path_compliance,
            "bars": self.bars_compliance,
        }[cue]


class TraitDistribution(_Strict):
    """How one trait varies between participants, clipped to [low, high]: normal (mean,
    sd), uniform (low, high), lognormal (median, sigma_log), fixed (mean), or a mixture of
    such distributions (`components`, each with its `weight`: e.g. a few participants unlike
    the rest)."""

    dist: Literal["normal", "uniform", "lognormal", "fixed", "mixture"] = "normal"
    mean: float = 0.0
    sd: float = Field(0.0, ge=0)
    median: float = Field(1.0, gt=0)
    sigma_log: float = Field(0.0, ge=0)
    low: float = -math.inf
    high: float = math.inf
    weight: float = Field(1.0, ge=0, description="the share of a mixture's component")
    components: tuple[TraitDistribution, ...] = ()

    @model_validator(mode="after")
    def _bounds(self) -> TraitDistribution:
        if self.low > self.high:
            raise ValueError("low must not exceed high")
        if (self.dist == "mixture") != bool(self.components):
            raise ValueError("components: a mixture needs components, and only a mixture has them")
        if self.components and sum(c.weight for c in self.components) <= 0:
            raise ValueError("components: the weights must not all be 0")
        return self

    def quantile(self, u: float) -> float:
        """The value at cumulative probability `u` in (0, 1), clipped to [low, high]. A
        mixture gives its components successive shares of u by weight, so a uniform u yields
        the mixture (whether or not the components overlap)."""
        u = min(max(u, 1e-12), 1.0 - 1e-12)
        if self.dist == "mixture":
            w = np.array([c.weight for c in self.components], dtype=float)
            edges = np.concatenate(([0.0], np.cumsum(w / w.sum())))
            k = min(int(np.searchsorted(edges, u, side="right")) - 1, len(w) - 1)
            x = self.components[k].quantile((u - edges[k]) / (edges[k + 1] - edges[k]))
        elif self.dist == "fixed":
            x = self.mean
        elif self.dist == "uniform":
            x = self.low + u * (self.high - self.low)
        elif self.dist == "lognormal":
            x = self.median * math.exp(self.sigma_log * NormalDist().inv_cdf(u))
        else:
            x = NormalDist(self.mean, self.sd).inv_cdf(u) if self.sd > 0 else self.mean
        return float(min(self.high, max(self.low, x)))

    def draw(self, rng: np.random.Generator) -> float:
        """One participant's value."""
        return self.quantile(float(rng.random()))


class Population(_Strict):
    """The distributions participants' traits are drawn from (traits not named keep their
    defaults)."""

    name: str
    description: str = ""
    traits: dict[str, TraitDistribution]

    @model_validator(mode="after")
    def _known(self) -> Population:
        unknown = set(self.traits) - set(DriverTraits.model_fields)
        if unknown:
            raise ValueError(f"traits: unknown trait(s) {', '.join(sorted(unknown))}")
        return self

    def draw(self, rng: np.random.Generator) -> DriverTraits:
        """One participant's traits, in the file's order of traits."""
        return DriverTraits(**{name: d.draw(rng) for name, d in self.traits.items()})

    def draw_cohort(self, n: int, rng: np.random.Generator) -> list[DriverTraits]:
        """`n` participants drawn together, stratified (a Latin hypercube): for each trait
        the cohort has one value in each of n equal-probability slices of its distribution,
        shuffled between participants independently per trait. Each participant's traits
        still follow the population; the cohort spans it as a recruited sample is meant to,
        so a trait a few people have (a mixture's small component) is held by about its share
        of a cohort instead of by anywhere from none to many (docs/calibration.md)."""
        if n < 1:
            raise ValueError("n: a cohort needs at least one participant")
        columns = {
            name: [d.quantile((k + float(rng.random())) / n) for k in rng.permutation(n)]
            for name, d in self.traits.items()
        }
        return [DriverTraits(**{name: col[i] for name, col in columns.items()}) for i in range(n)]


@cache
def load_population(name: str = "population") -> Population:
    """A packaged population (`sim/operators/<name>.json`)."""
    return load_packaged(Population, POPULATION_DIR, name, "population")


CANDIDATE_SPEEDS = (1.0, 0.7, 0.4, 0.0)
"""Fractions of the nominal speed it considers when someone is in the way."""
CANDIDATE_TURNS_RADPS = (0.0, 0.4, -0.4, 0.8, -0.8)
"""Turn-rate offsets from the nominal command it considers."""
PREDICTION_STEP_S = 0.25
PUSH_ON_S = 3.0
"""After `patience_s` without progress it drives on regardless for this long."""


class Driver:
    """A simulated participant: `command(state)` every tick (see the module docstring)."""

    def __init__(
        self,
        layout: Layout,
        traits: DriverTraits,
        seed: int,
        hfov_rad: float,
        limits: RobotLimits = FREIGHT,
    ) -> None:
        self.traits = traits
        self.limits = limits
        self.rng = np.random.default_rng(seed)
        self.perception = CameraPerception(hfov_rad)
        self.goal = np.array([layout.goal.x_m, layout.goal.y_m])
        self.route = ReplanningOperator(
            layout,
            clearance_m=traits.path_clearance_m,
            v_max_mps=traits.v_cruise_mps,
            lookahead_m=traits.lookahead_m,
            via_xy=self._via_points(layout),
        )
        self._seen: deque[tuple[float, np.ndarray, np.ndarray, np.ndarray]] = deque()
        self._noise = np.zeros(2)
        self._noise_t: float | None = None
        self._stick = Command()
        self._stick_t: float | None = None
        self._best_m = math.inf
        self._best_t = 0.0
        self._push_until = -math.inf
        self._target = Command()
        self._decided_t: float | None = None
        self.yields = 0
        """Ticks on which it gave way to someone (for the record)."""

    def _via_points(self, layout: Layout) -> list[np.ndarray]:
        """Its detour for this trial: `route_via_points` points spread along the start-goal
        line, each moved sideways by about `route_detour_m` to a random side (as far as it
        stays inside the hall and clear of tables by its path clearance; dropped when it
        cannot)."""
        p = self.traits
        if p.route_detour_m <= 0:
            return []
        start = np.array([layout.start.x_m, layout.start.y_m])
        axis = self.goal - start
        length = float(np.linalg.norm(axis))
        if length < 1e-6:
            return []
        side = np.array([-axis[1], axis[0]]) / length
        sdf = distance_field(layout)
        size = np.array(layout.size_m, dtype=float)
        k = p.route_via_points
        out = []
        for j in range(k):
            frac = (j + 1) / (k + 1) + float(self.rng.uniform(-0.1, 0.1)) / k
            along = start + axis * frac
            side_sign = 1.0 if self.rng.random() < 0.5 else -1.0
            offset = side_sign * p.route_detour_m * float(self.rng.uniform(0.75, 1.25))
            for shrink in np.linspace(1.0, 0.0, 11):
                xy = along + side * offset * shrink
                inside = np.all(xy > p.path_clearance_m) and np.all(xy < size - p.path_clearance_m)
                if inside and float(sdf.distance_m(xy[None])[0]) >= p.path_clearance_m:
                    out.append(xy)
                    break
        return out

    # -- perception --------------------------------------------------------------------
    def _perceive(self, state: WorldState) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The people it has seen by `reaction_s` ago, extrapolated to now: (pos, vel, r)."""
        seen = self.perception.visible(state)
        t = state.t_s
        self._seen.append(
            (t, state.ped_pos_m[seen], state.ped_vel_mps[seen], state.ped_radius_m[seen])
        )
        then = t - self.traits.reaction_s
        while len(self._seen) > 1 and self._seen[1][0] <= then + 1e-9:
            self._seen.popleft()
        t0, pos, vel, radius = self._seen[0]
        if t0 > then + 1e-9:  # not yet seen that long: nothing registered
            return np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0)
        return pos + vel * (t - t0), vel, radius

    # -- acting ------------------------------------------------------------------------
    def command(self, state: WorldState) -> Command:
        """The stick position now, as a command: it looks and decides every
        `decision_period_s`, and its hand moves towards the decision every call."""
        t = state.t_s
        due = self._decided_t is None or t - self._decided_t >= self.traits.decision_period_s - 1e-9
        if due:
            self._decided_t = t
            self._target = self._decide(state)
        return self._hand(self._target, t)

    def _decide(self, state: WorldState) -> Command:
        """What it intends now: the route, given way to people, plus the noise of its hand."""
        p = self.traits
        t = state.t_s
        people = self._perceive(state)
        nominal = self.route.command(state)
        r = state.robot
        heading_err = abs(nominal.omega_radps) / max(self.limits.omega_max_radps, 1e-9)
        v = nominal.v_mps * (1.0 - p.turn_slowdown * min(1.0, heading_err))
        target = Command(v, nominal.omega_radps)
        dist = float(np.hypot(*(self.goal - (r.x_m, r.y_m))))
        if dist < self._best_m - 0.3:
            self._best_m, self._best_t = dist, t
        elif t - self._best_t > p.patience_s and t >= self._push_until:
            self._push_until = t + PUSH_ON_S
            self._best_m, self._best_t = dist, t + PUSH_ON_S
        if t >= self._push_until and people[0].shape[0]:
            target = self._avoid(state, target, people)
        nx, nw = self._step_noise(t)
        lim = self.limits
        noisy = Command(
            target.v_mps + nx * lim.v_forward_max_mps if target.v_mps > 0 else target.v_mps,
            target.omega_radps + nw * lim.omega_max_radps,
        )
        return clamp_command(noisy, lim)

    def _avoid(
        self,
        state: WorldState,
        nominal: Command,
        people: tuple[np.ndarray, np.ndarray, np.ndarray],
    ) -> Command:
        """The candidate command that best keeps `comfort_m` from the people it sees over
        `look_ahead_s`, trading lost progress against comfort; the nominal one when it
        keeps it."""
        p = self.traits
        pos, vel, radius = people
        r = state.robot
        steps = max(1, round(p.look_ahead_s / PREDICTION_STEP_S))
        t = np.arange(1, steps + 1) * PREDICTION_STEP_S  # (K,)
        base_v = max(nominal.v_mps, 0.0)
        v = np.array([s * base_v for s in CANDIDATE_SPEEDS for _ in CANDIDATE_TURNS_RADPS])
        w = np.array(
            [nominal.omega_radps + dw for _ in CANDIDATE_SPEEDS for dw in CANDIDATE_TURNS_RADPS]
        )
        w = np.clip(w, -self.limits.omega_max_radps, self.limits.omega_max_radps)
        # unicycle arcs (C, K): exact for omega != 0, straight otherwise
        th = r.theta_rad + w[:, None] * t[None, :]
        small = np.abs(w) < 1e-6
        safe_w = np.where(small, 1.0, w)
        x = np.where(
            small[:, None],
            r.x_m + v[:, None] * t[None, :] * math.cos(r.theta_rad),
            r.x_m + (v / safe_w)[:, None] * (np.sin(th) - math.sin(r.theta_rad)),
        )
        y = np.where(
            small[:, None],
            r.y_m + v[:, None] * t[None, :] * math.sin(r.theta_rad),
            r.y_m - (v / safe_w)[:, None] * (np.cos(th) - math.cos(r.theta_rad)),
        )
        px = pos[None, :, 0] + vel[None, :, 0] * t[:, None]  # (K, M)
        py = pos[None, :, 1] + vel[None, :, 1] * t[:, None]
        gap = np.hypot(x[:, :, None] - px[None], y[:, :, None] - py[None])
        gap -= r.radius_m + radius[None, None, :]
        # now as well: someone already close counts at once
        now = np.hypot(pos[:, 0] - r.x_m, pos[:, 1] - r.y_m) - r.radius_m - radius
        clear = np.minimum(gap.min(axis=(1, 2)), now.min())
        if clear[0] >= p.comfort_m:
            return nominal
        shortfall = np.maximum(p.comfort_m - clear, 0.0)
        progress = v * np.cos(w * 0.5 * p.look_ahead_s) / max(p.v_cruise_mps, 1e-6)
        turn = np.abs(w - nominal.omega_radps) / self.limits.omega_max_radps
        cost = p.yield_weight * (shortfall / max(p.comfort_m, 1e-6)) ** 2 - progress + 0.3 * turn
        k = int(np.argmin(cost))
        if k:
            self.yields += 1
        return Command(float(v[k]), float(w[k]))

    def _hand(self, target: Command, t_s: float) -> Command:
        """The stick follows the intended command with a first-order lag."""
        dt = DT_S if self._stick_t is None else max(0.0, t_s - self._stick_t)
        self._stick_t = t_s
        tau = self.traits.stick_tau_s
        a = 1.0 if tau <= 0 else 1.0 - math.exp(-dt / tau)
        s = self._stick
        self._stick = Command(
            s.v_mps + a * (target.v_mps - s.v_mps),
            s.omega_radps + a * (target.omega_radps - s.omega_radps),
        )
        return self._stick

    def _step_noise(self, t_s: float) -> tuple[float, float]:
        """Advance the Ornstein-Uhlenbeck noise to `t_s` (exact discretisation)."""
        if self._noise_t is None:
            self._noise_t = t_s
        dt = max(0.0, t_s - self._noise_t)
        self._noise_t = t_s
        if dt > 0:
            p = self.traits
            a = math.exp(-dt / p.noise_tau_s)
            sd = np.array([p.noise_v, p.noise_omega]) * math.sqrt(1 - a * a)
            self._noise = a * self._noise + sd * self.rng.standard_normal(2)
        return float(self._noise[0]), float(self._noise[1])
