"""The simulated handle and hand, and the --device spec parser."""

import pytest

from bridge.devices import open_device
from bridge.devices.base import GRIP_BIT, DeviceError
from bridge.devices.hid import HidDevice
from bridge.devices.serial import SerialDevice
from bridge.devices.sim import Hand, SimDevice, SimParams
from bridge.mapping import MappingParams, axes_to_command
from bridge.protocol import DEFAULT_CONFIG, ServerTick


class Clock:
    def __init__(self) -> None:
        self.t = 10.0

    def __call__(self) -> float:
        return self.t


def settle(dev: SimDevice, clock: Clock, fx: float, fy: float, seconds: float = 1.0):
    state = None
    for _ in range(round(seconds * 1000)):
        clock.t += 0.001
        state = dev.exchange(fx, fy)
    return state


def test_force_reaches_the_handle_against_the_hand_spring() -> None:
    clock = Clock()
    dev = SimDevice(Hand("still"), clock=clock)
    dev.open()
    assert settle(dev, clock, 0.0, 0.0).axes == (0.0, 0.0, 0.0)
    p = SimParams()
    state = settle(dev, clock, 1.5, -0.75)
    # Equilibrium: the force is balanced by the hand's spring.
    assert dev.pos_m[0] == pytest.approx(1.5 / p.hand_stiffness_npm, rel=0.02)
    assert dev.pos_m[1] == pytest.approx(-0.75 / p.hand_stiffness_npm, rel=0.02)
    assert state.axes[0] == pytest.approx(dev.pos_m[0] / p.workspace_m)
    dev.close()
    with pytest.raises(DeviceError):
        dev.exchange(0.0, 0.0)


def test_end_stops_and_saturated_axes() -> None:
    clock = Clock()
    dev = SimDevice(Hand("push:1,1"), clock=clock)
    dev.open()
    state = settle(dev, clock, 8.0, 8.0)
    assert state.axes[:2] == (1.0, 1.0)
    assert dev.pos_m[0] < SimParams().limit_m + 0.01


def test_follow_hand_steers_to_v_opt_and_presses_grip_once_per_ready() -> None:
    tick = {"t": None}

    def view():
        return tick["t"], DEFAULT_CONFIG

    def mk(trial: str, v: float, w: float) -> ServerTick:
        return ServerTick(
            seq=1,
            sent_s=1.0,
            vopt_v_mps=v,
            vopt_omega_radps=w,
            fx_n=0.0,
            fy_n=0.0,
            haptic_enabled=False,
            trial=trial,
        )

    clock = Clock()
    dev = SimDevice(Hand("follow", view), clock=clock)
    dev.open()
    tick["t"] = mk("ready", 0.0, 0.0)
    presses = 0
    prev = False
    for _ in range(1000):
        clock.t += 0.001
        down = bool(dev.exchange(0.0, 0.0).buttons & GRIP_BIT)
        presses += down and not prev
        prev = down
    assert presses == 1
    tick["t"] = mk("running", 0.6, -0.5)
    state = settle(dev, clock, 0.0, 0.0, 2.0)
    v, w = axes_to_command(state.axes, MappingParams(), DEFAULT_CONFIG)
    assert v == pytest.approx(0.6, abs=0.05) and w == pytest.approx(-0.5, abs=0.05)


def test_bad_hand_and_device_specs() -> None:
    with pytest.raises(ValueError, match="hand"):
        Hand("wave")
    with pytest.raises(ValueError, match="hand"):
        Hand("push:1")
    with pytest.raises(ValueError, match="device"):
        open_device("joystick")
    with pytest.raises(ValueError, match="device"):
        open_device("hid:zz:1")
    assert isinstance(open_device("serial:/dev/ttyACM0"), SerialDevice)
    hid = open_device("hid:046d:c215")
    assert isinstance(hid, HidDevice) and (hid.vid, hid.pid) == (0x046D, 0xC215)
    assert isinstance(open_device("sim", hand="sine"), SimDevice)
