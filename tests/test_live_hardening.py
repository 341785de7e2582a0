"""The live channels of a real server against a careless or hostile client: websocket
handshakes from another site's pages, a monitor whose experimenter logs out, oversized and
loosely typed session messages, and device commands beyond the robot's limits (clamped, with
what arrived and what was applied recorded)."""

from __future__ import annotations

import asyncio
import json
import time

import httpx
import pytest
import websockets
from sqlalchemy import create_engine, select, update

from server.api.live import MONITOR_RECHECK_S
from server.db.models import Event, ExperimenterUser, Sample, Trial
from server.live.protocol import MAX_MESSAGE_BYTES, unpack_frame_header
from server.pilot.clients import ServerProcess, walk_to_first_hall_trial
from sim.robot import FREIGHT

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def server():
    with ServerProcess(shards=1) as srv:
        srv.exp = srv.experimenter()
        yield srv


def ws_url(server, path: str) -> str:
    return server.base_url.replace("http://", "ws://") + path


async def close_code(url: str, **kwargs) -> int:
    """Connect and read until the server closes; its close code."""
    async with websockets.connect(url, max_size=2**22, **kwargs) as ws:
        with pytest.raises(websockets.ConnectionClosed) as err:
            async with asyncio.timeout(30):
                while True:
                    msg = await ws.recv()
                    if isinstance(msg, bytes):
                        seq = unpack_frame_header(msg)[0]
                        await ws.send(json.dumps({"type": "ack", "seq": seq}))
        return err.value.rcvd.code


def test_websockets_refuse_another_sites_pages(server):
    token = server.exp.enrol()
    evil = {"origin": "http://evil.example"}
    for path in (f"/ws/session/{token}", f"/ws/device/{token}", "/ws/admin/monitor/1"):
        assert asyncio.run(close_code(ws_url(server, path), **evil)) == 4403, path
    assert asyncio.run(close_code(ws_url(server, f"/ws/session/{token}"), origin="null")) == 4403

    async def hello(**kwargs) -> dict:
        async with websockets.connect(ws_url(server, f"/ws/session/{token}"), **kwargs) as ws:
            return json.loads(await ws.recv())

    assert asyncio.run(hello(origin=server.base_url))["type"] == "hello"  # the page's own
    assert asyncio.run(hello())["type"] == "hello"  # no Origin: not a browser (the bridge)


def _login_cookie(server) -> tuple[httpx.Client, str]:
    http = httpx.Client(base_url=server.base_url, timeout=30)
    user, password = server.login
    r = http.post("/api/admin/login", json={"username": user, "password": password})
    r.raise_for_status()
    return http, r.json()["csrf_token"]


def test_a_monitor_closes_when_its_experimenter_logs_out(server):
    sid = server.exp.demo_study_id()
    participant_id = server.exp.post(f"/api/admin/studies/{sid}/participants").json()["id"]
    http, csrf = _login_cookie(server)
    cookie = f"socnav_session={http.cookies['socnav_session']}"
    url = ws_url(server, f"/ws/admin/monitor/{participant_id}")

    async def watch_then_log_out() -> tuple[dict, int, float]:
        async with websockets.connect(url, additional_headers={"Cookie": cookie}) as ws:
            first = json.loads(await ws.recv())
            t0 = time.monotonic()
            r = await asyncio.to_thread(
                http.post, "/api/admin/logout", headers={"X-CSRF-Token": csrf}
            )
            assert r.status_code == 200
            with pytest.raises(websockets.ConnectionClosed) as err:
                async with asyncio.timeout(30):
                    while True:
                        await ws.recv()
            return first, err.value.rcvd.code, time.monotonic() - t0

    try:
        first, code, took_s = asyncio.run(watch_then_log_out())
    finally:
        http.close()
        server.exp = server.experimenter()  # the logout ended every session of the account
    assert first["type"] == "trial" and code == 4401
    assert took_s < 5.0  # at once on this server, not at the next re-check
    # the old cookie opens no new monitor, nor does none
    assert asyncio.run(close_code(url, additional_headers={"Cookie": cookie})) == 4401
    assert asyncio.run(close_code(url)) == 4401
    cookie = f"socnav_session={server.exp.http.cookies['socnav_session']}"

    async def watch_then_logout_elsewhere() -> tuple[int, float]:
        """Another server of the same database takes the logout: this one's monitor sees it
        at its next re-check of the login."""
        async with websockets.connect(url, additional_headers={"Cookie": cookie}) as ws:
            await ws.recv()
            t0 = time.monotonic()
            await asyncio.to_thread(_end_sessions_in_the_database, server)
            with pytest.raises(websockets.ConnectionClosed) as err:
                async with asyncio.timeout(60):
                    while True:
                        await ws.recv()
            return err.value.rcvd.code, time.monotonic() - t0

    try:
        code, took_s = asyncio.run(watch_then_logout_elsewhere())
    finally:
        server.exp = server.experimenter()
    assert code == 4401 and took_s <= MONITOR_RECHECK_S + 10.0
    cookie = f"socnav_session={server.exp.http.cookies['socnav_session']}"
    for pid in (2**31, 2**63, 10**30):
        url = ws_url(server, f"/ws/admin/monitor/{pid}")
        assert asyncio.run(close_code(url, additional_headers={"Cookie": cookie})) == 4404


def _end_sessions_in_the_database(server) -> None:
    """What a logout on another server does: the account's session epoch moves on."""
    eng = create_engine(server.database_url)
    try:
        with eng.begin() as c:
            c.execute(
                update(ExperimenterUser).values(session_epoch=ExperimenterUser.session_epoch + 1)
            )
    finally:
        eng.dispose()


