"""A shard: a worker process that runs the tick loops of several live sessions.

The web process keeps the websockets; shards do the computation (world step, SA-RVO, camera
render, JPEG encode, recording), so that sessions spread over the machine's cores instead of
sharing one GIL. One pipe connects each shard to the web process; messages are tuples:

web -> shard: ("open", sid, spec) ("close", sid) ("command", sid, seq, x, y)
  ("command_vw", sid, seq, v, omega) ("ack", sid, frame_seq) ("viewer", sid, connected)
  ("start", sid) ("pause", sid, reason) ("resume", sid) ("finish", sid, kind) ("stop",)
  ("monitor", sid, on) ("device", sid, on)
shard -> web: ("frame", sid, bytes) ("map", sid, bytes) ("telemetry", sid, dict) ("tick", sid, dict)
  ("opened", sid, uid) ("finished", sid, uid, metrics) ("stats", dict) ("error", sid, text)

All sessions of a shard tick together on one absolute 60 Hz schedule (it never drifts: the
n-th tick is due at t0 + n dt; lag is how late a tick starts). Frames are rendered every
`tick_hz / frame_fps` ticks by the shard's render process (server.live.renderproc: its own
GIL, a lower priority, so ticks stay on time when CPU is short), one at a time per session and
only while the session has credits: at most FRAME_WINDOW frames are in flight between the
render and the client's ack, so a slow client gets fresh frames, never stale ones.

Each session's frames follow its commands' phase: with 60 Hz ticks, 30 fps and commands at
30 Hz, commands land on ticks of one parity, and a frame rendered on that tick shows the new
command at once instead of a tick later. After PHASE_VOTES commands in a row on the other
parity, the session's frame ticks move there (one frame interval is one tick short then).
"""

from __future__ import annotations

import logging
import queue
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from multiprocessing.connection import Connection
from typing import Any

import numpy as np

from server.live.core import SessionCore, warm_up_cores
from server.live.recorder import Recorder
from server.live.renderproc import RenderProcess
from server.live.seam import TrialSpec
from sim.state import DT_S

log = logging.getLogger(__name__)

SWITCH_INTERVAL_S = 0.0005
FRAME_WINDOW = 2
"""Frames in flight (sent, not yet acked) per session."""
PHASE_VOTES = 3
"""Commands in a row applied on another frame phase before a session's frames move there."""
MAP_FPS = 10.0
"""Frame rate of the experimenter's top-down view (rendered only while someone watches)."""
LAG_BIN_MS = 0.1
LAG_BINS = 1000
"""Tick lag histogram: 0.1 ms bins up to 100 ms (the last bin holds everything above)."""


def hist_percentile_ms(hist: np.ndarray, q: float) -> float | None:
    """The q-th percentile (upper bin edge) of a lag histogram; None when empty."""
    total = int(hist.sum())
    if total == 0:
        return None
    k = int(np.searchsorted(np.cumsum(hist), q / 100.0 * total))
    return (min(k, LAG_BINS) + 1) * LAG_BIN_MS


@dataclass
class RunClock:
    """Wall-clock time over a trial's running ticks, against the sim time they advanced.

    An overloaded machine does not catch up missed ticks (the schedule restarts), so the trial
    runs in slow motion: the participant saw people and robot move slower than real time. The
    ratio is stored with the trial's metrics (`realtime`), so that such trials can be found.
    Pauses (the page gone) do not count: the clock restarts at the next running tick."""

    sim_s: float = 0.0
    wall_s: float = 0.0
    _last_s: float | None = None

    def running_tick(self, now_s: float, dt_s: float) -> None:
        """A tick that advanced a running trial by `dt_s` of sim time, at wall time `now_s`."""
        if self._last_s is not None:
            self.wall_s += now_s - self._last_s
            self.sim_s += dt_s
        self._last_s = now_s

    def interrupted(self) -> None:
        """A tick that did not run the trial (paused, ready, finished)."""
        self._last_s = None

    def summary(self, time_scale: float = 1.0) -> dict[str, float]:
        """`sim_s`, `wall_s` and `realtime_factor` = sim / (wall x time_scale): 1.0 at
        real time (or at the pilots' `time_scale`), 0.5 when the trial ran at half speed."""
        factor = self.sim_s / (self.wall_s * time_scale) if self.wall_s > 0 else 1.0
        return {
            "sim_s": round(self.sim_s, 3),
            "wall_s": round(self.wall_s, 3),
            "realtime_factor": round(factor, 3),
        }


