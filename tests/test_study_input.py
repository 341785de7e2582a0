"""Bad input gets a 4xx naming the field and stores nothing; retries are idempotent."""

import pytest
from sqlalchemy import func, select
from study_walk import fast_forward, state

from server.db.models import Participant, QuestionnaireAnswer, Ranking, Trial


def _count(sessions, model, token):
    with sessions() as db:
        pid = db.scalar(select(Participant.id).where(Participant.token == token))
        return db.scalar(select(func.count()).select_from(model).where(model.participant_id == pid))


@pytest.fixture
def at_questionnaire(client, sessions, study, enrol):
    """A participant at the post-block questionnaire of their first block."""
    p = enrol(study["id"])
    fast_forward(sessions, p["token"], lambda s: s.id.startswith("questionnaire:"))
    return p["token"], state(client, p["token"])["step"]


def _post_q(client, token, step, answers, sid="sub-1"):
    return client.post(
        f"/api/p/{token}/questionnaire",
        json={"step_id": step["id"], "submission_id": sid, "answers": answers},
    )


def test_out_of_range_or_non_integer_likert(client, sessions, at_questionnaire):
    token, step = at_questionnaire
    first = step["items"][0]["id"]
    for bad in (0, 8, -1, 5.5, "5", None, True):
        answers = {i["id"]: 4 for i in step["items"]}
        answers[first] = bad
        r = _post_q(client, token, step, answers)
        assert r.status_code == 422, (bad, r.text)
        assert r.json()["detail"][0]["loc"][:3] == ["body", "answers", first]
    assert _count(sessions, QuestionnaireAnswer, token) == 0
    assert state(client, token)["step"]["id"] == step["id"]


def test_missing_and_unasked_items(client, sessions, at_questionnaire, demo_config):
    token, step = at_questionnaire
    answers = {i["id"]: 4 for i in step["items"]}
    last = step["items"][-1]["id"]
    del answers[last]
    r = _post_q(client, token, step, answers)
    assert r.status_code == 422
    assert r.json()["detail"][0]["loc"] == ["body", "answers", last]
    assert "required" in r.json()["detail"][0]["msg"]
    asked = {i["id"] for i in step["items"]}
    unasked = [q["id"] for q in demo_config["questionnaire"] if q["id"] not in asked]
    answers = {i["id"]: 4 for i in step["items"]}
    answers[unasked[0] if unasked else "no_such_item"] = 4
    r = _post_q(client, token, step, answers)
    assert r.status_code == 422
    assert r.json()["detail"][0]["loc"][:2] == ["body", "answers"]
    assert _count(sessions, QuestionnaireAnswer, token) == 0


def test_wrong_step_and_unknown_fields(client, sessions, at_questionnaire):
    token, step = at_questionnaire
    answers = {i["id"]: 4 for i in step["items"]}
    r = client.post(
        f"/api/p/{token}/questionnaire",
        json={"step_id": "questionnaire:5", "submission_id": "x", "answers": answers},
    )
    assert r.status_code == 409 and r.json()["detail"][0]["loc"] == ["body", "step_id"]
    r = client.post(
        f"/api/p/{token}/questionnaire",
        json={"step_id": step["id"], "submission_id": "x", "answers": answers, "extra": 1},
    )
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "extra"]
    r = client.post(
        f"/api/p/{token}/questionnaire",
        json={"step_id": step["id"], "submission_id": "bad id!", "answers": answers},
    )
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "submission_id"]
    assert _count(sessions, QuestionnaireAnswer, token) == 0


def test_questionnaire_retry_is_idempotent(client, sessions, at_questionnaire):
    token, step = at_questionnaire
    answers = {i["id"]: 3 for i in step["items"]}
    r1 = _post_q(client, token, step, answers, sid="same")
    n = _count(sessions, QuestionnaireAnswer, token)
    assert r1.status_code == 200 and n == 6
    r2 = _post_q(client, token, step, answers, sid="same")
    assert r2.status_code == 200 and r2.json() == r1.json()
    assert _count(sessions, QuestionnaireAnswer, token) == n
    # a second, different submission for the same (now past) step is refused
    r3 = _post_q(client, token, step, answers, sid="other")
    assert r3.status_code == 409
    assert _count(sessions, QuestionnaireAnswer, token) == n


