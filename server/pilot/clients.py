"""Real clients of a running server, as its users would be: the pilots, the benches and the
tests use them.

`ServerProcess` runs `socnav serve` on a free loopback port against its own database and
reads the admin login `serve` prints when it creates the install (`login`), as a person would.
`Experimenter` logs in to the admin API with a username and password and enrols participants.
`walk_to_first_hall_trial` consents and ends the familiarization drive as a participant.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import re
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx

from server.live.protocol import unpack_frame_header

LOGIN_LINE = re.compile(r"admin dashboard:\s+\S+\s+login (\S+) / (\S+)")
"""The admin login as `socnav serve` prints it on the run that creates the install."""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class ServerProcess:
    """`socnav serve` in a child process; a context manager. SIGKILL-able for fault tests.

    `login` is the (username, password) to log in with: the one `serve` printed when it
    created the install (on a new database), else the caller's. Without `secret_key` the
    server uses its install's own key, as a default install does (kept beside a SQLite file,
    else in this instance's temporary directory)."""

    def __init__(
        self,
        database_url: str | None = None,
        shards: int = 2,
        env: dict[str, str] | None = None,
        secret_key: str | None = None,
        port: int | None = None,
        login: tuple[str, str] | None = None,
    ) -> None:
        self._tmp = tempfile.TemporaryDirectory(prefix="socnav-")
        self.database_url = database_url or f"sqlite:///{Path(self._tmp.name) / 'socnav.db'}"
        self.port = port or free_port()
        self.base_url = f"http://127.0.0.1:{self.port}"
        self.secret_key = secret_key
        self.shards = shards
        self.extra_env = env or {}
        self.login = login
        self.proc: subprocess.Popen | None = None
        self.log_path = Path(self._tmp.name) / "server.log"

    def start(self, timeout_s: float = 120.0) -> ServerProcess:
        env = {k: v for k, v in os.environ.items() if k != "SOCNAV_SECRET_KEY"}
        env.update(
            {
                "DATABASE_URL": self.database_url,
                "SOCNAV_LIVE_SHARDS": str(self.shards),
                # Tests and benches drive haptic trials without a handle (recorded as run
                # without force); `socnav pilot` and the gating's tests require a device.
                "SOCNAV_HAPTIC_DEVICE_REQUIRED": "false",
                **self.extra_env,
            }
        )
        if self.secret_key is not None:
            env["SOCNAV_SECRET_KEY"] = self.secret_key
        elif not self.database_url.startswith("sqlite:///"):
            env.setdefault("SOCNAV_SECRET_KEY_FILE", str(Path(self._tmp.name) / "secret-key"))
        cmd = [sys.executable, "-m", "server.cli", "serve", "--port", str(self.port)]
        self._log = open(self.log_path, "ab")  # noqa: SIM115 - closed in stop()
        self.proc = subprocess.Popen(cmd, env=env, stdout=self._log, stderr=subprocess.STDOUT)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"server exited: {self.log_path.read_text()[-3000:]}")
            with contextlib.suppress(httpx.HTTPError, ValueError):
                r = httpx.get(f"{self.base_url}/api/health", timeout=1.0)
                if r.status_code == 200 and r.json()["ready"]:
                    found = LOGIN_LINE.search(self.log_path.read_text(errors="replace"))
                    if self.login is None and found:
                        self.login = (found[1], found[2])
                    return self
            time.sleep(0.2)
        self.kill()  # never leave a half-started server behind
        raise TimeoutError(f"server did not start: {self.log_path.read_text()[-3000:]}")

    def kill(self) -> None:
        """SIGKILL: no shutdown code runs (the crash case)."""
        if self.proc is not None:
            self.proc.kill()
            self.proc.wait()
            self.proc = None

    def stop(self) -> None:
        if self.proc is not None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
            self.proc = None
        if getattr(self, "_log", None):
            self._log.close()

    def experimenter(self) -> Experimenter:
        """The admin API logged in with this server's `login`."""
        if self.login is None:
            raise RuntimeError(
                "no login for this server: it printed none (an existing install); pass "
                "ServerProcess(login=(username, password))"
            )
        return Experimenter(self.base_url, *self.login)

    def stats(self, histogram: bool = False) -> dict:
        """GET /api/live/stats (logged in)."""
        with self.experimenter() as ex:
            r = ex.http.get("/api/live/stats", params={"histogram": histogram})
            r.raise_for_status()
            return r.json()

    def __enter__(self) -> ServerProcess:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
        self._tmp.cleanup()


