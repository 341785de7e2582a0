"""The deadlock escape: a robot stuck at a table corner turns back onto its path."""

from __future__ import annotations

import numpy as np

from assist.params import AssistParams
from assist.sarvo import Assistant
from sim.layout import load_layout
from sim.state import DT_S, Command
from tests.assist_helpers import make_state

# hall-b, 0.35 m west of table-1's north-west corner (4.6, 3.3), heading north-east: driving
# on scrapes the corner, and the goal path runs 0.45 m north of the table (a stall seen in
# the closed loop, hall-b random seed 1)
POSE = (4.25, 3.31, 0.396)
PUSH = Command(1.0, -0.05)  # the operator pursues a point beyond the corner


def _standing(c: Command) -> bool:
    return abs(c.v_mps) < 0.1 and abs(c.omega_radps) < 0.3


def _hold(a: Assistant, seconds: float) -> list[Command]:
    none = np.zeros((0, 2))
    out = []
    for k in range(round(seconds / DT_S)):
        state = make_state(POSE, (0.0, 0.0), none, none, t_s=k * DT_S, tick=k)
        out.append(a.decide(state, PUSH).v_opt)
    return out


def test_a_robot_stuck_at_a_table_corner_escapes_after_stuck_after_s():
    p = AssistParams()
    a = Assistant(load_layout("hall-b"), p)
    cmds = _hold(a, p.stuck_after_s + 0.5)
    before = cmds[: round(p.stuck_after_s / DT_S) - 1]
    after = cmds[round(p.stuck_after_s / DT_S) + 1 :]
    assert all(_standing(c) for c in before)  # forward is statically unsafe: it waits
    assert after and not any(_standing(c) for c in after)
    # it turns left, towards the path north of the table, not into the corner
    assert all(c.omega_radps > 0.0 for c in after)


def test_without_the_escape_the_robot_waits_at_the_corner_for_ever():
    a = Assistant(load_layout("hall-b"), AssistParams(stuck_after_s=None))
    assert all(_standing(c) for c in _hold(a, 4.0))


def test_the_escape_ends_after_escape_s():
    p = AssistParams(stuck_after_s=0.5, escape_s=0.5)
    a = Assistant(load_layout("hall-b"), p)
    cmds = _hold(a, 1.2)
    k0 = round(0.5 / DT_S) + 1
    k1 = round(1.0 / DT_S) + 2
    assert not any(_standing(c) for c in cmds[k0 : k1 - 2])
    assert _standing(cmds[k1 + 1])  # the operator's (blocked) intent rules again
