"""Routes of live sessions and the pages that serve them.

- `GET /p/{token}`: the participant page (the token is the participant's access token);
  `GET /admin/`: the experimenter dashboard.
- `WS /ws/session/{token}`: frames + telemetry out, commands and control in
  (server.live.protocol).
- `WS /ws/device/{token}`: the joystick bridge (bridge.protocol);
  `POST /api/sessions/{token}/command`: one device `state` in, the current `tick` out.
- `GET /api/health`: whether the server can take participants (no login; for load balancers
  and scripts).
- `GET /api/live/stats`: shard load, restarts and tick lag (the dashboard and benchmarks;
  login required).
- `GET /api/admin/live/sessions`, `WS /ws/admin/monitor/{participant_id}`: the experimenter's
  view of the live sessions (login required; a monitor closes when its experimenter logs out,
  here at once, on another server within MONITOR_RECHECK_S).
- `POST /api/admin/live/{participant_id}/force-override`: let the participant's loaded haptic
  trial start without a force device, with a reason (audit log and trial event).

Every websocket handshake that carries an Origin header (every browser's does) must come from
this server's own origin or SOCNAV_PUBLIC_URL's, else it is refused (close 4403), so another
site cannot open a participant's or an experimenter's socket with their cookies. The
channels' loops are server.live.sockets'; here are who may connect and the study's data the
dashboard joins in (participant ids and codes).
"""

from __future__ import annotations

import asyncio
import contextlib
from typing import Annotated, Any
from urllib.parse import urlsplit

from fastapi import APIRouter, Depends, Request, WebSocket
from fastapi.responses import FileResponse, JSONResponse, RedirectResponse
from pydantic import BaseModel, Field
from sqlalchemy import select

from bridge.protocol import DeviceState, ServerError, ServerTick
from server.api.deps import (
    MAX_ROW_ID,
    CurrentUser,
    DbSession,
    RowId,
    current_user,
    limit_body,
    session_user,
    token_shaped,
    writes,
)
from server.api.schemas import ForceOverrideOut, RequestBody, errors
from server.auth import SESSION_COOKIE
from server.db.models import Participant
from server.live import sockets
from server.live.protocol import MAX_MESSAGE_BYTES
from server.live.runtime import LiveRuntime
from server.settings import WEB_DIR

router = APIRouter()

MONITOR_RECHECK_S = 5.0
"""How often an open monitor re-checks its experimenter's login (logout elsewhere, expiry)."""


def get_runtime(request: Request) -> LiveRuntime:
    """The app's live runtime."""
    return request.app.state.runtime


Runtime = Annotated[LiveRuntime, Depends(get_runtime)]


@router.get("/", include_in_schema=False)
def root() -> RedirectResponse:
    return RedirectResponse("/admin/")


@router.get("/admin/", include_in_schema=False)
def admin_page() -> FileResponse:
    return FileResponse(WEB_DIR / "admin" / "index.html")


@router.get("/p/{token}", include_in_schema=False)
def participant_page(token: str) -> FileResponse:
    return FileResponse(WEB_DIR / "participant" / "index.html")


class ShardLoad(BaseModel):
    """One shard's load over its last second (absent until its first report)."""

    index: int
    pid: int | None = Field(description="the shard's process id (None before it starts)")
    sessions: int
    restarts: int = Field(description="shards of this index that died and were replaced")
    warm: bool | None = None
    ticks: int | None = None
    tick_lag_ms_p50: float | None = None
    tick_lag_ms_p99: float | None = None
    tick_lag_ms_max: float | None = None
    render_ms_median: float | None = None
    recorder_failures: int | None = None
    lag_hist: list[int] | None = None
    """Cumulative tick-lag histogram, 0.1 ms bins (with `histogram=true`)."""


class LiveStats(BaseModel):
    """Live sessions of this server and the load of its shards."""

    sessions: int
    shard_restarts: int = Field(description="shard processes that died and were replaced")
    shards: list[ShardLoad]


class Health(BaseModel):
    """Whether the server can take participants."""

    ready: bool = Field(description="every shard process runs with its layouts loaded")


@router.get("/api/health", responses=errors(400))
def health(runtime: Runtime) -> Health:
    return Health(ready=runtime.warm())


@router.get(
    "/api/live/stats",
    response_model=LiveStats,
    response_model_exclude_unset=True,
    dependencies=[Depends(current_user)],
    responses=errors(400, 401),
)
def live_stats(runtime: Runtime, histogram: bool = False) -> dict[str, Any]:
    """Sessions per shard, shard restarts and tick lag (`histogram=true` adds the cumulative
    lag histogram)."""
    return runtime.stats(with_histogram=histogram)


