"""The whole bridge on the emulated Falcon (`server.bench.falcon_emulator`): the force loop and
runner with a protocol peer (unplug and replug, an exception in the loop), the `socnav-bridge`
process stopped by SIGINT and SIGTERM, `--identify-buttons`, and a real `socnav serve` trial
started by the chosen button."""

from __future__ import annotations

import asyncio
import io
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from bridge.devices.falcon import LED_BLUE, FalconDevice
from bridge.runner import BridgeRunner, RunnerOptions, identify_buttons
from server.bench.falcon_emulator import CONFIG_ENV, EmulatedHand, EmulatorConfig, FalconEmulator
from server.bench.testpeer import PeerState, serve_peer
from server.pilot.clients import free_port

BRIDGE = [sys.executable, "-c", "from bridge.cli import main; main()"]
EMULATOR_MODULE = "server.bench.falcon_emulator"


@pytest.fixture
def firmware(tmp_path) -> tuple[bytes, Path]:
    blob = os.urandom(4000)  # a made-up image: Novint's firmware is never in the project
    path = tmp_path / "firmware.bin"
    path.write_bytes(blob)
    return blob, path


async def until(cond, timeout_s: float, what: str) -> None:
    """Wait for `cond` (a generous bound: the machine is shared)."""
    t_end = time.monotonic() + timeout_s
    while not cond():
        assert time.monotonic() < t_end, what
        await asyncio.sleep(0.002)


def forcing(runner: BridgeRunner) -> bool:
    out = runner.loop.output
    return out.handle.status == "ok" and abs(out.fx_n) + abs(out.fy_n) > 0.2


def test_unplug_and_replug_recover_within_3_s_at_zero_force(firmware) -> None:
    blob, path = firmware
    emu = FalconEmulator(EmulatorConfig(firmware=blob, stray_zero="random", boot_s=0.3))
    dev = FalconDevice(firmware_path=str(path), usb_backend=emu)
    port = free_port()
    runner = BridgeRunner(
        RunnerOptions(server=f"http://127.0.0.1:{port}", token="t", device="falcon"), device=dev
    )
    runner.client.backoff.initial_s = 0.05

    async def scenario() -> None:
        peer, peer_stop, stop = PeerState(), asyncio.Event(), asyncio.Event()
        tasks = [
            asyncio.create_task(serve_peer("127.0.0.1", port, peer, peer_stop)),
            asyncio.create_task(runner.serve(stop)),
        ]
        loop = runner.loop
        await until(lambda: forcing(runner), 60.0, "no force after homing")
        assert emu.obs.max_abs_motor > 0  # the Falcon is rendering it
        emu.unplug()  # power goes with the cable: firmware and calibration are lost
        await until(lambda: loop.output.handle.status == "fault", 10.0, "unplug not noticed")
        assert (loop.output.fx_n, loop.output.fy_n, loop.output.v_mps) == (0.0, 0.0, 0.0)
        await until(lambda: peer.last_state.status == "fault", 10.0, "fault not reported")
        await asyncio.sleep(0.6)  # out for a while: at least one reopen attempt fails
        n0, t_replug = loop.iterations, time.monotonic()
        emu.replug()
        await until(lambda: loop.output.handle.status != "fault", 30.0, "not reopened")
        reopen_s = time.monotonic() - t_replug
        # The loop ran all along (the reopen, with its firmware load, has its own thread).
        assert loop.iterations - n0 > 0.25 * 1000 * reopen_s
        await until(lambda: loop.output.handle.status == "ok", 30.0, "not homed again")
        t_ok = next(t for t, st in loop.status_changes if t > t_replug and st == "ok")
        # Nothing reaches an unplugged Falcon; a frame written just before the unplug can still
        # arrive after it (line time), so the recovery's frames are those from the replug on.
        t_back = emu.replugged_at if emu.replugged_at is not None else t_replug
        recovery = [m for t, m, _ in emu.obs.motor_log.copy() if t_back <= t < t_ok]
        assert recovery and all(m == (0, 0, 0) for m in recovery)  # zero force throughout
        await until(lambda: forcing(runner), 30.0, "force did not come back")
        stop.set()
        peer_stop.set()
        await asyncio.gather(*tasks)
        assert reopen_s <= 3.0, reopen_s
        assert emu.obs.images_complete == 2

    runner.start()
    try:
        asyncio.run(scenario())
    finally:
        runner.stop()
    assert emu.obs.last_motor == (0, 0, 0) and emu.obs.leds == LED_BLUE
    assert not emu.plugged or emu.obs.frames_without_homing_bit == 0


