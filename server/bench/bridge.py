"""`socnav bench bridge`: the bridge's force loop against a device-channel server.

The device (`device`): `sim` (the simulated handle, `bridge.devices.sim`) or
`falcon-emulator` (the real Falcon driver, through pyftdi and pyusb, against the emulated
Falcon of `server.bench.falcon_emulator`: its FTDI chip's 1 ms latency ticks set the pace).

Measured, in this process, with the real loop, client and device:
- `loop_hz_median`: median of the loop iterations counted in each 1-s window;
- `loop_period_ms_p99` (and median, max): iteration start to iteration start;
- `setpoint_age_ms_p99` (and median): server send time (`tick.sent_s`) to the first loop
  iteration using that tick (same clock on loopback);
- `watchdog_zero_ms`: from SIGKILL of the server process (the connection dies with it) to the
  first loop iteration rendering exactly zero force (worst of the kills);
- `watchdog_stall_zero_ms`: from SIGSTOP of the server (connection kept, no more ticks) to zero
  force, i.e. the 200 ms watchdog (`watchdog_stall_after_last_tick_ms`: from the last tick);
- each watchdog measurement starts from live force and a tick less than 20 ms old;
- `baseline_loop_period_ms_p99`: a bare sleep-paced loop in the same run (the machine's floor).

With `falcon-emulator`, also: `firmware_load_attempts` (of the first open; the emulated
Falcon leaves its first probes unanswered and answers with or without the stray 00),
`firmware_open_s` (the first open, firmware load included); `homing_flaps` (device status
changes after it first homed, up to the unplug); then the cable is pulled (the Falcon loses
power, so its firmware and calibration) and pushed back: `reopen_after_unplug_s` (replug to
the device open again), `rehomed_after_unplug_s` (to homed again: the emulated user sweeps
the handle while the LED is red), `recovery_max_motor` (the largest motor value the Falcon
received from the replug until it was homed again: 0 is zero force throughout; nothing
reaches it while unplugged) and
`loop_hz_during_recovery` (the loop keeps running while the device is reopened).

Servers (`against`): `socnav` runs `socnav serve` (server.pilot.clients.ServerProcess) on its
own SQLite database, enrols demo participants until one's first hall trial is a haptic
condition, has a minimal browser acknowledge frames, and starts the trial with the simulated
grip; `test-peer` runs `python -m server.bench.testpeer` (scripted v_opt, haptics on). The JSON's
`server` key says which one was measured.
"""

from __future__ import annotations

import asyncio
import json
import os
import random
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from bridge.devices.base import Device
from bridge.devices.sim import Hand, SimDevice
from bridge.runner import BridgeRunner, RunnerOptions

DEVICES = ("sim", "falcon-emulator")
EMULATED_FIRMWARE_BYTES = 8000
"""A made-up image of about the size of libnifalcon's nvent firmware."""
FALCON_START_BUTTON = 3
"""The start button the bench chooses on the emulated Falcon (bit 2)."""


def _pct(values: list[float], q: float) -> float:
    s = sorted(values)
    if not s:
        return float("nan")
    return s[min(len(s) - 1, round(q * (len(s) - 1)))]


async def _until(cond: Callable[[], bool], timeout_s: float, poll_s: float = 0.0005) -> bool:
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        if cond():
            return True
        await asyncio.sleep(poll_s)
    return cond()


def baseline_loop(seconds: float = 3.0, period_s: float = 0.001) -> list[float]:
    """Periods (ms) of a bare time.sleep-paced loop doing nothing: the machine's floor now."""
    periods: list[float] = []
    next_t = last = time.monotonic()
    t_end = last + seconds
    while last < t_end:
        next_t += period_s
        delay = next_t - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        t = time.monotonic()
        periods.append((t - last) * 1000.0)
        last = t
    return periods


class _Browser:
    """A minimal participant page: acknowledges frames, keeps the last trial status."""

    def __init__(self, base_url: str, token: str) -> None:
        self.url = base_url.replace("http://", "ws://") + f"/ws/session/{token}"
        self.status = ""

    async def run(self, stop: asyncio.Event) -> None:
        import websockets

        from server.live.protocol import unpack_frame_header

        try:
            async with websockets.connect(self.url, max_size=2**22, compression=None) as ws:
                while not stop.is_set():
                    try:
                        msg = await asyncio.wait_for(ws.recv(), timeout=0.2)
                    except TimeoutError:
                        continue
                    if isinstance(msg, bytes):
                        seq = unpack_frame_header(msg)[0]
                        await ws.send(json.dumps({"type": "ack", "seq": seq}))
                    else:
                        obj = json.loads(msg)
                        if obj.get("type") == "trial":
                            self.status = str(obj.get("status"))
        except Exception:  # the server was killed: the bench measures that on purpose
            return


