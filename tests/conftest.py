"""Shared fixtures: migrated databases on SQLite (temp file) and PostgreSQL.

PostgreSQL: a uniquely named database is created on the server at SOCNAV_TEST_PG_URL
(default postgresql+psycopg://postgres@127.0.0.1:5432/test) for each test session and dropped
after it, so parallel runs never collide. Tests using `db_url` run on both backends; the
PostgreSQL half is marked `postgres` and skipped when the server is unreachable.
"""

from __future__ import annotations

import os
import secrets
from collections.abc import Iterator

import pytest

PG_ADMIN_URL = os.environ.get(
    "SOCNAV_TEST_PG_URL", "postgresql+psycopg://postgres@127.0.0.1:5432/test"
)


def _pg_conninfo(url: str, dbname: str | None = None) -> str:
    from sqlalchemy.engine import make_url

    u = make_url(url)
    if dbname:
        u = u.set(database=dbname)
    return u.set(drivername="postgresql").render_as_string(hide_password=False)


class PgDatabases:
    """Creates and finally drops uniquely named PostgreSQL databases."""

    def __init__(self, admin_url: str) -> None:
        self.admin_url = admin_url
        self.created: list[str] = []
        self.error: str | None = None
        try:
            import psycopg

            with psycopg.connect(_pg_conninfo(admin_url), connect_timeout=3) as c:
                c.execute("SELECT 1")
        except Exception as e:  # unreachable server: the postgres tests skip
            self.error = f"PostgreSQL not reachable at {admin_url}: {e}"

    def create(self) -> str:
        import psycopg

        if self.error:
            pytest.skip(self.error)
        name = f"socnav_test_{os.getpid()}_{secrets.token_hex(4)}"
        with psycopg.connect(_pg_conninfo(self.admin_url), autocommit=True) as c:
            c.execute(f'CREATE DATABASE "{name}"')
        self.created.append(name)
        from sqlalchemy.engine import make_url

        return make_url(self.admin_url).set(database=name).render_as_string(hide_password=False)

    def drop_all(self) -> None:
        import psycopg

        if self.error or not self.created:
            return
        with psycopg.connect(_pg_conninfo(self.admin_url), autocommit=True) as c:
            for name in self.created:
                c.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')
        self.created.clear()


@pytest.fixture(scope="session")
def pg_databases() -> Iterator[PgDatabases]:
    dbs = PgDatabases(PG_ADMIN_URL)
    yield dbs
    dbs.drop_all()


@pytest.fixture
def empty_db_url(request, tmp_path, pg_databases) -> str:
    """A URL of an empty database (no tables); parametrize with backend via `backend`."""
    backend = getattr(request, "param", "sqlite")
    if backend == "sqlite":
        return f"sqlite:///{tmp_path / 'empty.db'}"
    return pg_databases.create()


@pytest.fixture(
    scope="session", params=["sqlite", pytest.param("postgres", marks=pytest.mark.postgres)]
)
def db_url(request, tmp_path_factory, pg_databases) -> str:
    """A migrated database shared by the session's tests (they use unique names)."""
    from server.db.engine import upgrade

    if request.param == "sqlite":
        url = f"sqlite:///{tmp_path_factory.mktemp('db') / 'socnav.db'}"
    else:
        url = pg_databases.create()
    upgrade(url)
    return url


@pytest.fixture(scope="session")
def engine(db_url):
    from server.db.engine import make_engine

    eng = make_engine(db_url)
    yield eng
    eng.dispose()


@pytest.fixture(scope="session")
def sessions(engine):
    from server.db.engine import make_sessionmaker

    return make_sessionmaker(engine)


# ---------------------------------------------------------------- the study API


TEST_SECRET = "test-secret-key-0123456789"


@pytest.fixture(scope="session")
def study_app(db_url, engine, sessions):
    """The participant and admin routers on the session's database (no live runtime)."""
    from fastapi import FastAPI

    from server.api import admin, participant
    from server.settings import Settings
    from server.study.store import DbTrialStore

    app = FastAPI()
    app.state.settings = Settings(database_url=db_url, secret_key=TEST_SECRET, public_url=None)
    app.state.sessionmaker = sessions
    app.state.trial_store = DbTrialStore(engine, sessions)
    app.include_router(participant.router)
    app.include_router(admin.router)
    return app


@pytest.fixture(scope="session")
def store(study_app):
    return study_app.state.trial_store


@pytest.fixture
def client(study_app):
    from fastapi.testclient import TestClient

    with TestClient(study_app) as c:
        yield c


def make_user(sessions, password: str = "correct horse battery") -> str:
    """A new experimenter with a unique name; returns the username."""
    from server.auth import hash_password
    from server.db.models import ExperimenterUser

    name = f"exp-{secrets.token_hex(4)}"
    with sessions() as db:
        db.add(ExperimenterUser(username=name, password_hash=hash_password(password)))
        db.commit()
    return name


def login(app, username: str, password: str = "correct horse battery"):
    """A TestClient logged in as `username`, sending the CSRF header (caller closes it)."""
    from fastapi.testclient import TestClient

    c = TestClient(app)
    r = c.post("/api/admin/login", json={"username": username, "password": password})
    assert r.status_code == 200, r.text
    c.headers["X-CSRF-Token"] = r.json()["csrf_token"]
    c.username = username
    return c


@pytest.fixture(scope="session")
def admin_session(study_app, sessions):
    """One experimenter logged in once per test session (argon2 is deliberately slow)."""
    c = login(study_app, make_user(sessions))
    yield c
    c.close()


@pytest.fixture
def admin(study_app, admin_session):
    """A client with the session experimenter's cookies and CSRF header."""
    from fastapi.testclient import TestClient

    with TestClient(study_app) as c:
        for name in ("socnav_session", "socnav_csrf"):
            c.cookies.set(name, admin_session.cookies.get(name))
        c.headers["X-CSRF-Token"] = admin_session.headers["X-CSRF-Token"]
        c.username = admin_session.username
        yield c


@pytest.fixture
def demo_config():
    from server.study.config import load_demo_config

    return load_demo_config().model_dump(mode="json")


@pytest.fixture
def study(admin, demo_config):
    """A fresh study (demo config) created through the admin API."""
    r = admin.post(
        "/api/admin/studies", json={"name": f"study-{secrets.token_hex(4)}", "config": demo_config}
    )
    assert r.status_code == 201, r.text
    return r.json()


@pytest.fixture
def enrol(admin):
    """enrol(study_id) -> the enrolment JSON (code, token, link, williams_row, ...)."""

    def _enrol(study_id: int) -> dict:
        r = admin.post(f"/api/admin/studies/{study_id}/participants")
        assert r.status_code == 201, r.text
        return r.json()

    return _enrol
