"""A shard's render process: camera and map frames drawn and JPEG-encoded beside the ticks.

Rendering used to share the shard's process (and so its GIL) with the tick loop. Under load
the OS scheduler could not favour the ticks: a tick waiting for the GIL held by a frame
thread waits as long as the frame thread waits for a core. Frames are therefore drawn in a
process of their own, at a lower priority (`RENDER_NICE`): when the machine is short of CPU,
the simulation keeps real time and frames drop (the shard's credit window skips them; none
queue). Inside the render process a few threads render (drawing and JPEG encoding release
the GIL for most of their time).

One duplex pipe per render process; messages are tuples:

shard -> render: ("frame", sid, seq, state, decision, cmd_seq, spec)
  ("map", sid, seq, state, decision, cmd_seq, layout_name) ("stop",)
render -> shard: ("frame", sid, data, render_ms) ("map", sid, data, render_ms)
  ("failed", kind, sid, text)

`data` is the frame header (server.live.protocol) followed by the JPEG. A job carries
immutable snapshots (`WorldState`, `Decision`, `TrialSpec`), so the tick loop never waits for
a frame; a camera job's decision leaves out the velocity-space picture, which only the map
draws.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import multiprocessing as mp
import os
import queue
import threading
import time
from collections.abc import Callable
from multiprocessing.connection import Connection
from typing import Any

from server.live.protocol import MAP_MAGIC, pack_frame_header

log = logging.getLogger(__name__)

RENDER_NICE = 5
"""How much lower the render process's priority is than its shard's (nice increment): a
weight of about 1/3 of the tick loop's when both want a core."""


class RenderProcess:
    """The shard's end: start the process, submit jobs, get results on a reader thread."""

    def __init__(
        self,
        jpeg_quality: int,
        workers: int,
        on_result: Callable[[tuple], None],
        nice: int = RENDER_NICE,
        name: str = "socnav-render",
    ) -> None:
        ctx = mp.get_context("spawn")
        self.conn, child = ctx.Pipe(duplex=True)
        self.process = ctx.Process(
            target=render_main,
            args=(child, jpeg_quality, workers, nice),
            name=name,
            daemon=True,
        )
        self.process.start()
        child.close()
        self._lock = threading.Lock()
        self._on_result = on_result
        self.alive = True
        threading.Thread(target=self._read, name="render-reader", daemon=True).start()

    def _read(self) -> None:
        while True:
            try:
                msg = self.conn.recv()
            except (EOFError, OSError):
                self.alive = False
                return
            self._on_result(msg)

    def submit(self, job: tuple) -> bool:
        """Send a job; False if the render process is gone."""
        if not self.alive:
            return False
        if job[0] == "frame" and job[4].velocity_space is not None:
            job = (*job[:4], dataclasses.replace(job[4], velocity_space=None), *job[5:])
        with self._lock:
            try:
                self.conn.send(job)
            except (BrokenPipeError, OSError):
                self.alive = False
                return False
        return True

    def stop(self, timeout_s: float = 5.0) -> None:
        with self._lock, contextlib.suppress(BrokenPipeError, OSError):
            self.conn.send(("stop",))
        self.process.join(timeout=timeout_s)
        if self.process.is_alive():
            self.process.kill()


def render_main(conn: Connection, jpeg_quality: int, workers: int, nice: int) -> None:
    """Entry point of a render process: render jobs until ("stop",) or the pipe closes."""
    from server.live.frames import FrameRenderer
    from sim.layout import load_layout

    logging.basicConfig(level=logging.WARNING)
    if nice:
        try:
            os.nice(nice)
        except OSError:
            log.warning("render process: could not lower its priority")
    renderer = FrameRenderer(jpeg_quality)
    send_lock = threading.Lock()
    jobs: queue.SimpleQueue = queue.SimpleQueue()

    def send(msg: tuple) -> None:
        with send_lock:
            conn.send(msg)

    def run(job: tuple) -> None:
        kind, sid, seq, state, decision, cmd_seq, what = job
        t = time.perf_counter()
        try:
            if kind == "frame":
                jpeg = renderer.render(state, decision, what, load_layout(what.layout))
                header = pack_frame_header(seq, state.t_s, 0.0, cmd_seq)
            else:
                jpeg = renderer.render_map(state, decision, load_layout(what))
                header = pack_frame_header(seq, state.t_s, 0.0, cmd_seq, MAP_MAGIC)
            send((kind, sid, header + jpeg, (time.perf_counter() - t) * 1000.0))
        except (BrokenPipeError, OSError):
            pass
        except Exception as exc:
            log.exception("render process: %s of %s failed", kind, sid)
            with contextlib.suppress(BrokenPipeError, OSError):
                send(("failed", kind, sid, f"{type(exc).__name__}: {exc}"))

    def worker() -> None:
        while True:
            job = jobs.get()
            if job is None:
                return
            run(job)

    threads = [
        threading.Thread(target=worker, name=f"render-{i}", daemon=True) for i in range(workers)
    ]
    for th in threads:
        th.start()
    threading.Thread(target=_warm_up, args=(renderer,), name="warm-up", daemon=True).start()
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            break
        if msg[0] == "stop":
            break
        jobs.put(msg)
    for _ in threads:
        jobs.put(None)
    for th in threads:
        th.join(timeout=5)


def _warm_up(renderer: Any) -> None:
    """Build the packaged layouts' static render data before the first frame needs it."""
    from server.live.core import warm_up_cores

    for core, name in warm_up_cores():
        if core is None:
            continue
        try:
            renderer.image(core.state, core.decision, core.spec, core.layout)
        except Exception:
            log.exception("render process: warming up %s failed", name)
