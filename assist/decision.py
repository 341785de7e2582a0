"""The assistant's output for one tick: everything the three feedback modalities need."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from sim.state import Command

Tier = Literal["personal", "intimate", "fallback"]
"""Which constraint set the chosen v_opt satisfies: personal space from everyone, only the
intimate band, or neither (least-penalised candidate, RVO time-to-collision penalty)."""


@dataclass(frozen=True, slots=True)
class Decision:
    """One SA-RVO decision. Paths are (K, 2) read-only float64 arrays of floor points (m).

    - `v_opt`: the command the assistant proposes.
    - `u_op`: the operator's command that it was computed from (v_pref).
    - `disagreement`: |u_op - v_opt| with v normalised by v_max and omega by omega_max.
    - `force`: F = Kp (v_opt - u_op) in joystick axes [forward, lateral] (N), clamped by
      scaling the vector; lateral positive = turn left (positive omega).
    - `steering_bars`: (left, right) in [0, 1], how far to steer to align with v_opt.
    - `guidance_visible`: disagreement above the threshold, with hysteresis.
    - `candidates` / `safe_candidates`: how many (v, omega) samples were evaluated / kept.
    """

    v_opt: Command
    u_op: Command
    tier: Tier
    disagreement: float
    force: tuple[float, float]
    operator_path: np.ndarray
    guidance_path: np.ndarray
    steering_bars: tuple[float, float]
    guidance_visible: bool
    candidates: int
    safe_candidates: int
