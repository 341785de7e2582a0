"""The assistant's output for one tick: everything the three feedback modalities need."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from sim.state import Command

_SpaceValues = tuple[
    tuple[float, float],
    np.ndarray,
    np.ndarray,
    np.ndarray,
    np.ndarray,
    np.ndarray,
    np.ndarray,
    float,
    np.ndarray,
    np.ndarray,
    np.ndarray,
    np.ndarray,
]


class VelocitySpace:
    """The velocity-space picture behind one decision, for a top-down map view.

    Floor frame, m/s, measured at the robot's control point `origin_m` (x, y). Row m of the
    (M, ...) arrays is one obstacle disc (a pedestrian or a detected group, `is_group`):
    - `apex_mps`: the cone's apex: (1 - alpha) v_A + alpha v_B for the intimate cones, the
      personal cones' own apex in the personal tier (`AssistParams.personal_apex`);
    - `left_dir`, `right_dir`: unit directions of the cone's edges from the apex;
    - `rel_pos_m`, `radius_m`: the disc relative to the robot and its combined radius for the
      tier used (the cone is truncated at the disc of centre rel_pos / T, radius R / T);
    - `horizon_s`: T.
    `safe_mps` (S, 2) are the candidate velocities of the tier used (the safe velocity set);
    `v_opt_mps`, `v_pref_mps`, `v_goal_mps` (2,) the chosen, operator's and goal velocities.

    Immutable. Built from its values, or by `VelocitySpace.deferred(make)` from a function
    that returns them (in the order above), called on the first access: decide() runs 60
    times a second, the map view reads the picture a few times a second at most. Pickles as
    its values.
    """

    __slots__ = ("_make", "_values")

    def __init__(
        self,
        origin_m: tuple[float, float],
        apex_mps: np.ndarray,
        left_dir: np.ndarray,
        right_dir: np.ndarray,
        rel_pos_m: np.ndarray,
        radius_m: np.ndarray,
        is_group: np.ndarray,
        horizon_s: float,
        safe_mps: np.ndarray,
        v_opt_mps: np.ndarray,
        v_pref_mps: np.ndarray,
        v_goal_mps: np.ndarray,
    ) -> None:
        values: _SpaceValues = (
            origin_m,
            apex_mps,
            left_dir,
            right_dir,
            rel_pos_m,
            radius_m,
            is_group,
            horizon_s,
            safe_mps,
            v_opt_mps,
            v_pref_mps,
            v_goal_mps,
        )
        object.__setattr__(self, "_values", values)
        object.__setattr__(self, "_make", None)

    @classmethod
    def deferred(cls, make: Callable[[], _SpaceValues]) -> VelocitySpace:
        """A picture computed by `make()` when first read (`make` must not depend on state
        that changes afterwards)."""
        space = cls.__new__(cls)
        object.__setattr__(space, "_values", None)
        object.__setattr__(space, "_make", make)
        return space

    def _get(self) -> _SpaceValues:
        values = self._values
        if values is None:
            make = self._make
            if make is None:  # another thread has just computed them
                values = self._values
                assert values is not None
                return values
            values = make()
            object.__setattr__(self, "_values", values)
            object.__setattr__(self, "_make", None)
        return values

    def __setattr__(self, name: str, value: object) -> None:
        raise AttributeError(f"VelocitySpace is immutable (cannot set {name!r})")

    def __reduce__(self) -> tuple[type[VelocitySpace], _SpaceValues]:
        return (VelocitySpace, self._get())

    def __repr__(self) -> str:
        return f"VelocitySpace(origin_m={self.origin_m}, cones={self.apex_mps.shape[0]})"

    @property
    def origin_m(self) -> tuple[float, float]:
        return self._get()[0]

    @property
    def apex_mps(self) -> np.ndarray:
        return self._get()[1]

    @property
    def left_dir(self) -> np.ndarray:
        return self._get()[2]

    @property
    def right_dir(self) -> np.ndarray:
        return self._get()[3]

    @property
    def rel_pos_m(self) -> np.ndarray:
        return self._get()[4]

    @property
    def radius_m(self) -> np.ndarray:
        return self._get()[5]

    @property
    def is_group(self) -> np.ndarray:
        return self._get()[6]

    @property
    def horizon_s(self) -> float:
        return self._get()[7]

    @property
    def safe_mps(self) -> np.ndarray:
        return self._get()[8]

    @property
    def v_opt_mps(self) -> np.ndarray:
        return self._get()[9]

    @property
    def v_pref_mps(self) -> np.ndarray:
        return self._get()[10]

    @property
    def v_goal_mps(self) -> np.ndarray:
        return self._get()[11]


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
    - `velocity_space`: optional cones and safe velocity set (for the map view); None when the
      producer does not provide them.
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
    velocity_space: VelocitySpace | None = None


def decision_to_dict(decision: Decision, velocity_space: bool = False) -> dict[str, Any]:
    """The decision as plain JSON-able data (the `socnav assist decide --json` keys)."""
    out: dict[str, Any] = {
        "v_opt": [decision.v_opt.v_mps, decision.v_opt.omega_radps],
        "u_op": [decision.u_op.v_mps, decision.u_op.omega_radps],
        "tier": decision.tier,
        "disagreement": decision.disagreement,
        "force": list(decision.force),
        "guidance_visible": decision.guidance_visible,
        "steering_bars": list(decision.steering_bars),
        "operator_path": np.asarray(decision.operator_path).tolist(),
        "guidance_path": np.asarray(decision.guidance_path).tolist(),
        "candidates": decision.candidates,
        "safe_candidates": decision.safe_candidates,
    }
    vs = decision.velocity_space
    if velocity_space and vs is not None:
        out["velocity_space"] = {
            "origin_m": list(vs.origin_m),
            "apex_mps": vs.apex_mps.tolist(),
            "left_dir": vs.left_dir.tolist(),
            "right_dir": vs.right_dir.tolist(),
            "rel_pos_m": vs.rel_pos_m.tolist(),
            "radius_m": vs.radius_m.tolist(),
            "is_group": vs.is_group.tolist(),
            "horizon_s": vs.horizon_s,
            "safe_mps": vs.safe_mps.tolist(),
            "v_opt_mps": vs.v_opt_mps.tolist(),
            "v_pref_mps": vs.v_pref_mps.tolist(),
            "v_goal_mps": vs.v_goal_mps.tolist(),
        }
    return out
