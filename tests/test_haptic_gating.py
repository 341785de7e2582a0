"""A haptic trial starts only with a force device on the device channel, or with the
experimenter's recorded override: a real server, real websocket clients for the page, the
bridge and the monitor list, and the admin API."""

from __future__ import annotations

import asyncio
import json
import os
import shutil
import time
from pathlib import Path

import pytest
import websockets
from sqlalchemy import create_engine, select
from sqlalchemy.orm import sessionmaker
from study_walk import fast_forward

from server.db.models import AuditLog, Event, Participant, Trial
from server.live.protocol import unpack_frame_header
from server.pilot.clients import ServerProcess
from server.study import protocol
from server.study.config import load_demo_config
from tests.browser import CHROMIUM, launch_chromium

pytestmark = pytest.mark.slow

HAPTIC = {c.name for c in load_demo_config().conditions if c.haptic}
WAIT_S = 60.0


@pytest.fixture(scope="module")
def server():
    env = {"SOCNAV_HAPTIC_DEVICE_REQUIRED": "true"}
    with ServerProcess(shards=1, env=env) as srv:
        srv.exp = srv.experimenter()
        srv.engine = create_engine(srv.database_url)
        yield srv
        srv.engine.dispose()


def at_haptic_learning_trial(server) -> tuple[str, int]:
    """A new participant whose current step is their first haptic learning trial (the steps
    before it completed through the service layer); (token, participant id)."""
    token = server.exp.enrol()

    def stop(step) -> bool:
        return (
            isinstance(step, protocol.TrialSlot)
            and step.phase == "learning"
            and step.condition in HAPTIC
        )

    fast_forward(sessionmaker(server.engine), token, stop)
    with server.engine.connect() as c:
        pid = c.scalar(select(Participant.id).where(Participant.token == token))
    return token, pid


def ws_url(server, channel: str, token: str) -> str:
    return server.base_url.replace("http://", "ws://") + f"/ws/{channel}/{token}"


class Page:
    """The participant page's websocket: acks frames, queues the text messages."""

    def __init__(self, ws) -> None:
        self.ws = ws
        self.messages: asyncio.Queue[dict] = asyncio.Queue()
        self.reader = asyncio.ensure_future(self._read())

    async def _read(self) -> None:
        async for raw in self.ws:
            if isinstance(raw, bytes):
                await self.ws.send(json.dumps({"type": "ack", "seq": unpack_frame_header(raw)[0]}))
            else:
                await self.messages.put(json.loads(raw))

    async def send(self, obj: dict) -> None:
        await self.ws.send(json.dumps(obj))

    async def until(self, pred) -> dict:
        """The next message for which `pred` holds (others are dropped)."""
        async with asyncio.timeout(WAIT_S):
            while True:
                msg = await self.messages.get()
                if pred(msg):
                    return msg


def trial_msg(status: str, blocked: bool | None = None):
    def pred(m: dict) -> bool:
        if m.get("type") != "trial" or m.get("status") != status:
            return False
        return blocked is None or bool(m.get("start_blocked")) == blocked

    return pred


def is_refusal(m: dict) -> bool:
    return m.get("type") == "refused" and m.get("action") == "start"


async def hello(ws, force_capable: bool, device: str) -> None:
    config = json.loads(await ws.recv())
    assert config["type"] == "config"
    body = {"type": "hello", "device": device, "force_capable": force_capable, "loop_hz": 500}
    await ws.send(json.dumps(body))


def trial_events(server, token: str) -> list[tuple[str, dict]]:
    with server.engine.connect() as c:
        pid = c.scalar(select(Participant.id).where(Participant.token == token))
        rows = c.execute(
            select(Event.kind, Event.detail)
            .join(Trial, Trial.id == Event.trial_id)
            .where(Trial.participant_id == pid)
            .order_by(Event.id)
        ).all()
    return [(k, d) for k, d in rows]


def wait_for_events(server, token: str, kinds: set[str]) -> list[tuple[str, dict]]:
    """The participant's trial events once all of `kinds` are stored (the recorder writes
    every 0.5 s)."""
    deadline = time.monotonic() + WAIT_S
    while True:
        events = trial_events(server, token)
        if kinds <= {k for k, _ in events} or time.monotonic() > deadline:
            return events
        time.sleep(0.2)


def test_a_haptic_trial_starts_only_with_a_force_device(server):
    token, pid = at_haptic_learning_trial(server)

    async def go() -> tuple[dict, dict, dict, dict]:
        async with websockets.connect(ws_url(server, "session", token), max_size=2**22) as ws:
            page = Page(ws)
            ready = await page.until(trial_msg("ready"))
            await page.send({"type": "start"})
            refused = await page.until(is_refusal)
            # a device that renders no force (a HID stick) does not count
            async with websockets.connect(ws_url(server, "device", token)) as dev:
                await hello(dev, False, "hid")
                await page.until(trial_msg("ready", blocked=True))
                await page.send({"type": "start"})
                refused_hid = await page.until(is_refusal)
            async with websockets.connect(ws_url(server, "device", token)) as dev:
                await hello(dev, True, "sim")
                await page.until(trial_msg("ready", blocked=False))
                listed = server.exp.http.get("/api/admin/live/sessions").json()
                await page.send({"type": "start"})
                running = await page.until(trial_msg("running"))
                page.reader.cancel()
        return ready, refused, refused_hid, {"listed": listed, "running": running}

    ready, refused, refused_hid, later = asyncio.run(go())
    assert ready["start_blocked"] and f"--token {token}" in ready["start_blocked"]
    assert "./socnav bridge --server" in refused["message"]
    assert "joystick" in refused_hid["message"]
    assert later["running"]["uid"] == ready["uid"]
    mine = next(s for s in later["listed"] if s["participant_id"] == pid)
    assert mine["force_device"] and mine["device"] == "sim"
    events = wait_for_events(server, token, {"start_refused", "start"})
    kinds = [k for k, _ in events]
    assert kinds.count("start_refused") == 2 and "start" in kinds
    assert "start_without_force" not in kinds and "force_override" not in kinds


