"""A shard run in-process (its tick loop in a thread) against a fresh SQLite database."""

from __future__ import annotations

import multiprocessing as mp
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from multiprocessing.connection import Connection
from pathlib import Path

from server.live.shard import Shard


@contextmanager
def running_shard(tmp_path: Path) -> Iterator[tuple[Connection, Shard]]:
    """(the web process's end of the pipe, the shard); stopped, and its thread joined, after."""
    from server.db.engine import upgrade

    url = f"sqlite:///{tmp_path / 'shard.db'}"
    upgrade(url)
    web, child = mp.Pipe()
    sh = Shard(child, {"tick_hz": 60, "frame_fps": 30, "jpeg_quality": 80, "database_url": url})
    th = threading.Thread(target=sh.run, daemon=True)
    th.start()
    try:
        yield web, sh
    finally:
        web.send(("stop",))
        th.join(15)
    assert not th.is_alive()


def collect(web: Connection, seconds: float, ack_sid: str = "s1") -> dict[str, int]:
    """Messages by kind over `seconds`, acking every frame as a page that drew it would."""
    kinds: dict[str, int] = {}
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        if web.poll(0.05):
            msg = web.recv()
            kinds[msg[0]] = kinds.get(msg[0], 0) + 1
            if msg[0] == "frame":
                web.send(("ack", ack_sid, int.from_bytes(msg[2][4:8], "little")))
    return kinds
