"""The experimenter dashboard's fixes of issue 17 (points 9 and 11), in Chromium against a real
`socnav serve` process whose database holds a study of 5 finished participants (walked
through the protocol by the service layer, tests/dashboard_data.py) and one testing trial
recorded from a real simulated episode (its crowd, groups, cues and camera view are real):

- the participants table fits 1366 px and scrolls inside its card at 390 px; a finished
  participant shows every step done;
- the live monitor shows one trial clock (the telemetry's) in the list, the telemetry and on
  the map;
- the results page says it is drawing the figure and when that failed; warns that Friedman's
  p values come from too few participants; draws box plots of every objective measure and the
  trajectories per condition;
- the replay colours pedestrians by walking group, draws their velocities and the shown cues,
  and plays the participant's camera view drawn on the server;
- the study page shows the Williams row counts and asks before closing an unbalanced study.

SOCNAV_SCREENSHOTS=DIR keeps a screenshot of every page type at 1366x768 and 390x844.
"""

from __future__ import annotations

import os
import re
import shutil
from pathlib import Path

import pytest
from dashboard_data import make_study, populate

from tests.browser import CHROMIUM, launch_chromium

pytestmark = [
    pytest.mark.browser,
    pytest.mark.slow,
    pytest.mark.skipif(not shutil.which(CHROMIUM), reason="needs Debian's Chromium"),
]

N_PARTICIPANTS = 5
RECORDED_TICKS = 360
DRIFT_RADPS = 0.5
WIDE = {"width": 1366, "height": 768}
NARROW = {"width": 390, "height": 844}


def record_episode(sessions, study_id: int, condition: str) -> str:
    """Replace the samples of the first participant's first testing trial of `condition` with
    the ticks of a real simulated episode of that trial (its layout, scenario and seed, the
    built-in path-following operator veering left, the assistant deciding every tick); its
    uid."""
    from sqlalchemy import delete, select

    from server.db.models import Participant, Sample, Trial
    from server.study import service
    from server.study.store import sample_row
    from server.trial.episode import Episode
    from server.trial.sample import TickSample
    from sim.layout import load_layout
    from sim.operators.scripted import PathOperator
    from sim.state import Command

    with sessions() as db:
        p = db.scalars(
            select(Participant)
            .where(Participant.study_id == study_id)
            .order_by(Participant.enrolment_index)
        ).first()
        t = db.scalars(
            select(Trial)
            .where(
                Trial.participant_id == p.id,
                Trial.phase == "testing",
                Trial.condition == condition,
            )
            .order_by(Trial.index)
        ).first()
        cfg = service.study_config(p.study)
        lay = load_layout(t.layout)
        path = PathOperator(lay)

        def drifting(state):  # follows the shortest path but veers left: the assistant disagrees
            c = path.command(state)
            return Command(c.v_mps, c.omega_radps + DRIFT_RADPS)

        ep = Episode(lay, t.scenario, t.seed, params=cfg.assist_params, operator=drifting)
        ep.start()
        rows = []
        for _ in range(RECORDED_TICKS):
            st = ep.step(ep.u_op)
            sample = TickSample.of(
                ep.tick, st.t_s, st.state, st.u_op, st.decision, cfg.condition(condition),
                st.nearest_clearance_m,
            )  # fmt: skip
            rows.append(sample_row(t.id, sample))
            if st.ended:
                break
        db.execute(delete(Sample).where(Sample.trial_id == t.id))
        db.execute(Sample.__table__.insert(), rows)
        db.commit()
        return t.uid


def enrol_others(sessions, study_id: int) -> None:
    """Three more participants as a study under way has them: one through learning and now on
    a break before testing (row 5), one withdrawn with a reason (row 0, not counted), one only
    enrolled (row 1). The Williams rows are then used 1/2/1/1/1/1."""
    from server.db.models import Study
    from server.study import protocol, service

    with sessions() as db:
        study = db.get(Study, study_id)
        p = service.enrol(db, study)
        service.give_consent(db, p, None)
        db.flush()
        for step in service.participant_plan(p):
            if isinstance(step, protocol.TrialSlot) and step.phase != "testing":
                t = service.latest_attempts(db, p)[(step.phase, step.index)]
                service.start_trial(db, t.uid)
                service.finish_trial(db, t.uid, {"trial_time_s": 40.0})
                db.flush()
        service.start_break(db, p)
        gone = service.enrol(db, study)
        gone.status, gone.withdraw_reason = "withdrawn", "did not show up on the day"
        service.enrol(db, study)
        db.commit()


