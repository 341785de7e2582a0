"""Seed the demo study (the paper's, server/study/demo_study.json), a demo experimenter and, when
the demo study has nobody yet, one demo participant.

Idempotent: a second run finds both and changes nothing. The demo password is derived from the
app's secret key, so `./socnav serve` can print the same login every time without storing it.
"""

from __future__ import annotations

import hashlib
import hmac
from dataclasses import dataclass

from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker

from server.auth import hash_password, verify_password
from server.db.models import ExperimenterUser, Study
from server.study import audit, service
from server.study.config import load_demo_config

DEMO_STUDY_NAME = "demo: multimodal shared autonomy (paper)"
DEMO_USERNAME = "demo"


@dataclass(frozen=True, slots=True)
class DemoInfo:
    study_id: int
    username: str
    password: str
    created: bool
    participant_links: list[str]
    """Paths "/p/{token}" of the demo study's participants who can still take part."""


def demo_password(secret_key: str) -> str:
    """The demo experimenter's password for this secret key."""
    return hmac.new(secret_key.encode(), b"socnav-demo-login", hashlib.sha256).hexdigest()[:12]


def seed_demo(sessions: sessionmaker[Session], secret_key: str) -> DemoInfo:
    """Create the demo study and experimenter if missing; return the login to print."""
    password = demo_password(secret_key)
    created = False
    with sessions() as db:
        study = db.scalar(
            select(Study).where(Study.name == DEMO_STUDY_NAME).order_by(Study.version.desc())
        )
        if study is None:
            study = Study(
                name=DEMO_STUDY_NAME, version=1, config=load_demo_config().model_dump(mode="json")
            )
            db.add(study)
            db.flush()
            audit.append(
                db,
                "system:seed",
                "study_create",
                f"study:{study.id}",
                {"name": study.name, "version": 1},
            )
            created = True
        user = db.scalar(select(ExperimenterUser).where(ExperimenterUser.username == DEMO_USERNAME))
        if user is None:
            db.add(ExperimenterUser(username=DEMO_USERNAME, password_hash=hash_password(password)))
            audit.append(db, "system:seed", "user_create", f"user:{DEMO_USERNAME}")
            created = True
        elif not verify_password(user.password_hash, password):
            user.password_hash = hash_password(password)  # the secret key changed
            audit.append(db, "system:seed", "user_password_reset", f"user:{DEMO_USERNAME}")
        if not study.participants:
            p = service.enrol(db, study)
            audit.append(
                db,
                "system:seed",
                "participant_enrol",
                f"participant:{p.id}",
                {"code": p.code, "williams_row": p.williams_row},
            )
            created = True
        db.commit()
        db.refresh(study)
        links = [
            f"/p/{p.token}"
            for p in sorted(study.participants, key=lambda p: p.id)
            if p.status in ("enrolled", "active")
        ]
        return DemoInfo(study.id, DEMO_USERNAME, password, created, links)
