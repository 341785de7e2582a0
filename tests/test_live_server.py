"""The live session through a real server process and real websocket clients."""

from __future__ import annotations

import asyncio
import json
import time

import httpx
import pytest
import websockets
from sqlalchemy import create_engine, select

from server.bench.stream import HeadlessSession, percentile
from server.db.models import Event, LiveServer, Participant, Sample, Trial
from server.live.protocol import unpack_frame_header
from server.pilot.clients import ServerProcess, walk_to_first_hall_trial

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def server():
    with ServerProcess(shards=1, env={"SOCNAV_RECONNECT_GRACE_S": "3"}) as srv:
        srv.exp = srv.experimenter()
        yield srv


@pytest.fixture
def hall_token(server) -> str:
    tok = server.exp.enrol(server.exp.hall_study_id())
    walk_to_first_hall_trial(server.base_url, tok)
    return tok


def ws_url(server, token: str, channel: str = "session") -> str:
    return server.base_url.replace("http://", "ws://") + f"/ws/{channel}/{token}"


def trials_of(server, token: str) -> list[Trial]:
    eng = create_engine(server.database_url)
    with eng.connect() as c:
        pid = c.scalar(select(Participant.id).where(Participant.token == token))
        rows = c.execute(select(Trial).where(Trial.participant_id == pid).order_by(Trial.id)).all()
    eng.dispose()
    return rows


def running(stats) -> list[dict]:
    return [t for t in stats.telemetry if t["status"] == "running"]


def test_frames_arrive_and_the_robot_drives(server, hall_token):
    def drove_a_metre(s) -> bool:
        r = running(s)
        return s.frames >= 60 and bool(r) and r[-1]["x_m"] - r[0]["x_m"] > 1.0

    hs = HeadlessSession(server.base_url, hall_token)
    hs.x = 1.0
    asyncio.run(hs.run(120.0, until=drove_a_metre))
    s = hs.stats
    assert running(s)[-1]["v_mps"] > 0.5
    # functional checks; the frame rate and latency are measured by `bench stream`
    assert s.fps() > 5
    assert percentile(s.input_latency_ms, 50) < 250
    trial = next(t for t in trials_of(server, hall_token) if t.phase == "learning")
    assert trial.status == "running"


def test_unknown_token_is_refused(server):
    async def go():
        async with websockets.connect(ws_url(server, "nobody")) as ws:
            with pytest.raises(websockets.ConnectionClosed) as err:
                await ws.recv()
            return err.value.rcvd.code

    assert asyncio.run(go()) == 4404


def test_bad_messages_get_an_error_and_the_session_keeps_running(server, hall_token):
    async def go():
        async with websockets.connect(ws_url(server, hall_token), max_size=2**22) as ws:
            await ws.send('{"type": "command", "seq": 1, "x": NaN, "y": 0}')
            await ws.send("{not json")
            await ws.send(b"\x00\x01binary")
            await ws.send(json.dumps({"type": "ping", "t": 5}))
            errors, pong, frames = [], None, 0
            async with asyncio.timeout(10):
                while pong is None or len(errors) < 3 or frames < 3:
                    msg = await ws.recv()
                    if isinstance(msg, bytes):
                        frames += 1
                        await ws.send(
                            json.dumps({"type": "ack", "seq": unpack_frame_header(msg)[0]})
                        )
                        continue
                    obj = json.loads(msg)
                    if obj["type"] == "error":
                        errors.append(obj)
                    elif obj["type"] == "pong":
                        pong = obj
            return errors, pong

    errors, pong = asyncio.run(go())
    assert errors[0]["field"] == "x"
    assert "JSON" in errors[1]["message"]
    assert "binary" in errors[2]["message"]
    assert pong["t"] == 5


def test_a_client_that_stops_acking_gets_no_stale_frames(server, hall_token):
    """At most 2 frames are in flight; after a 2 s stall the next frame is fresh."""

    async def go():
        async with websockets.connect(ws_url(server, hall_token), max_size=2**22) as ws:

            async def frame():
                while True:
                    msg = await ws.recv()
                    if isinstance(msg, bytes):
                        return msg

            async with asyncio.timeout(15):
                for _ in range(10):  # steady state, acking
                    await ws.send(
                        json.dumps({"type": "ack", "seq": unpack_frame_header(await frame())[0]})
                    )
                stalled = []
                end = time.monotonic() + 2.0
                while time.monotonic() < end:  # stop acking
                    try:
                        stalled.append(await asyncio.wait_for(frame(), end - time.monotonic()))
                    except TimeoutError:
                        break
                for f in stalled:  # resume: ack what we hold
                    await ws.send(json.dumps({"type": "ack", "seq": unpack_frame_header(f)[0]}))
                fresh = await frame()
                age_ms = (time.time() - unpack_frame_header(fresh)[2]) * 1000
                return len(stalled), age_ms

    n_stalled, age_ms = asyncio.run(go())
    assert n_stalled <= 2
    assert age_ms < 500, age_ms  # a stale frame would be the stall's 2 s old