@pytest.fixture(scope="module")
def served():
    """(server, study id, replay uid): a real server over a populated database."""
    from server.db.engine import make_engine, make_sessionmaker
    from server.pilot.clients import ServerProcess

    with ServerProcess(shards=1) as srv:
        engine = make_engine(srv.database_url)
        sessions = make_sessionmaker(engine)
        sid = make_study(sessions, "ux study")
        populate(sessions, sid, N_PARTICIPANTS, seed=17)
        enrol_others(sessions, sid)
        uids = {
            c: record_episode(sessions, sid, c) for c in ("MC", "H", "V-T", "V-B", "HV-T", "HV-B")
        }
        uid = uids["V-T"]
        engine.dispose()
        yield srv, sid, uid


@pytest.fixture(scope="module")
def browser():
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        b = launch_chromium(pw)
        yield b
        b.close()


SHOTS = os.environ.get("SOCNAV_SCREENSHOTS")


def shoot(page, name: str) -> None:
    """docs/screens-style screenshot admin-<name>-<w>x<h>.jpg (JPEG q80) when asked for."""
    if not SHOTS:
        return
    vp = page.viewport_size
    out = Path(SHOTS)
    out.mkdir(parents=True, exist_ok=True)
    page.screenshot(
        path=out / f"admin-{name}-{vp['width']}x{vp['height']}.jpg", type="jpeg", quality=80
    )


def logged_in(browser, srv, viewport=WIDE):
    from playwright.sync_api import expect

    expect.set_options(timeout=20_000)  # a shared 2-core machine answers slowly at times
    page = browser.new_page(viewport=viewport)
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.on("console", lambda m: "Content Security Policy" in m.text and errors.append(m.text))
    page.goto(f"{srv.base_url}/admin/")
    expect(page.get_by_label("Username")).to_be_visible()
    shoot(page, "login")
    page.get_by_label("Username").fill(srv.login[0])
    page.get_by_label("Password").fill(srv.login[1])
    page.get_by_label("Password").press("Enter")
    # argon2 on a busy 2-core machine can take seconds
    expect(page.get_by_role("heading", name="Studies")).to_be_visible(timeout=30_000)
    page.errors = errors
    return page


def overflow_px(page) -> int:
    """How far the page is wider than the window (px; 0 when nothing scrolls sideways)."""
    return page.evaluate("document.documentElement.scrollWidth - window.innerWidth")


@pytest.mark.parametrize("viewport", [WIDE, NARROW], ids=["1366", "390"])
def test_participant_table_fits_and_a_finished_participant_is_done(served, browser, viewport):
    from playwright.sync_api import expect

    srv, sid, _ = served
    page = logged_in(browser, srv, viewport)
    shoot(page, "studies")
    page.goto(f"{srv.base_url}/admin/#/study/{sid}")
    table = page.locator("#participants")
    expect(table.locator("tbody tr[data-code]")).to_have_count(N_PARTICIPANTS + 3)
    expect(table).to_contain_text("on a break")
    assert overflow_px(page) <= 0, "the page scrolls sideways"
    if viewport is WIDE:  # the whole table is visible without scrolling its card
        assert table.evaluate("t => t.scrollWidth <= t.parentElement.clientWidth + 1")
    else:  # it scrolls inside its card
        assert table.evaluate("t => t.parentElement.scrollWidth > t.parentElement.clientWidth")
    finished = table.locator("tbody tr", has=page.locator(".status-completed")).locator(".progress")
    expect(finished).to_have_count(N_PARTICIPANTS)
    for progress in finished.all():
        assert progress.get_attribute("data-done") == progress.get_attribute("data-steps")
        expect(progress).to_contain_text("finished")
    shoot(page, "study")
    page.evaluate("document.querySelector('#participants').scrollIntoView()")
    shoot(page, "participants")
    page.locator("#participants tbody tr[data-code] a").first.click()
    expect(page.locator("#trials")).to_be_visible()
    assert overflow_px(page) <= 0
    shoot(page, "participant")
    page.get_by_role("link", name="Audit log").click()
    expect(page.locator("#chain")).to_contain_text("intact")
    assert overflow_px(page) <= 0
    shoot(page, "audit")
    page.close()
    assert not page.errors, page.errors