async def _measure(runner: BridgeRunner, duration_s: float, result: dict) -> None:
    loop = runner.loop
    loop.periods_s.clear()
    loop.setpoint_ages_s.clear()
    loop.step_s.clear()
    counts: list[int] = []
    t_next = time.monotonic() + 1.0
    n0 = loop.iterations
    while len(counts) < max(1, round(duration_s)):
        await asyncio.sleep(max(0.0, t_next - time.monotonic()))
        n1 = loop.iterations
        counts.append(n1 - n0)
        n0 = n1
        t_next += 1.0
    periods = [p * 1000.0 for p in loop.periods_s.copy()]  # copy: atomic
    ages = [a * 1000.0 for a in loop.setpoint_ages_s.copy()]
    result.update(
        duration_s=float(len(counts)),
        loop_hz_median=float(statistics.median(counts)),
        loop_period_ms_median=round(statistics.median(periods), 4),
        loop_period_ms_p99=round(_pct(periods, 0.99), 4),
        loop_period_ms_max=round(max(periods), 4),
        setpoint_age_ms_median=round(statistics.median(ages), 3) if ages else None,
        setpoint_age_ms_p99=round(_pct(ages, 0.99), 3) if ages else None,
        loop_step_us_median=round(statistics.median(loop.step_s.copy()) * 1e6, 1),
        realtime_priority=loop.realtime_priority,
        network_realtime_priority=runner.network_realtime,
        ticks_used=len(ages),
        states_sent=runner.client.stats.states_sent,
    )


def _forcing(runner: BridgeRunner) -> Callable[[], bool]:
    return lambda: abs(runner.loop.output.fx_n) + abs(runner.loop.output.fy_n) > 0.2


async def _armed(runner: BridgeRunner) -> float:
    """Wait until force is on and a tick arrived within the last 20 ms (so the measurement
    starts from a live setpoint, not from a server that already paused on a loaded machine);
    returns that tick's receipt time (monotonic s)."""
    forcing = _forcing(runner)

    def ready() -> bool:
        tick_mono = runner.box.snapshot()[1]
        return (
            forcing()
            and runner.loop.zero_since_mono is None
            and (time.monotonic() - tick_mono < 0.02)
        )

    await asyncio.sleep(0.2)
    if not await _until(ready, 10.0, 0.0005):
        raise RuntimeError("no live force to measure the watchdog with")
    return runner.box.snapshot()[1]


async def _stall_then_kill(
    runner: BridgeRunner, pid: int, result: dict, kill: Callable[[], None]
) -> float:
    """SIGSTOP (watchdog) then SIGCONT; then kill(); returns the kill-to-zero time (ms)."""
    loop = runner.loop
    last_tick = await _armed(runner)
    t_stop = time.monotonic()
    os.kill(pid, signal.SIGSTOP)
    ok = await _until(lambda: loop.zero_since_mono is not None, 2.0)
    if ok:
        result["watchdog_stall_zero_ms"] = round((loop.zero_since_mono - t_stop) * 1000.0, 2)
        result["watchdog_stall_after_last_tick_ms"] = round(
            (loop.zero_since_mono - last_tick) * 1000.0, 2
        )
    os.kill(pid, signal.SIGCONT)
    await _armed(runner)
    t_kill = time.monotonic()
    kill()
    ok = await _until(lambda: loop.zero_since_mono is not None, 2.0)
    return round((loop.zero_since_mono - t_kill) * 1000.0, 2) if ok else 1e9


