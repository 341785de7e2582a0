"""Falcon kinematics at known poses, and the driver (through pyftdi and pyusb) against the
emulated Falcon of `server.bench.falcon_emulator`, written from libnifalcon's behaviour."""

import math
import os
import random
import statistics
import time

import pytest

from bridge.devices import kinematics as kin
from bridge.devices.base import DeviceError
from bridge.devices.falcon import (
    CENTRE_Z_M,
    FIRMWARE_ATTEMPTS,
    LED_BLUE,
    LED_GREEN,
    LED_RED,
    NO_REPLY_S,
    FalconDevice,
    FrameReader,
    decode_frame,
    encode_frame,
)
from server.bench.falcon_emulator import (
    EmulatedHand,
    EmulatorConfig,
    FalconEmulator,
    arm_angles_rad,
    pack_report,
    unpack_command,
)

# --- kinematics -----------------------------------------------------------------------------


def test_encoder_angle_conversion() -> None:
    assert math.degrees(kin.encoder_to_angle_rad(0)) == pytest.approx(35.0)
    # 1280 counts per motor turn, geared by 14.25 / 110: one count is about 0.0364 degrees.
    step = math.degrees(kin.encoder_to_angle_rad(1000)) - 35.0
    assert step == pytest.approx(1000 * 0.01425 * 360 / (1280 * 0.110))
    for e in (-3000, -1, 0, 7, 2500):
        assert kin.angle_to_encoder(kin.encoder_to_angle_rad(e)) == e


def test_equal_angles_put_the_handle_on_the_axis() -> None:
    t = kin.encoder_to_angle_rad(0)
    x, y, z = kin.forward((t, t, t))
    assert abs(x) < 1e-12 and abs(y) < 1e-12
    assert 0.10 < z < 0.16
    # Larger angles (arms swung out) move the handle further out along z.
    z2 = kin.forward((t + 0.1, t + 0.1, t + 0.1))[2]
    assert z2 > z


def _halfangle_ik(p):
    """libnifalcon's form of the leg equation (tan half-angle quadratic, its root)."""
    out = []
    for i in range(3):
        pu, pv, pw = kin.leg_point(i, p)
        s3 = math.sin(math.acos((pv + kin.F_M) / kin.B_M))
        length = kin.D_M + kin.E_M + kin.B_M * s3
        x, z = pu + kin.C_M, pw
        k = x * x + z * z + kin.A_M**2 - length * length
        t = (2 * kin.A_M * z - math.sqrt(4 * kin.A_M**2 * (x * x + z * z) - k * k)) / (
            k + 2 * kin.A_M * x
        )
        out.append(2 * math.atan(t))
    return out


POSES = [
    (0.0, 0.0, 0.11),
    (0.02, -0.01, 0.12),
    (-0.03, 0.02, 0.09),
    (0.0, 0.04, 0.13),
    (0.035, 0.035, 0.1),
]


@pytest.mark.parametrize("p", POSES)
def test_inverse_and_forward_agree(p) -> None:
    theta = kin.inverse(p)
    assert theta == pytest.approx(_halfangle_ik(p), abs=1e-9)
    assert kin.forward(theta) == pytest.approx(p, abs=1e-9)


@pytest.mark.parametrize("p", POSES)
def test_torques_are_the_jacobian_transpose(p) -> None:
    force = (1.0, -2.0, 0.5)
    tau = kin.joint_torques(p, force)
    theta = kin.inverse(p)
    eps = 1e-6
    for j in range(3):  # virtual work: tau_j = F . dp/dtheta_j
        tp, tm = list(theta), list(theta)
        tp[j] += eps
        tm[j] -= eps
        dp = [
            (a - b) / (2 * eps)
            for a, b in zip(kin.forward(tuple(tp), p), kin.forward(tuple(tm), p), strict=True)
        ]
        assert tau[j] == pytest.approx(
            sum(f * d for f, d in zip(force, dp, strict=True)), rel=1e-5, abs=1e-9
        )
    assert kin.cartesian_force(p, tau) == pytest.approx(force, abs=1e-9)


def test_axial_force_on_the_axis_loads_all_motors_equally() -> None:
    t = kin.encoder_to_angle_rad(0)
    p = kin.forward((t, t, t))
    tau = kin.joint_torques(p, (0.0, 0.0, 3.0))
    assert tau[0] == pytest.approx(tau[1]) and tau[1] == pytest.approx(tau[2])
    assert abs(tau[0]) > 0.01


def test_motor_values_are_scaled_together() -> None:
    assert kin.torques_to_motor((0.1, -0.2, 0.05)) == (-1000, 2000, -500)
    vals = kin.torques_to_motor((10.0, -5.0, 1.0))
    assert max(abs(v) for v in vals) == 32767
    assert vals[1] / vals[0] == pytest.approx(-0.5, abs=1e-4)