def test_oversized_body_refused(client, at_questionnaire):
    token, step = at_questionnaire
    big = {
        "step_id": step["id"],
        "submission_id": "x",
        "answers": {"a" * 60: 1},
        "pad": "x" * 70_000,
    }
    r = client.post(f"/api/p/{token}/questionnaire", json=big)
    assert r.status_code == 413 and r.json()["detail"][0]["loc"] == ["body"]
    r = client.post(
        f"/api/p/{token}/questionnaire",
        content=(b'{"pad":"' + b"x" * 70_000 + b'"}'),
        headers={"content-type": "application/json", "transfer-encoding": "chunked"},
    )
    assert r.status_code in (413, 422)


def test_malformed_json(client, at_questionnaire):
    token, _ = at_questionnaire
    r = client.post(
        f"/api/p/{token}/questionnaire",
        content=b"{not json",
        headers={"content-type": "application/json"},
    )
    assert r.status_code == 422


@pytest.fixture
def at_ranking(client, sessions, study, enrol):
    p = enrol(study["id"])
    fast_forward(sessions, p["token"], lambda s: s.id.startswith("ranking:"))
    return p["token"], state(client, p["token"])["step"]


def _post_r(client, token, step, order, sid="r-1"):
    return client.post(
        f"/api/p/{token}/ranking",
        json={"step_id": step["id"], "submission_id": sid, "order": order},
    )


def test_ranking_bad_orders(client, sessions, at_ranking):
    token, step = at_ranking
    order = list(step["initial_order"])
    assert len(order) == 6
    cases = [
        (order[:-1], ["body", "order"], "missing"),
        ([*order[:-1], order[0]], ["body", "order", 5], "repeated"),
        ([*order[:-1], "XX"], ["body", "order", 5], "unknown"),
        ([*order, "XX"], ["body", "order", 6], "unknown"),
        ([], ["body", "order"], "at least"),
    ]
    for bad, loc, word in cases:
        r = _post_r(client, token, step, bad)
        assert r.status_code == 422, (bad, r.text)
        d = r.json()["detail"][0]
        assert d["loc"] == loc and word in d["msg"].lower(), d
    assert _count(sessions, Ranking, token) == 0
    r = _post_r(client, token, step, order)
    assert r.status_code == 200
    assert _count(sessions, Ranking, token) == 6
    assert _post_r(client, token, step, order).status_code == 200  # retry
    assert _count(sessions, Ranking, token) == 6
    assert r.json()["step"]["id"] == "ranking:intent_understanding"
    five = r.json()["step"]["initial_order"]
    assert sorted(five) == sorted(["H", "V-T", "V-B", "HV-T", "HV-B"])
    r = _post_r(client, token, r.json()["step"], [*five[:4], "MC"], sid="r-2")
    assert r.status_code == 422 and "unknown" in r.json()["detail"][0]["msg"]


def test_consent_retry_does_not_duplicate_trials(client, sessions, study, enrol):
    p = enrol(study["id"])
    for _ in range(3):
        r = client.post(f"/api/p/{p['token']}/consent", json={"agree": True, "submission_id": "c"})
        assert r.status_code == 200
    assert _count(sessions, Trial, p["token"]) == 31
    r = client.post(f"/api/p/{p['token']}/consent", json={"agree": False})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "agree"]


def test_bad_study_config_names_the_field(admin, demo_config):
    cfg = dict(demo_config)
    cfg["questionnaire"] = [dict(q) for q in cfg["questionnaire"]]
    cfg["questionnaire"][0]["applies_to"] = ["XYZ"]
    r = admin.post("/api/admin/studies", json={"name": "bad", "config": cfg})
    assert r.status_code == 422
    assert "XYZ" in r.json()["detail"][0]["msg"]
    cfg = dict(demo_config, haptic_gain_kp_n=-1)
    r = admin.post("/api/admin/studies", json={"name": "bad", "config": cfg})
    assert r.status_code == 422
    assert r.json()["detail"][0]["loc"] == ["body", "config", "haptic_gain_kp_n"]
    cfg = dict(demo_config, assistance={"no_such_param": 1})
    r = admin.post("/api/admin/studies", json={"name": "bad", "config": cfg})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"][:3] == [
        "body",
        "config",
        "assistance",
    ]
    cfg = dict(demo_config, learning_trials=7)
    r = admin.post("/api/admin/studies", json={"name": "bad", "config": cfg})
    assert r.status_code == 422 and "learning_trials" in r.json()["detail"][0]["msg"]


