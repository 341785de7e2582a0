"""Per-websocket send queue in which control messages overtake frames.

One sender task per connection drains it: text (control, telemetry) first, then frames, so
a small message never waits behind more than the frame being written. Frames are already
bounded upstream by the credit window; `keep_latest` kinds (telemetry, device ticks) keep
only their newest message so a slow reader never builds a backlog.
"""

from __future__ import annotations

import asyncio
import json
import logging
import time
from collections import deque
from typing import Any

from fastapi import WebSocket
from starlette.websockets import WebSocketState

from server.live.protocol import stamp_send_time

log = logging.getLogger(__name__)


class Outbox:
    """Queue + sender task for one websocket."""

    def __init__(self, ws: WebSocket) -> None:
        self.ws = ws
        self._control: deque[str] = deque()
        self._latest: dict[str, str] = {}
        self._frames: deque[bytes] = deque()
        self._wake = asyncio.Event()
        self._task: asyncio.Task | None = None
        self.closed = False

    def start(self) -> None:
        self._task = asyncio.create_task(self._run())

    def json(self, obj: dict[str, Any], latest: str | None = None) -> None:
        """Queue a JSON text message; with `latest`, replace an unsent one of that kind."""
        text = json.dumps(obj, separators=(",", ":"))
        if latest is None:
            self._control.append(text)
        else:
            self._latest[latest] = text
        self._wake.set()

    def text(self, text: str, latest: str | None = None) -> None:
        if latest is None:
            self._control.append(text)
        else:
            self._latest[latest] = text
        self._wake.set()

    def frame(self, data: bytes) -> None:
        self._frames.append(data)
        self._wake.set()

    async def _run(self) -> None:
        ws = self.ws
        try:
            while not self.closed:
                await self._wake.wait()
                self._wake.clear()
                while self._control or self._latest or self._frames:
                    if ws.application_state != WebSocketState.CONNECTED:
                        return
                    if self._control:
                        await ws.send_text(self._control.popleft())
                    elif self._latest:
                        key = next(iter(self._latest))
                        await ws.send_text(self._latest.pop(key))
                    else:
                        data = self._frames.popleft()
                        await ws.send_bytes(stamp_send_time(data, time.time()))
        except Exception as exc:  # the connection went away; the receive loop handles it
            log.warning("outbox: sender ended: %r", exc)
            return
        finally:
            self.closed = True

    async def close(self) -> None:
        self.closed = True
        self._wake.set()
        if self._task is not None:
            self._task.cancel()
