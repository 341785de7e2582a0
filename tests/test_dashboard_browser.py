"""The experimenter dashboard in Chromium against a real `socnav serve` process: log in, enrol
a participant, watch their live session (frames arrive), invalidate a trial with a reason,
download the export, and find it in the audit log.

Screenshots of every page go to $SOCNAV_SCREENSHOTS (default: the test's tmp dir).
"""

from __future__ import annotations

import asyncio
import csv
import io
import os
import re
import shutil
import threading
import zipfile
from pathlib import Path

import httpx
import pytest

from tests.browser import CHROMIUM, launch_chromium

pytestmark = [
    pytest.mark.browser,
    pytest.mark.slow,
    pytest.mark.skipif(not shutil.which(CHROMIUM), reason="needs Debian's Chromium"),
]


def dashboard_url(base: str) -> str:
    """/admin/ once the app serves it there, else the static file (same page)."""
    r = httpx.get(f"{base}/admin/", timeout=10.0)
    ok = r.status_code == 200 and "experimenter dashboard" in r.text
    return f"{base}/admin/" if ok else f"{base}/static/admin/index.html"


def drive_in_background(base_url: str, token: str, x: float, seconds: float):
    """A headless participant page that drives the running trial with stick `x` for
    `seconds` in a thread of its own; (the session, an Event set when it has stopped)."""
    from server.bench.stream import HeadlessSession

    driver = HeadlessSession(base_url, token)
    driver.x = x
    done = threading.Event()

    def drive() -> None:
        try:
            asyncio.run(driver.run(seconds))
        finally:
            done.set()

    threading.Thread(target=drive, daemon=True).start()
    return driver, done


def in_thread(fn, *args):
    """Run `fn(*args)` in a thread and return its result (asyncio.run needs a loop-free
    thread; Playwright's sync API runs one in the main thread)."""
    out: dict = {}

    def run() -> None:
        try:
            out["value"] = fn(*args)
        except BaseException as e:  # re-raised in the caller
            out["error"] = e

    t = threading.Thread(target=run, daemon=True)
    t.start()
    t.join(120)
    if "error" in out:
        raise out["error"]
    return out.get("value")