def test_concurrent_identical_submissions_store_one_answer_set(
    study_app, sessions, at_questionnaire
):
    from concurrent.futures import ThreadPoolExecutor

    from fastapi.testclient import TestClient

    token, step = at_questionnaire
    body = {
        "step_id": step["id"],
        "submission_id": "race",
        "answers": {i["id"]: 5 for i in step["items"]},
    }

    def post(_):
        with TestClient(study_app) as c:
            return c.post(f"/api/p/{token}/questionnaire", json=body).status_code

    with ThreadPoolExecutor(4) as ex:
        codes = list(ex.map(post, range(4)))
    assert codes == [200] * 4
    assert _count(sessions, QuestionnaireAnswer, token) == 6


def test_condition_hidden_when_the_study_says_so(admin, client, sessions, demo_config, enrol):
    r = admin.post(
        "/api/admin/studies",
        json={"name": "hidden", "config": dict(demo_config, show_condition_name=False)},
    )
    p = enrol(r.json()["id"])
    fast_forward(sessions, p["token"], lambda s: s.id == "testing:0")
    st = state(client, p["token"])["step"]
    assert st["kind"] == "trial" and st["condition"] is None
    fast_forward(sessions, p["token"], lambda s: s.id.startswith("questionnaire:"))
    assert state(client, p["token"])["step"]["condition"] is None


def test_request_guard_refuses_large_bodies_before_reading(study_app):
    import asyncio

    from server.api.edge import RequestGuardMiddleware

    reached = []

    async def app(scope, receive, send):
        msg = await receive()
        reached.append(len(msg["body"]))
        await send({"type": "http.response.start", "status": 200, "headers": []})
        await send({"type": "http.response.body", "body": b"ok"})

    mw = RequestGuardMiddleware(app, max_bytes=100)

    def call(chunks, headers=()):
        sent = []
        msgs = [
            {"type": "http.request", "body": c, "more_body": i < len(chunks) - 1}
            for i, c in enumerate(chunks)
        ]

        async def receive():
            return msgs.pop(0)

        async def send(m):
            sent.append(m)

        scope = {"type": "http", "path": "/api/x", "headers": list(headers)}
        asyncio.run(mw(scope, receive, send))
        return sent[0]["status"]

    assert call([b"x" * 50]) == 200 and reached == [50]
    assert call([b"x" * 60, b"x" * 60]) == 413  # streamed, no length declared
    assert call([b"x"], headers=[(b"content-length", b"1000")]) == 413
    assert reached == [50]  # the app never saw the refused bodies


def test_a_haptic_block_run_without_force_does_not_ask_about_the_force(
    client, sessions, study, enrol
):
    """After a haptic block whose trials ran without force (the experimenter's override), the
    questionnaire does not ask how well the forces could be anticipated: stored as missing."""
    from server.study import protocol, service

    haptic_q = lambda s: (  # noqa: E731
        isinstance(s, protocol.QuestionnaireStep) and s.condition in ("H", "HV-T", "HV-B")
    )
    p = enrol(study["id"])
    token = p["token"]

    def stop(step):
        if isinstance(step, protocol.TrialSlot) and step.phase == "testing":
            return step.condition in ("H", "HV-T", "HV-B") and step.index % 3 == 2
        return haptic_q(step)

    fast_forward(sessions, token, stop)
    with sessions() as db:  # the block's last trial ran without force
        participant = db.scalar(select(Participant).where(Participant.token == token))
        pid = participant.id
        t = service.compute_state(db, participant).trial
        t.metrics = {"without_force": True, "force_override": {"reason": "no Falcon"}}
        db.commit()
    fast_forward(sessions, token, haptic_q)
    step = state(client, token)["step"]
    asked = {i["id"] for i in step["items"]}
    assert "force_anticipation" not in asked
    assert {"ease_of_use", "intent_understanding", "cooperation"} <= asked
    r = _post_q(client, token, step, {i: 4 for i in asked})
    assert r.status_code == 200, r.text
    with sessions() as db:
        stored = dict(
            db.execute(
                select(QuestionnaireAnswer.item_id, QuestionnaireAnswer.value).where(
                    QuestionnaireAnswer.participant_id == pid,
                    QuestionnaireAnswer.step_id == step["id"],
                )
            ).all()
        )
    assert stored["force_anticipation"] is None and stored["ease_of_use"] == 4


def test_a_haptic_block_with_force_asks_about_the_force(client, sessions, study, enrol):
    from server.study import protocol

    p = enrol(study["id"])
    fast_forward(
        sessions,
        p["token"],
        lambda s: isinstance(s, protocol.QuestionnaireStep) and s.condition == "H",
    )
    asked = {i["id"] for i in state(client, p["token"])["step"]["items"]}
    assert "force_anticipation" in asked