class LiveTrialView(BaseModel):
    """The trial a live session has loaded."""

    uid: str
    phase: str
    index: int
    total: int
    block: int | None
    condition: str
    layout: str
    scenario: str


class LiveSessionView(BaseModel):
    """One live session as the dashboard's monitor list shows it."""

    participant_id: int | None
    participant_code: str | None
    status: str
    """none, loading, ready, running, paused, finishing or finished."""
    trial: LiveTrialView | None
    trial_clock_s: float
    telemetry: dict[str, Any]
    """The latest `telemetry` message (server.live.protocol), {} before the first."""
    browser_connected: bool
    device_connected: bool
    device_status: str | None
    device: str | None = Field(default=None, description="the bridge's driver (its `hello`)")
    device_name: str | None = None
    force_device: bool = Field(
        default=False, description="a device that renders force is on the device websocket"
    )
    force_override: dict[str, Any] | None = Field(
        default=None,
        description="the experimenter's override of the loaded trial {uid, reason, by}",
    )
    force_blocked: bool = Field(
        default=False,
        description="the loaded haptic trial may not start: no force device and no override",
    )
    client: dict[str, Any] | None = Field(
        default=None, description="the page's last `stats`: fps, latency_ms, frame_age_ms, at_s"
    )


class ForceOverrideIn(RequestBody):
    reason: str = Field(min_length=1, max_length=2000)


def origin_allowed(ws: WebSocket) -> bool:
    """The handshake has no Origin (not a browser) or comes from this server's origin (the
    Host it asked for, which TrustedHostMiddleware vouches for) or SOCNAV_PUBLIC_URL's."""
    origin = ws.headers.get("origin")
    if origin is None:
        return True
    parts = urlsplit(origin.lower())
    if parts.scheme not in ("http", "https") or not parts.netloc:
        return False  # "null" (a sandboxed frame, a file), or not an origin at all
    host = (ws.headers.get("host") or "").lower()
    public = ws.app.state.settings.public_url
    own = urlsplit(public.lower()) if public else None
    return parts.netloc == host or (own is not None and parts[:2] == own[:2])


async def _refuse(ws: WebSocket, code: int, reason: str) -> None:
    """Accept, then close with an application code the page can tell apart (a refused
    handshake reaches a browser's script only as 1006)."""
    await ws.accept()
    await ws.close(code, reason)


async def _participant_socket(ws: WebSocket, token: str) -> bool:
    """Accept a participant's socket; False (closed) for a foreign origin or a token that
    cannot be one."""
    if not origin_allowed(ws):
        await _refuse(ws, sockets.CLOSE_FOREIGN_ORIGIN, "foreign origin")
        return False
    if not token_shaped(token):
        await _refuse(ws, sockets.CLOSE_UNKNOWN_TOKEN, "unknown participant")
        return False
    await ws.accept()
    return True


@router.websocket("/ws/session/{token}")
async def session_socket(ws: WebSocket, token: str) -> None:
    if await _participant_socket(ws, token):
        await sockets.serve_session(ws.app.state.runtime, ws, token)


@router.websocket("/ws/device/{token}")
async def device_socket(ws: WebSocket, token: str) -> None:
    if await _participant_socket(ws, token):
        await sockets.serve_device(ws.app.state.runtime, ws, token)


@router.post(
    "/api/sessions/{token}/command",
    response_model=ServerTick,
    openapi_extra={
        "requestBody": {
            "required": True,
            "description": "a device `state` (bridge.protocol; `type` may be left out)",
            "content": {"application/json": {"schema": DeviceState.model_json_schema()}},
        }
    },
    responses={
        **errors(400, 404, 413, _404="unknown participant link (the token)"),
        422: {"model": ServerError, "description": "a field is bad (named in `field`)"},
    },
)
async def post_command(token: str, request: Request, runtime: Runtime) -> JSONResponse:
    """One device `state` (bridge.protocol) in; the session's current `tick` out."""
    if not token_shaped(token):
        return JSONResponse({"detail": [sockets.UNKNOWN_TOKEN]}, status_code=404)
    body = await request.body()
    if len(body) > MAX_MESSAGE_BYTES:
        msg = f"body larger than {MAX_MESSAGE_BYTES} bytes"
        detail = [{"loc": ["body"], "msg": msg, "type": "too_large"}]
        return JSONResponse({"detail": detail}, status_code=413)
    status, content = await sockets.post_device_state(runtime, token, body)
    return JSONResponse(content, status_code=status)


