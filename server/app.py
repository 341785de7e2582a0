"""The FastAPI application factory.

Routers follow FastAPI's "bigger applications" layout: each module under server/api (and
server/live/routes.py for the websockets) exposes a `router`; shared dependencies live in
server/api/deps.py. Application-wide objects (database engine, trial store, live sessions)
are created in the lifespan and kept on `app.state`.
"""

from __future__ import annotations

import importlib
from contextlib import asynccontextmanager

from fastapi import FastAPI
from fastapi.staticfiles import StaticFiles

from server.settings import WEB_DIR, Settings, get_settings

ROUTER_MODULES = (
    "server.api.participant",
    "server.api.admin",
    "server.api.results",
    "server.live.routes",
)


def create_app(settings: Settings | None = None) -> FastAPI:
    """Build the app for `settings` (default: from the environment)."""
    settings = settings or get_settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        from server.live.runtime import LiveRuntime

        runtime = LiveRuntime.create(settings)
        app.state.runtime = runtime
        app.state.sessionmaker = runtime.sessionmaker
        app.state.trial_store = runtime.store
        await runtime.start()
        try:
            yield
        finally:
            await runtime.stop()

    from server.api.deps import BodyLimitMiddleware

    app = FastAPI(title="socnav-assist", lifespan=lifespan)
    app.state.settings = settings
    app.add_middleware(BodyLimitMiddleware)
    for name in ROUTER_MODULES:
        app.include_router(importlib.import_module(name).router)
    app.mount("/static", StaticFiles(directory=WEB_DIR), name="static")
    return app