def test_the_study_page_plots_power_per_measure(served, browser):
    from playwright.sync_api import expect

    srv, sid, _ = served
    page = logged_in(browser, srv)
    api = page.request.get(f"{srv.base_url}/api/admin/studies/{sid}/results/power").json()
    page.goto(f"{srv.base_url}/admin/#/study/{sid}")
    power = page.locator("#power")
    expect(power).not_to_have_attribute("aria-busy", "true")
    curves = power.locator("svg g.curve")
    expect(curves).to_have_count(len(api["measures"]))
    assert len(api["measures"]) >= 4
    for m in api["measures"]:
        item = power.locator(f"li[data-measure={m['measure']}]")
        reached = next((n for n, p in zip(api["sizes"], m["power"], strict=True) if p >= 0.8), None)
        expect(item).to_contain_text(
            f"0.8 from n = {reached}" if reached else f"below 0.8 up to n = {api['sizes'][-1]}"
        )
        expect(item).to_contain_text(f"from {m['participants']} participants")
    assert curves.filter(has=page.locator("polyline")).count() == len(api["measures"])
    # fewer participants than one Williams design: the page says the curves are optimistic
    assert api["design_participants"] > N_PARTICIPANTS
    expect(page.locator("#power-warning")).to_contain_text("optimistic")
    page.locator("#power").scroll_into_view_if_needed()
    shoot(page, "study-power")
    page.close()
    assert not page.errors, page.errors


def test_counterbalancing_rows_and_closing_unbalanced_asks(served, browser):
    from playwright.sync_api import expect

    srv, sid, _ = served
    page = logged_in(browser, srv)
    page.goto(f"{srv.base_url}/admin/#/study/{sid}")
    msg = page.locator("#balance-message")
    expect(msg).to_contain_text("rows used 1/2/1/1/1/1")
    expect(msg).to_contain_text("Unbalanced")
    expect(page.locator("#williams-rows tbody tr")).to_have_count(6)
    expect(page.locator("#williams-rows tr.short")).to_have_count(5)
    page.get_by_role("button", name="Close the study").click()
    dialog = page.locator("dialog.reason-dialog")
    expect(dialog).to_contain_text("rows used 1/2/1/1/1/1")
    expect(dialog).to_contain_text("rows 0, 2, 3, 4, 5 have fewer participants")
    dialog.get_by_role("button", name="Cancel").click()
    expect(page.get_by_role("button", name="Close the study")).to_be_visible()
    expect(page.locator("#enrol-btn")).to_be_enabled()
    page.get_by_role("button", name="Close the study").click()
    page.get_by_role("button", name="Close it unbalanced").click()
    expect(page.locator("#closed-note")).to_contain_text("no more enrolments")
    expect(page.locator("#enrol-btn")).to_be_disabled()
    page.get_by_role("link", name="Audit log").click()
    entry = page.locator("#audit tr[data-action=study_close]")
    expect(entry).to_contain_text('"rows_used":[1,2,1,1,1,1]')
    page.close()
    assert not page.errors, page.errors


def test_results_progress_warning_boxplots_and_trajectories(served, browser):
    from playwright.sync_api import expect

    srv, sid, _ = served
    page = logged_in(browser, srv)
    held = []
    page.route(re.compile(r".*/results/figure\.svg.*"), lambda route: held.append(route))
    page.goto(f"{srv.base_url}/admin/#/results/{sid}")
    status = page.locator("#figure-status")
    expect(status).to_contain_text("Drawing the figure", timeout=60_000)
    warning = page.locator("#friedman-warning")
    expect(warning).to_contain_text(f"n = {N_PARTICIPANTS}")
    expect(warning).to_contain_text("from n = 6")
    # box plots: every objective measure, a box per condition
    boxes = page.locator("svg.boxplot")
    expect(boxes.first).to_be_visible(timeout=60_000)
    assert boxes.count() >= 5
    for m in ("intimate_intrusions", "personal_intrusions", "path_length_m", "trial_time_s"):
        expect(page.locator(f"svg.boxplot[data-measure={m}] g.box")).to_have_count(6)
    expect(page.locator("svg.boxplot[data-measure=mean_disagreement] g.box")).to_have_count(5)
    # trajectories: a canvas per condition and hall, every analysed trial drawn
    paths = page.locator("canvas.paths")
    expect(paths.first).to_be_visible(timeout=60_000)
    drawn = sum(int(c.get_attribute("data-paths")) for c in paths.all())
    assert drawn == N_PARTICIPANTS * 18
    assert held, "the figure request was held while the page said it was drawing it"
    held.pop(0).continue_()
    expect(page.locator("#preference-figure")).to_be_visible(timeout=60_000)
    expect(status).to_be_hidden()
    shoot(page, "results")
    page.evaluate("document.querySelector('#box-h').scrollIntoView()")
    shoot(page, "results-boxplots")
    page.evaluate("document.querySelector('#paths-h').scrollIntoView()")
    shoot(page, "results-trajectories")
    # a figure that fails says so
    page.unroute(re.compile(r".*/results/figure\.svg.*"))
    page.route(
        re.compile(r".*/results/figure\.svg.*"), lambda route: route.fulfill(status=500, body="")
    )
    page.locator("#criterion").select_option(index=0)
    expect(status).to_contain_text("could not be drawn")
    page.close()
    assert not page.errors, page.errors


