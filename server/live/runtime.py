"""The web process's side of live sessions: shards, routing, trial lifecycle.

`LiveRuntime` owns the database engine, the trial store and the shard processes. For every
participant with a connection it keeps a `LiveSession`: which shard runs it, which trial is
loaded, and the outboxes of the browser and device websockets. Shard messages arrive through
a reader thread per shard pipe and are routed, on the event loop, to the sessions' outboxes.

Lifecycle of a trial: the browser connects -> the store says which trial is current -> the
shard loads it ("ready": people walk, the robot waits) -> start press -> "running" -> goal,
time limit or "ready" (familiarization) -> the shard flushes the samples and reports metrics ->
`store.finish_trial` -> the next trial is loaded, or the browser is told to fetch its next
protocol step. A dropped connection pauses the trial (robot stopped, event logged); if nobody
reconnects within `reconnect_grace_s`, the trial is marked interrupted and offered again.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import multiprocessing as mp
import threading
import time
import uuid
from dataclasses import dataclass, field
from typing import Any

from server.live.outbox import Outbox
from server.live.seam import TrialSpec
from server.live.shard import shard_main
from server.settings import Settings

log = logging.getLogger(__name__)


class ShardHandle:
    """A shard process and the web process's end of its pipe.

    A thread per shard does the blocking `recv` and hands each message to the event loop.
    (The pipe must stay in blocking mode: `loop.add_reader` would make it non-blocking under
    uvloop, and multiprocessing's framing then breaks on partial reads.)
    """

    def __init__(self, index: int, config: dict[str, Any]) -> None:
        ctx = mp.get_context("spawn")
        self.index = index
        self.conn, child = ctx.Pipe(duplex=True)
        # Not a daemon: a shard starts its own render process, which a daemonic process may
        # not. A shard ends on ("stop",) or when this end of the pipe closes (the web process
        # exited, however it did), and its render process ends with it the same way.
        self.process = ctx.Process(
            target=shard_main, args=(child, config), name=f"socnav-shard-{index}"
        )
        self.process.start()
        child.close()
        self.sessions = 0
        self.stats: dict[str, Any] = {}

    def send(self, msg: tuple) -> None:
        try:
            self.conn.send(msg)
        except (BrokenPipeError, OSError):
            log.error("shard %d is gone", self.index)

    def start_reader(self, loop: asyncio.AbstractEventLoop, route) -> None:
        def read() -> None:
            while True:
                try:
                    msg = self.conn.recv()
                except (EOFError, OSError):
                    log.warning("shard %d exited", self.index)
                    return
                loop.call_soon_threadsafe(route, self, msg)

        threading.Thread(target=read, name=f"shard-{self.index}-reader", daemon=True).start()

    def stop(self) -> None:
        self.send(("stop",))
        self.process.join(timeout=10)
        if self.process.is_alive():
            self.process.kill()


@dataclass(eq=False)
class Monitor:
    """An experimenter watching a session: its outbox and frames in flight per view."""

    box: Outbox
    in_flight: dict[str, int] = field(default_factory=lambda: {"camera": 0, "map": 0})

    def offer(self, view: str, data: bytes) -> None:
        """Send a frame if this view has a credit left, else skip it (never queue)."""
        if self.in_flight[view] < MONITOR_WINDOW:
            self.in_flight[view] += 1
            self.box.frame(data)

    def ack(self, view: str) -> None:
        self.in_flight[view] = max(0, self.in_flight[view] - 1)


HEARTBEAT_S = 10.0
"""Seconds between refreshes of this server's live_server row (stale after
server.study.service.LIVE_SERVER_STALE_S)."""
MONITOR_WINDOW = 2
CLOSE_REPLACED = 4409
"""Close code for a page replaced by a newer connection of the same participant."""


@dataclass
class LiveSession:
    """One participant's live state in the web process."""

    token: str
    sid: str
    shard: ShardHandle
    spec: TrialSpec | None = None
    status: str = "none"
    browser: Outbox | None = None
    device: Outbox | None = None
    last_tick: dict[str, Any] = field(default_factory=dict)
    last_telemetry: dict[str, Any] = field(default_factory=dict)
    grip_presses: int = -1
    grace: asyncio.TimerHandle | None = None
    lock: asyncio.Lock = field(default_factory=asyncio.Lock)
    opened_at_s: float = field(default_factory=time.time)
    monitors: set[Monitor] = field(default_factory=set)
    ticks_wanted: bool = False
    device_status: str | None = None


