"""`socnav bench bridge`: the sim device's force loop against a device-channel server.

Measured, in this process, with the real loop, client and simulated handle:
- `loop_hz_median`: median of the loop iterations counted in each 1-s window;
- `loop_period_ms_p99` (and median): iteration start to iteration start;
- `setpoint_age_ms_p99` (and median): server send time (`tick.sent_s`) to the first loop
  iteration using that tick (same clock on loopback);
- `watchdog_zero_ms`: from SIGKILL of the server process (the connection dies with it) to the
  first loop iteration rendering exactly zero force; worst of `kills` repetitions;
- `watchdog_stall_zero_ms`: from SIGSTOP of the server (connection kept, no more ticks) to zero
  force, i.e. the 200 ms watchdog plus its ramp.

The server is a process the bench can kill: by default `python -m bridge.testpeer` (reported as
`"server": "test-peer"`), or any command given with `--server-cmd` that prints `ready PORT`.
"""

from __future__ import annotations

import asyncio
import os
import signal
import statistics
import subprocess
import sys
import time
from dataclasses import dataclass

from bridge.devices.sim import Hand, SimDevice
from bridge.runner import BridgeRunner, RunnerOptions


def _pct(values: list[float], q: float) -> float:
    s = sorted(values)
    if not s:
        return float("nan")
    return s[min(len(s) - 1, round(q * (len(s) - 1)))]


@dataclass
class _Peer:
    proc: subprocess.Popen
    port: int


def _start_peer(cmd: list[str]) -> _Peer:
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True)
    line = proc.stdout.readline() if proc.stdout else ""
    if not line.startswith("ready "):
        proc.kill()
        raise RuntimeError(f"server command did not print 'ready PORT': {line!r}")
    return _Peer(proc, int(line.split()[1]))


async def _until(cond, timeout_s: float, poll_s: float = 0.0005) -> bool:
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


def run_bench(
    duration_s: float = 10.0, kills: int = 3, server_cmd: list[str] | None = None
) -> dict:
    """Run the measurement; returns the JSON object (see the module docstring)."""
    base = baseline_loop()
    cmd = server_cmd or [sys.executable, "-m", "bridge.testpeer", "--port", "0"]
    peer = _start_peer(cmd)
    dev = SimDevice(Hand("still"))
    runner = BridgeRunner(
        RunnerOptions(server=f"http://127.0.0.1:{peer.port}", token="bench", device="sim"),
        device=dev,
    )
    runner.client.backoff.initial_s = 0.05
    runner.client.backoff.max_s = 0.2
    loop = runner.loop
    result: dict = {"server": "test-peer" if server_cmd is None else " ".join(cmd)}

    def forcing() -> bool:
        return abs(loop.output.fx_n) + abs(loop.output.fy_n) > 0.2

    async def scenario() -> None:
        nonlocal peer
        stop = asyncio.Event()
        task = asyncio.create_task(runner.serve(stop))
        if not await _until(forcing, 5.0, 0.01):
            raise RuntimeError("no force from the server within 5 s")
        await asyncio.sleep(0.5)
        loop.periods_s.clear()
        loop.setpoint_ages_s.clear()
        counts: list[int] = []
        t_next = time.monotonic() + 1.0
        n0 = loop.iterations
        while len(counts) < max(1, round(duration_s)):
            await asyncio.sleep(max(0.0, t_next - time.monotonic()))
            n1 = loop.iterations
            counts.append(n1 - n0)
            n0 = n1
            t_next += 1.0
        periods = [p * 1000.0 for p in loop.periods_s]
        ages = [a * 1000.0 for a in loop.setpoint_ages_s]
        result.update(
            duration_s=float(len(counts)),
            loop_hz_median=float(statistics.median(counts)),
            loop_period_ms_median=round(statistics.median(periods), 4),
            loop_period_ms_p99=round(_pct(periods, 0.99), 4),
            loop_period_ms_max=round(max(periods), 4),
            setpoint_age_ms_median=round(statistics.median(ages), 3),
            setpoint_age_ms_p99=round(_pct(ages, 0.99), 3),
            loop_step_us_median=round(statistics.median(loop.step_s) * 1e6, 1),
            baseline_loop_period_ms_p99=round(_pct(base, 0.99), 4),
            realtime_priority=loop.realtime_priority,
            ticks_used=len(ages),
            states_sent=runner.client.stats.states_sent,
        )
        # Silent server: SIGSTOP keeps the socket open but no more ticks come.
        t_stop = time.monotonic()
        os.kill(peer.proc.pid, signal.SIGSTOP)
        ok = await _until(lambda: loop.zero_since_mono is not None, 2.0)
        result["watchdog_stall_zero_ms"] = (
            round((loop.zero_since_mono - t_stop) * 1000.0, 2) if ok else None
        )
        os.kill(peer.proc.pid, signal.SIGCONT)
        # Crash: SIGKILL the server; the kernel closes the connection.
        kill_ms: list[float] = []
        for i in range(kills):
            if not await _until(forcing, 5.0, 0.01):
                raise RuntimeError("force did not come back after a restart")
            await asyncio.sleep(0.3)
            t_kill = time.monotonic()
            os.kill(peer.proc.pid, signal.SIGKILL)
            ok = await _until(lambda: loop.zero_since_mono is not None, 2.0)
            kill_ms.append(round((loop.zero_since_mono - t_kill) * 1000.0, 2) if ok else 1e9)
            peer.proc.wait()
            if i < kills - 1:
                peer = _start_peer([*cmd[:-1], str(peer.port)] if cmd[-2:-1] == ["--port"] else cmd)
        result["watchdog_zero_ms"] = max(kill_ms)
        result["watchdog_zero_ms_each"] = kill_ms
        result["reconnects"] = runner.client.stats.connects - 1
        stop.set()
        await task

    runner.start()
    try:
        asyncio.run(scenario())
    finally:
        runner.stop()
        if peer.proc.poll() is None:
            peer.proc.kill()
            peer.proc.wait()
    result["force_after_exit_n"] = list(dev.force_n)
    return result
