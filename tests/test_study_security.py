"""Admin routes refuse without login, CSRF is enforced, a token reaches only its own data."""

import re

import pytest

from server.api import admin as admin_api

ADMIN_ROUTES = [
    (method, route.path)
    for route in admin_api.router.routes
    for method in sorted(route.methods)
    if route.path != "/api/admin/login"
]


def _concrete(path: str) -> str:
    return re.sub(r"\{[^}]+\}", lambda m: "abc" if m.group(0) == "{uid}" else "1", path)


def test_every_admin_route_is_listed():
    assert len(ADMIN_ROUTES) >= 18


@pytest.mark.parametrize(("method", "path"), ADMIN_ROUTES)
def test_admin_route_refuses_without_login(client, method, path):
    r = client.request(method, _concrete(path), json={})
    assert r.status_code == 401, (method, path, r.text)


def test_forged_or_expired_cookie_refused(client, admin):
    good = admin.cookies.get("socnav_session")
    body, sig = good.split(".")
    client.cookies.set(
        "socnav_session", body + "." + sig[:-2] + ("AA" if sig[-2:] != "AA" else "BB")
    )
    assert client.get("/api/admin/me").status_code == 401
    client.cookies.set("socnav_session", "garbage")
    assert client.get("/api/admin/me").status_code == 401
    from server.auth import make_session_cookie

    value, _ = make_session_cookie("another-secret-key", 1, 0)
    client.cookies.set("socnav_session", value)
    assert client.get("/api/admin/me").status_code == 401


def test_wrong_password_refused_and_audited(client, admin):
    r = client.post("/api/admin/login", json={"username": admin.username, "password": "nope-nope"})
    assert r.status_code == 401
    assert r.json()["detail"][0]["loc"] == ["body", "password"]
    r2 = client.post("/api/admin/login", json={"username": "no-such-user", "password": "x" * 9})
    assert r2.status_code == 401 and r2.json() == r.json()  # no hint which part was wrong
    entries = admin.get("/api/admin/audit").json()["entries"]
    assert any(e["action"] == "login_failed" for e in entries)


def test_csrf_enforced_on_state_changing_routes(admin, demo_config):
    body = {"name": "csrf-test", "config": demo_config}
    token = admin.headers.pop("X-CSRF-Token")
    r = admin.post("/api/admin/studies", json=body)
    assert r.status_code == 403 and r.json()["detail"][0]["loc"] == ["header", "X-CSRF-Token"]
    r = admin.post("/api/admin/studies", json=body, headers={"X-CSRF-Token": token[:-1] + "x"})
    assert r.status_code == 403
    # a cookie planted by another site does not help without the session's token
    admin.cookies.set("socnav_csrf", "planted")
    r = admin.post("/api/admin/studies", json=body, headers={"X-CSRF-Token": "planted"})
    assert r.status_code == 403
    admin.cookies.set("socnav_csrf", token)
    r = admin.post("/api/admin/studies", json=body, headers={"X-CSRF-Token": token})
    assert r.status_code == 201
    # reads need no CSRF token
    assert admin.get("/api/admin/studies").status_code == 200


def test_logout_voids_the_session(study_app, sessions, client):
    from conftest import login, make_user

    own = login(study_app, make_user(sessions))
    cookie = own.cookies.get("socnav_session")
    assert own.get("/api/admin/me").status_code == 200
    assert own.post("/api/admin/logout").status_code == 200
    assert own.get("/api/admin/me").status_code == 401
    client.cookies.set("socnav_session", cookie)  # a copy of the old cookie
    assert client.get("/api/admin/me").status_code == 401
    own.close()


def test_token_reaches_only_its_own_data(client, admin, study, enrol):
    a, b = enrol(study["id"]), enrol(study["id"])
    for p in (a, b):
        r = client.post(f"/api/p/{p['token']}/consent", json={"agree": True})
        assert r.status_code == 200
    sa = client.get(f"/api/p/{a['token']}/state").json()
    sb = client.get(f"/api/p/{b['token']}/state").json()
    assert sa["participant"]["code"] == a["code"] and sb["participant"]["code"] == b["code"]
    text = str(sa)
    assert b["code"] not in text and b["token"] not in text and sb["step"]["uid"] not in text
    # nothing in a participant's state reveals admin data
    for key in ("seed", "williams_row", "token", "study_id", "enrolment_index"):
        assert key not in str(sa["participant"])
    # unknown and truncated tokens
    assert client.get(f"/api/p/{a['token'][:-1]}/state").status_code == 404
    assert client.get("/api/p/x/state").status_code == 404
    assert client.post(f"/api/p/{'z' * 40}/consent", json={"agree": True}).status_code == 404
    # a participant token is no admin credential
    client.cookies.set("socnav_session", a["token"])
    assert client.get("/api/admin/studies").status_code == 401
