"""web/participant/study.js in a real Chromium: keyboard-operable questionnaires and rankings."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.browser import launch_chromium

pytestmark = [pytest.mark.browser, pytest.mark.slow]

WEB = Path(__file__).resolve().parents[1] / "web"
ORIGIN = "http://study.test"
HARNESS = """<!doctype html><html lang="en"><body><main id="c"></main>
<script type="module">
import * as study from "/participant/study.js";
window.study = study;
window.submitted = [];
window.failNext = null;
window.submit = (p) => {
  window.submitted.push(p);
  if (window.failNext) { const e = new Error("bad"); e.detail = window.failNext;
    window.failNext = null; return Promise.reject(e); }
  return Promise.resolve({});
};
window.ready = true;
</script></body></html>"""

ITEMS = [
    {
        "id": "helpfulness",
        "text": "Helpful?",
        "low_label": "Strongly disagree",
        "high_label": "Strongly agree",
        "scale_min": 1,
        "scale_max": 7,
        "version": 1,
    },
    {
        "id": "ease_of_use",
        "text": "Easy?",
        "low_label": "Strongly disagree",
        "high_label": "Strongly agree",
        "scale_min": 1,
        "scale_max": 7,
        "version": 1,
    },
]
RANKING = {
    "id": "ranking:cooperation",
    "kind": "ranking",
    "criterion": "cooperation",
    "prompt": "Rank by cooperation",
    "initial_order": ["V-B", "H", "HV-T", "V-T", "HV-B"],
    "conditions": [{"id": c, "label": f"label {c}"} for c in ["V-B", "H", "HV-T", "V-T", "HV-B"]],
}


@pytest.fixture(scope="module")
def browser():
    if not Path("/usr/bin/chromium").exists():
        pytest.skip("needs /usr/bin/chromium")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = launch_chromium(p)
        yield b
        b.close()


@pytest.fixture
def page(browser):
    page = browser.new_page()

    def serve(route):
        path = route.request.url.removeprefix(ORIGIN)
        if path in ("/", "/index.html"):
            return route.fulfill(body=HARNESS, content_type="text/html")
        f = (WEB / path.lstrip("/")).resolve()
        if WEB in f.parents and f.is_file():
            return route.fulfill(body=f.read_bytes(), content_type="text/javascript")
        return route.fulfill(status=404, body="")

    page.route(f"{ORIGIN}/**", serve)
    page.goto(f"{ORIGIN}/")
    page.wait_for_function("window.ready === true")
    yield page
    page.close()


def render(page, fn: str, step: dict) -> None:
    page.evaluate(f"s => window.study.{fn}(document.getElementById('c'), s, window.submit)", step)


def submitted(page) -> list:
    return page.evaluate("window.submitted")


def test_questionnaire_by_keyboard_nothing_preselected_all_required(page):
    step = {
        "id": "questionnaire:0",
        "kind": "questionnaire",
        "form": "post_block",
        "block": 0,
        "condition": "H",
        "items": ITEMS,
    }
    render(page, "renderQuestionnaire", step)
    assert page.locator("fieldset").count() == 2
    assert page.locator("fieldset legend").all_inner_texts() == ["Helpful?", "Easy?"]
    assert page.locator("input[type=radio]").count() == 14
    assert page.locator("input[type=radio]:checked").count() == 0
    page.get_by_role("button", name="Continue").click()
    assert submitted(page) == []
    assert "answer every question" in page.get_by_role("alert").inner_text()
    # keyboard only: the first group got focus; Space picks, arrows move the choice
    assert page.evaluate("document.activeElement.name") == "q-helpfulness"
    page.keyboard.press("Space")
    page.keyboard.press("ArrowRight")
    page.keyboard.press("ArrowRight")  # 3
    page.keyboard.press("Tab")  # next group
    page.keyboard.press("Space")  # 1
    page.keyboard.press("Tab")  # the button
    page.evaluate("window.failNext = [{loc: ['body', 'answers', 'ease_of_use'], msg: 'nope'}]")
    page.keyboard.press("Enter")
    page.wait_for_function("window.submitted.length === 1")
    assert "answers.ease_of_use: nope" in page.get_by_role("alert").inner_text()
    page.get_by_role("button", name="Continue").click()  # retry after the error
    page.wait_for_function("window.submitted.length === 2")
    first, second = submitted(page)
    assert first["answers"] == {"helpfulness": 3, "ease_of_use": 1}
    assert first == second  # same submission_id: the retry is idempotent on the server
    assert first["step_id"] == "questionnaire:0" and first["submission_id"]


def test_ranking_buttons_keyboard_and_drag(page):
    render(page, "renderRanking", RANKING)
    items = page.locator("li.ranking-item")

    def order():
        return items.evaluate_all("els => els.map(e => e.dataset.condition)")

    assert order() == RANKING["initial_order"]
    page.get_by_role("button", name="Move label V-B down").click()
    assert order() == ["H", "V-B", "HV-T", "V-T", "HV-B"]
    # focus follows the moved entry's button, so repeated presses keep moving it
    page.keyboard.press("Enter")
    assert order() == ["H", "HV-T", "V-B", "V-T", "HV-B"]
    assert page.get_by_role("button", name="Move label H up").is_disabled()
    items.nth(4).focus()  # HV-B
    page.keyboard.press("Alt+ArrowUp")
    page.keyboard.press("Alt+ArrowUp")
    assert order() == ["H", "HV-T", "HV-B", "V-B", "V-T"]
    assert "place 3 of 5" in page.locator("[aria-live=polite]").inner_text()
    items.nth(4).drag_to(items.nth(0))
    assert order() == ["V-T", "H", "HV-T", "HV-B", "V-B"]
    page.get_by_role("button", name="Confirm this ranking").click()
    page.wait_for_function("window.submitted.length === 1")
    (p,) = submitted(page)
    assert p["order"] == ["V-T", "H", "HV-T", "HV-B", "V-B"]
    assert p["step_id"] == "ranking:cooperation"


def test_consent_requires_the_box(page):
    render(
        page,
        "renderConsent",
        {
            "id": "consent",
            "kind": "consent",
            "title": "Consent",
            "text": "Para one.\n\nPara <b>two</b>.",
        },
    )
    assert page.locator(".consent-text p").count() == 2
    assert page.locator(".consent-text b").count() == 0  # text, never HTML
    page.get_by_role("button", name="Continue").click()
    assert submitted(page) == []
    page.get_by_role("checkbox").check()
    page.get_by_role("button", name="Continue").click()
    page.wait_for_function("window.submitted.length === 1")
    assert submitted(page)[0]["agree"] is True
    json.dumps(submitted(page))


def test_break_and_done(page):
    render(
        page,
        "renderBreak",
        {
            "id": "break",
            "kind": "break",
            "next": {"kind": "trial", "phase": "learning", "index": 2, "total": 12},
        },
    )
    assert "learning trial 3 of 12" in page.inner_text("main")
    page.get_by_role("button", name="Resume").click()
    page.wait_for_function("window.submitted.length === 1")
    render(page, "renderDone", {"id": "done", "kind": "done"})
    assert "Thank you" in page.inner_text("h1")


def test_post_step_maps_kinds_to_endpoints_and_surfaces_errors(page):
    calls = []

    def api(route):
        req = route.request
        calls.append((req.method, req.url.removeprefix(ORIGIN), req.post_data))
        if req.url.endswith("/questionnaire"):
            body = {"detail": [{"loc": ["body", "answers", "x"], "msg": "must be 1-7"}]}
            return route.fulfill(status=422, body=json.dumps(body), content_type="application/json")
        return route.fulfill(
            body=json.dumps({"step": {"kind": "done"}}), content_type="application/json"
        )

    page.route(f"{ORIGIN}/api/**", api)
    got = page.evaluate("""async () => {
        const s = window.study;
        const kinds = ["consent", "questionnaire", "ranking", "break", "trial", "done"]
            .map(k => s.endpointFor(k));
        const ok = await s.postStep("t/k", {kind: "break"}, {});
        let err = null;
        try { await s.postStep("tok", {kind: "questionnaire"}, {answers: {x: 9}}); }
        catch (e) { err = {status: e.status, detail: e.detail}; }
        return {kinds, ok, err};
    }""")
    assert got["kinds"] == ["consent", "questionnaire", "ranking", "resume", None, None]
    assert got["ok"] == {"step": {"kind": "done"}}
    assert got["err"]["status"] == 422 and got["err"]["detail"][0]["loc"][-1] == "x"
    assert calls[0][:2] == ("POST", "/api/p/t%2Fk/resume")  # the token is escaped
    assert json.loads(calls[1][2]) == {"answers": {"x": 9}}


def test_live_region_is_visually_hidden_and_missing_answers_marked(page):
    render(page, "renderRanking", RANKING)
    box = page.locator("[aria-live=polite]").bounding_box()
    assert box is None or (box["width"] <= 1 and box["height"] <= 1)
    step = {
        "id": "questionnaire:0",
        "kind": "questionnaire",
        "form": "post_block",
        "block": 0,
        "condition": None,
        "items": ITEMS,
    }
    render(page, "renderQuestionnaire", step)
    page.get_by_role("radio", name="2").first.check()
    page.get_by_role("button", name="Continue").click()
    assert page.locator("fieldset.missing").count() == 1
    assert page.locator("fieldset[aria-invalid=true] legend").inner_text() == "Easy?"
