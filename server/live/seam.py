"""The seam between a live session and the study: what to run next, and where records go.

The live session (server/live) only knows these types. The study (server/study + server/db)
implements `TrialStore` on the database; the session calls it from the event loop, except
`append_samples`/`append_events`, which the recorder calls from its writer thread in batches.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal, Protocol

import numpy as np

Phase = Literal["familiarization", "learning", "testing"]


@dataclass(frozen=True, slots=True)
class TrialSpec:
    """One trial as the protocol defines it.

    `overlays` are the overlay names the condition shows (see assist/conditions.py);
    `haptic` says whether force is rendered; `time_limit_s` ends the trial without a goal
    (familiarization: 7 minutes), None for none.
    """

    uid: str
    phase: Phase
    index: int
    total: int
    block: int | None
    condition: str
    haptic: bool
    overlays: frozenset[str]
    layout: str
    scenario: str
    seed: int
    show_condition: bool = False
    time_limit_s: float | None = None
    assist_params: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class TickSample:
    """One tick of a trial, as recorded. Pedestrian arrays are float32 (N, 2)."""

    tick: int
    t_s: float
    x_m: float
    y_m: float
    theta_rad: float
    v_mps: float
    omega_radps: float
    u_v_mps: float
    u_omega_radps: float
    vopt_v_mps: float
    vopt_omega_radps: float
    tier: str
    force_x_n: float
    force_y_n: float
    nearest_clearance_m: float
    guidance_visible: bool
    ped_pos_m: np.ndarray
    ped_vel_mps: np.ndarray


@dataclass(frozen=True, slots=True)
class TrialEvent:
    """Something that happened in a trial: start, goal, collision, intrusion, disconnect, ..."""

    t_s: float
    kind: str
    detail: dict[str, Any] = field(default_factory=dict)


class TrialStore(Protocol):
    """What a live session needs from the study."""

    async def current_trial(self, participant_token: str) -> TrialSpec | None:
        """The trial the participant is at now (None when not at a driving step)."""
        ...

    async def start_trial(self, uid: str) -> None:
        """Mark the trial running (the participant pressed start)."""
        ...

    def append_samples(self, uid: str, samples: list[TickSample]) -> None:
        """Store a batch of ticks (idempotent on (uid, tick)); called off the event loop."""
        ...

    def append_events(self, uid: str, events: list[TrialEvent]) -> None:
        """Store a batch of events; called off the event loop."""
        ...

    async def finish_trial(self, uid: str, metrics: dict[str, Any]) -> None:
        """Mark the trial completed with its per-trial metrics; the protocol advances."""
        ...

    async def interrupt_trial(self, uid: str, reason: str) -> None:
        """Mark a running trial interrupted (its samples kept); it is offered again."""
        ...