class LiveRuntime:
    """All live sessions of this web process."""

    def __init__(self, settings: Settings, store: Any, sessionmaker: Any, engine: Any) -> None:
        self.settings = settings
        self.store = store
        self.sessionmaker = sessionmaker
        self.engine = engine
        self.shards: list[ShardHandle] = []
        self.sessions: dict[str, LiveSession] = {}
        self._by_sid: dict[str, LiveSession] = {}
        self._loop: asyncio.AbstractEventLoop | None = None
        self._next_sid = 0
        self._tasks: set[asyncio.Task] = set()
        self._beat: asyncio.Task | None = None

    def _spawn(self, coro) -> None:
        """Run a coroutine in the background, keeping a reference until it ends."""
        task = asyncio.ensure_future(coro)
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    @classmethod
    def create(cls, settings: Settings) -> LiveRuntime:
        from server.db.engine import make_engine, make_sessionmaker, upgrade
        from server.study.store import DbTrialStore

        upgrade(settings.database_url)
        engine = make_engine(settings.database_url)
        sessionmaker = make_sessionmaker(engine)
        store = DbTrialStore(engine, sessionmaker, runner=uuid.uuid4().hex)
        return cls(settings, store, sessionmaker, engine)

    # -- process lifecycle -------------------------------------------------------------------
    async def start(self) -> None:
        self._loop = asyncio.get_running_loop()
        if self.store.runner is not None:
            s = self.settings
            self.store.register_server(s.public_url or f"http://{s.host}:{s.port}")
            self._beat = asyncio.ensure_future(self._heartbeat())
        recovered = self.store.recover_interrupted()
        if recovered:
            log.warning(
                "marked %d trials interrupted (they were running at the last stop)", recovered
            )
        s = self.settings
        config = {
            "tick_hz": s.tick_hz,
            "frame_fps": s.frame_fps,
            "jpeg_quality": s.jpeg_quality,
            "database_url": s.database_url,
            "frame_workers": s.frame_workers,
            "time_scale": s.time_scale,
        }
        for i in range(s.live_shards):
            shard = ShardHandle(i, config)
            self.shards.append(shard)
            shard.start_reader(self._loop, self._route)

    async def _heartbeat(self) -> None:
        """Tell other servers on the database that this one is alive; interrupt (and offer
        again) the trials of servers that are gone."""
        while True:
            await asyncio.sleep(HEARTBEAT_S)
            try:
                if n := await asyncio.to_thread(self.store.heartbeat):
                    log.warning("marked %d trials of a stopped server interrupted", n)
            except Exception:  # the database is away for a moment: try again next beat
                log.exception("live server heartbeat failed")

    async def stop(self) -> None:
        if self._beat is not None:
            self._beat.cancel()
        if self.store.runner is not None:
            await asyncio.to_thread(self.store.unregister_server)
        for sess in list(self.sessions.values()):
            for box in (sess.browser, sess.device):
                if box is not None:
                    await box.close()
        for shard in self.shards:
            await asyncio.get_running_loop().run_in_executor(None, shard.stop)
        self.shards.clear()

    # -- sessions ---------------------------------------------------------------------------
    def session(self, token: str) -> LiveSession:
        """The participant's live session, placed on the least busy shard when new."""
        sess = self.sessions.get(token)
        if sess is None:
            shard = min(self.shards, key=lambda s: s.sessions)
            shard.sessions += 1
            self._next_sid += 1
            sess = LiveSession(token=token, sid=f"s{self._next_sid}", shard=shard)
            self.sessions[token] = sess
            self._by_sid[sess.sid] = sess
        return sess

    async def load_current(self, sess: LiveSession) -> None:
        """Load the participant's current trial into the shard (or tell the page to move on)."""
        async with sess.lock:
            spec = await self.store.current_trial(sess.token)
            if spec is None:
                if sess.spec is not None:
                    sess.shard.send(("close", sess.sid))
                sess.spec, sess.status = None, "none"
                self._to_browser(sess, {"type": "trial", "status": "none"})
                self._to_browser(sess, {"type": "step"})
                return
            if sess.spec is not None and sess.spec.uid == spec.uid and sess.status != "finished":
                self._to_browser(sess, self._trial_msg(sess))
                return
            sess.spec, sess.status = spec, "loading"
            sess.shard.send(("open", sess.sid, spec))

    def _trial_msg(self, sess: LiveSession) -> dict[str, Any]:
        spec = sess.spec
        msg: dict[str, Any] = {"type": "trial", "status": sess.status}
        if spec is not None:
            msg.update(
                uid=spec.uid,
                phase=spec.phase,
                index=spec.index,
                total=spec.total,
                block=spec.block,
                condition=spec.condition if spec.show_condition else None,
                time_limit_s=spec.time_limit_s,
            )
        return msg

    def _to_browser(self, sess: LiveSession, obj: dict[str, Any]) -> None:
        """A control message for the participant's page (and anyone monitoring it)."""
        if sess.browser is not None:
            sess.browser.json(obj)
        if obj.get("type") == "trial":
            for mon in sess.monitors:
                mon.box.json({**obj, **self.connection_state(sess)})

    def connection_state(self, sess: LiveSession) -> dict[str, Any]:
        return {
            "browser_connected": sess.browser is not None,
            "device_connected": sess.device is not None,
            "device_status": sess.device_status,
        }

    def attach_monitor(self, sess: LiveSession, mon: Monitor) -> None:
        sess.monitors.add(mon)
        sess.shard.send(("monitor", sess.sid, True))
        mon.box.json(self._trial_msg(sess) | self.connection_state(sess))

    async def detach_monitor(self, sess: LiveSession, mon: Monitor) -> None:
        sess.monitors.discard(mon)
        await mon.box.close()
        if not sess.monitors:
            sess.shard.send(("monitor", sess.sid, False))

    def overview(self) -> list[dict[str, Any]]:
        """Every live session, for the dashboard's monitor list."""
        out = []
        for sess in self.sessions.values():
            spec = sess.spec
            trial = None
            if spec is not None:
                trial = {
                    "uid": spec.uid,
                    "phase": spec.phase,
                    "index": spec.index,
                    "total": spec.total,
                    "block": spec.block,
                    "condition": spec.condition,
                    "layout": spec.layout,
                    "scenario": spec.scenario,
                }
            tel = sess.last_telemetry
            out.append(
                {
                    "token": sess.token,
                    "status": sess.status,
                    "trial": trial,
                    "trial_clock_s": tel.get("trial_clock_s", 0.0),
                    "telemetry": tel,
                    **self.connection_state(sess),
                }
            )
        return out

    # -- connections ------------------------------------------------------------------------
    async def attach_browser(self, sess: LiveSession, box: Outbox) -> None:
        old, sess.browser = sess.browser, box
        if old is not None:  # the page was opened again elsewhere: the newest one drives
            await old.close()
            self._spawn(_close_quietly(old.ws, CLOSE_REPLACED, "opened in another window"))
        self._cancel_grace(sess)
        # Resume before the shard learns of the viewer: the pipe keeps order, so every
        # telemetry the new page gets is from after the resume (never a stale "paused").
        if sess.status == "paused":
            sess.shard.send(("resume", sess.sid))
            sess.status = "running"
        sess.shard.send(("viewer", sess.sid, True))
        await self.load_current(sess)

    async def detach_browser(self, sess: LiveSession, box: Outbox) -> None:
        if sess.browser is not box:
            return  # replaced by a newer connection
        sess.browser = None
        await box.close()
        sess.shard.send(("viewer", sess.sid, False))
        self._dropped(sess, "browser disconnected")

    async def attach_device(self, sess: LiveSession, box: Outbox) -> None:
        old, sess.device = sess.device, box
        if old is not None:
            await old.close()
        self.want_ticks(sess)

    def want_ticks(self, sess: LiveSession) -> None:
        """The shard sends per-tick decisions for this session from now on (a device channel,
        websocket or HTTP, is in use)."""
        if not sess.ticks_wanted:
            sess.ticks_wanted = True
            sess.shard.send(("device", sess.sid, True))

    async def detach_device(self, sess: LiveSession, box: Outbox) -> None:
        if sess.device is not box:
            return
        sess.device = None
        await box.close()
        if sess.status == "running":
            sess.shard.send(("command_vw", sess.sid, 0, 0.0, 0.0))
            self._record_event(sess, "disconnect", {"channel": "device"})

    def _dropped(self, sess: LiveSession, reason: str) -> None:
        """A browser went away: stop the robot, log it, and wait for it to come back."""
        if sess.status == "running":
            sess.shard.send(("pause", sess.sid, reason))
            sess.status = "paused"
        assert self._loop is not None
        self._cancel_grace(sess)
        sess.grace = self._loop.call_later(
            self.settings.reconnect_grace_s,
            lambda: self._spawn(self._grace_expired(sess)),
        )

    def _cancel_grace(self, sess: LiveSession) -> None:
        if sess.grace is not None:
            sess.grace.cancel()
            sess.grace = None

    async def _grace_expired(self, sess: LiveSession) -> None:
        if sess.browser is not None:
            return
        async with sess.lock:
            if sess.spec is not None and sess.status == "paused":
                await self.store.interrupt_trial(sess.spec.uid, "connection lost")
            sess.shard.send(("close", sess.sid))
            self._forget(sess)

    def _forget(self, sess: LiveSession) -> None:
        self.sessions.pop(sess.token, None)
        self._by_sid.pop(sess.sid, None)
        sess.shard.sessions -= 1

    def _record_event(self, sess: LiveSession, kind: str, detail: dict[str, Any]) -> None:
        if sess.spec is None:
            return
        from server.live.seam import TrialEvent

        ev = TrialEvent(t_s=time.time() - sess.opened_at_s, kind=kind, detail=detail)
        asyncio.get_running_loop().run_in_executor(
            None, self.store.append_events, sess.spec.uid, [ev]
        )

    # -- inputs -----------------------------------------------------------------------------
    def command(self, sess: LiveSession, seq: int, x: float, y: float) -> None:
        sess.shard.send(("command", sess.sid, seq, x, y))

    def command_vw(self, sess: LiveSession, seq: int, v: float, omega: float) -> None:
        sess.shard.send(("command_vw", sess.sid, seq, v, omega))

    def ack(self, sess: LiveSession, seq: int) -> None:
        sess.shard.send(("ack", sess.sid, seq))

    async def start_trial(self, sess: LiveSession) -> bool:
        async with sess.lock:
            if sess.spec is None or sess.status != "ready":
                return False
            await self.store.start_trial(sess.spec.uid)
            sess.shard.send(("start", sess.sid))
            sess.status = "running"
        self._to_browser(sess, self._trial_msg(sess))
        return True

    async def finish_familiarization(self, sess: LiveSession) -> bool:
        """The participant says they are ready: end the familiarization drive (starting it
        first if they never pressed start, so that the record says what happened)."""
        if sess.spec is None or sess.spec.phase != "familiarization":
            return False
        if sess.status == "ready":
            await self.start_trial(sess)
        if sess.status != "running":
            return False
        sess.shard.send(("finish", sess.sid, "ready"))
        sess.status = "finishing"
        return True

    async def participant_known(self, token: str) -> bool:
        """The token belongs to a participant who may still take part."""
        from server.study import service

        def check() -> bool:
            with self.sessionmaker() as db:
                return service.participant_known(db, token)

        return await asyncio.to_thread(check)

    # -- shard messages ---------------------------------------------------------------------
    def _route(self, shard: ShardHandle, msg: tuple) -> None:
        kind = msg[0]
        if kind == "stats":
            shard.stats = msg[1]
            return
        sess = self._by_sid.get(msg[1])
        if sess is None:
            return
        if kind == "frame":
            if sess.browser is not None:
                sess.browser.frame(msg[2])
            for mon in sess.monitors:
                mon.offer("camera", msg[2])
        elif kind == "map":
            for mon in sess.monitors:
                mon.offer("map", msg[2])
        elif kind == "telemetry":
            sess.last_telemetry = msg[2]
            if sess.browser is not None:
                sess.browser.json(msg[2], latest="telemetry")
            if sess.monitors:
                mon_msg = {**msg[2], **self.connection_state(sess)}
                for mon in sess.monitors:
                    mon.box.json(mon_msg, latest="telemetry")
        elif kind == "tick":
            tick = msg[2]
            sess.last_tick = tick
            if sess.device is not None:
                tick = {"type": "tick", **tick, "sent_s": time.time()}
                sess.device.json(tick, latest="tick")
        elif kind == "opened":
            if sess.spec is not None and sess.spec.uid == msg[2]:
                sess.status = "ready"
                self._to_browser(sess, self._trial_msg(sess))
        elif kind == "finished":
            self._spawn(self._finished(sess, msg[2], msg[3]))
        elif kind == "error":
            log.error("session %s: %s", sess.sid, msg[2])
            self._to_browser(sess, {"type": "error", "field": "", "message": msg[2]})

    async def _finished(self, sess: LiveSession, uid: str, metrics: dict[str, Any]) -> None:
        async with sess.lock:
            if sess.spec is None or sess.spec.uid != uid:
                return
            await self.store.finish_trial(uid, metrics)
            sess.status = "finished"
        self._to_browser(sess, {**self._trial_msg(sess), "metrics": _public_metrics(metrics)})
        await self.load_current(sess)

    def stats(self, with_histogram: bool = False) -> dict[str, Any]:
        """Shard load and tick lag; `lag_hist` (cumulative, 0.1 ms bins) on request."""
        shards = []
        for s in self.shards:
            st = {k: v for k, v in s.stats.items() if with_histogram or k != "lag_hist"}
            shards.append({"index": s.index, "sessions": s.sessions, **st})
        return {"sessions": len(self.sessions), "shards": shards}


async def _close_quietly(ws: Any, code: int, reason: str) -> None:
    """Close a websocket that may already be going away (never blocks the caller)."""
    with contextlib.suppress(Exception):
        await ws.close(code, reason)


def _public_metrics(metrics: dict[str, Any]) -> dict[str, Any]:
    """The few numbers the participant page shows after a trial."""
    keys = ("trial_time_s", "path_length_m", "collisions")
    return {k: metrics[k] for k in keys if k in metrics}
