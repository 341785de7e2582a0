"""`AssistParams.decide_every_ticks`: the last decision holds while the command repeats and is
fresh enough (the default, 2: a browser's 30 Hz commands are decided on as they come); a new
command is decided on at once; 1 decides every tick."""

from __future__ import annotations

import numpy as np
import pytest

from assist.params import AssistParams, parse_params
from server.trial.episode import Episode
from sim.state import Command


def run(every: int, command_every: int, ticks: int = 120) -> tuple[Episode, list]:
    ep = Episode("hall-a", "crossing", 3, params=AssistParams(decide_every_ticks=every))
    ep.start()
    decisions = []
    cmd = Command(0.6, 0.0)
    for n in range(ticks):
        if n % command_every == 0:  # a new command (as a page sends at 30 Hz: every 2nd tick)
            cmd = Command(0.6, 0.2 if (n // command_every) % 2 else -0.2)
        step = ep.step(cmd)
        decisions.append(step.decision)
    return ep, decisions


def test_deciding_every_tick_decides_every_tick():
    ep, _ = run(1, command_every=2)
    assert ep.decisions == 121  # the one at reset, then one per tick


def test_every_second_tick_holds_the_decision_while_the_command_repeats():
    ep, decisions = run(2, command_every=2)
    assert ep.decisions == 61  # at reset, then on each new command
    for n in range(1, len(decisions), 2):  # the ticks that repeat the command: held
        held, last = decisions[n], decisions[n - 1]
        assert (held.v_opt, held.tier, held.force) == (last.v_opt, last.tier, last.force)
        assert held.steering_bars == last.steering_bars
    # a held decision's paths are drawn from where the robot is now
    _, moving = run(2, command_every=2, ticks=3)
    assert moving[1].v_opt == moving[0].v_opt
    assert not np.allclose(moving[1].operator_path, moving[0].operator_path)


def test_a_command_that_changes_every_tick_is_decided_every_tick():
    ep, _ = run(2, command_every=1)  # a force device's bridge sends 200 Hz
    assert ep.decisions == 121


def test_an_unchanged_command_is_still_decided_at_the_stated_rate():
    ep = Episode("hall-a", "crossing", 3, params=AssistParams(decide_every_ticks=3))
    ep.start()
    for _ in range(90):
        ep.step(Command(0.5, 0.0))
    assert ep.decisions == 31


def test_the_default_holds_for_one_tick():
    assert AssistParams().decide_every_ticks == 2


def test_the_rate_is_validated():
    with pytest.raises(ValueError, match="decide_every_ticks"):
        parse_params({"decide_every_ticks": 0}, "study")
