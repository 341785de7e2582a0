"""A simulated participant who takes a condition's cues, in process: `GuidedDriver`.

    driver = GuidedDriver(layout, traits, seed=7, hfov_rad=hfov, haptic=True, cue="path",
                          force_ratio=f_max_n / kp_n)
    driver.show(Shown(t_s, v_opt, u_op, guidance_visible, steering_bars))  # what the cues show
    command = driver.command(state)                                        # every tick

It is the `Driver` (its route, speed, noise, reaction and giving way), and:
- a visual cue (`cue`: the red trajectory or the steering bars) enters its intent when it
  decides, read as it was at least `reaction_s` ago and weighted by its compliance with that
  cue (`path_compliance`, `bars_compliance`);
- the haptic force (`haptic`) moves the handle from where its hand holds it towards the
  latest v_opt, as far as its `haptic_compliance` lets it (the force acts at once: no
  reaction time);
- while it pushes on after `patience_s` without progress it takes the lead: it ignores the
  visual cue and holds the handle firmly (`FIRM_COMPLIANCE`).

The rules are `sim.operators.cues`. `Shown` is plain data: the simulator knows nothing of
the assistant that produces it.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

from sim.layout import Layout
from sim.operators.cues import FIRM_COMPLIANCE, Cue, blend, haptic_handle, visual_suggestion
from sim.operators.driver import Driver, DriverTraits
from sim.robot import FREIGHT, RobotLimits
from sim.state import Command, WorldState


@dataclass(frozen=True, slots=True)
class Shown:
    """What the cues showed for the state at `t_s` (sim s)."""

    t_s: float
    v_opt: Command
    """The assistant's velocity (the red trajectory's, and where the force pulls)."""
    u_op: Command
    """The command the cues were computed from (the handle's position then)."""
    guidance_visible: bool
    """Whether the red trajectory was drawn."""
    steering_bars: tuple[float, float]
    """(left, right) bar lengths in [0, 1]."""


class GuidedDriver(Driver):
    """A `Driver` taking the cues of one condition (module docstring)."""

    def __init__(
        self,
        layout: Layout,
        traits: DriverTraits,
        seed: int,
        hfov_rad: float,
        *,
        haptic: bool,
        cue: Cue | None,
        force_ratio: float,
        limits: RobotLimits = FREIGHT,
    ) -> None:
        super().__init__(layout, traits, seed, hfov_rad, limits)
        self.haptic = haptic
        self.cue = cue
        self.force_ratio = force_ratio
        """F_max / Kp of the force law (normalised command units)."""
        self._shown: deque[Shown] = deque()

    def show(self, shown: Shown) -> None:
        """What the cues show now (the assistant's decision for the latest state)."""
        self._shown.append(shown)

    def command(self, state: WorldState) -> Command:
        """The handle: where the hand holds it (`Driver.command`), moved by the force."""
        stick = super().command(state)
        if not self.haptic or not self._shown:
            return stick
        c = FIRM_COMPLIANCE if self._pushing(state.t_s) else self.traits.compliance("haptic")
        return haptic_handle(stick, self._shown[-1].v_opt, c, self.force_ratio, self.limits)

    def _decide(self, state: WorldState) -> Command:
        own = super()._decide(state)
        seen = self._seen_cue(state.t_s)
        if self.cue is None or seen is None or self._pushing(state.t_s):
            return own
        suggestion = visual_suggestion(
            self.cue,
            seen.u_op,
            seen.v_opt,
            seen.guidance_visible,
            seen.steering_bars,
            0.0,
            self.limits,
        )
        if suggestion is None:
            return own
        return blend(own, suggestion, self.traits.compliance(self.cue), self.limits)

    def _pushing(self, t_s: float) -> bool:
        return t_s < self._push_until

    def _seen_cue(self, t_s: float) -> Shown | None:
        """The newest cue at least `reaction_s` old (older ones are dropped); None if none."""
        then = t_s - self.traits.reaction_s + 1e-9
        while len(self._shown) > 1 and self._shown[1].t_s <= then:
            self._shown.popleft()
        first = self._shown[0] if self._shown else None
        return first if first is not None and first.t_s <= then else None