def test_unreachable_position_is_an_error() -> None:
    with pytest.raises(kin.KinematicsError):
        kin.inverse((0.0, 0.0, 0.5))


# --- frames ---------------------------------------------------------------------------------


def test_frame_round_trip_and_reader() -> None:
    f = encode_frame((-1234, 32767, -32768), 0x35)
    assert len(f) == 16 and f[:1] == b"<" and f[15:] == b">"
    assert all(0x41 <= b <= 0x50 for b in f[1:13])  # value nibbles
    assert decode_frame(f) == ((-1234, 32767, -32768), 0x35)
    r = FrameReader()
    assert r.feed(b"xx<AAA" + f[:5]) == []
    assert r.feed(f[5:] + f) == [f, f] and r.malformed >= 1


def test_emulator_and_driver_agree_on_frames_and_kinematics() -> None:
    """Two independent implementations (the emulator's from libnifalcon's formatInput /
    formatOutput and IK, the driver's own) agree, so either can catch the other."""
    rng = random.Random(3)
    for _ in range(500):
        values = tuple(rng.randint(-32768, 32767) for _ in range(3))
        info = rng.randint(0, 0x7F)
        assert unpack_command(encode_frame(values, info)) == (values, info)
        assert decode_frame(pack_report(values, info)) == (values, info)
    for _ in range(200):
        p = (rng.uniform(-0.03, 0.03), rng.uniform(-0.03, 0.03), rng.uniform(0.09, 0.15))
        assert arm_angles_rad(p) == pytest.approx(kin.inverse(p), abs=1e-9)


# --- the driver against the emulated Falcon -------------------------------------------------


@pytest.fixture(scope="module")
def firmware(tmp_path_factory) -> tuple[bytes, str]:
    """A made-up firmware image (Novint's is never part of the project) and its file."""
    blob = os.urandom(3000)
    path = tmp_path_factory.mktemp("falcon") / "firmware.bin"
    path.write_bytes(blob)
    return blob, str(path)


def falcon(firmware, hand: EmulatedHand | None = None, skip_echo_check: bool = False, **cfg):
    blob, path = firmware
    emu = FalconEmulator(EmulatorConfig(firmware=blob, **cfg), hand)
    return emu, FalconDevice(firmware_path=path, usb_backend=emu, skip_echo_check=skip_echo_check)


def until_homed(dev: FalconDevice, timeout_s: float = 20.0) -> None:
    """Exchange at zero force until the Falcon is homed and the user's sweep has ended."""
    t_end = time.monotonic() + timeout_s
    hand = dev.usb_backend.hand
    while dev.exchange(0.0, 0.0).status != "ok" or hand.sweeping:
        assert time.monotonic() < t_end, "the Falcon never homed"


@pytest.mark.parametrize("stray_zero", ["never", "always"])
def test_firmware_loads_with_or_without_the_stray_zero(firmware, stray_zero) -> None:
    """The probe's answer comes with or without a leading 00, and 'A' is answered by one byte;
    the firmware answers only after booting (0.5 s: more than the few polls of old)."""
    emu, dev = falcon(firmware, stray_zero=stray_zero, boot_s=0.5)
    dev.open()
    assert emu.obs.stray_zeros == (stray_zero == "always")
    assert emu.obs.images_complete == 1 and dev.firmware_load_attempts == 1
    assert emu.mcu.state == "running"
    dev.close()


def test_lost_probes_and_an_early_ack_are_retried(firmware) -> None:
    """The first probes after power-up go unanswered, and the loader drops bytes until it
    raises CTS (libnifalcon issues #9, #24)."""
    emu, dev = falcon(firmware, probe_misses=7, drop_before_cts=True, loader_ready_s=0.02)
    dev.open()
    assert emu.obs.probes == 8 and emu.obs.acks == 1 and emu.obs.images_complete == 1
    dev.close()


def test_a_wrong_echo_fails_every_attempt_unless_the_check_is_skipped(firmware) -> None:
    emu, dev = falcon(firmware, echo_errors=(100,), boot_s=0.05)
    with pytest.raises(DeviceError, match=f"after {FIRMWARE_ATTEMPTS} attempts.*echo mismatch"):
        dev.open()
    assert dev.firmware_load_attempts == FIRMWARE_ATTEMPTS
    assert emu.obs.images_started == FIRMWARE_ATTEMPTS  # each attempt reset the loader
    assert emu.opens >= FIRMWARE_ATTEMPTS  # closed and reopened between attempts
    emu, dev = falcon(firmware, skip_echo_check=True, echo_errors=(100,), boot_s=0.05)
    dev.open()
    assert emu.mcu.state == "running"
    dev.close()


