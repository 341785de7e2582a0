"""The render process: real frames from real snapshots, failures reported, lower priority,
and a shard that starts another when its render process dies."""

from __future__ import annotations

import os
import queue

import pytest

from assist.conditions import DEFAULT_CONDITIONS
from server.live.core import SessionCore
from server.live.jpeg import decode_jpeg
from server.live.protocol import FRAME_HEADER, MAP_MAGIC, unpack_frame_header
from server.live.renderproc import RENDER_NICE, RenderProcess
from server.live.seam import TrialSpec
from tests.shard_helpers import collect, running_shard


def spec(uid: str = "t1", layout: str = "hall-a") -> TrialSpec:
    c = DEFAULT_CONDITIONS["HV-T"]
    return TrialSpec(
        uid=uid,
        phase="testing",
        index=1,
        total=12,
        block=1,
        condition=c.name,
        haptic=c.haptic,
        overlays=c.overlays,
        layout=layout,
        scenario="crossing",
        seed=2,
    )


@pytest.fixture(scope="module")
def render():
    results: queue.SimpleQueue = queue.SimpleQueue()
    proc = RenderProcess(80, 2, results.put)
    yield proc, results
    proc.stop()


def next_result(results: queue.SimpleQueue, timeout_s: float = 60.0) -> tuple:
    return results.get(timeout=timeout_s)


def test_a_frame_job_comes_back_as_header_and_jpeg(render):
    proc, results = render
    core = SessionCore(spec())
    core.start()
    for i in range(30):
        core.command(i, 0.6, 0.0)
        core.tick()
    assert proc.submit(("frame", "s1", 7, core.state, core.decision, 29, core.spec))
    kind, sid, data, render_ms = next_result(results)
    assert (kind, sid) == ("frame", "s1") and render_ms > 0
    seq, sim_t_s, _sent, cmd_seq = unpack_frame_header(data)
    assert (seq, cmd_seq) == (7, 29) and sim_t_s == pytest.approx(core.state.t_s)
    assert decode_jpeg(data[FRAME_HEADER.size :]).shape == (540, 960, 3)


def test_a_map_job_comes_back_with_the_map_magic(render):
    proc, results = render
    core = SessionCore(spec(layout="hall-b"))
    assert proc.submit(("map", "s2", 3, core.state, core.decision, -1, "hall-b"))
    kind, sid, data, _ms = next_result(results)
    assert (kind, sid) == ("map", "s2") and data[:4] == MAP_MAGIC


def test_a_failing_job_is_reported_and_the_process_goes_on(render):
    proc, results = render
    core = SessionCore(spec())
    assert proc.submit(("map", "s3", 1, core.state, core.decision, -1, "no-such-hall"))
    kind, job_kind, sid, text = next_result(results)
    assert (kind, job_kind, sid) == ("failed", "map", "s3") and "no-such-hall" in text
    assert proc.submit(("frame", "s3", 2, core.state, core.decision, -1, core.spec))
    assert next_result(results)[:2] == ("frame", "s3")


def test_the_render_process_runs_at_a_lower_priority(render):
    proc, _ = render
    mine = os.getpriority(os.PRIO_PROCESS, 0)
    assert os.getpriority(os.PRIO_PROCESS, proc.process.pid) == min(19, mine + RENDER_NICE)


def test_a_shard_starts_another_render_process_when_its_own_dies(tmp_path):
    with running_shard(tmp_path) as (web, sh):
        web.send(("viewer", "s1", True))
        web.send(("open", "s1", spec()))
        assert collect(web, 20.0).get("frame", 0) > 20
        first = sh._frames
        assert first is not None
        first.process.kill()
        first.process.join(5)
        collect(web, 1.5)  # the shard notices and waits at most a second before starting another
        again = collect(web, 15.0).get("frame", 0)
        assert sh._frames is not first and sh._frames.process.is_alive()
        assert again > 20