def test_http_command_returns_the_setpoint_and_rejects_bad_input(server, hall_token):
    with httpx.Client(base_url=server.base_url) as http:
        body = {"type": "state", "seq": 1, "sent_s": time.time(), "v_mps": 0.5, "omega_radps": 0.0}
        r = http.post(f"/api/sessions/{hall_token}/command", json=body)
        assert r.status_code == 200, r.text
        tick = r.json()
        assert tick["type"] == "tick" and {"fx_n", "fy_n", "vopt_v_mps"} <= set(tick)
        bad = {**body, "v_mps": float("inf")}
        r = http.post(
            f"/api/sessions/{hall_token}/command",
            content=json.dumps(bad).replace("Infinity", "1e999"),
            headers={"content-type": "application/json"},
        )
        assert r.status_code == 422 and r.json()["field"] == "v_mps"
        r = http.post(f"/api/sessions/{hall_token}/command", json={**body, "omega_radps": 99})
        assert r.status_code == 422 and r.json()["field"] == "omega_radps"
        assert http.post("/api/sessions/nobody/command", json=body).status_code == 404


def test_device_socket_gets_config_and_ticks(server, hall_token):
    async def go():
        async with websockets.connect(ws_url(server, hall_token, "device")) as ws:
            config = json.loads(await ws.recv())
            await ws.send(
                json.dumps(
                    {"type": "hello", "device": "sim", "force_capable": True, "loop_hz": 1000}
                )
            )
            await ws.send(
                json.dumps(
                    {
                        "type": "state",
                        "seq": 1,
                        "sent_s": time.time(),
                        "v_mps": 0.3,
                        "omega_radps": 0.1,
                    }
                )
            )
            await ws.send(
                json.dumps(
                    {
                        "type": "state",
                        "seq": 2,
                        "sent_s": time.time(),
                        "v_mps": 9.0,
                        "omega_radps": 0.1,
                    }
                )
            )
            ticks, errors = [], []
            async with asyncio.timeout(10):
                while len(ticks) < 30:
                    obj = json.loads(await ws.recv())
                    (ticks if obj["type"] == "tick" else errors).append(obj)
            return config, ticks, errors

    config, ticks, errors = asyncio.run(go())
    assert config["type"] == "config" and config["force_max_n"] > 0
    assert errors and errors[0]["field"] == "v_mps"
    seqs = [t["seq"] for t in ticks]
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
    assert all(abs(t["sent_s"] - time.time()) < 5 for t in ticks)


def test_a_dropped_connection_pauses_and_the_session_resumes(server, hall_token):
    async def drive(telemetry: int) -> list[dict]:
        hs = HeadlessSession(server.base_url, hall_token)
        hs.x = 1.0
        await hs.run(120.0, until=lambda s: len(running(s)) >= telemetry)
        return hs.stats.telemetry

    first = asyncio.run(drive(30))
    x_before = first[-1]["x_m"]
    time.sleep(1.0)  # disconnected, within the 3 s grace: paused, robot held
    second = asyncio.run(drive(5))
    assert second[0]["status"] == "running"
    assert abs(second[0]["x_m"] - x_before) < 0.1  # resumed where it was
    trial = next(t for t in trials_of(server, hall_token) if t.phase == "learning")
    eng = create_engine(server.database_url)
    deadline = time.monotonic() + 30  # the recorder writes events every 0.5 s
    while True:
        with eng.connect() as c:
            kinds = [e.kind for e in c.execute(select(Event).where(Event.trial_id == trial.id))]
        if ("pause" in kinds and "resume" in kinds) or time.monotonic() > deadline:
            break
        time.sleep(0.2)
    eng.dispose()
    assert "pause" in kinds and "resume" in kinds


def test_a_connection_lost_beyond_the_grace_interrupts_and_reoffers(server, hall_token):
    hs = HeadlessSession(server.base_url, hall_token)
    hs.x = 1.0
    asyncio.run(hs.run(120.0, until=lambda s: len(running(s)) >= 10))
    t_dropped = time.monotonic()

    def statuses() -> list[str]:
        rows = trials_of(server, hall_token)
        return [t.status for t in rows if t.phase == "learning" and t.index == 0]

    while statuses() != ["interrupted", "pending"]:  # the trial is re-offered after 3 s
        assert time.monotonic() - t_dropped < 120, statuses()
        time.sleep(0.2)
    assert time.monotonic() - t_dropped >= 3.0  # not before the grace ran out