def test_without_firmware_the_error_says_how_to_fix_it(firmware) -> None:
    emu = FalconEmulator(EmulatorConfig(firmware=firmware[0]))
    dev = FalconDevice(usb_backend=emu)
    with pytest.raises(DeviceError, match="--firmware"):
        dev.open()
    assert emu.obs.probes == 0  # it only polled for a running firmware


def test_homing_follows_the_red_led_then_holds(firmware) -> None:
    """The emulated user sweeps the handle out and in while the LED is red (what the docs
    say); the homing bit is in every packet; once homed the status stays ok and the LED
    green; no force is rendered before."""
    emu, dev = falcon(firmware, firmware_loaded=True)
    dev.open()
    assert dev.exchange(3.0, 0.0).status == "homing"
    until_homed(dev)
    assert emu.hand.sweeps >= 1 and emu.mcu.homed == [True, True, True]
    assert all(m == (0, 0, 0) for _, m, _ in emu.obs.motor_log)  # zero force until homed
    statuses = {dev.exchange(1.0, 0.0).status for _ in range(1000)}
    assert statuses == {"ok"}
    assert emu.obs.led_history == [LED_RED, LED_GREEN]
    assert emu.obs.frames_without_homing_bit == 0
    dev.close()
    assert emu.obs.last_motor == (0, 0, 0) and emu.obs.leds == LED_BLUE


def test_encoders_in_positions_out_and_force_out_as_torques(firmware) -> None:
    # The handle held 2 cm into the device and 1 cm to the right (device frame +x).
    hand = EmulatedHand(rest_m=(0.01, 0.0, CENTRE_Z_M - 0.02))
    emu, dev = falcon(firmware, hand, firmware_loaded=True)
    dev.open()
    until_homed(dev)
    emu.hand.press(0x4, time.monotonic(), 1.0)
    state = dev.exchange(0.0, 0.0)
    assert state.axes[0] == pytest.approx(0.5, abs=0.01)  # forward
    assert state.axes[1] == pytest.approx(-0.25, abs=0.01)  # right is negative lateral
    assert state.buttons == 0x4
    # 2 N forward and 1 N left: forward is -z, left is -x in the device frame; the force is
    # the emulator's (its own Jacobian of its own IK, libnifalcon's -10000 per N m).
    dev.exchange(2.0, 1.0)
    assert emu.force_n() == pytest.approx((-1.0, 0.0, -2.0), abs=0.01)
    dev.close()


def test_one_frame_costs_one_usb_transfer_and_one_latency_tick(firmware) -> None:
    """pyftdi's read_data(64) would wait for a second transfer after the frame (one more
    1 ms latency tick); exactly one frame is read instead."""
    emu, dev = falcon(firmware, firmware_loaded=True)
    dev.open()
    until_homed(dev)
    reads0 = emu.obs.bulk_reads
    periods = []
    t_prev = time.monotonic()
    for _ in range(400):
        dev.exchange(0.5, 0.0)
        t = time.monotonic()
        periods.append(t - t_prev)
        t_prev = t
    # about one transfer per frame (read_data's way: two); a frame that straddles the chip's
    # 1 ms latency tick takes two, which here happens to a quarter of the frames or fewer
    assert (emu.obs.bulk_reads - reads0) / 400 < 1.5
    assert statistics.median(periods) < 0.0013  # one tick (two would be 2 ms)
    dev.close()


def test_a_stalled_usb_transfer_cannot_hold_the_loop(firmware) -> None:
    """USB transfers time out in milliseconds, not pyftdi's 5 s; a Falcon that stops
    answering is a DeviceError within NO_REPLY_S."""
    emu, dev = falcon(firmware, firmware_loaded=True)
    dev.open()
    until_homed(dev)
    emu.hang_reads = True
    t0 = time.monotonic()
    worst = 0.0
    with pytest.raises(DeviceError, match="no reply"):
        while True:
            t = time.monotonic()
            dev.exchange(1.0, 0.0)
            worst = max(worst, time.monotonic() - t)
    assert worst < 0.05 and time.monotonic() - t0 < NO_REPLY_S + 0.1
    dev.close()


def test_unplug_fails_fast_and_a_replug_opens_afresh(firmware) -> None:
    emu, dev = falcon(firmware, boot_s=0.05)
    dev.open()
    until_homed(dev)
    emu.unplug()  # the Falcon loses power with the cable: firmware and homing are gone
    with pytest.raises(DeviceError):
        dev.exchange(1.0, 0.0)
    dev.close()  # must not raise
    with pytest.raises(DeviceError, match="no Novint Falcon"):
        dev.open()  # nothing kept: the next open looks for the device again
    emu.replug()
    dev.open()
    assert emu.obs.images_complete == 2
    assert dev.exchange(1.0, 0.0).status == "homing"  # homed is latched per open
    until_homed(dev)
    dev.close()
