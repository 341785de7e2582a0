"""How the simulated participants take the cues (sim.operators.cues, sim.operators.guided)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from server.trial.episode import Episode
from sim.layout import load_layout
from sim.operators.cues import haptic_handle, visual_suggestion
from sim.operators.driver import Driver, DriverTraits
from sim.operators.guided import GuidedDriver, Shown
from sim.robot import FREIGHT
from sim.state import DT_S, Command

LIM = FREIGHT
HFOV_RAD = math.radians(70.0)


def _norm(c: Command) -> np.ndarray:
    return np.array([c.v_mps / LIM.v_forward_max_mps, c.omega_radps / LIM.omega_max_radps])


def test_the_handle_settles_at_the_compliance_blend_below_the_force_clamp():
    own, v_opt = Command(0.5, 0.0), Command(0.3, 0.4)
    u = haptic_handle(own, v_opt, compliance=0.4, force_ratio=10.0, limits=LIM)
    np.testing.assert_allclose(_norm(u), 0.6 * _norm(own) + 0.4 * _norm(v_opt), atol=1e-12)
    # at equilibrium the force on the handle, Kp (v_opt - u), balances the hand's spring
    # k w (u - own) with k w = Kp (1 - c) / c
    kp = 6.0
    np.testing.assert_allclose(
        kp * (_norm(v_opt) - _norm(u)), kp * 0.6 / 0.4 * (_norm(u) - _norm(own)), atol=1e-12
    )
    assert haptic_handle(own, v_opt, 0.0, 10.0, LIM) == own


def test_a_clamped_force_moves_the_handle_no_further_than_its_clamp_allows():
    own, v_opt = Command(0.0, -1.0), Command(1.0, 1.0)
    c, ratio = 0.8, 0.3  # unclamped, the force would be Kp (1 - c) |e| > F_max
    u = haptic_handle(own, v_opt, c, ratio, LIM)
    shift = np.linalg.norm(_norm(u) - _norm(own))
    assert shift == pytest.approx(c * ratio / (1 - c))
    e = _norm(v_opt) - _norm(own)
    np.testing.assert_allclose((_norm(u) - _norm(own)) / shift, e / np.linalg.norm(e))


def test_the_red_trajectory_suggests_v_opt_only_while_it_is_drawn():
    u, v_opt = Command(0.5, 0.0), Command(0.2, 0.3)
    assert visual_suggestion("path", u, v_opt, True, (0.2, 0.0), 0.3, LIM) == v_opt
    assert visual_suggestion("path", u, v_opt, False, (0.2, 0.0), 0.3, LIM) is None


def test_the_bars_suggest_a_turn_by_their_difference_at_the_same_speed():
    u = Command(0.5, 0.1)
    s = visual_suggestion("bars", u, Command(0.2, 0.4), False, (0.0, 0.25), 0.0, LIM)
    assert s == Command(0.5, 0.1 - 0.25 * LIM.omega_max_radps)
    assert visual_suggestion("bars", u, None, False, (0.01, 0.0), 0.0, LIM) is None


def _drive(make, steps: int = 240, shown=None) -> list[Command]:
    ep = Episode("hall-a", "crossing", 4, assistant=False)
    driver = make(ep)
    ep.start()
    out = []
    for _ in range(steps):
        if shown is not None:
            driver.show(shown(ep))
        cmd = driver.command(ep.state)
        out.append(cmd)
        ep.step(cmd)
    return out


def test_without_cues_it_drives_exactly_as_the_driver():
    traits, layout = DriverTraits(), load_layout("hall-a")
    plain = _drive(lambda ep: Driver(layout, traits, seed=3, hfov_rad=HFOV_RAD))
    guided = _drive(
        lambda ep: GuidedDriver(
            layout, traits, 3, HFOV_RAD, haptic=False, cue=None, force_ratio=0.5
        )
    )
    assert plain == guided


def test_a_visual_cue_reaches_its_intent_only_after_its_reaction_time():
    """The red trajectory says "stop" from the start; the driver's intent follows it
    `reaction_s` later (its hand then moves towards the blend)."""
    layout = load_layout("hall-a")
    traits = DriverTraits(reaction_s=1.0, path_compliance=1.0, noise_v=0.0, noise_omega=0.0)

    def stop(ep):
        return Shown(ep.state.t_s, Command(0.0, 0.0), Command(0.5, 0.0), True, (0.0, 0.0))

    cmds = _drive(
        lambda ep: GuidedDriver(
            layout, traits, 3, HFOV_RAD, haptic=False, cue="path", force_ratio=0.5
        ),
        steps=150,
        shown=stop,
    )
    ticks_per_s = round(1.0 / DT_S)
    assert max(c.v_mps for c in cmds[: ticks_per_s - 5]) > 0.2  # drives off as it sees no cue yet
    assert abs(cmds[-1].v_mps) < 0.02  # then does what the cue says
