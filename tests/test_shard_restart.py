"""A shard process killed mid-trial (with its render process) is replaced: the web process
notices, marks the trial interrupted (as a server restart does), offers it again on a live
shard, and the participant's page gets frames of the new attempt within 5 s; what was
recorded before the kill stays; the load report counts the restart. Real server, real
websocket client, SIGKILL."""

from __future__ import annotations

import asyncio
import json
import os
import signal
import time
from pathlib import Path

import pytest
import websockets
from sqlalchemy import create_engine, select

from server.db.models import Participant, Sample, Trial
from server.live.protocol import unpack_frame_header
from server.pilot.clients import ServerProcess, walk_to_first_hall_trial

pytestmark = [pytest.mark.slow, pytest.mark.timeout(900)]

FRAMES_AGAIN_S = {2: 5.0, 1: 60.0}
"""Kill to the new attempt's first frame, by the server's shards: with the default two the
session moves to the other, running shard; alone, it waits for the replacement to start
(about 4.5 s on this machine)."""


def children(pid: int) -> list[int]:
    """The processes whose parent is `pid` (from /proc)."""
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                stat = (d / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                out.append(int(d.name))
    return out


class Page:
    """The participant's page as a websocket client: acks frames, presses start on `ready`,
    drives forward, and records when each message and frame arrived."""

    def __init__(self, base_url: str, token: str) -> None:
        self.url = base_url.replace("http://", "ws://") + f"/ws/session/{token}"
        self.trials: list[tuple[float, dict]] = []
        self.frames: list[float] = []
        self.telemetry: list[dict] = []
        self.press_start = True

    async def run(self, until, timeout_s: float) -> None:
        async with websockets.connect(self.url, max_size=2**22, compression=None) as ws:
            drive = asyncio.create_task(self._drive(ws))
            try:
                async with asyncio.timeout(timeout_s):
                    while not until(self):
                        msg = await ws.recv()
                        now = time.monotonic()
                        if isinstance(msg, bytes):
                            self.frames.append(now)
                            seq = unpack_frame_header(msg)[0]
                            await ws.send(json.dumps({"type": "ack", "seq": seq}))
                            continue
                        obj = json.loads(msg)
                        if obj.get("type") == "telemetry":
                            self.telemetry.append(obj)
                        elif obj.get("type") == "trial":
                            self.trials.append((now, obj))
                            if obj.get("status") == "ready" and self.press_start:
                                await ws.send(json.dumps({"type": "start"}))
            finally:
                drive.cancel()

    async def _drive(self, ws) -> None:
        seq = 0
        while True:
            seq += 1
            await ws.send(json.dumps({"type": "command", "seq": seq, "x": 0.5, "y": 0.0}))
            await asyncio.sleep(1 / 30)


def _trials(db_url: str, token: str) -> list:
    eng = create_engine(db_url)
    try:
        with eng.connect() as c:
            pid = c.scalar(select(Participant.id).where(Participant.token == token))
            return c.execute(
                select(Trial).where(Trial.participant_id == pid, Trial.phase == "learning")
            ).all()
    finally:
        eng.dispose()


def _ticks(db_url: str, trial_id: int) -> list[int]:
    eng = create_engine(db_url)
    try:
        with eng.connect() as c:
            q = select(Sample.tick).where(Sample.trial_id == trial_id).order_by(Sample.tick)
            return [r[0] for r in c.execute(q)]
    finally:
        eng.dispose()


@pytest.mark.parametrize("shards", [2, 1])
def test_a_killed_shard_is_replaced_and_the_trial_offered_again(shards):
    with ServerProcess(shards=shards) as srv:
        ex = srv.experimenter()
        token = ex.enrol(ex.hall_study_id())
        first = walk_to_first_hall_trial(srv.base_url, token)
        page = Page(srv.base_url, token)
        killed: dict = {}

        def running_a_while(p: Page) -> bool:
            return any(
                t.get("status") == "running" and t["trial_clock_s"] > 2.0 for t in p.telemetry
            )

        def kill_when_samples_stored(p: Page) -> None:
            (trial,) = [t for t in _trials(srv.database_url, token) if t.uid == first["uid"]]
            ticks = _ticks(srv.database_url, trial.id)
            if not ticks:
                return  # the recorder writes every 0.5 s
            shard = next(s for s in srv.stats()["shards"] if s["sessions"] == 1)
            victims = [shard["pid"], *children(shard["pid"])]
            assert len(victims) >= 2, victims  # the shard and its render process
            for pid in victims:
                os.kill(pid, signal.SIGKILL)
            killed.update(t=time.monotonic(), shard=shard, ticks=ticks, trial_id=trial.id)
            p.press_start = False  # look at the new attempt as it is offered

        def done(p: Page) -> bool:
            """One connection throughout: kill once the trial has run a while, then wait for
            the new attempt's frames."""
            if "t" not in killed:
                if running_a_while(p):
                    kill_when_samples_stored(p)
                return False
            return _frames_of_new_attempt(p, killed["t"])

        asyncio.run(page.run(done, timeout_s=300))
        offered_at, offered = next(
            (t, m)
            for t, m in page.trials
            if t > killed["t"] and m.get("status") == "ready" and m["uid"] != first["uid"]
        )
        first_frame = next(t for t in page.frames if t > offered_at)
        print(
            f"new attempt offered {offered_at - killed['t']:.2f} s after the kill, "
            f"its first frame {first_frame - killed['t']:.2f} s"
        )
        assert first_frame - killed["t"] < FRAMES_AGAIN_S[shards], first_frame - killed["t"]

        # the interrupted attempt keeps every sample stored before the kill
        attempts = _trials(srv.database_url, token)
        old = next(t for t in attempts if t.uid == first["uid"])
        new = next(t for t in attempts if t.uid == offered["uid"])
        assert old.status == "interrupted" and "shard" in old.status_reason
        assert (new.index, new.attempt, new.status) == (old.index, old.attempt + 1, "pending")
        after = _ticks(srv.database_url, killed["trial_id"])
        assert after[: len(killed["ticks"])] == killed["ticks"]
        assert after == list(range(1, len(after) + 1))  # no gaps, no duplicates

        # the load report says it, the shard of that index runs again, and the participant's
        # session is on a shard again (it re-attaches on its own schedule, not with `warm`)
        deadline = time.monotonic() + 120
        while True:
            stats = srv.stats()
            again = next(s for s in stats["shards"] if s["index"] == killed["shard"]["index"])
            if again.get("warm") and sum(s["sessions"] for s in stats["shards"]) == 1:
                break
            assert time.monotonic() < deadline, stats
            time.sleep(0.5)
        assert stats["shard_restarts"] == 1 and again["restarts"] == 1
        assert again["pid"] != killed["shard"]["pid"]

        # the participant drives the new attempt to running on the live shard
        page.press_start = True

        def runs_again(p: Page) -> bool:
            return any(
                m.get("uid") == offered["uid"] and m.get("status") == "running" for _, m in p.trials
            )

        asyncio.run(page.run(runs_again, timeout_s=120))


def _frames_of_new_attempt(p: Page, t_kill: float) -> bool:
    offered = [t for t, m in p.trials if t > t_kill and m.get("status") == "ready"]
    return bool(offered) and any(t > offered[0] for t in p.frames)