class _BenchDevice:
    """The device the bench drives, with its user: presses the start button, and says what
    force the device was left with."""

    def __init__(self, kind: str, hand: str) -> None:
        if kind not in DEVICES:
            raise ValueError(f"device: unknown {kind!r} ({', '.join(DEVICES)})")
        self.kind = kind
        self.emulator = None
        self._tmp: tempfile.TemporaryDirectory | None = None
        if kind == "sim":
            self.device: Device = SimDevice(Hand(hand))
            self.start_button = 1
            return
        from bridge.devices.falcon import CENTRE_Z_M, FalconDevice
        from server.bench.falcon_emulator import EmulatedHand, EmulatorConfig, FalconEmulator

        self._tmp = tempfile.TemporaryDirectory(prefix="socnav-falcon-")
        blob = random.Random(0).randbytes(EMULATED_FIRMWARE_BYTES)
        path = Path(self._tmp.name) / "firmware.bin"
        path.write_bytes(blob)
        fwd, lat = (float(v) for v in hand.split(":")[1].split(",")) if ":" in hand else (0, 0)
        rest = (-lat * 0.04, 0.0, CENTRE_Z_M - fwd * 0.04)  # the driver's axes, 4 cm range
        config = EmulatorConfig(firmware=blob, stray_zero="random", probe_misses=2, seed=1)
        self.emulator = FalconEmulator(config, EmulatedHand(rest_m=rest))
        self.device = FalconDevice(firmware_path=str(path), usb_backend=self.emulator)
        self.start_button = FALCON_START_BUTTON

    def options(self, server: str, token: str) -> RunnerOptions:
        device = "sim" if self.kind == "sim" else "falcon"
        return RunnerOptions(
            server=server, token=token, device=device, start_button=self.start_button
        )

    def press_start(self) -> None:
        if isinstance(self.device, SimDevice):
            self.device.press_grip()
        else:
            self.emulator.hand.press(1 << (self.start_button - 1), time.monotonic(), 0.15)

    def force_after_exit_n(self) -> list[float]:
        if isinstance(self.device, SimDevice):
            return list(self.device.force_n)
        return [round(f, 6) for f in self.emulator.force_n()]

    def cleanup(self) -> None:
        if self._tmp is not None:
            self._tmp.cleanup()


async def _homed(runner: BridgeRunner, bench_dev: _BenchDevice, result: dict) -> None:
    """Falcon: wait for the first homing (the emulated user sweeps while the LED is red)."""
    if bench_dev.emulator is None:
        return
    result.setdefault("firmware_load_attempts", bench_dev.device.firmware_load_attempts)
    if not await _until(lambda: runner.loop.output.handle.status == "ok", 30.0, 0.01):
        raise RuntimeError("the emulated Falcon did not home within 30 s")


async def _unplug_and_replug(runner: BridgeRunner, bench_dev: _BenchDevice, result: dict) -> None:
    """Falcon: count the status flaps so far, then pull the cable and push it back."""
    emu = bench_dev.emulator
    if emu is None:
        return
    loop = runner.loop
    changes = list(loop.status_changes)
    first_ok = next(i for i, (_, st) in enumerate(changes) if st == "ok")
    result["homing_flaps"] = len(changes) - first_ok - 1
    reopens0 = loop.reopens
    emu.unplug()  # the Falcon loses power with the cable: firmware and calibration are gone
    if not await _until(lambda: loop.output.handle.status == "fault", 5.0, 0.001):
        raise RuntimeError("the unplug was not noticed within 5 s")
    await asyncio.sleep(0.3)
    t_replug = time.monotonic()
    n0 = loop.iterations
    emu.replug()
    if not await _until(lambda: loop.output.handle.status == "ok", 30.0, 0.001):
        raise RuntimeError("the Falcon was not back and homed within 30 s of the replug")
    n1, t1 = loop.iterations, time.monotonic()
    after = [(t, st) for t, st in loop.status_changes if t > t_replug]
    t_open = next(t for t, st in after if st != "fault")
    t_ok = next(t for t, st in after if st == "ok")
    log = emu.obs.motor_log.copy()  # copy: atomic
    # Nothing reaches an unplugged Falcon, so the recovery's frames are those from the replug
    # on (a frame written just before the unplug can still arrive after it: line time).
    t_back = emu.replugged_at if emu.replugged_at is not None else t_replug
    motors = [max(map(abs, m)) for t, m, _ in log if t_back <= t < t_ok]
    result.update(
        reopen_after_unplug_s=round(t_open - t_replug, 3),
        rehomed_after_unplug_s=round(t_ok - t_replug, 3),
        recovery_max_motor=max(motors, default=0),
        recovery_frames=len(motors),
        loop_hz_during_recovery=round((n1 - n0) / (t1 - t_replug), 1),
        reopens=loop.reopens - reopens0,
    )


