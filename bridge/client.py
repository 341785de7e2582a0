"""The websocket client of the device channel: sends device state, receives ticks; reconnects.

One connection at a time to `/ws/device/{token}`. On connect it sends `hello`, then `state`
messages at `send_hz` from the force loop's latest output, and stores every `tick`/`config`
in the `SetpointBox`. Any transport error or close calls `box.transport_lost()` at once (the
force loop cuts force at its next iteration) and the client reconnects with exponential
backoff and jitter. Compression is off: the messages are tiny and latency matters.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import random
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from urllib.parse import quote, urlsplit, urlunsplit

from websockets.asyncio.client import ClientConnection, connect
from websockets.exceptions import InvalidStatus, WebSocketException

from bridge.forceloop import LoopOutput, SetpointBox
from bridge.protocol import (
    DeviceHello,
    DeviceState,
    ProtocolError,
    ServerConfig,
    ServerError,
    ServerTick,
    encode,
    parse_server_message,
)

log = logging.getLogger("bridge.client")

CLOSE_UNKNOWN_TOKEN = 4404
"""Websocket close code of the server for a token it does not know."""


def device_url(server: str, token: str) -> str:
    """ws(s)://host:port/ws/device/{token} from an http(s):// or ws(s):// server URL."""
    parts = urlsplit(server if "://" in server else "http://" + server)
    scheme = {"http": "ws", "https": "wss", "ws": "ws", "wss": "wss"}.get(parts.scheme)
    if scheme is None or not parts.netloc:
        raise ValueError(f"server: not an http(s) or ws(s) URL: {server!r}")
    path = parts.path.rstrip("/") + "/ws/device/" + quote(token, safe="")
    return urlunsplit((scheme, parts.netloc, path, "", ""))


@dataclass(slots=True)
class Backoff:
    """Exponential backoff with +-20 % jitter: initial_s, doubling up to max_s."""

    initial_s: float = 0.2
    max_s: float = 5.0
    _next: float = field(default=0.0, init=False)

    def reset(self) -> None:
        self._next = 0.0

    def saturate(self) -> None:
        """Retry slowly from now on (e.g. the server does not know the token)."""
        self._next = self.max_s

    def next_delay(self) -> float:
        self._next = self.initial_s if self._next == 0.0 else min(self.max_s, self._next * 2.0)
        return self._next * random.uniform(0.8, 1.2)


@dataclass(slots=True)
class ClientStats:
    """Counters for the status line."""

    connected: bool = False
    connects: int = 0
    disconnects: int = 0
    ticks: int = 0
    states_sent: int = 0
    errors_from_server: int = 0
    last_error: str = ""
    last_server_error: str = ""


class BridgeClient:
    """Keeps the device channel up until `stop` is set."""

    def __init__(
        self,
        url: str,
        box: SetpointBox,
        output: Callable[[], LoopOutput],
        hello: DeviceHello,
        send_hz: float = 200.0,
        backoff: Backoff | None = None,
        open_timeout_s: float = 3.0,
    ) -> None:
        self.url = url
        self.box = box
        self.output = output
        self.hello = hello
        self.send_period_s = 1.0 / max(1.0, min(1000.0, send_hz))
        self.backoff = backoff or Backoff()
        self.open_timeout_s = open_timeout_s
        self.stats = ClientStats()
        self._seq = 0
        self.ws: ClientConnection | None = None

    def state_message(self) -> DeviceState:
        """The `state` message for the loop's latest output."""
        out = self.output()
        self._seq += 1
        return DeviceState(
            seq=self._seq,
            sent_s=time.time(),
            v_mps=out.v_mps,
            omega_radps=out.omega_radps,
            axes=out.handle.axes,
            buttons=out.handle.buttons,
            grip_presses=out.grip_presses,
            status=out.handle.status,
            ack_seq=out.ack_seq,
        )

    async def run(self, stop: asyncio.Event) -> None:
        """Connect, serve, reconnect with backoff; returns when `stop` is set."""
        while not stop.is_set():
            started = time.monotonic()
            try:
                await self._serve_once(stop)
            except (OSError, WebSocketException, TimeoutError, ValueError) as exc:
                self.stats.last_error = f"{type(exc).__name__}: {exc}"
                if isinstance(exc, InvalidStatus):
                    self.stats.last_error = f"server refused: HTTP {exc.response.status_code}"
                rcvd = getattr(exc, "rcvd", None)
                if rcvd is not None and rcvd.code == CLOSE_UNKNOWN_TOKEN:
                    self.stats.last_error = "server: unknown participant token (close 4404)"
                    self.backoff.saturate()
                log.info("device channel: %s", self.stats.last_error)
            finally:
                self.box.transport_lost()
                if self.stats.connected:
                    self.stats.disconnects += 1
                self.stats.connected = False
                self.ws = None
            if stop.is_set():
                break
            if time.monotonic() - started > 5.0:
                self.backoff.reset()
            delay = self.backoff.next_delay()
            with contextlib.suppress(asyncio.TimeoutError, TimeoutError):
                await asyncio.wait_for(stop.wait(), timeout=delay)

    async def _serve_once(self, stop: asyncio.Event) -> None:
        async with connect(
            self.url,
            compression=None,
            open_timeout=self.open_timeout_s,
            ping_interval=1.0,
            ping_timeout=2.0,
            close_timeout=0.5,
            max_size=2**16,
        ) as ws:
            self.ws = ws
            self.stats.connected = True
            self.stats.connects += 1
            await ws.send(encode(self.hello))
            recv = asyncio.create_task(self._receive(ws))
            send = asyncio.create_task(self._send(ws))
            stopper = asyncio.create_task(stop.wait())
            done, pending = await asyncio.wait(
                {recv, send, stopper}, return_when=asyncio.FIRST_COMPLETED
            )
            for task in pending:
                task.cancel()
            for task in pending:
                with contextlib.suppress(asyncio.CancelledError, Exception):
                    await task
            errors = [t.exception() for t in done if t is not stopper]
            for exc in errors:
                if exc is not None:
                    raise exc
            if recv in done:
                raise ConnectionError("server closed the device channel")

    async def _receive(self, ws: ClientConnection) -> None:
        async for raw in ws:
            now = time.monotonic()
            try:
                msg = parse_server_message(raw)
            except ProtocolError as exc:
                self.stats.last_error = f"bad message from server: {exc}"
                continue
            if isinstance(msg, ServerTick):
                self.box.set_tick(msg, now)
                self.stats.ticks += 1
                self.backoff.reset()
            elif isinstance(msg, ServerConfig):
                self.box.set_config(msg)
            elif isinstance(msg, ServerError):
                self.stats.errors_from_server += 1
                self.stats.last_server_error = f"{msg.field}: {msg.message}"

    async def _send(self, ws: ClientConnection) -> None:
        next_t = time.monotonic()
        while True:
            await ws.send(encode(self.state_message()))
            self.stats.states_sent += 1
            next_t += self.send_period_s
            delay = next_t - time.monotonic()
            if delay < -0.5:
                next_t = time.monotonic()
            await asyncio.sleep(max(0.0, delay))