def test_sigkill_mid_trial_keeps_samples_and_the_participant_resumes(tmp_path):
    db = f"sqlite:///{tmp_path / 'kill.db'}"
    srv = ServerProcess(database_url=db, shards=1)
    srv.start()
    try:
        exp = srv.experimenter()
        tok = exp.enrol(exp.hall_study_id())
        walk_to_first_hall_trial(srv.base_url, tok)
        hs = HeadlessSession(srv.base_url, tok)
        hs.x = 0.8
        asyncio.run(
            hs.run(120.0, until=lambda s: any(t["trial_clock_s"] > 3.0 for t in s.telemetry))
        )
        clock_at_kill = hs.stats.telemetry[-1]["trial_clock_s"]
        srv.kill()
        eng = create_engine(db)
        with eng.connect() as c:
            trial = c.execute(select(Trial).where(Trial.phase == "learning")).first()
            last_t = c.scalar(
                select(Sample.t_s)
                .where(Sample.trial_id == trial.id)
                .order_by(Sample.tick.desc())
                .limit(1)
            )
            ticks = [
                r[0] for r in c.execute(select(Sample.tick).where(Sample.trial_id == trial.id))
            ]
        eng.dispose()
        assert trial.status == "running"  # nobody marked it yet: the process died
        assert last_t >= clock_at_kill - 1.0, (last_t, clock_at_kill)
        assert ticks == list(range(1, len(ticks) + 1))  # no gaps, no duplicates
        srv.start()  # the same database
        trials = [t for t in trials_of(srv, tok) if t.phase == "learning" and t.index == 0]
        assert [t.status for t in trials] == ["interrupted", "pending"]
        hs2 = HeadlessSession(srv.base_url, tok)

        def offered(s) -> bool:
            return any(m.get("type") == "trial" and m.get("status") == "ready" for m in s.messages)

        asyncio.run(hs2.run(120.0, start=False, until=offered))
        ready = [m for m in hs2.stats.messages if m.get("type") == "trial"]
        assert ready[-1]["status"] == "ready" and ready[-1]["uid"] == trials[1].uid
    finally:
        srv.stop()


def test_a_second_page_takes_over_and_the_first_is_closed(server, hall_token):
    async def go():
        first = await websockets.connect(ws_url(server, hall_token), max_size=2**22)
        await first.recv()  # hello
        second = await websockets.connect(ws_url(server, hall_token), max_size=2**22)
        await second.recv()
        with pytest.raises(websockets.ConnectionClosed) as err:
            async with asyncio.timeout(5):
                while True:
                    await first.recv()
        code = err.value.rcvd.code
        await second.close()
        return code

    assert asyncio.run(go()) == 4409


def test_a_server_registers_while_it_runs_and_leaves_on_a_clean_stop(tmp_path):
    srv = ServerProcess(database_url=f"sqlite:///{tmp_path / 'reg.db'}", shards=1)
    srv.start()
    eng = create_engine(srv.database_url)
    try:
        with eng.connect() as c:
            urls = [r.url for r in c.execute(select(LiveServer))]
        assert urls == [srv.base_url]
    finally:
        srv.stop()
    with eng.connect() as c:
        assert c.execute(select(LiveServer)).all() == []
    eng.dispose()


def test_telemetry_carries_who_is_in_view_only_when_the_page_asks(server, hall_token):
    """`?in_view=1` (the simulated participants) adds the camera's people to telemetry."""

    async def telemetry(query: str, count: int) -> list[dict]:
        url = ws_url(server, hall_token) + query
        got: list[dict] = []
        async with websockets.connect(url, max_size=2**22) as ws:
            await ws.send(json.dumps({"type": "start"}))
            async with asyncio.timeout(20):
                while len(got) < count:
                    msg = await ws.recv()
                    if isinstance(msg, bytes):
                        seq = unpack_frame_header(msg)[0]
                        await ws.send(json.dumps({"type": "ack", "seq": seq}))
                        continue
                    obj = json.loads(msg)
                    if obj["type"] == "telemetry" and obj["status"] == "running":
                        got.append(obj)
        return got

    asked = asyncio.run(telemetry("?in_view=1", 5))
    assert all(isinstance(t["in_view"], list) for t in asked)
    assert all(len(p) == 5 for t in asked for p in t["in_view"])  # x, y, vx, vy, radius
    assert any(t["in_view"] for t in asked)  # the hall's people, seen from the start
    plain = asyncio.run(telemetry("", 5))
    assert not any("in_view" in t for t in plain)