def _bench_test_peer(duration_s: float, kills: int, result: dict, bench_dev: _BenchDevice) -> None:
    cmd = [sys.executable, "-m", "server.bench.testpeer", "--port", "0"]

    def start(port: int = 0) -> tuple[subprocess.Popen, int]:
        proc = subprocess.Popen([*cmd[:-1], str(port)], stdout=subprocess.PIPE, text=True)
        line = proc.stdout.readline() if proc.stdout else ""
        if not line.startswith("ready "):
            proc.kill()
            raise RuntimeError(f"test peer did not start: {line!r}")
        return proc, int(line.split()[1])

    proc, port = start()
    runner = BridgeRunner(
        bench_dev.options(f"http://127.0.0.1:{port}", "bench"), device=bench_dev.device
    )
    runner.client.backoff.initial_s, runner.client.backoff.max_s = 0.05, 0.2
    result["server"] = "test-peer"

    async def scenario() -> None:
        nonlocal proc
        stop = asyncio.Event()
        task = asyncio.create_task(runner.serve(stop))
        await _homed(runner, bench_dev, result)
        if not await _until(_forcing(runner), 5.0, 0.01):
            raise RuntimeError("no force from the test peer within 5 s")
        await asyncio.sleep(0.5)
        await _measure(runner, duration_s, result)
        await _unplug_and_replug(runner, bench_dev, result)
        kill_ms = []
        for i in range(kills):
            p = proc
            kill_ms.append(await _stall_then_kill(runner, p.pid, result, p.kill))
            p.wait()
            if i < kills - 1:
                proc, _ = start(port)
        result["watchdog_zero_ms"] = max(kill_ms)
        result["watchdog_zero_ms_each"] = kill_ms
        result["reconnects"] = runner.client.stats.connects - 1
        stop.set()
        await task

    t0 = time.monotonic()
    runner.start()
    if bench_dev.emulator is not None:
        result["firmware_open_s"] = round(time.monotonic() - t0, 3)
    try:
        asyncio.run(scenario())
    finally:
        runner.stop()
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def _bench_socnav(duration_s: float, result: dict, bench_dev: _BenchDevice) -> None:
    from server.pilot.clients import ServerProcess, walk_to_first_hall_trial

    result["server"] = "socnav serve"
    srv = ServerProcess(shards=1).start()
    dev = bench_dev.device
    try:
        ex = srv.experimenter()

        async def attempt(token: str) -> bool:
            """Drive this participant's first trial; measure if it is a haptic condition."""
            runner = BridgeRunner(bench_dev.options(srv.base_url, token), device=dev)
            browser = _Browser(srv.base_url, token)
            stop = asyncio.Event()
            t0 = time.monotonic()
            runner.start()
            if bench_dev.emulator is not None:
                result.setdefault("firmware_open_s", round(time.monotonic() - t0, 3))
            tasks = [
                asyncio.create_task(runner.serve(stop)),
                asyncio.create_task(browser.run(stop)),
            ]

            def tick_haptic() -> bool:
                tick = runner.box.snapshot()[0]
                return bool(tick and tick.haptic_enabled)

            try:
                if not await _until(lambda: runner.box.snapshot()[0] is not None, 10.0, 0.01):
                    raise RuntimeError("no tick from the server within 10 s")
                await _homed(runner, bench_dev, result)
                await asyncio.sleep(0.5)
                bench_dev.press_start()
                if not await _until(tick_haptic, 3.0, 0.01):
                    return False
                await asyncio.sleep(0.5)
                await _measure(runner, duration_s, result)
                await _unplug_and_replug(runner, bench_dev, result)
                result["watchdog_zero_ms"] = await _stall_then_kill(
                    runner, srv.proc.pid, result, srv.kill
                )
                result["watchdog_zero_ms_each"] = [result["watchdog_zero_ms"]]
                return True
            finally:
                stop.set()
                await asyncio.gather(*tasks, return_exceptions=True)
                runner.stop()

        async def scenario() -> None:
            study = ex.hall_study_id()
            for n in range(1, 9):
                token = ex.enrol(study)
                trial = await asyncio.to_thread(walk_to_first_hall_trial, srv.base_url, token)
                if trial.get("condition") not in (None, "H", "HV-T", "HV-B"):
                    continue  # a condition without force
                if await attempt(token):
                    result["participants_tried"] = n
                    return
            raise RuntimeError("no haptic condition among the first trials of 8 participants")

        asyncio.run(scenario())
    finally:
        srv.stop()
        srv._tmp.cleanup()
    dev.close()


def run_bench(
    duration_s: float = 10.0, kills: int = 3, against: str = "socnav", device: str = "sim"
) -> dict:
    """Run the measurement; returns the JSON object (see the module docstring)."""
    if against not in ("socnav", "test-peer"):
        raise ValueError(f"against: unknown server {against!r} (socnav, test-peer)")
    bench_dev = _BenchDevice(device, "push:0.5,0.3" if against == "socnav" else "still")
    base = baseline_loop()
    result: dict = {"device": device}
    try:
        if against == "socnav":
            _bench_socnav(duration_s, result, bench_dev)
        else:
            _bench_test_peer(duration_s, kills, result, bench_dev)
    finally:
        bench_dev.cleanup()
    result["baseline_loop_period_ms_p99"] = round(_pct(base, 0.99), 4)
    result["force_after_exit_n"] = bench_dev.force_after_exit_n()
    return result
