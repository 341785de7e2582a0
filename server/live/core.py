"""One participant's live trial: world + assistant + renderer, stepped by its shard.

`SessionCore` is plain synchronous computation with no I/O: the shard calls `tick()` at
60 Hz and `render()` from a frame thread. Commands arrive as normalised axes; the latest one
wins and the world's 0.25 s command timeout stops the robot when they stop.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from server.live.seam import TickSample, TrialEvent, TrialSpec
from sim.metrics import INTIMATE_M, PERSONAL_M, EntryCounter
from sim.state import DT_S, Command, WorldState

log = logging.getLogger(__name__)

Status = Literal["ready", "running", "paused", "finished"]


@dataclass(frozen=True, slots=True)
class Limits:
    """The robot's command range used to map normalised axes (DESIGN.md, Fetch Freight)."""

    v_max_mps: float = 1.0
    v_reverse_mps: float = 0.5
    omega_max_radps: float = 1.5

    def command(self, x: float, y: float) -> Command:
        """Normalised axes (x forward, y left, in [-1, 1]) to a (v, omega) command."""
        v = x * (self.v_max_mps if x >= 0 else self.v_reverse_mps)
        return Command(v_mps=v, omega_radps=y * self.omega_max_radps)


@dataclass(slots=True)
class TickOutput:
    """What one tick produced (for telemetry, the device channel and the recorder)."""

    state: WorldState
    decision: Any
    sample: TickSample | None
    events: list[TrialEvent] = field(default_factory=list)
    finished: bool = False


def clearances_m(state: WorldState) -> np.ndarray:
    """Edge-to-edge distance (m) from the robot to each pedestrian, (N,)."""
    r = state.robot
    d = np.hypot(state.ped_pos_m[:, 0] - r.x_m, state.ped_pos_m[:, 1] - r.y_m)
    return d - state.ped_radius_m - r.radius_m


def nearest_clearance_m(state: WorldState) -> float:
    """Edge-to-edge distance from the robot to the nearest pedestrian (inf if none)."""
    if state.n_pedestrians == 0:
        return math.inf
    return float(np.min(clearances_m(state)))