def test_session_messages_are_capped_and_strictly_typed(server):
    token = server.exp.enrol()
    url = ws_url(server, f"/ws/session/{token}")

    async def errors_for(messages: list[str]) -> list[dict]:
        """The `error` replies to `messages`: all of them have come when the ping sent after
        them is answered (one connection keeps the order)."""
        async with websockets.connect(url) as ws:
            for m in messages:
                await ws.send(m)
            await ws.send(json.dumps({"type": "ping", "t": 1.0}))
            out = []
            async with asyncio.timeout(30):
                while True:
                    msg = await ws.recv()
                    if isinstance(msg, bytes):
                        continue
                    obj = json.loads(msg)
                    if obj["type"] == "pong":
                        return out
                    if obj["type"] == "error":
                        out.append(obj)

    errs = asyncio.run(
        errors_for(
            [
                json.dumps({"type": "command", "seq": "3", "x": 0.0, "y": 0.0}),
                json.dumps({"type": "command", "seq": 3.0, "x": 0.0, "y": 0.0}),  # an integer
                json.dumps({"type": "command", "seq": 3.5, "x": 0.0, "y": 0.0}),
                json.dumps({"type": "ack", "seq": True}),
                json.dumps({"type": "command", "seq": 3, "x": "0.5", "y": 0.0}),
            ]
        )
    )
    assert [e["field"] for e in errs] == ["seq", "seq", "seq", "x"]

    async def oversized() -> int:
        async with websockets.connect(url) as ws:
            await ws.recv()  # hello
            await ws.send(json.dumps({"type": "ping", "pad": "x" * MAX_MESSAGE_BYTES}))
            with pytest.raises(websockets.ConnectionClosed) as err:
                async with asyncio.timeout(30):
                    while True:
                        await ws.recv()
            return err.value.rcvd.code

    assert asyncio.run(oversized()) == 1009  # refused by the server's frame limit, unbuffered


def _trial_rows(db_url: str, uid: str):
    eng = create_engine(db_url)
    try:
        with eng.connect() as c:
            trial = c.execute(select(Trial).where(Trial.uid == uid)).one()
            samples = c.execute(
                select(Sample.u_v_mps, Sample.u_omega_radps, Sample.v_mps, Sample.omega_radps)
                .where(Sample.trial_id == trial.id)
                .order_by(Sample.tick)
            ).all()
            events = c.execute(
                select(Event.kind, Event.detail).where(Event.trial_id == trial.id)
            ).all()
        return samples, events
    finally:
        eng.dispose()


def test_device_commands_beyond_the_limits_are_clamped_and_both_recorded(server):
    token = server.exp.enrol(server.exp.hall_study_id())
    trial = walk_to_first_hall_trial(server.base_url, token)
    command = f"/api/sessions/{token}/command"

    async def drive() -> list[dict]:
        """A page that starts the trial and watches; the device posts out-of-range commands
        for 1.5 s of running, then commands in range."""
        async with websockets.connect(ws_url(server, f"/ws/session/{token}")) as ws:
            await ws.send(json.dumps({"type": "start"}))
            telemetry: list[dict] = []
            async with (
                httpx.AsyncClient(base_url=server.base_url, timeout=30) as http,
                asyncio.timeout(120),
            ):
                seq = 0

                async def post(v: float, w: float) -> None:
                    nonlocal seq
                    seq += 1
                    body = {"seq": seq, "sent_s": time.time(), "v_mps": v, "omega_radps": w}
                    r = await http.post(command, json=body)
                    assert r.status_code == 200, r.text

                async def read() -> None:
                    while True:
                        msg = await ws.recv()
                        if isinstance(msg, bytes):
                            seq_ = unpack_frame_header(msg)[0]
                            await ws.send(json.dumps({"type": "ack", "seq": seq_}))
                        elif (obj := json.loads(msg))["type"] == "telemetry":
                            telemetry.append(obj)

                reader = asyncio.create_task(read())
                try:
                    while not any(t["trial_clock_s"] > 1.5 for t in telemetry):
                        await post(2.0, -4.0)
                        await asyncio.sleep(1 / 30)
                    for _ in range(15):
                        await post(0.2, 0.0)
                        await asyncio.sleep(1 / 30)
                finally:
                    reader.cancel()
            return telemetry

    telemetry = asyncio.run(drive())
    assert max(t["v_mps"] for t in telemetry) <= FREIGHT.v_forward_max_mps + 1e-9

    def recorded():
        samples, events = _trial_rows(server.database_url, trial["uid"])
        kinds = [k for k, _ in events]
        return samples, events if "command_in_range" in kinds else None

    deadline = time.monotonic() + 60  # the recorder writes every 0.5 s
    while (found := recorded())[1] is None:
        assert time.monotonic() < deadline, found
        time.sleep(0.3)
    samples, events = found
    # the stored operator command is the one the robot could execute: it agrees with the robot
    assert samples and max(s.u_v_mps for s in samples) == FREIGHT.v_forward_max_mps
    assert min(s.u_omega_radps for s in samples) == -FREIGHT.omega_max_radps
    assert all(s.v_mps <= FREIGHT.v_forward_max_mps + 1e-9 for s in samples)
    (clamped,) = [d for k, d in events if k == "command_clamped"]
    assert clamped["channel"] == "device"
    assert clamped["arrived"] == {"v_mps": 2.0, "omega_radps": -4.0}
    assert clamped["applied"] == {
        "v_mps": FREIGHT.v_forward_max_mps,
        "omega_radps": -FREIGHT.omega_max_radps,
    }
    (back,) = [d for k, d in events if k == "command_in_range"]
    assert back["clamped"] >= 10 and back["arrived_peak"] == {"v_mps": 2.0, "omega_radps": -4.0}
