"""Builders for the camera and overlay tests: hand-made snapshots and decisions."""

from __future__ import annotations

import dataclasses

import numpy as np
from assist_helpers import make_state

from assist.decision import Decision
from assist.guidance import rollout_path
from sim.state import Command, WorldState, frozen_array

__all__ = ["make_decision", "make_state", "with_groups"]


def with_groups(state: WorldState, groups: list[int]) -> WorldState:
    """The same snapshot with ground-truth group ids."""
    return dataclasses.replace(state, ped_group=frozen_array(np.asarray(groups), np.int64))


def make_decision(
    state: WorldState,
    u_op: Command = Command(0.8, 0.0),
    v_opt: Command = Command(0.8, 0.3),
    steering_bars: tuple[float, float] = (0.4, 0.0),
    guidance_visible: bool = True,
    horizon_s: float = 5.0,
) -> Decision:
    """A decision whose paths are the real unicycle rollouts of u_op and v_opt."""
    r = state.robot
    pose = (r.x_m, r.y_m, r.theta_rad)
    return Decision(
        v_opt=v_opt,
        u_op=u_op,
        tier="personal",
        disagreement=0.3,
        force=(0.0, 1.0),
        operator_path=rollout_path(pose, u_op, horizon_s, 0.1),
        guidance_path=rollout_path(pose, v_opt, horizon_s, 0.1),
        steering_bars=steering_bars,
        guidance_visible=guidance_visible,
        candidates=600,
        safe_candidates=300,
    )