def test_replay_groups_velocities_cues_and_camera(served, browser):
    from playwright.sync_api import expect

    srv, _, uid = served
    page = logged_in(browser, srv)
    page.goto(f"{srv.base_url}/admin/#/replay/{uid}")
    expect(page.locator("#replay-readout")).to_contain_text(
        "cues shown: predicted path", timeout=60_000
    )
    data = page.evaluate(f"fetch('/api/admin/trials/{uid}/replay').then(r => r.json())")
    groups = {g for g in data["ped_group"] if g >= 0}
    assert groups, "the recorded crowd has walking groups"
    assert len(data["samples"]["ped_vel"][0]) == len(data["samples"]["peds"][0])
    assert data["cues"] == ["footprint", "guidance_path", "operator_path", "speed"]
    expect(page.locator(".legend")).to_contain_text(f"({len(groups)} in this trial)")
    # the map shows a group colour and the green predicted path
    colours = page.evaluate(
        """() => {
          const c = document.querySelector('canvas.topdown');
          const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
          const near = (i, r, g, b) =>
            Math.abs(d[i] - r) < 6 && Math.abs(d[i + 1] - g) < 6 && Math.abs(d[i + 2] - b) < 6;
          let group = 0, green = 0;
          for (let i = 0; i < d.length; i += 4) {
            if (near(i, 0xe0, 0x67, 0x2b)) group++;
            if (d[i + 1] > 120 && d[i] < 90 && d[i + 2] < 110 && d[i + 1] - d[i] > 50) green++;
          }
          return {group, green};
        }"""
    )
    assert colours["group"] > 0 and colours["green"] > 0, colours
    # at a tick where the guidance was shown, the map draws it (red)
    shown = next(i for i, g in enumerate(data["samples"]["guidance_path"]) if g)
    page.evaluate(
        """i => { const s = document.querySelector('#replay-slider');
        s.value = i; s.dispatchEvent(new Event('input')); }""",
        shown,
    )
    expect(page.locator("#replay-readout")).to_contain_text(
        f"tick {data['samples']['tick'][shown]} "
    )
    red = page.evaluate(
        """() => { const c = document.querySelector('canvas.topdown');
        const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
        let n = 0;
        for (let i = 0; i < d.length; i += 4) if (d[i] > 180 && d[i + 1] < 90 && d[i + 2] < 90) n++;
        return n; }"""
    )
    assert red > 20, red
    page.locator("#replay-slider").press("Home")
    # the camera view: the server draws the participant's frame of the current tick
    drawn = """t => { const i = document.querySelector('#replay-camera');
        return i.complete && i.naturalWidth >= 320 && i.dataset.tick === String(t); }"""
    page.wait_for_function(drawn, arg=data["samples"]["tick"][0], timeout=60_000)
    page.locator("#replay-slider").focus()
    page.keyboard.press("End")
    last = str(data["samples"]["tick"][-1])
    page.wait_for_function(drawn, arg=int(last), timeout=60_000)
    expect(page.locator("#camera-status")).to_contain_text(f"tick {last}")
    shoot(page, "replay")
    # playing walks the camera view along
    page.locator("#replay-slider").press("Home")
    page.get_by_role("button", name="Play").click()
    page.wait_for_function(
        "t => Number(document.querySelector('#replay-camera').dataset.tick) > t",
        arg=data["samples"]["tick"][0],
        timeout=60_000,
    )
    page.close()
    assert not page.errors, page.errors


