"""The Novint Falcon over USB (an FTDI chip, VID 0x0403 PID 0xCB48; not HID), via pyftdi.

Follows libnifalcon's documented protocol (Novint SDK firmware):
- Firmware: it must be loaded at every power-up and may not be redistributed, so the user
  supplies the file (`--firmware PATH`). Loading: purge, reset, latency timer 16 ms, 9600 baud
  8N1 without flow control, RTS low, DTR low then high; send 0A 43 0D, read 4 bytes; DTR low,
  140000 baud, send 'A', read 2 bytes; then send the file in 128-byte chunks, each echoed back
  byte for byte. Normal mode: latency timer 1 ms, 1456312 baud.
- I/O frames, 16 bytes each way: '<', 14 payload bytes each carrying a nibble plus 0x41, '>'.
  Host -> device: bytes 1-12 are three signed 16-bit motor values, low nibble first; byte 13
  is LED bits (red 0x02, green 0x04, blue 0x08) | 0x01 for homing mode. Device -> host: bytes
  1-12 are the three encoder counts the same way; byte 13 has the grip buttons in its low
  nibble and the per-axis homing flags in bits 4-6.
- Homing: with homing mode on, the user moves the handle through its range once; encoders are
  absolute only when all three axes report homed. Force is zero until then.

Kinematics (`bridge.devices.kinematics`) turn encoders into the handle position and the
requested force into motor values. Mapping to joystick axes: forward = -z (pushing the handle
into the device), left = -x, up = y, about the workspace centre (0, 0, CENTRE_Z_M), normalised
by `workspace_m`.
"""

from __future__ import annotations

import contextlib
import time
from pathlib import Path
from typing import Protocol

from bridge.devices import kinematics as kin
from bridge.devices.base import Device, DeviceError, HandleState, clamp_unit

VENDOR_ID = 0x0403
PRODUCT_ID = 0xCB48
NORMAL_BAUD = 1456312
FIRMWARE_BAUD_1 = 9600
FIRMWARE_BAUD_2 = 140000
LED_RED, LED_GREEN, LED_BLUE = 0x02, 0x04, 0x08
HOMING_MODE = 0x01
HOMED_ALL = 0x7
CENTRE_Z_M = 0.11
NO_REPLY_S = 0.1


class FtdiPort(Protocol):
    """The few FTDI operations the Falcon needs (pyftdi's Ftdi, or a fake in tests)."""

    def write(self, data: bytes) -> int: ...
    def read(self, size: int) -> bytes: ...
    def set_baudrate(self, baud: int) -> None: ...
    def set_latency_timer(self, ms: int) -> None: ...
    def set_line_8n1_no_flow(self) -> None: ...
    def set_rts(self, state: bool) -> None: ...
    def set_dtr(self, state: bool) -> None: ...
    def purge(self) -> None: ...
    def reset(self) -> None: ...
    def close(self) -> None: ...


class PyFtdiPort:
    """`FtdiPort` on pyftdi (libusb); errors become DeviceError."""

    def __init__(self, index: int = 0) -> None:
        try:
            from pyftdi.ftdi import Ftdi
            from pyftdi.usbtools import UsbTools

            UsbTools.flush_cache()
            with contextlib.suppress(ValueError):  # already registered
                Ftdi.add_custom_product(VENDOR_ID, PRODUCT_ID, "falcon")
            self._ftdi = Ftdi()
            self._ftdi.open(VENDOR_ID, PRODUCT_ID, index=index)
        except DeviceError:
            raise
        except Exception as exc:  # pyftdi raises usb.core errors, FtdiError, ValueError
            raise DeviceError(
                f"falcon: no Novint Falcon on USB (VID 0x0403 PID 0xCB48): {exc}. "
                "Check the cable, the power supply and the udev rule (docs/bridge.md)."
            ) from None

    def _call(self, fn, *args):
        try:
            return fn(*args)
        except Exception as exc:
            raise DeviceError(f"falcon: USB error: {exc}") from None

    def write(self, data: bytes) -> int:
        return self._call(self._ftdi.write_data, data)

    def read(self, size: int) -> bytes:
        return bytes(self._call(self._ftdi.read_data, size))

    def set_baudrate(self, baud: int) -> None:
        self._call(lambda: self._ftdi.set_baudrate(baud, constrain=False))

    def set_latency_timer(self, ms: int) -> None:
        self._call(self._ftdi.set_latency_timer, ms)

    def set_line_8n1_no_flow(self) -> None:
        self._call(self._ftdi.set_line_property, 8, 1, "N")
        self._call(self._ftdi.set_flowctrl, "")

    def set_rts(self, state: bool) -> None:
        self._call(self._ftdi.set_rts, state)

    def set_dtr(self, state: bool) -> None:
        self._call(self._ftdi.set_dtr, state)

    def purge(self) -> None:
        self._call(self._ftdi.purge_buffers)

    def reset(self) -> None:
        self._call(self._ftdi.reset)

    def close(self) -> None:
        self._call(self._ftdi.close)