def test_dashboard_end_to_end(tmp_path):
    from playwright.sync_api import expect, sync_playwright

    from server.pilot.clients import ServerProcess, walk_to_first_hall_trial
    from server.study.seed import DEMO_USERNAME

    shots = Path(os.environ.get("SOCNAV_SCREENSHOTS", tmp_path / "shots"))
    shots.mkdir(parents=True, exist_ok=True)
    errors: list[str] = []

    with ServerProcess(shards=1) as srv, sync_playwright() as pw:
        browser = launch_chromium(pw)
        page = browser.new_page(viewport={"width": 1400, "height": 900}, accept_downloads=True)
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.on(  # the dashboard must work under the server's Content-Security-Policy
            "console", lambda m: "Content Security Policy" in m.text and errors.append(m.text)
        )
        url = dashboard_url(srv.base_url)

        # log in
        page.goto(url)
        page.get_by_label("Username").fill(DEMO_USERNAME)
        page.get_by_label("Password").fill("wrong password")
        page.get_by_role("button", name="Log in").click()
        expect(page.locator("#login-error")).to_contain_text("wrong username or password")
        page.get_by_label("Password").fill(srv.login[1])  # as `socnav serve` printed it
        page.screenshot(path=shots / "01_login.png")
        page.get_by_label("Password").press("Enter")  # keyboard submits
        expect(page.get_by_role("heading", name="Studies")).to_be_visible()
        expect(page.locator("#who")).to_have_text(DEMO_USERNAME)
        page.screenshot(path=shots / "02_studies.png", full_page=True)

        # create a study from the demo template and edit it (not locked: no participant yet)
        page.get_by_label("Name of the new study").fill("pilot from template")
        page.get_by_role("button", name="Create study").click()
        expect(page.get_by_role("heading", name="pilot from template (version 1)")).to_be_visible()
        page.get_by_text("Configuration (editable)").click()
        config = page.get_by_label("Configuration (JSON)")
        text = config.input_value()
        assert '"learning_trials": 12' in text
        config.fill(text.replace('"learning_trials": 12', '"learning_trials": 7'))
        page.get_by_role("button", name="Save", exact=True).click()
        expect(page.locator("#config-form .error")).to_contain_text("learning_trials")
        config.fill(text.replace('"learning_trials": 12', '"learning_trials": 6'))
        page.get_by_role("button", name="Save", exact=True).click()
        expect(page.locator("#flash")).to_have_text("Configuration saved.")
        page.get_by_text("Configuration (editable)").click()
        expect(page.get_by_label("Configuration (JSON)")).to_have_value(
            re.compile(r'"learning_trials": 6')
        )
        page.get_by_role("link", name="Studies").click()

        # the demo study without its minimum practice (the participant below goes straight
        # to the first hall trial), then enrol a participant in it
        page.get_by_role("link", name="demo: multimodal shared autonomy (paper)").click()
        page.get_by_text("Configuration (editable)").click()
        config = page.get_by_label("Configuration (JSON)")
        text = config.input_value()
        assert '"min_drive_s": 60' in text and '"goal_required": true' in text
        text = text.replace('"min_drive_s": 60', '"min_drive_s": 0')
        config.fill(text.replace('"goal_required": true', '"goal_required": false'))
        page.get_by_role("button", name="Save", exact=True).click()
        expect(page.locator("#flash")).to_have_text("Configuration saved.")
        expect(page.locator("#participants caption")).to_contain_text("Participants (")
        rows = page.locator("#participants tbody tr[data-code]")
        before = rows.count()
        page.get_by_role("button", name="Enrol a participant").click()
        expect(rows).to_have_count(before + 1)
        expect(page.locator("#flash")).to_contain_text("Enrolled")
        row = rows.nth(before)
        code = row.get_attribute("data-code")
        link = row.locator("input.link").input_value()
        token = link.rstrip("/").split("/")[-1]
        assert link.startswith(srv.base_url) and len(token) > 20
        expect(row).to_contain_text("enrolled")

        # withdraw another participant with a reason and enrol a replacement (same Williams row)
        page.get_by_role("button", name="Enrol a participant").click()
        expect(rows).to_have_count(before + 2)
        other = rows.nth(before + 1)
        other_code = other.get_attribute("data-code")
        other_row = other.locator("td").nth(2).inner_text()
        other.get_by_role("button", name="Withdraw").click()
        page.get_by_label("Reason for the withdrawal").fill("did not show up")
        page.get_by_role("button", name="Confirm").click()
        other = page.locator(f"#participants tr[data-code='{other_code}']")
        expect(other).to_contain_text("withdrawn")
        other.get_by_role("button", name="Enrol a replacement").click()
        expect(rows).to_have_count(before + 3)
        expect(page.locator("#flash")).to_contain_text(f"replaces {other_code}")
        assert rows.nth(before + 2).locator("td").nth(2).inner_text() == other_row
        page.screenshot(path=shots / "03_study.png", full_page=True)

        # the participant consents, finishes familiarization and drives learning trial 1
        in_thread(walk_to_first_hall_trial, srv.base_url, token)  # (playwright owns this loop)
        driver, done = drive_in_background(srv.base_url, token, 0.5, 12.0)  # forward

        # watch the live session: frames of both views arrive and are drawn
        page.get_by_role("link", name="Live monitor").first.click()
        session_row = page.locator("#sessions tbody tr", has_text=code)
        expect(session_row).to_be_visible(timeout=15_000)
        session_row.get_by_role("button", name="Watch").click()
        monitor = page.locator("section.monitor", has_text=code)
        expect(monitor.locator("[data-field=socket]")).to_have_text("connected")
        counter = monitor.locator("[data-field=frames]")
        page.wait_for_function(
            "el => Number(el.dataset.camera || 0) >= 10 && Number(el.dataset.map || 0) >= 3",
            arg=counter.element_handle(),
            timeout=20_000,
        )
        expect(monitor.locator("[data-field=status]")).to_have_text("running")
        expect(monitor.locator("[data-field=clock]")).not_to_have_text("–")
        expect(monitor.locator("[data-field=trial]")).to_contain_text("learning 1/12")
        expect(session_row).to_contain_text("connected")
        # the server's load: one session, its tick lag over the last second
        expect(page.locator("#server-load")).to_contain_text("1 live session on")
        expect(page.locator("#server-load")).to_contain_text(re.compile(r"tick lag p99 [\d.]+ ms"))
        page.wait_for_timeout(1500)
        page.screenshot(path=shots / "04_live.png", full_page=True)
        monitor.get_by_role("button", name="Stop watching").click()
        expect(monitor).to_have_count(0)
        assert done.wait(30)
        assert driver.stats.frames >= 10  # the participant's own stream ran meanwhile

        # invalidate the completed familiarization trial with a reason
        page.get_by_role("link", name="Studies").click()
        page.get_by_role("link", name="demo: multimodal shared autonomy (paper)").click()
        page.get_by_role("link", name=code).click()
        fam = page.locator("#trials tbody tr[data-status=completed]").first
        uid = fam.get_attribute("data-uid")
        # how close to real time it ran (sim seconds per wall second), stored by the shard
        expect(fam).to_contain_text(re.compile(r"\d\.\d\d×"))
        fam.get_by_role("button", name="Invalidate").click()
        dialog = page.locator("dialog.reason-dialog")
        expect(dialog).to_be_visible()
        page.get_by_label("Why does this trial not count?").fill("participant was interrupted")
        page.screenshot(path=shots / "05_invalidate.png")
        dialog.get_by_role("button", name="Confirm").click()
        invalidated = page.locator(f"#trials tr[data-uid='{uid}']")
        expect(invalidated).to_have_attribute("data-status", "invalidated")
        expect(invalidated).to_contain_text("participant was interrupted")
        page.get_by_label("New interview note").fill("Said the bars were easy to follow.")
        page.get_by_role("button", name="Add note").click()
        expect(page.locator("ol.notes")).to_contain_text("bars were easy")
        page.screenshot(path=shots / "06_participant.png", full_page=True)

        # replay the learning trial that was driven (it has recorded samples)
        replay_link = page.locator("#trials a", has_text="Replay").first
        if replay_link.count():
            replay_link.click()
            expect(page.locator("#replay-readout")).to_contain_text("t =")
            page.locator("#replay-slider").focus()
            page.keyboard.press("End")
            expect(page.locator("#replay-slider")).not_to_have_value("0")
            page.get_by_role("button", name=re.compile(r"^Go to start at ")).click()
            expect(page.locator("#replay-slider")).to_have_value("0")
            page.keyboard.press("End")
            page.screenshot(path=shots / "07_replay.png", full_page=True)
            page.go_back()

        # download the export
        page.get_by_role("link", name="Studies").click()
        page.get_by_role("link", name="demo: multimodal shared autonomy (paper)").click()
        with page.expect_download() as dl:
            page.get_by_role("button", name="Download export (zip)").click()
        path = tmp_path / dl.value.suggested_filename
        dl.value.save_as(path)
        expect(page.locator("#flash")).to_contain_text("Export downloaded")
        with zipfile.ZipFile(path) as zf:
            assert "README.md" in zf.namelist()
            trials = list(csv.DictReader(io.TextIOWrapper(zf.open("trials.csv"), "utf-8")))
        mine = next(t for t in trials if t["trial_uid"] == uid)
        assert mine["status"] == "invalidated"
        assert mine["status_reason"] == "participant was interrupted"
        assert any(int(t["samples"]) > 0 for t in trials if t["participant"] == code)

        # the audit log shows the enrolment, the invalidation and the export
        page.get_by_role("link", name="Audit log").click()
        expect(page.locator("#chain")).to_contain_text("intact")
        for action in ("export", "trial_invalidate", "participant_enrol", "note_add"):
            expect(page.locator(f"#audit tr[data-action={action}]").first).to_be_visible()
        page.screenshot(path=shots / "08_audit.png", full_page=True)

        # results page renders (no testing data yet in the demo study)
        page.get_by_role("link", name="Studies").click()
        page.locator("table.data a", has_text="Results").first.click()
        expect(page.get_by_role("heading", name="Results:")).to_be_visible(timeout=20_000)
        expect(page.locator("#no-results")).to_contain_text("No results yet")
        page.screenshot(path=shots / "09_results.png", full_page=True)

        # log out: the dashboard is back at the login
        page.get_by_role("button", name="Log out").click()
        expect(page.get_by_role("heading", name="Experimenter login")).to_be_visible()
        browser.close()
    assert not errors, errors
