"""A HID joystick through hidapi: axes and buttons in; no force out.

The report layout comes from the device's own HID report descriptor (a small parser of the
items a joystick uses: Generic Desktop X/Y/Z/Rx/Ry/Rz, the Button page, report IDs, padding).
Mapping: pushing the stick forward gives -Y on joysticks, so forward = -Y and left = -X; each
axis is normalised by its logical range. Force: a plain HID joystick has none. Devices with the
HID Physical Interface Device page (0x0F, force feedback) are reported as such, but PID effects
are driven by the operating system's force-feedback drivers, not over raw HID, so the bridge
renders no force on HID devices (`force_capable` False; the server still gets the command).
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from bridge.devices.base import Device, DeviceError, HandleState, clamp_unit

PAGE_GENERIC_DESKTOP = 0x01
PAGE_BUTTON = 0x09
PAGE_PID = 0x0F
USAGE_X, USAGE_Y, USAGE_Z = 0x30, 0x31, 0x32


@dataclass(frozen=True, slots=True)
class Field:
    """One input value: where it sits in its report and how to read it."""

    report_id: int
    bit_offset: int
    bit_size: int
    logical_min: int
    logical_max: int
    usage_page: int
    usage: int

    def extract(self, data: bytes) -> int:
        """The field's value from a report body (without the report id byte)."""
        raw = int.from_bytes(data, "little") >> self.bit_offset
        raw &= (1 << self.bit_size) - 1
        if self.logical_min < 0 and raw & (1 << (self.bit_size - 1)):
            raw -= 1 << self.bit_size
        return raw

    def normalised(self, data: bytes) -> float:
        """The value mapped to [-1, 1] over the logical range."""
        lo, hi = self.logical_min, self.logical_max
        if hi <= lo:
            return 0.0
        return clamp_unit(2.0 * (self.extract(data) - lo) / (hi - lo) - 1.0)


@dataclass(frozen=True, slots=True)
class ReportLayout:
    """Input fields by usage, whether report ids are used, and whether PID is present."""

    fields: tuple[Field, ...]
    uses_report_ids: bool
    has_pid: bool

    def axis(self, usage: int) -> Field | None:
        for f in self.fields:
            if f.usage_page == PAGE_GENERIC_DESKTOP and f.usage == usage:
                return f
        return None

    def buttons(self) -> list[Field]:
        return sorted(
            (f for f in self.fields if f.usage_page == PAGE_BUTTON), key=lambda f: f.usage
        )


def _signed(value: int, size: int) -> int:
    bits = 8 * size
    return value - (1 << bits) if size and value & (1 << (bits - 1)) else value


def parse_report_descriptor(desc: bytes | list[int]) -> ReportLayout:
    """Input-report layout from a HID report descriptor (short items only)."""
    desc = bytes(desc)
    g = {"page": 0, "lmin": 0, "lmax": 0, "size": 0, "count": 0, "id": 0}
    stack: list[dict] = []
    usages: list[int] = []
    umin = umax = None
    offsets: dict[int, int] = {}
    fields: list[Field] = []
    uses_ids = False
    has_pid = False
    i = 0
    while i < len(desc):
        prefix = desc[i]
        if prefix == 0xFE:  # long item
            i += 3 + desc[i + 1] if i + 1 < len(desc) else len(desc)
            continue
        size = (0, 1, 2, 4)[prefix & 0x3]
        raw = int.from_bytes(desc[i + 1 : i + 1 + size], "little")
        i += 1 + size
        kind, tag = (prefix >> 2) & 0x3, prefix >> 4
        if kind == 1:  # global
            if tag == 0x0:
                g["page"] = raw
                has_pid = has_pid or raw == PAGE_PID
            elif tag == 0x1:
                g["lmin"] = _signed(raw, size)
            elif tag == 0x2:
                g["lmax"] = _signed(raw, size) if g["lmin"] < 0 else raw
            elif tag == 0x7:
                g["size"] = raw
            elif tag == 0x8:
                g["id"] = raw
                uses_ids = True
            elif tag == 0x9:
                g["count"] = raw
            elif tag == 0xA:
                stack.append(dict(g))
            elif tag == 0xB and stack:
                g = stack.pop()
        elif kind == 2:  # local
            if tag == 0x0:
                usages.append(raw)
            elif tag == 0x1:
                umin = raw
            elif tag == 0x2:
                umax = raw
        elif kind == 0:  # main
            if tag == 0x8:  # Input
                off = offsets.get(g["id"], 0)
                constant = bool(raw & 0x1)
                if not constant:
                    names = list(usages)
                    if umin is not None and umax is not None:
                        names += list(range(umin, umax + 1))
                    for k in range(g["count"]):
                        if not names:
                            break
                        usage = names[k] if k < len(names) else names[-1]
                        page = g["page"]
                        if usage > 0xFFFF:  # extended usage: page in the high word
                            page, usage = usage >> 16, usage & 0xFFFF
                        fields.append(
                            Field(
                                g["id"],
                                off + k * g["size"],
                                g["size"],
                                g["lmin"],
                                g["lmax"],
                                page,
                                usage,
                            )
                        )
                offsets[g["id"]] = off + g["size"] * g["count"]
            if tag in (0x8, 0x9, 0xB, 0xA):  # Input, Output, Feature, Collection
                usages, umin, umax = [], None, None
    return ReportLayout(tuple(fields), uses_ids, has_pid)


