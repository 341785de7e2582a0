"""A force joystick on a serial line (for instance a microcontroller build), via pyserial.

The binary protocol (also in docs/bridge.md). Every frame is

    0xA5  TYPE  PAYLOAD...  CRC8

with CRC-8 (polynomial 0x07, initial 0x00, no reflection) over TYPE and PAYLOAD, integers
little-endian.

Host -> device:
- `F` (0x46) force, 5 bytes: seq u8, fx i16, fy i16 (millinewtons, joystick axes). The device
  answers every `F` with one `S`.
- `Z` (0x5A) release, no payload: zero force now (sent when the bridge exits).
- `I` (0x49) identify, no payload: the device answers with `I`.

Device -> host:
- `S` (0x53) state, 10 bytes: seq u8 (of the `F` it answers), x i16, y i16, z i16 (normalised
  axes times 32767: x forward, y left, z up), buttons u16 (bit 0 grip), status u8 (0 ok,
  1 homing, 2 no_force, 3 fault).
- `I` (0x49) info, 21 bytes: protocol version u8 (1), axes u8, force_capable u8,
  max_force_mN u16, name 16 bytes ASCII (NUL padded).

Device duties: clamp force to its maximum, and zero it by itself when no `F` came for 50 ms.
Link: USB CDC-ACM (baud ignored) or a UART; at 1 kHz the state frames alone are 130 kbit/s
(13 bytes of 10 bits per millisecond), so use 460800 baud or more (default 1 Mbaud).
"""

from __future__ import annotations

import contextlib
import struct
import time

from bridge.devices.base import Device, DeviceError, HandleState, clamp_unit
from bridge.protocol import DeviceStatus

SYNC = 0xA5
T_FORCE, T_RELEASE, T_IDENT, T_STATE = 0x46, 0x5A, 0x49, 0x53
STATE_PAYLOAD = struct.Struct("<BhhhHB")
INFO_PAYLOAD = struct.Struct("<BBBH16s")
FORCE_PAYLOAD = struct.Struct("<Bhh")
PAYLOAD_LEN = {T_STATE: STATE_PAYLOAD.size, T_IDENT: INFO_PAYLOAD.size}
STATUS: dict[int, DeviceStatus] = {0: "ok", 1: "homing", 2: "no_force", 3: "fault"}
NO_REPLY_S = 0.1
"""No state frame for this long: the device is considered gone."""


def crc8(data: bytes, crc: int = 0) -> int:
    """CRC-8, polynomial 0x07 (ATM HEC without the final xor), MSB first."""
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x07) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc


def frame(kind: int, payload: bytes = b"") -> bytes:
    """One frame: sync, type, payload, CRC over type + payload."""
    body = bytes([kind]) + payload
    return bytes([SYNC]) + body + bytes([crc8(body)])


def force_frame(seq: int, fx_n: float, fy_n: float, limit_n: float = 32.0) -> bytes:
    """The `F` frame for a force in newtons (clamped to +-limit_n, in mN)."""

    def mn(f: float) -> int:
        f = max(-limit_n, min(limit_n, f))
        return round(f * 1000.0)

    return frame(T_FORCE, FORCE_PAYLOAD.pack(seq & 0xFF, mn(fx_n), mn(fy_n)))


class FrameParser:
    """Incremental parser of device -> host frames (resynchronises on garbage or bad CRC).

    `lengths` maps frame type to payload length; defaults to the device -> host frames.
    """

    def __init__(self, lengths: dict[int, int] | None = None) -> None:
        self.lengths = lengths or PAYLOAD_LEN
        self.buf = bytearray()
        self.bad_frames = 0

    def feed(self, data: bytes) -> list[tuple[int, bytes]]:
        """Append bytes; return the complete, valid frames as (type, payload)."""
        self.buf += data
        out: list[tuple[int, bytes]] = []
        buf = self.buf
        while True:
            start = buf.find(SYNC)
            if start < 0:
                buf.clear()
                break
            if start:
                del buf[:start]
            if len(buf) < 2:
                break
            n = self.lengths.get(buf[1])
            if n is None:
                self.bad_frames += 1
                del buf[:1]
                continue
            if len(buf) < n + 3:
                break
            body = bytes(buf[1 : n + 2])
            if crc8(body) != buf[n + 2]:
                self.bad_frames += 1
                del buf[:1]
                continue
            out.append((body[0], body[1:]))
            del buf[: n + 3]
        return out