def test_live_monitor_has_one_trial_clock(served, browser):
    from playwright.sync_api import expect

    from server.pilot.clients import walk_to_first_hall_trial
    from tests.test_dashboard_browser import drive_in_background, in_thread

    srv, sid, _ = served
    page = logged_in(browser, srv)
    page.goto(f"{srv.base_url}/admin/#/study/{sid}")
    # a participant of the demo protocol (without its minimum practice) drives learning trial 1
    with srv.experimenter() as ex:
        hall = ex.hall_study_id()
    page.goto(f"{srv.base_url}/admin/#/study/{hall}")
    # the hall study's page, not the one before it (a hash change renders asynchronously)
    expect(page.get_by_role("heading", level=1)).to_contain_text("without minimum practice")
    page.get_by_role("button", name="Enrol a participant").click()
    expect(page.locator("#flash")).to_contain_text("Enrolled")
    row = page.locator("#participants tbody tr[data-code]").last
    code = row.get_attribute("data-code")
    token = row.locator("input.link").input_value().rstrip("/").split("/")[-1]
    in_thread(walk_to_first_hall_trial, srv.base_url, token)
    _, done = drive_in_background(srv.base_url, token, 0.4, 25.0)
    page.get_by_role("link", name="Live monitor").first.click()
    session_row = page.locator("#sessions tbody tr", has_text=code)
    expect(session_row).to_be_visible(timeout=20_000)
    session_row.get_by_role("button", name="Watch").click()
    monitor = page.locator("section.monitor", has_text=code)
    page.wait_for_function(
        "el => Number(el.dataset.map || 0) >= 3",
        arg=monitor.locator("[data-field=frames]").element_handle(),
        timeout=30_000,
    )
    # the list, the telemetry and the map show the same trial clock, and it runs
    same = """([code]) => {
      const has = (el) => el.textContent.includes(code);
      const row = [...document.querySelectorAll('#sessions tbody tr')].find(has);
      const mon = [...document.querySelectorAll('section.monitor')].find(has);
      if (!row || !mon) return null;
      const list = row.querySelector('td.clock').textContent;
      const tel = mon.querySelector('[data-field=clock]').textContent;
      const map = mon.querySelector('[data-field=map-clock]').textContent;
      const ok = list === tel && tel === map && /^\\d+\\.\\d s$/.test(tel);
      return ok && parseFloat(tel) > 0.5 ? tel : null;
    }"""
    first = float(page.wait_for_function(same, arg=[code], timeout=30_000).json_value()[:-2])
    # the level the session's camera stream is sent at (server.live.streamrate)
    expect(monitor.locator("[data-field=stream]")).to_contain_text(
        re.compile(r"\d+ fps / quality \d+")
    )
    later = (
        f"([code]) => {{ const v = ({same})([code]); return v && parseFloat(v) >= {first + 2.5}; }}"
    )
    page.wait_for_function(  # across refreshes of the list (every 2 s) it still agrees
        later,
        arg=[code],
        timeout=30_000,
    )
    shoot(page, "live")
    monitor.locator("[data-field=stream]").scroll_into_view_if_needed()
    shoot(page, "live-measures")
    page.set_viewport_size(NARROW)  # the monitor on a phone: nothing scrolls sideways
    monitor.scroll_into_view_if_needed()
    page.wait_for_function(same, arg=[code], timeout=30_000)
    assert overflow_px(page) <= 0, "the live monitor scrolls sideways at 390 px"
    shoot(page, "live")
    assert done.wait(60)
    page.close()
    assert not page.errors, page.errors


@pytest.mark.parametrize("name", ["results", "replay"])
def test_narrow_screens(served, browser, name):
    """The results and replay pages at 390 px: nothing scrolls sideways (the other page types
    are checked at 390 px above; screenshots when asked)."""
    from playwright.sync_api import expect

    srv, sid, uid = served
    page = logged_in(browser, srv, NARROW)
    route = {"results": f"#/results/{sid}", "replay": f"#/replay/{uid}"}[name]
    page.goto(f"{srv.base_url}/admin/{route}")
    ready = {"results": "svg.boxplot", "replay": "#replay-camera[data-tick]"}
    expect(page.locator(ready[name]).first).to_be_visible(timeout=60_000)
    assert overflow_px(page) <= 0, f"{name} scrolls sideways at 390 px"
    shoot(page, name)
    if name == "results":
        page.evaluate("document.querySelector('#box-h').scrollIntoView()")
        shoot(page, "results-boxplots")
        page.evaluate("document.querySelector('#paths-h').scrollIntoView()")
        shoot(page, "results-trajectories")
    if name == "replay":
        page.evaluate("document.querySelector('#replay-camera').scrollIntoView()")
        shoot(page, "replay-camera")
    page.close()
    assert not page.errors, page.errors