class HidDevice(Device):
    """A HID joystick by vendor and product id (hidapi). `factory` is injectable for tests."""

    kind = "hid"
    force_capable = False
    max_force_n = 0.0

    def __init__(self, vid: int, pid: int, factory: Callable[[], Any] | None = None) -> None:
        self.vid, self.pid = vid, pid
        self.name = f"HID {vid:04x}:{pid:04x}"
        self._factory = factory
        self._dev: Any = None
        self.layout: ReportLayout | None = None
        self._state = HandleState()
        self._reports: dict[int, bytes] = {}

    def open(self) -> None:
        self.close()
        try:
            if self._factory is None:
                import hid

                self._factory = hid.device
            dev = self._factory()
            dev.open(self.vid, self.pid)
            self.layout = parse_report_descriptor(dev.get_report_descriptor())
            dev.set_nonblocking(1)
            product = dev.get_product_string() or ""
        except (OSError, ValueError, ImportError) as exc:
            raise DeviceError(f"hid: cannot open {self.vid:04x}:{self.pid:04x}: {exc}") from None
        if self.layout.axis(USAGE_X) is None or self.layout.axis(USAGE_Y) is None:
            dev.close()
            raise DeviceError("hid: the device reports no X and Y axes (not a joystick?)")
        self._dev = dev
        pid_note = ", PID force feedback not driven" if self.layout.has_pid else ""
        self.name = f"HID {self.vid:04x}:{self.pid:04x} {product}{pid_note}".strip()

    def _decode(self) -> HandleState:
        lay = self.layout
        assert lay is not None

        def val(f: Field | None) -> float:
            if f is None or f.report_id not in self._reports:
                return 0.0
            return f.normalised(self._reports[f.report_id])

        x, y, z = val(lay.axis(USAGE_X)), val(lay.axis(USAGE_Y)), val(lay.axis(USAGE_Z))
        buttons = 0
        for f in lay.buttons():
            data = self._reports.get(f.report_id)
            if data is not None and 1 <= f.usage <= 16 and f.extract(data):
                buttons |= 1 << (f.usage - 1)
        return HandleState(axes=(-y, -x, z), buttons=buttons, status="no_force")

    def exchange(self, fx_n: float, fy_n: float) -> HandleState:
        if self._dev is None:
            raise DeviceError("hid: not open")
        got = False
        for _ in range(32):  # drain what queued up since the last iteration
            try:
                report = self._dev.read(64)
            except (OSError, ValueError) as exc:
                raise DeviceError(f"hid: read failed (unplugged?): {exc}") from None
            if not report:
                break
            report = bytes(report)
            if self.layout and self.layout.uses_report_ids:
                self._reports[report[0]] = report[1:]
            else:
                self._reports[0] = report
            got = True
        if got:
            self._state = self._decode()
        return self._state

    def close(self) -> None:
        if self._dev is not None:
            dev, self._dev = self._dev, None
            with contextlib.suppress(OSError, ValueError):
                dev.close()
