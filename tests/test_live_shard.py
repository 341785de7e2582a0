"""A shard in-process: sessions are opened, closed and reopened on the same sid."""

from __future__ import annotations

import multiprocessing as mp

import pytest

from server.live.seam import TrialSpec
from server.live.shard import Shard
from tests.shard_helpers import collect, running_shard


def spec(uid: str) -> TrialSpec:
    return TrialSpec(
        uid=uid,
        phase="learning",
        index=0,
        total=12,
        block=None,
        condition="V-T",
        haptic=False,
        overlays=frozenset({"footprint", "speed", "operator_path", "guidance_path"}),
        layout="open",
        scenario="none",
        seed=1,
    )


@pytest.fixture
def shard(tmp_path):
    with running_shard(tmp_path) as (web, _sh):
        yield web


def test_a_watched_session_keeps_its_frames_across_close_and_reopen(shard):
    web = shard
    web.send(("viewer", "s1", True))
    web.send(("open", "s1", spec("a")))
    first = collect(web, 12.0)  # includes the shard's warm-up of every layout
    assert first.get("opened") == 1 and first.get("frame", 0) > 20
    web.send(("close", "s1"))  # e.g. a questionnaire comes next
    collect(web, 0.5)
    web.send(("open", "s1", spec("b")))  # the next trial, same page still watching
    second = collect(web, 2.0)
    assert second.get("opened") == 1
    assert second.get("frame", 0) >= 30 and second.get("telemetry", 0) >= 30


def test_frames_move_to_the_ticks_the_commands_are_applied_on():
    from server.live.core import SessionCore
    from server.live.shard import PHASE_VOTES, _Slot

    _web, child = mp.Pipe()
    sh = Shard(child, {"tick_hz": 60, "frame_fps": 30, "jpeg_quality": 80, "database_url": ""})
    slot = _Slot("s1", SessionCore(spec("a")))
    assert sh.frame_every == 2 and slot.frame_phase == 0  # frames on even ticks

    def frame_ticks() -> list[int]:
        return [n for n in range(40, 50) if (n + slot.frame_phase) % sh.frame_every == 0]

    seq = 0
    for n in (0, 2, 4, 6):  # commands applied on even ticks: the frames stay there
        seq += 1
        slot.core.command(seq, 0.5, 0.0)
        sh._follow_commands(slot, n)
    assert frame_ticks() == [40, 42, 44, 46, 48]
    for k, n in enumerate((9, 11, 13)):  # 30 Hz commands now land on odd ticks
        assert slot.frame_phase == 0, f"moved after {k} of {PHASE_VOTES} votes"
        seq += 1
        slot.core.command(seq, 0.5, 0.0)
        sh._follow_commands(slot, n)
        sh._follow_commands(slot, n + 1)  # no new command on the next tick: no vote
    assert frame_ticks() == [41, 43, 45, 47, 49]
    # one command on the old phase does not move them back
    seq += 1
    slot.core.command(seq, 0.5, 0.0)
    sh._follow_commands(slot, 16)
    assert frame_ticks() == [41, 43, 45, 47, 49]


def test_the_run_clock_tells_slow_motion_from_real_time_and_skips_pauses():
    from server.live.shard import RunClock
    from sim.state import DT_S

    real = RunClock()
    for k in range(61):
        real.running_tick(100.0 + k * DT_S, DT_S)
    assert real.summary() == {"sim_s": 1.0, "wall_s": 1.0, "realtime_factor": 1.0}

    slow = RunClock()  # every tick took two periods: the trial ran at half speed
    for k in range(61):
        slow.running_tick(k * 2 * DT_S, DT_S)
    assert slow.summary()["realtime_factor"] == 0.5

    paused = RunClock()  # 1 s running, a 30 s pause, 1 s running: 2 s of each
    for k in range(61):
        paused.running_tick(k * DT_S, DT_S)
    paused.interrupted()
    for k in range(61):
        paused.running_tick(31.0 + k * DT_S, DT_S)
    assert paused.summary() == {"sim_s": 2.0, "wall_s": 2.0, "realtime_factor": 1.0}

    fast = RunClock()  # a pilot at time_scale 10: ten ticks per period is real time for it
    for k in range(61):
        fast.running_tick(k * DT_S / 10, DT_S)
    assert fast.summary(time_scale=10.0)["realtime_factor"] == 1.0
    assert RunClock().summary()["realtime_factor"] == 1.0  # a trial ended at its start