def test_the_experimenters_override_lets_it_start_and_is_recorded(server):
    token, pid = at_haptic_learning_trial(server)
    exp = server.exp
    path = f"/api/admin/live/{pid}/force-override"
    headers = {"X-CSRF-Token": exp.csrf}
    reason = "pilot session: the Falcon is at the workshop"
    # no live session yet: nothing to override
    r = exp.http.post(path, json={"reason": reason}, headers=headers)
    assert r.status_code == 409, r.text

    async def go() -> tuple[dict, dict, dict]:
        async with websockets.connect(ws_url(server, "session", token), max_size=2**22) as ws:
            page = Page(ws)
            ready = await page.until(trial_msg("ready", blocked=True))
            await page.send({"type": "start"})
            await page.until(is_refusal)
            empty = exp.http.post(path, json={"reason": ""}, headers=headers)
            assert empty.status_code == 422, empty.text
            no_csrf = exp.http.post(path, json={"reason": reason})
            assert no_csrf.status_code == 403, no_csrf.text
            r = exp.http.post(path, json={"reason": reason}, headers=headers)
            assert r.status_code == 200, r.text
            await page.until(trial_msg("ready", blocked=False))
            await page.send({"type": "start"})
            running = await page.until(trial_msg("running"))
            page.reader.cancel()
        return ready, r.json(), running

    ready, out, running = asyncio.run(go())
    assert out["uid"] == ready["uid"] == running["uid"]
    assert out["reason"] == reason and out["by"].startswith("user:")
    events = wait_for_events(server, token, {"force_override", "start_without_force"})
    detail = dict(events)
    assert detail["force_override"] == {"reason": reason, "by": out["by"]}
    assert detail["start_without_force"]["reason"] == reason
    with server.engine.connect() as c:
        audits = c.execute(
            select(AuditLog.target, AuditLog.detail).where(
                AuditLog.action == "trial_force_override"
            )
        ).all()
    assert (f"trial:{out['uid']}", {"reason": reason}) in [(t, d) for t, d in audits]


@pytest.mark.browser
@pytest.mark.skipif(not shutil.which(CHROMIUM), reason="needs Debian's Chromium")
def test_the_page_says_what_to_do_and_the_dashboard_overrides(server, tmp_path):
    """Chromium as the participant (the message with the bridge command) and as the
    experimenter (the monitor's warning, the override with a reason)."""
    from playwright.sync_api import expect, sync_playwright

    from server.study.seed import DEMO_USERNAME

    shots = Path(os.environ.get("SOCNAV_SCREENSHOTS", tmp_path / "shots"))
    shots.mkdir(parents=True, exist_ok=True)
    token, pid = at_haptic_learning_trial(server)
    with sync_playwright() as pw:
        browser = launch_chromium(pw)
        try:
            part = browser.new_page(viewport={"width": 1366, "height": 768})
            part.goto(f"{server.base_url}/p/{token}")
            prompt = part.locator("#prompt")
            expect(prompt).to_contain_text("no force joystick is connected", timeout=30_000)
            expect(prompt).to_contain_text(f"./socnav bridge --server {server.base_url}")
            part.keyboard.press("Space")  # refused: the page says why, the trial waits
            expect(part.locator("#drive-msg")).to_contain_text("run the bridge")
            part.screenshot(path=shots / "haptic_no_device_participant.png")

            admin = browser.new_page(viewport={"width": 1366, "height": 768})
            admin.goto(f"{server.base_url}/admin/")
            admin.get_by_label("Username").fill(DEMO_USERNAME)
            admin.get_by_label("Password").fill(server.login[1])
            admin.get_by_role("button", name="Log in").click()
            expect(admin.get_by_role("heading", name="Studies")).to_be_visible()
            admin.get_by_role("link", name="Live monitor").first.click()
            code = server.exp.http.get(f"/api/admin/participants/{pid}").json()["code"]
            row = admin.locator("#sessions tbody tr", has_text=code)
            expect(row).to_be_visible(timeout=15_000)
            expect(row).to_contain_text("blocked: needs force")  # the list's Device column
            row.get_by_role("button", name="Watch").click()
            monitor = admin.locator(f"section.monitor[data-participant='{pid}']")
            alert = monitor.locator("[data-field=alert]")
            expect(alert).to_be_visible(timeout=15_000)
            expect(alert).to_contain_text("no force device is connected")
            expect(monitor.locator("[data-field=device]")).to_contain_text("none, no force")
            alert.get_by_role("button", name="Let it start without force").click()
            expect(monitor.locator("[data-field=override-msg]")).to_contain_text("reason")
            alert.get_by_label("Reason for starting without a force device").fill(
                "browser check: no Falcon here"
            )
            alert.get_by_role("button", name="Let it start without force").click()
            expect(alert).to_be_hidden(timeout=15_000)
            expect(monitor.locator("[data-field=device]")).to_contain_text(
                "override: browser check: no Falcon here"
            )
            expect(row).to_contain_text("without force (override)", timeout=15_000)
            expect(row).not_to_contain_text("blocked")
            admin.screenshot(path=shots / "haptic_override_dashboard.png", full_page=True)
            expect(prompt).to_contain_text("Press Space", timeout=15_000)
            part.keyboard.press("Space")
            expect(monitor.locator("[data-field=status]")).to_have_text("running", timeout=15_000)
            expect(monitor.locator("[data-field=client]")).to_contain_text("fps", timeout=15_000)
        finally:
            browser.close()