class SessionCore:
    """The world, the assistant and the condition of one trial."""

    def __init__(self, spec: TrialSpec, limits: Limits | None = None) -> None:
        from assist.params import parse_params
        from assist.sarvo import Assistant
        from sim.layout import load_layout
        from sim.world import World

        self.spec = spec
        self.limits = limits or Limits()
        self.layout = load_layout(spec.layout)
        self.world = World()
        self.state = self.world.reset(spec.layout, spec.scenario, spec.seed)
        self.assistant = Assistant(self.layout, parse_params(spec.assist_params or None))
        self.u_op = Command()
        self.decision = self.assistant.decide(self.state, self.u_op)
        self.status: Status = "ready"
        self.cmd_seq = -1
        self._cmd_wall_s = -math.inf
        self._new_command: Command | None = None
        self.trial_clock_s = 0.0
        self.started_tick: int | None = None
        self._contacts: frozenset[tuple[str, str]] = frozenset()
        self.trajectory: list[tuple[WorldState, Command, Command]] = []
        # Running intrusion counts for the live monitor (same rule as sim.metrics).
        self.intimate = EntryCounter(INTIMATE_M)
        self.personal = EntryCounter(PERSONAL_M)

    # -- inputs ------------------------------------------------------------------------
    def command(self, seq: int, x: float, y: float) -> None:
        """A new operator command (normalised axes); the latest wins."""
        self.cmd_seq = seq
        self._new_command = self.limits.command(x, y)
        self._cmd_wall_s = time.monotonic()

    def command_vw(self, seq: int, v_mps: float, omega_radps: float) -> None:
        """A new operator command already in (v, omega), e.g. from the joystick bridge."""
        self.cmd_seq = seq
        self._new_command = Command(v_mps, omega_radps)
        self._cmd_wall_s = time.monotonic()

    def start(self) -> TrialEvent | None:
        if self.status != "ready":
            return None
        self.status = "running"
        self.started_tick = self.state.tick
        return TrialEvent(t_s=0.0, kind="start")

    def pause(self, reason: str) -> TrialEvent | None:
        """Freeze the world (a dropped connection); the robot's command is zeroed."""
        if self.status not in ("running", "ready"):
            return None
        self._prev_status = self.status
        self.status = "paused"
        self._new_command = Command()
        return TrialEvent(t_s=self.trial_clock_s, kind="pause", detail={"reason": reason})

    def resume(self) -> TrialEvent | None:
        if self.status != "paused":
            return None
        self.status = self._prev_status
        return TrialEvent(t_s=self.trial_clock_s, kind="resume")

    # -- the tick ------------------------------------------------------------------------
    def tick(self) -> TickOutput | None:
        """Advance one dt; None when paused or finished (the world is frozen)."""
        if self.status in ("paused", "finished"):
            return None
        cmd = self._new_command
        self._new_command = None
        if self.status == "ready":
            cmd = Command()  # the robot waits for the start press; people walk
        state = self.world.step(cmd)
        # u_op is what the operator holds now: zero once their command timed out.
        u_op = state.command if self.status == "running" else Command()
        decision = self.assistant.decide(state, u_op)
        self.state, self.u_op, self.decision = state, u_op, decision
        out = TickOutput(state=state, decision=decision, sample=None)
        if self.status != "running":
            return out
        self.trial_clock_s = (state.tick - (self.started_tick or 0)) * DT_S
        self.trajectory.append((state, u_op, decision.v_opt))
        clearance = clearances_m(state)
        self.intimate.update(clearance)
        self.personal.update(clearance)
        out.sample = self._sample(state, decision, clearance)
        out.events.extend(self._contact_events(state))
        limit = self.spec.time_limit_s
        if state.goal_reached and self.spec.phase != "familiarization":
            out.events.append(TrialEvent(t_s=self.trial_clock_s, kind="goal"))
            self.status, out.finished = "finished", True
        elif limit is not None and self.trial_clock_s >= limit:
            out.events.append(TrialEvent(t_s=self.trial_clock_s, kind="time_limit"))
            self.status, out.finished = "finished", True
        return out

    def finish(self, kind: str) -> TrialEvent:
        """End the trial from outside (familiarization: the participant is ready)."""
        self.status = "finished"
        return TrialEvent(t_s=self.trial_clock_s, kind=kind)

    def _contact_events(self, state: WorldState) -> list[TrialEvent]:
        now = frozenset((c.kind, c.other_id) for c in state.contacts)
        new = now - self._contacts
        self._contacts = now
        return [
            TrialEvent(t_s=self.trial_clock_s, kind="collision", detail={"with": k, "id": i})
            for k, i in sorted(new)
        ]

    def _sample(self, state: WorldState, decision: Any, clearance: np.ndarray) -> TickSample:
        r = state.robot
        return TickSample(
            tick=state.tick - (self.started_tick or 0),
            t_s=self.trial_clock_s,
            x_m=r.x_m,
            y_m=r.y_m,
            theta_rad=r.theta_rad,
            v_mps=r.v_mps,
            omega_radps=r.omega_radps,
            u_v_mps=self.u_op.v_mps,
            u_omega_radps=self.u_op.omega_radps,
            vopt_v_mps=decision.v_opt.v_mps,
            vopt_omega_radps=decision.v_opt.omega_radps,
            tier=decision.tier,
            force_x_n=float(decision.force[0]) if self.spec.haptic else 0.0,
            force_y_n=float(decision.force[1]) if self.spec.haptic else 0.0,
            nearest_clearance_m=float(clearance.min()) if clearance.size else math.inf,
            guidance_visible=bool(decision.guidance_visible),
            ped_pos_m=state.ped_pos_m.astype(np.float32),
            ped_vel_mps=state.ped_vel_mps.astype(np.float32),
        )

    def metrics(self) -> dict[str, Any]:
        """Per-trial metrics over the recorded trajectory (sim.metrics)."""
        from sim.metrics import Trajectory, trial_metrics

        if not self.trajectory:
            return {}
        states = [s for s, _, _ in self.trajectory]
        u_op = [(u.v_mps, u.omega_radps) for _, u, _ in self.trajectory]
        u_opt = [(o.v_mps, o.omega_radps) for _, _, o in self.trajectory]
        return trial_metrics(Trajectory.from_states(states, u_op, u_opt))

    def telemetry(self) -> dict[str, Any]:
        r = self.state.robot
        d = self.decision
        return {
            "type": "telemetry",
            "t_s": round(self.state.t_s, 4),
            "x_m": round(r.x_m, 4),
            "y_m": round(r.y_m, 4),
            "theta_rad": round(r.theta_rad, 4),
            "v_mps": round(r.v_mps, 4),
            "omega_radps": round(r.omega_radps, 4),
            "trial_clock_s": round(self.trial_clock_s, 3),
            "status": self.status,
            "cmd_seq": self.cmd_seq,
            "tier": d.tier,
            "v_opt": [round(d.v_opt.v_mps, 4), round(d.v_opt.omega_radps, 4)],
            "disagreement": round(float(d.disagreement), 4),
            "guidance_visible": bool(d.guidance_visible),
            "steering_bars": [round(float(b), 3) for b in d.steering_bars],
            "force": [round(float(f), 3) for f in d.force] if self.spec.haptic else [0.0, 0.0],
            "nearest_clearance_m": round(min(nearest_clearance_m(self.state), 99.0), 3),
            "intimate_intrusions": self.intimate.total,
            "personal_intrusions": self.personal.total,
        }


def warm_up_cores() -> Iterator[tuple[SessionCore | None, str]]:
    """A plain session (manual control, no pedestrians) on each packaged layout, built in
    turn, so that a process's static data (distance fields, path graphs, render scenes) is
    ready before the first participant needs it: the first build of a hall takes seconds,
    later ones about 30 ms. Yields (core, layout name), core None when that layout failed
    (logged)."""
    from sim.layout import list_layouts

    for name in list_layouts():
        spec = TrialSpec(
            uid="warm-up",
            phase="learning",
            index=0,
            total=0,
            block=None,
            condition="MC",
            haptic=False,
            overlays=frozenset(),
            layout=name,
            scenario="none",
            seed=0,
        )
        core: SessionCore | None = None
        try:
            core = SessionCore(spec)
        except Exception:
            log.exception("warming up %s failed", name)
        yield core, name
