"""Experimenter authentication: argon2 password hashes, HMAC-signed session cookies, CSRF tokens.

The session cookie is `base64url(json payload) + "." + base64url(hmac_sha256(secret, payload))`
with the payload {"u": user id, "e": the user's session epoch, "s": a random session id,
"x": expiry (unix s)}; logging out increments the epoch, voiding every cookie issued before.
CSRF is a double-submit token: the `socnav_csrf` cookie (readable by the page) must equal the
`X-CSRF-Token` header and be the HMAC of the session id, so another site can neither read nor
forge it.
"""

from __future__ import annotations

import base64
import hashlib
import hmac
import json
import secrets
import time
from dataclasses import dataclass

from argon2 import PasswordHasher
from argon2.exceptions import InvalidHashError, VerificationError, VerifyMismatchError

SESSION_COOKIE = "socnav_session"
CSRF_COOKIE = "socnav_csrf"
CSRF_HEADER = "X-CSRF-Token"
SESSION_TTL_S = 12 * 3600

_hasher = PasswordHasher()


def hash_password(password: str) -> str:
    """An argon2id hash of `password`."""
    return _hasher.hash(password)


def verify_password(password_hash: str, password: str) -> bool:
    """True when `password` matches the hash (never raises on a bad hash)."""
    try:
        return _hasher.verify(password_hash, password)
    except (VerifyMismatchError, VerificationError, InvalidHashError):
        return False


def _b64(data: bytes) -> str:
    return base64.urlsafe_b64encode(data).rstrip(b"=").decode()


def _unb64(text: str) -> bytes:
    return base64.urlsafe_b64decode(text + "=" * (-len(text) % 4))


def _sign(secret: str, purpose: str, data: bytes) -> bytes:
    return hmac.new(secret.encode(), purpose.encode() + b"\0" + data, hashlib.sha256).digest()


@dataclass(frozen=True, slots=True)
class SessionClaims:
    user_id: int
    epoch: int
    session_id: str
    expires_at: float


def make_session_cookie(secret: str, user_id: int, epoch: int, ttl_s: float = SESSION_TTL_S):
    """(cookie value, claims) for a new session of `user_id`."""
    claims = SessionClaims(user_id, epoch, secrets.token_urlsafe(16), time.time() + ttl_s)
    payload = json.dumps(
        {"u": claims.user_id, "e": claims.epoch, "s": claims.session_id, "x": claims.expires_at},
        separators=(",", ":"),
    ).encode()
    return f"{_b64(payload)}.{_b64(_sign(secret, 'session', payload))}", claims


def read_session_cookie(secret: str, value: str | None) -> SessionClaims | None:
    """The claims of a valid, unexpired cookie, else None."""
    if not value or value.count(".") != 1 or len(value) > 1024:
        return None
    body, sig = value.split(".")
    try:
        payload = _unb64(body)
        if not hmac.compare_digest(_unb64(sig), _sign(secret, "session", payload)):
            return None
        d = json.loads(payload)
        claims = SessionClaims(int(d["u"]), int(d["e"]), str(d["s"]), float(d["x"]))
    except (ValueError, KeyError, TypeError):
        return None
    return claims if claims.expires_at > time.time() else None


def csrf_token(secret: str, session_id: str) -> str:
    """The CSRF token bound to a session."""
    return _b64(_sign(secret, "csrf", session_id.encode()))


def csrf_ok(secret: str, session_id: str, cookie: str | None, header: str | None) -> bool:
    """Double-submit check: header == cookie == the session's token."""
    if not cookie or not header:
        return False
    want = csrf_token(secret, session_id)
    return hmac.compare_digest(cookie, header) and hmac.compare_digest(header, want)