@dataclass
class _Slot:
    sid: str
    core: SessionCore
    frame_seq: int = 0
    acked_seq: int = 0
    in_flight: int = 0
    viewer: bool = False
    tick_seq: int = 0
    monitored: bool = False
    device: bool = False
    map_seq: int = 0
    render_ms: list[float] = field(default_factory=list)
    frame_phase: int = 0
    """Frames are due on ticks n with (n + frame_phase) % frame_every == 0."""
    phase_votes: int = 0
    last_cmd_seq: int = -1
    run_clock: RunClock = field(default_factory=RunClock)


class Shard:
    """The worker loop. `run()` blocks until a ("stop",) message."""

    def __init__(self, conn: Connection, config: dict[str, Any]) -> None:
        self.conn = conn
        # With time_scale > 1 (simulated pilots) ticks run faster than real time; frames and
        # the map view keep their wall-clock rates.
        scale = float(config.get("time_scale", 1.0))
        self.time_scale = scale
        self.tick_hz = float(config["tick_hz"]) * scale
        self.frame_every = max(1, round(self.tick_hz / float(config["frame_fps"])))
        self.map_every = max(1, round(self.tick_hz / MAP_FPS))
        self._map_tick = False
        self.jpeg_quality = int(config["jpeg_quality"])
        self.database_url = config["database_url"]
        self.slots: dict[str, _Slot] = {}
        self.inbox: queue.SimpleQueue = queue.SimpleQueue()
        self._send_lock = threading.Lock()
        self._frame_workers = int(config.get("frame_workers", 2))
        self._frames: RenderProcess | None = None
        self._frames_started_s = -1e9
        self._rendering: dict[tuple[str, str], _Slot] = {}
        """(kind, sid) -> the slot whose frame or map is being rendered (one of each kind per
        session at a time; `_rendering_for`). Set by the tick loop, emptied by the results."""
        self._lag_ms: list[float] = []
        self.lag_hist = np.zeros(LAG_BINS + 1, dtype=np.int64)
        self._opening: dict[str, str] = {}
        self._viewers: dict[str, bool] = {}
        self._devices: dict[str, bool] = {}
        self._loader = ThreadPoolExecutor(1, "loader")
        self.warm = False
        self._running = True

    # -- plumbing --------------------------------------------------------------------------
    def send(self, msg: tuple) -> None:
        with self._send_lock:
            try:
                self.conn.send(msg)
            except (BrokenPipeError, OSError):
                self._running = False

    def _reader(self) -> None:
        while True:
            try:
                msg = self.conn.recv()
            except (EOFError, OSError):
                self.inbox.put(("stop",))
                return
            self.inbox.put(msg)
            if msg[0] == "stop":
                return

    def _render_process(self) -> RenderProcess | None:
        """The render process, (re)started if it is not running (at most once a second)."""
        if self._frames is not None and self._frames.alive:
            return self._frames
        now = time.monotonic()
        if now - self._frames_started_s < 1.0:
            return None
        if self._frames is not None:
            log.error("shard: the render process exited; starting another")
            self._frames.stop(timeout_s=0.5)
            # jobs in flight are lost: nothing is being rendered, nothing is in flight
            self._rendering.clear()
            for slot in self.slots.values():
                slot.in_flight, slot.acked_seq = 0, slot.frame_seq
        self._frames_started_s = now
        self._frames = RenderProcess(self.jpeg_quality, self._frame_workers, self._rendered)
        return self._frames

    def _rendered(self, msg: tuple) -> None:
        """A result from the render process (its reader thread)."""
        kind = msg[0]
        if kind == "failed":
            kind, sid = msg[1], msg[2]
        else:
            sid = msg[1]
        slot = self._rendering.pop((kind, sid), None)
        if slot is None or msg[0] == "failed":
            return
        if kind == "frame":
            slot.render_ms.append(msg[3])
        self.send((kind, sid, msg[2]))

    def run(self) -> None:
        from server.db.engine import make_engine
        from server.study.store import DbTrialStore

        self._render_process()
        self.recorder = Recorder(DbTrialStore(make_engine(self.database_url)))
        self.recorder.start()
        threading.Thread(target=self._reader, name="shard-reader", daemon=True).start()
        self._loader.submit(self._warm_up)
        dt_s = 1.0 / self.tick_hz
        t0 = time.monotonic()
        n = 0
        last_stats = t0
        while self._running:
            self._drain()
            if not self._running:
                break
            self._render_process()
            due = t0 + n * dt_s
            now = time.monotonic()
            if now - due > 0.25:  # suspended or overloaded: restart the schedule
                t0, n, due = now, 0, now
            lag_ms = (now - due) * 1000.0
            self._lag_ms.append(lag_ms)
            self.lag_hist[min(int(lag_ms / LAG_BIN_MS), LAG_BINS)] += 1
            self._map_tick = n % self.map_every == 0
            for slot in list(self.slots.values()):
                self._tick(slot, n, now)
            n += 1
            if now - last_stats >= 1.0:
                self._send_stats()
                last_stats = now
            delay = t0 + n * dt_s - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        self.recorder.stop()
        self._loader.shutdown(wait=False, cancel_futures=True)
        if self._frames is not None:
            self._frames.stop()

    def _send_stats(self) -> None:
        lag = np.asarray(self._lag_ms or [0.0])
        render = [ms for s in self.slots.values() for ms in s.render_ms]
        for s in self.slots.values():
            s.render_ms.clear()
        self._lag_ms.clear()
        self.send(
            (
                "stats",
                {
                    "sessions": len(self.slots),
                    "warm": self.warm,
                    "ticks": int(lag.size),
                    "tick_lag_ms_p50": float(np.percentile(lag, 50)),
                    "tick_lag_ms_p99": float(np.percentile(lag, 99)),
                    "tick_lag_ms_max": float(lag.max()),
                    "render_ms_median": float(np.median(render)) if render else None,
                    "recorder_failures": self.recorder.failures,
                    "lag_hist": self.lag_hist.tolist(),
                },
            )
        )

    # -- messages ----------------------------------------------------------------------------
    def _drain(self) -> None:
        while True:
            try:
                msg = self.inbox.get_nowait()
            except queue.Empty:
                return
            try:
                self._handle(msg)
            except Exception as exc:  # one bad session must not stop the others
                log.exception("shard: %r failed", msg[:2])
                if len(msg) > 1:
                    self.send(("error", msg[1], f"{type(exc).__name__}: {exc}"))

    def _handle(self, msg: tuple) -> None:
        kind = msg[0]
        if kind == "stop":
            self._running = False
            return
        sid = msg[1]
        if kind == "open":
            # Building a world takes tens of ms: do it beside the tick loop, then install it.
            spec: TrialSpec = msg[2]
            self._opening[sid] = spec.uid
            self._loader.submit(self._build, sid, spec)
            return
        if kind == "installed":
            self._install(sid, msg[2])
            return
        if kind == "viewer":
            self._viewers[sid] = bool(msg[2])
        if kind == "device":
            self._devices[sid] = bool(msg[2])
        if kind == "close":
            self._opening.pop(sid, None)
        slot = self.slots.get(sid)
        if slot is None:
            return
        core = slot.core
        uid = core.spec.uid
        if kind == "command":
            core.command(msg[2], msg[3], msg[4])
        elif kind == "command_vw":
            core.command_vw(msg[2], msg[3], msg[4])
        elif kind == "ack":
            seq = int(msg[2])
            if slot.acked_seq < seq <= slot.frame_seq:
                slot.in_flight -= seq - slot.acked_seq
                slot.acked_seq = seq
        elif kind == "monitor":
            slot.monitored = bool(msg[2])
        elif kind == "device":
            slot.device = bool(msg[2])
        elif kind == "viewer":
            slot.viewer = bool(msg[2])
            slot.in_flight, slot.acked_seq = 0, slot.frame_seq
        elif kind in ("start", "pause", "resume", "finish"):
            if kind == "start":
                ev = core.start()
            elif kind == "pause":
                ev = core.pause(msg[2])
            elif kind == "resume":
                ev = core.resume()
            else:
                ev = core.finish(msg[2]) if core.status != "finished" else None
            if ev:
                self.recorder.event(uid, ev)
            if kind == "finish" and ev:
                self._finished(slot)
        elif kind == "close":
            # `_viewers` stays: it is the web process's word on whether a page is watching,
            # and the participant's next trial (after a questionnaire) opens on the same sid.
            del self.slots[sid]
            self.recorder.flush_then(uid, lambda: None)

    def _install(self, sid: str, core: SessionCore) -> None:
        """Put a freshly built session in place (unless it was closed or replaced meanwhile)."""
        if self._opening.get(sid) != core.spec.uid:
            return
        del self._opening[sid]
        old = self.slots.get(sid)
        viewer = old.viewer if old else self._viewers.get(sid, False)
        self.slots[sid] = _Slot(sid, core, viewer=viewer, device=self._devices.get(sid, False))
        self.send(("opened", sid, core.spec.uid))

    # -- per tick ----------------------------------------------------------------------------
    def _follow_commands(self, slot: _Slot, n: int) -> None:
        """Move the session's frame phase to the ticks its commands are applied on."""
        seq = slot.core.cmd_seq
        if seq == slot.last_cmd_seq:
            return
        slot.last_cmd_seq = seq
        phase = -n % self.frame_every
        if phase == slot.frame_phase:
            slot.phase_votes = 0
            return
        slot.phase_votes += 1
        if slot.phase_votes >= PHASE_VOTES:
            slot.frame_phase, slot.phase_votes = phase, 0

    def _tick(self, slot: _Slot, n: int, now_s: float) -> None:
        core = slot.core
        running = core.status == "running"
        out = core.tick()
        if running and out is not None:
            slot.run_clock.running_tick(now_s, DT_S)
        else:
            slot.run_clock.interrupted()
        self._follow_commands(slot, n)
        frame_tick = (n + slot.frame_phase) % self.frame_every == 0
        if out is not None:
            uid = core.spec.uid
            if out.sample is not None:
                self.recorder.sample(uid, out.sample)
            for ev in out.events:
                self.recorder.event(uid, ev)
            if slot.device:
                self._send_tick(slot, out.decision)
            if out.finished:
                self._finished(slot)
        if slot.monitored and self._map_tick and not self._rendering_for("map", slot):
            frames = self._render_process()
            if frames is not None:
                slot.map_seq += 1
                job = ("map", slot.sid, slot.map_seq, core.state, core.decision, core.cmd_seq)
                self._submit(frames, slot, (*job, core.layout.name))
        if frame_tick and slot.viewer:
            self.send(("telemetry", slot.sid, core.telemetry()))
            if slot.in_flight < FRAME_WINDOW and not self._rendering_for("frame", slot):
                frames = self._render_process()
                if frames is not None:
                    slot.in_flight += 1
                    slot.frame_seq += 1
                    job = ("frame", slot.sid, slot.frame_seq, core.state, core.decision)
                    if not self._submit(frames, slot, (*job, core.cmd_seq, core.spec)):
                        slot.in_flight -= 1

    def _rendering_for(self, kind: str, slot: _Slot) -> bool:
        """Whether this slot's frame (or map) is being rendered now."""
        return self._rendering.get((kind, slot.sid)) is slot

    def _submit(self, frames: RenderProcess, slot: _Slot, job: tuple) -> bool:
        """Hand a ("frame" | "map", sid, ...) job to the render process; False if it was not
        taken (then nothing is being rendered for it)."""
        key = (job[0], slot.sid)
        self._rendering[key] = slot
        if frames.submit(job):
            return True
        if self._rendering.get(key) is slot:
            self._rendering.pop(key, None)
        return False

    def _warm_up(self) -> None:
        """Build every layout's static data before the first participant needs it (the
        render process warms its own drawing data)."""
        for _ in warm_up_cores():
            pass
        self.warm = True

    def _send_tick(self, slot: _Slot, d) -> None:
        """The decision for the joystick bridge (only while a device channel is in use)."""
        core = slot.core
        haptic = core.spec.haptic and core.status == "running"
        slot.tick_seq += 1
        self.send(
            (
                "tick",
                slot.sid,
                {
                    "seq": slot.tick_seq,
                    "vopt_v_mps": float(d.v_opt.v_mps),
                    "vopt_omega_radps": float(d.v_opt.omega_radps),
                    "fx_n": float(d.force[0]) if haptic else 0.0,
                    "fy_n": float(d.force[1]) if haptic else 0.0,
                    "haptic_enabled": haptic,
                    "trial": core.status if core.status != "paused" else "ready",
                },
            )
        )

    def _build(self, sid: str, spec: TrialSpec) -> None:
        try:
            self.inbox.put(("installed", sid, SessionCore(spec)))
        except Exception as exc:
            log.exception("shard: loading %s failed", spec.uid)
            self.send(("error", sid, f"loading the trial failed: {exc}"))

    def _finished(self, slot: _Slot) -> None:
        core = slot.core
        uid = core.spec.uid
        realtime = slot.run_clock.summary(self.time_scale)

        # Metrics are computed in the writer thread, after the last samples are durable, so
        # the tick loop does not pause for them.
        def report() -> None:
            try:
                metrics = core.metrics()
            except Exception as exc:  # the trial still ends; its samples are stored
                log.exception("shard: metrics of %s failed", uid)
                metrics = {"metrics_error": f"{type(exc).__name__}: {exc}"}
            metrics["realtime"] = realtime
            self.send(("finished", slot.sid, uid, metrics))

        self.recorder.flush_then(uid, report)


def shard_main(conn: Connection, config: dict[str, Any]) -> None:
    """Entry point of a shard process."""
    logging.basicConfig(level=config.get("log_level", "WARNING"))
    # The tick thread shares the GIL with the frame threads; a short switch interval lets it
    # take the GIL back within ~0.5 ms instead of 5 ms when its tick is due.
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    Shard(conn, config).run()