@pytest.mark.filterwarnings("ignore::pytest.PytestUnhandledThreadExceptionWarning")
def test_an_exception_in_the_loop_leaves_zero_force_and_a_fault(firmware) -> None:
    blob, path = firmware
    emu = FalconEmulator(EmulatorConfig(firmware=blob, firmware_loaded=True))
    dev = FalconDevice(firmware_path=str(path), usb_backend=emu)
    port = free_port()
    runner = BridgeRunner(
        RunnerOptions(server=f"http://127.0.0.1:{port}", token="t", device="falcon"), device=dev
    )

    def bug(*_args):
        raise ZeroDivisionError("a bug in the force law")

    async def scenario() -> PeerState:
        peer, peer_stop, stop = PeerState(), asyncio.Event(), asyncio.Event()
        server = asyncio.create_task(serve_peer("127.0.0.1", port, peer, peer_stop))
        bridge = asyncio.create_task(runner.serve(stop))
        await until(lambda: forcing(runner), 60.0, "no force after homing")
        runner.loop.law.compute = bug
        await asyncio.wait_for(bridge, 30.0)  # the bridge stops by itself
        peer_stop.set()
        await server
        return peer

    runner.start()
    try:
        peer = asyncio.run(scenario())
    finally:
        runner.stop()
    assert runner.loop_died and isinstance(runner.loop.error, ZeroDivisionError)
    assert peer.last_state.status == "fault" and peer.last_state.v_mps == 0.0
    assert emu.obs.last_motor == (0, 0, 0) and emu.obs.leds == LED_BLUE


def _bridge_process(tmp_path: Path, blob: bytes, port: int) -> tuple[subprocess.Popen, Path]:
    fw = tmp_path / "firmware.bin"
    fw.write_bytes(blob)
    record = tmp_path / "falcon.json"
    config = tmp_path / "emulator.json"
    config.write_text(
        json.dumps(
            {
                "firmware_path": str(fw),
                "record_path": str(record),
                "stray_zero": "always",
                "probe_misses": 2,
            }
        )
    )
    proc = subprocess.Popen(
        [
            *BRIDGE,
            "--server",
            f"http://127.0.0.1:{port}",
            "--token",
            "t",
            "--device",
            "falcon",
            "--firmware",
            str(fw),
            "--usb-backend",
            EMULATOR_MODULE,
            "--json",
            "--no-realtime",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, CONFIG_ENV: str(config)},
    )
    return proc, record


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_the_bridge_process_on_a_falcon_stops_at_zero_force(tmp_path, sig) -> None:
    peer = subprocess.Popen(
        [sys.executable, "-m", "server.bench.testpeer", "--port", "0"],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        port = int(peer.stdout.readline().split()[1])
        proc, record = _bridge_process(tmp_path, os.urandom(3000), port)
        try:
            t_end = time.monotonic() + 90.0
            for line in proc.stdout:  # one status line a second
                status = json.loads(line)
                if status["device_status"] == "ok" and abs(status["fx_n"]) > 0.2:
                    break
                assert time.monotonic() < t_end, "no force from the Falcon"
            proc.send_signal(sig)
            assert proc.wait(30) == 0, proc.stderr.read()
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    finally:
        peer.kill()
        peer.wait()
    seen = json.loads(record.read_text())
    assert seen["images_complete"] == 1 and seen["probes"] == 3  # two went unanswered
    assert seen["frames_with_force"] > 100 and seen["max_abs_motor"] > 0
    assert seen["last_motor"] == [0, 0, 0] and seen["leds"] == LED_BLUE
    assert seen["frames_without_homing_bit"] == 0 and seen["homed"] == [True, True, True]


def test_identify_buttons_names_the_bit_each_button_sets(firmware) -> None:
    blob, path = firmware
    hand = EmulatedHand()
    emu = FalconEmulator(EmulatorConfig(firmware=blob), hand)
    dev = FalconDevice(firmware_path=str(path), usb_backend=emu)
    out = io.StringIO()
    stop = threading.Event()

    def wait_for(text: str) -> None:
        t_end = time.monotonic() + 60.0
        while text not in out.getvalue():
            assert time.monotonic() < t_end, (text, out.getvalue())
            time.sleep(0.005)

    def user() -> None:
        try:
            wait_for("press each button")
            for mask, name in ((0x4, "button 3 (bit 2)"), (0x1, "button 1 (bit 0)")):
                hand.press(mask, time.monotonic(), 60.0)
                wait_for(name)
                hand.release(mask, time.monotonic())
                wait_for(f"{name}  [device homing]\nbuttons 0x0000: none")
        finally:
            stop.set()

    presser = threading.Thread(target=user, daemon=True)
    presser.start()
    assert identify_buttons(dev, out=out, stop=stop) == 0
    presser.join(5.0)
    lines = out.getvalue().splitlines()
    assert "buttons 0x0004: button 3 (bit 2)  [device homing]" in lines
    assert "buttons 0x0001: button 1 (bit 0)  [device homing]" in lines
    assert emu.obs.images_complete == 1  # the firmware was loaded to read the buttons
    assert emu.obs.max_abs_motor == 0 and emu.obs.last_motor == (0, 0, 0)


@pytest.mark.slow
def test_a_real_trial_is_started_by_the_chosen_falcon_button() -> None:
    """`bench bridge --device falcon-emulator` against `socnav serve`: the start button (3)
    starts a haptic trial, the Falcon renders its force, and the unplug is survived."""
    from server.bench.bridge import run_bench

    result = run_bench(duration_s=3.0, against="socnav", device="falcon-emulator")
    assert result["server"] == "socnav serve" and result["participants_tried"] >= 1
    assert result["firmware_load_attempts"] >= 1
    assert result["homing_flaps"] == 0
    assert result["recovery_max_motor"] == 0 and result["reopen_after_unplug_s"] <= 3.0
    assert result["watchdog_zero_ms"] < 250.0
    assert result["force_after_exit_n"] == [0.0, 0.0, 0.0]