class Experimenter:
    """The admin API as an experimenter (cookie session + CSRF header); a context manager
    that closes its connection."""

    def __init__(self, base_url: str, username: str, password: str) -> None:
        self.http = httpx.Client(base_url=base_url, timeout=30.0)
        r = self.http.post("/api/admin/login", json={"username": username, "password": password})
        r.raise_for_status()
        self.csrf = r.json()["csrf_token"]

    def __enter__(self) -> Experimenter:
        return self

    def __exit__(self, *exc) -> None:
        self.http.close()

    def post(self, path: str, body: dict | None = None) -> httpx.Response:
        r = self.http.post(path, json=body or {}, headers={"X-CSRF-Token": self.csrf})
        r.raise_for_status()
        return r

    def demo_study_id(self) -> int:
        from server.study.seed import DEMO_STUDY_NAME

        studies = self.http.get("/api/admin/studies").json()
        return next(s["id"] for s in studies if s["name"] == DEMO_STUDY_NAME)

    def hall_study_id(self) -> int:
        """A study with the demo's protocol but no minimum practice ("ready" ends the
        familiarization at once), created on first use: for tests and benches that begin at
        the first hall trial (`walk_to_first_hall_trial`), not at the practice."""
        from server.study.config import load_demo_config

        name = "demo without minimum practice"
        for s in self.http.get("/api/admin/studies").json():
            if s["name"] == name:
                return s["id"]
        cfg = load_demo_config()
        fam = cfg.familiarization.model_copy(update={"min_drive_s": 0.0, "goal_required": False})
        config = cfg.model_copy(update={"familiarization": fam}).model_dump(mode="json")
        return self.post("/api/admin/studies", {"name": name, "config": config}).json()["id"]

    def enrol(self, study_id: int | None = None) -> str:
        """Enrol a participant; their access token."""
        sid = study_id if study_id is not None else self.demo_study_id()
        return self.post(f"/api/admin/studies/{sid}/participants").json()["token"]


def walk_to_first_hall_trial(base_url: str, token: str, timeout_s: float = 60.0) -> dict:
    """Consent (HTTP), then end the familiarization drive (websocket `ready`): the participant
    is at learning trial 1, in a hall with people. Returns that trial's `trial` message. The
    study must accept "ready" at once (no minimum practice: `Experimenter.hall_study_id`)."""
    import websockets

    with httpx.Client(base_url=base_url, timeout=30.0) as http:
        r = http.post(f"/api/p/{token}/consent", json={"agree": True, "submission_id": "c1"})
        r.raise_for_status()

    async def walk() -> dict:
        url = base_url.replace("http://", "ws://") + f"/ws/session/{token}"
        async with websockets.connect(url, max_size=2**22, compression=None) as ws:
            async with asyncio.timeout(timeout_s):
                while True:
                    msg = await ws.recv()
                    if isinstance(msg, bytes):
                        seq = unpack_frame_header(msg)[0]
                        await ws.send(json.dumps({"type": "ack", "seq": seq}))
                        continue
                    obj = json.loads(msg)
                    if obj.get("type") != "trial" or obj.get("status") != "ready":
                        continue
                    if obj.get("phase") == "familiarization":
                        await ws.send(json.dumps({"type": "ready"}))
                    else:
                        return obj

    return asyncio.run(walk())