def command_url(server: str, token: str) -> str:
    """http(s)://host:port/api/sessions/{token}/command from the server URL."""
    parts = urlsplit(server if "://" in server else "http://" + server)
    scheme = {"http": "http", "https": "https", "ws": "http", "wss": "https"}.get(parts.scheme)
    if scheme is None or not parts.netloc:
        raise ValueError(f"server: not an http(s) or ws(s) URL: {server!r}")
    path = parts.path.rstrip("/") + "/api/sessions/" + quote(token, safe="") + "/command"
    return urlunsplit((scheme, parts.netloc, path, "", ""))


class HttpBridgeClient(BridgeClient):
    """The HTTP variant of the device channel: POST a `state`, get the current `tick` back.

    For networks where websockets do not pass. One keep-alive connection; a request every
    1/send_hz s (the setpoint is only as fresh as the last response, so use 60-120 Hz). A
    failed request cuts force (`transport_lost`) and backs off like the websocket client; the
    server sends no `config` over HTTP, so the bridge renders the server's own setpoint.
    """

    async def run(self, stop: asyncio.Event) -> None:
        import httpx

        async with httpx.AsyncClient(timeout=self.open_timeout_s) as http:
            while not stop.is_set():
                try:
                    await self._serve_http(http, stop)
                except (httpx.HTTPError, ProtocolError, OSError) as exc:
                    self.stats.last_error = f"{type(exc).__name__}: {exc}"
                finally:
                    self.box.transport_lost()
                    if self.stats.connected:
                        self.stats.disconnects += 1
                    self.stats.connected = False
                if stop.is_set():
                    break
                with contextlib.suppress(asyncio.TimeoutError, TimeoutError):
                    await asyncio.wait_for(stop.wait(), timeout=self.backoff.next_delay())

    async def _serve_http(self, http, stop: asyncio.Event) -> None:
        next_t = time.monotonic()
        while not stop.is_set():
            r = await http.post(
                self.url,
                content=encode(self.state_message()),
                headers={"content-type": "application/json"},
            )
            self.stats.states_sent += 1
            if r.status_code == 404:
                self.stats.last_error = "server: unknown participant token (HTTP 404)"
                self.backoff.saturate()
                return
            if r.status_code == 422:
                err = parse_server_message(r.content)
                self.stats.errors_from_server += 1
                if isinstance(err, ServerError):
                    self.stats.last_server_error = f"{err.field}: {err.message}"
            elif r.status_code != 200:
                raise ConnectionError(f"HTTP {r.status_code}")
            else:
                msg = parse_server_message(r.content)
                if isinstance(msg, ServerTick):
                    if not self.stats.connected:
                        self.stats.connected = True
                        self.stats.connects += 1
                    self.box.set_tick(msg, time.monotonic())
                    self.stats.ticks += 1
                    self.backoff.reset()
            next_t += self.send_period_s
            delay = next_t - time.monotonic()
            if delay < -0.5:
                next_t = time.monotonic()
            await asyncio.sleep(max(0.0, delay))