# --- frames --------------------------------------------------------------------------------


def encode_frame(values: tuple[int, int, int], info: int) -> bytes:
    """A 16-byte frame: '<', three int16 as 4 nibbles each (low first), info nibble, '>'."""
    out = bytearray(16)
    out[0], out[15] = ord("<"), ord(">")
    for i, v in enumerate(values):
        u = int(v) & 0xFFFF
        for k in range(4):
            out[1 + 4 * i + k] = ((u >> (4 * k)) & 0xF) + 0x41
    out[13] = (info & 0xFF) + 0x41
    out[14] = 0x41
    return bytes(out)


def decode_frame(frame: bytes) -> tuple[tuple[int, int, int], int]:
    """(three int16 values, info byte) from a 16-byte frame."""
    vals = []
    for i in range(3):
        u = 0
        for k in range(4):
            u |= ((frame[1 + 4 * i + k] - 0x41) & 0xF) << (4 * k)
        vals.append(u - 0x10000 if u & 0x8000 else u)
    return (vals[0], vals[1], vals[2]), (frame[13] - 0x41) & 0xFF


class FrameReader:
    """Finds complete '<' ... '>' 16-byte frames in a byte stream (drops malformed ones)."""

    def __init__(self) -> None:
        self.buf = bytearray()
        self.malformed = 0

    def feed(self, data: bytes) -> list[bytes]:
        self.buf += data
        out = []
        while True:
            start = self.buf.find(b"<")
            if start < 0:
                self.buf.clear()
                return out
            del self.buf[:start]
            if len(self.buf) < 16:
                return out
            if self.buf[15] == ord(">"):
                out.append(bytes(self.buf[:16]))
                del self.buf[:16]
            else:
                self.malformed += 1
                del self.buf[:1]


# --- the driver ----------------------------------------------------------------------------