def _admin_user_id(ws: WebSocket) -> int | None:
    """The logged-in experimenter of a websocket handshake (its session cookie), else None."""
    with ws.app.state.sessionmaker() as db:
        found = session_user(db, ws.app.state.settings.secret_key, ws.cookies.get(SESSION_COOKIE))
        return found[0].id if found is not None else None


def _participant_token(ws: WebSocket, participant_id: int) -> str | None:
    return _participant_token_of(ws.app.state, participant_id)


@router.get(
    "/api/admin/live/sessions",
    dependencies=[Depends(current_user)],
    response_model=list[LiveSessionView],
    responses=errors(400, 401),
)
def live_sessions(runtime: Runtime, db: DbSession) -> list[dict[str, Any]]:
    """Every live session with its trial, clock, connection state and latest telemetry."""
    sessions = runtime.overview()
    tokens = [s["token"] for s in sessions]
    who: dict[str, tuple[int, str]] = {}
    if tokens:
        rows = db.execute(
            select(Participant.token, Participant.id, Participant.code).where(
                Participant.token.in_(tokens)
            )
        )
        who = {t: (i, c) for t, i, c in rows}
    out = []
    for s in sessions:
        pid, code = who.get(s.pop("token"), (None, None))
        out.append({"participant_id": pid, "participant_code": code, **s})
    return out


@router.post(
    "/api/admin/live/{participant_id}/force-override",
    dependencies=[Depends(limit_body), *writes],
    responses=errors(
        400,
        401,
        403,
        404,
        409,
        413,
        _409="no haptic trial of this participant waits in a live session on this server",
    ),
)
async def force_override(
    participant_id: RowId,
    body: ForceOverrideIn,
    request: Request,
    runtime: Runtime,
    user: CurrentUser,
) -> ForceOverrideOut:
    """Let the participant's loaded haptic trial start without a force device (this attempt
    only). The reason goes to the audit log (`trial_force_override`) and the trial's events
    (`force_override`); the trial's metrics then say `without_force`."""
    from fastapi import HTTPException

    from server.study import audit

    state = request.app.state
    token = await asyncio.to_thread(_participant_token_of, state, participant_id)
    if token is None:
        msg = "no such participant"
        detail = [{"loc": ["path", "participant_id"], "msg": msg, "type": "not_found"}]
        raise HTTPException(404, detail=detail)
    sess = runtime.sessions.get(token)
    actor = f"user:{user.username}"
    try:
        if sess is None:
            raise ValueError("the participant has no live session on this server")
        uid = runtime.override_force(sess, body.reason, actor)
    except ValueError as exc:
        detail = [{"loc": ["path", "participant_id"], "msg": str(exc), "type": "conflict"}]
        raise HTTPException(409, detail=detail) from None

    def record() -> None:
        with state.sessionmaker() as db:
            audit.append(db, actor, "trial_force_override", f"trial:{uid}", {"reason": body.reason})
            db.commit()

    await asyncio.to_thread(record)
    return ForceOverrideOut(uid=uid, reason=body.reason, by=actor)


def _participant_token_of(state: Any, participant_id: int) -> str | None:
    if not 1 <= participant_id <= MAX_ROW_ID:
        return None
    with state.sessionmaker() as db:
        p = db.get(Participant, participant_id)
        return p.token if p is not None else None


@router.websocket("/ws/admin/monitor/{participant_id}")
async def monitor_socket(ws: WebSocket, participant_id: int) -> None:
    """An experimenter watches a participant: telemetry, camera frames and the map view."""
    if not origin_allowed(ws):
        await _refuse(ws, sockets.CLOSE_FOREIGN_ORIGIN, "foreign origin")
        return
    await ws.accept()
    user_id = await asyncio.to_thread(_admin_user_id, ws)
    if user_id is None:
        await ws.close(sockets.CLOSE_LOGIN_REQUIRED, "login required")
        return
    token = await asyncio.to_thread(_participant_token, ws, participant_id)
    if token is None:
        await ws.close(sockets.CLOSE_UNKNOWN_TOKEN, "unknown participant")
        return
    recheck = asyncio.ensure_future(_close_when_logged_out(ws, user_id))
    try:
        await sockets.serve_monitor(ws.app.state.runtime, ws, token, user_id)
    finally:
        recheck.cancel()


async def _close_when_logged_out(ws: WebSocket, user_id: int) -> None:
    """Close the monitor once its experimenter's login has ended (a logout on any server,
    the session's expiry, the account disabled)."""
    while True:
        await asyncio.sleep(MONITOR_RECHECK_S)
        if await asyncio.to_thread(_admin_user_id, ws) != user_id:
            with contextlib.suppress(Exception):
                await ws.close(sockets.CLOSE_LOGIN_REQUIRED, "logged out")
            return