def decode_state(payload: bytes) -> tuple[int, HandleState]:
    """(seq, HandleState) from an `S` payload."""
    seq, x, y, z, buttons, status = STATE_PAYLOAD.unpack(payload)
    axes = (clamp_unit(x / 32767.0), clamp_unit(y / 32767.0), clamp_unit(z / 32767.0))
    return seq, HandleState(axes=axes, buttons=buttons, status=STATUS.get(status, "fault"))


class SerialDevice(Device):
    """The serial force joystick (see the module docstring for the protocol)."""

    kind = "serial"

    def __init__(self, port: str, baud: int = 1_000_000, ident_timeout_s: float = 1.0) -> None:
        self.port = port
        self.baud = baud
        self.ident_timeout_s = ident_timeout_s
        self.name = f"serial {port}"
        self._ser = None
        self._parser = FrameParser()
        self._seq = 0
        self._state = HandleState(status="homing")
        self._last_reply = 0.0
        self.info: dict | None = None

    def open(self) -> None:
        import serial  # pyserial

        self.close()
        try:
            self._ser = serial.serial_for_url(self.port, baudrate=self.baud, timeout=0)
            self._ser.reset_input_buffer()
            self._ser.write(frame(T_IDENT))
        except (serial.SerialException, OSError, ValueError) as exc:
            self._ser = None
            raise DeviceError(f"serial: cannot open {self.port}: {exc}") from None
        self._parser = FrameParser()
        t_end = time.monotonic() + self.ident_timeout_s
        while time.monotonic() < t_end and self.info is None:
            self._read()
            time.sleep(0.002)
        if self.info is None:
            self.close()
            raise DeviceError(f"serial: no identify reply from {self.port}")
        self._last_reply = time.monotonic()

    def _read(self) -> None:
        import serial

        try:
            n = self._ser.in_waiting
            data = self._ser.read(n) if n else b""
        except (serial.SerialException, OSError) as exc:
            raise DeviceError(f"serial: read failed: {exc}") from None
        for kind, payload in self._parser.feed(data):
            if kind == T_STATE:
                _, self._state = decode_state(payload)
                self._last_reply = time.monotonic()
            elif kind == T_IDENT:
                version, axes, force, max_mn, name = INFO_PAYLOAD.unpack(payload)
                self.info = {"version": version, "axes": axes, "force_capable": bool(force)}
                self.force_capable = bool(force)
                self.max_force_n = max_mn / 1000.0
                label = name.rstrip(b"\0").decode("ascii", "replace")
                self.name = f"serial {self.port} ({label})" if label else self.name

    def exchange(self, fx_n: float, fy_n: float) -> HandleState:
        import serial

        if self._ser is None:
            raise DeviceError("serial: not open")
        if not self.force_capable:
            fx_n = fy_n = 0.0
        self._seq = (self._seq + 1) & 0xFF
        try:
            self._ser.write(force_frame(self._seq, fx_n, fy_n, self.max_force_n))
        except (serial.SerialException, OSError) as exc:
            raise DeviceError(f"serial: write failed: {exc}") from None
        self._read()
        if time.monotonic() - self._last_reply > NO_REPLY_S:
            raise DeviceError(f"serial: no state from {self.port} for {NO_REPLY_S * 1000:.0f} ms")
        return self._state

    def close(self) -> None:
        if self._ser is None:
            return
        ser, self._ser = self._ser, None
        with contextlib.suppress(Exception):  # unplugged: nothing left to zero
            ser.write(force_frame(self._seq, 0.0, 0.0) + frame(T_RELEASE))
            ser.flush()
        with contextlib.suppress(Exception):
            ser.close()