class FalconDevice(Device):
    """The Novint Falcon (see the module docstring). `port` is injectable for tests."""

    kind = "falcon"
    force_capable = True
    max_force_n = 8.0

    def __init__(
        self,
        firmware_path: str | None = None,
        port: FtdiPort | None = None,
        workspace_m: float = 0.04,
        home: bool = True,
    ) -> None:
        self.firmware_path = firmware_path
        self._port = port
        self._own_port = port is None
        self.workspace_m = workspace_m
        self.home = home
        self.name = "Novint Falcon"
        self._reader = FrameReader()
        self._pos: kin.Vec3 = (0.0, 0.0, CENTRE_Z_M)
        self._encoders = (0, 0, 0)
        self._info = 0
        self._last_reply = 0.0
        self._open = False
        self.frames_in = 0

    # --- setup ---------------------------------------------------------------------------

    def open(self) -> None:
        if self._port is None:
            self._port = PyFtdiPort()
        self._set_normal_mode()
        if not self._firmware_running():
            if not self.firmware_path:
                raise DeviceError(
                    "falcon: firmware not loaded; pass --firmware PATH (the Novint firmware file "
                    "from your Falcon driver install; it is not shipped with socnav)"
                )
            self.load_firmware(self.firmware_path)
            if not self._firmware_running():
                raise DeviceError("falcon: firmware loaded but the Falcon does not answer")
        self._last_reply = time.monotonic()
        self._open = True

    def _set_normal_mode(self) -> None:
        self._port.set_latency_timer(1)
        self._port.set_baudrate(NORMAL_BAUD)

    def _io(self, values: tuple[int, int, int], info: int) -> bool:
        """Write one frame and take in whatever arrived; True if a frame came back."""
        self._port.write(encode_frame(values, info))
        got = False
        for frame in self._reader.feed(self._port.read(64)):
            self._encoders, self._info = decode_frame(frame)
            self._last_reply = time.monotonic()
            self.frames_in += 1
            got = True
        return got

    def _firmware_running(self, tries: int = 10) -> bool:
        for _ in range(tries):
            if self._io((0, 0, 0), LED_RED):
                return True
            time.sleep(0.002)
        return False

    def load_firmware(self, path: str) -> None:
        """libnifalcon's firmware sequence; raises DeviceError on any mismatch."""
        try:
            data = Path(path).read_bytes()
        except OSError as exc:
            raise DeviceError(f"falcon: cannot read firmware {path!r}: {exc}") from None
        if not data:
            raise DeviceError(f"falcon: firmware file {path!r} is empty")
        p = self._port
        p.purge()
        p.reset()
        p.set_latency_timer(16)
        p.set_baudrate(FIRMWARE_BAUD_1)
        p.set_line_8n1_no_flow()
        p.set_rts(False)
        p.set_dtr(False)
        p.set_dtr(True)
        p.write(b"\x0a\x43\x0d")
        if len(self._read_exact(4)) != 4:
            raise DeviceError("falcon: no answer to the firmware-mode request")
        p.set_dtr(False)
        p.set_baudrate(FIRMWARE_BAUD_2)
        p.write(b"A")
        if len(self._read_exact(2)) != 2:
            raise DeviceError("falcon: no answer to the firmware-mode 'A'")
        for off in range(0, len(data), 128):
            chunk = data[off : off + 128]
            p.write(chunk)
            echo = self._read_exact(len(chunk))
            if echo != chunk:
                raise DeviceError(f"falcon: firmware echo mismatch at byte {off}")
        self._set_normal_mode()
        self._reader = FrameReader()

    def _read_exact(self, n: int, timeout_s: float = 1.0) -> bytes:
        out = bytearray()
        t_end = time.monotonic() + timeout_s
        while len(out) < n and time.monotonic() < t_end:
            chunk = self._port.read(n - len(out))
            if chunk:
                out += chunk
            else:
                time.sleep(0.001)
        return bytes(out)

    # --- the loop ------------------------------------------------------------------------

    @property
    def homed(self) -> bool:
        return ((self._info >> 4) & HOMED_ALL) == HOMED_ALL or not self.home

    def position_m(self) -> kin.Vec3:
        """The handle position (device frame, m) from the latest encoders."""
        return self._pos

    def exchange(self, fx_n: float, fy_n: float) -> HandleState:
        if not self._open or self._port is None:
            raise DeviceError("falcon: not open")
        values = (0, 0, 0)
        homed = self.homed
        if homed and (fx_n or fy_n):
            # joystick forward = -z, left = -x
            try:
                tau = kin.joint_torques(self._pos, (-fy_n, 0.0, -fx_n))
                values = kin.torques_to_motor(tau)
            except kin.KinematicsError:
                values = (0, 0, 0)
        info = (LED_GREEN if homed else LED_RED) | (0 if homed or not self.home else HOMING_MODE)
        self._io(values, info)
        if time.monotonic() - self._last_reply > NO_REPLY_S:
            raise DeviceError("falcon: no reply for 100 ms (unplugged or power lost?)")
        try:
            theta = tuple(kin.encoder_to_angle_rad(e) for e in self._encoders)
            self._pos = kin.forward(theta, self._pos)  # type: ignore[arg-type]
        except kin.KinematicsError:
            self._pos = (0.0, 0.0, CENTRE_Z_M)
            return HandleState(status="homing")
        buttons = self._info & 0x0F
        if not homed:  # encoders are not absolute yet: no command
            return HandleState(buttons=buttons, status="homing")
        x, y, z = self._pos
        w = self.workspace_m
        axes = (clamp_unit(-(z - CENTRE_Z_M) / w), clamp_unit(-x / w), clamp_unit(y / w))
        return HandleState(axes=axes, buttons=buttons, status="ok")

    def close(self) -> None:
        if self._port is None:
            return
        with contextlib.suppress(Exception):  # unplugged: the motors are unpowered anyway
            if self._open:
                self._port.write(encode_frame((0, 0, 0), LED_BLUE))
        self._open = False
        if self._own_port:
            with contextlib.suppress(Exception):
                self._port.close()
            self._port = None
