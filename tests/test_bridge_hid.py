"""The HID driver against a fake hid.device object with a real joystick report descriptor."""

import pytest

from bridge.devices.base import DeviceError
from bridge.devices.hid import HidDevice, parse_report_descriptor
from bridge.forceloop import ForceLoop, SetpointBox

# A typical joystick: report id 1; X, Y 16-bit 0..1023; Z 8-bit -127..127; 4 buttons; padding.
JOYSTICK = bytes.fromhex(
    "05 01 09 04 a1 01 85 01"  # Generic Desktop, Joystick, Application, report id 1
    " 09 01 a1 00 09 30 09 31 15 00 26 ff 03 75 10 95 02 81 02 c0"  # X, Y 16-bit 0..1023
    " 09 32 15 81 25 7f 75 08 95 01 81 02"  # Z 8-bit -127..127
    " 05 09 19 01 29 04 15 00 25 01 75 01 95 04 81 02"  # buttons 1-4
    " 75 04 95 01 81 03"  # 4 bits of constant padding
    " c0"
)
# The same with a Physical Interface Device (force feedback) usage page.
WITH_PID = JOYSTICK[:-1] + bytes.fromhex("050f0921a1020922c0") + b"\xc0"


class FakeHid:
    """Stands in for hidapi's hid.device: a descriptor and a queue of input reports."""

    def __init__(self, descriptor: bytes, vid: int = 0x046D, pid: int = 0xC215) -> None:
        self.descriptor = descriptor
        self.ids = (vid, pid)
        self.queue: list[list[int]] = []
        self.unplugged = False
        self.opened = False
        self.nonblocking = False
        self.writes: list[list[int]] = []

    def __call__(self) -> "FakeHid":  # the factory
        return self

    def open(self, vid: int, pid: int) -> None:
        if (vid, pid) != self.ids:
            raise OSError("open failed")
        self.opened = True

    def get_report_descriptor(self) -> list[int]:
        return list(self.descriptor)

    def get_product_string(self) -> str:
        return "Fake Stick"

    def set_nonblocking(self, v: int) -> None:
        self.nonblocking = bool(v)

    def read(self, size: int) -> list[int]:
        if self.unplugged:
            raise OSError("read error")
        return self.queue.pop(0) if self.queue else []

    def write(self, data: list[int]) -> int:
        self.writes.append(list(data))
        return len(data)

    def close(self) -> None:
        self.opened = False


def report(x: int, y: int, z: int, buttons: int) -> list[int]:
    return [1, x & 0xFF, x >> 8, y & 0xFF, y >> 8, z & 0xFF, buttons & 0x0F]


def test_descriptor_parser_finds_axes_buttons_and_padding() -> None:
    lay = parse_report_descriptor(JOYSTICK)
    assert lay.uses_report_ids and not lay.has_pid
    x, y, z = lay.axis(0x30), lay.axis(0x31), lay.axis(0x32)
    assert (x.bit_offset, x.bit_size, x.logical_max) == (0, 16, 1023)
    assert (y.bit_offset, z.bit_offset, z.logical_min, z.logical_max) == (16, 32, -127, 127)
    assert [b.usage for b in lay.buttons()] == [1, 2, 3, 4]
    assert [b.bit_offset for b in lay.buttons()] == [40, 41, 42, 43]
    assert parse_report_descriptor(WITH_PID).has_pid


def test_axes_and_buttons_in() -> None:
    fake = FakeHid(JOYSTICK)
    dev = HidDevice(0x046D, 0xC215, factory=fake)
    dev.open()
    assert fake.nonblocking and "Fake Stick" in dev.name
    fake.queue.append(report(512, 512, 0, 0))
    s = dev.exchange(0.0, 0.0)
    assert s.axes[0] == pytest.approx(0.0, abs=0.01) and s.axes[1] == pytest.approx(0.0, abs=0.01)
    # Stick fully forward (Y minimum) and fully right (X maximum), Z at its minimum, grip held.
    fake.queue += [report(600, 600, 5, 0), report(1023, 0, -127, 0b0001)]
    s = dev.exchange(0.0, 0.0)  # drains both, keeps the newest
    assert s.axes == pytest.approx((1.0, -1.0, -1.0))
    assert s.buttons == 1 and s.status == "no_force"
    # No new report: the last state stays.
    assert dev.exchange(0.0, 0.0) == s
    dev.close()
    assert not fake.opened


def test_no_force_is_sent_to_a_hid_joystick() -> None:
    fake = FakeHid(WITH_PID)
    dev = HidDevice(0x046D, 0xC215, factory=fake)
    dev.open()
    assert not dev.force_capable and "PID force feedback not driven" in dev.name
    loop = ForceLoop(dev, SetpointBox())
    assert loop.law.max_force_n == 0.0
    dev.close()


def test_open_errors_and_unplug() -> None:
    with pytest.raises(DeviceError, match="cannot open"):
        HidDevice(0x1234, 0x5678, factory=FakeHid(JOYSTICK)).open()
    mouse_like = bytes.fromhex("05010902a10105091901290315002501950375018102c0")
    with pytest.raises(DeviceError, match="no X and Y"):
        HidDevice(0x046D, 0xC215, factory=FakeHid(mouse_like)).open()
    fake = FakeHid(JOYSTICK)
    dev = HidDevice(0x046D, 0xC215, factory=fake)
    dev.open()
    fake.unplugged = True
    with pytest.raises(DeviceError, match="unplugged"):
        dev.exchange(0.0, 0.0)
    dev.close()
