"""The session websocket's message validation and frame header."""

import json
import math

import pytest

from server.live.protocol import (
    MAX_MESSAGE_BYTES,
    CommandMsg,
    MessageError,
    pack_frame_header,
    parse_client_message,
    stamp_send_time,
    unpack_frame_header,
)


def test_frame_header_round_trip_and_send_stamp():
    frame = pack_frame_header(7, 12.5, 0.0, 41) + b"\xff\xd8jpeg"
    assert unpack_frame_header(frame) == (7, 12.5, 0.0, 41)
    stamped = stamp_send_time(frame, 1234.5)
    assert unpack_frame_header(stamped) == (7, 12.5, 1234.5, 41)
    assert stamped[28:] == b"\xff\xd8jpeg"
    with pytest.raises(ValueError):
        unpack_frame_header(b"XXXX" + frame[4:])


def test_command_parses():
    msg = parse_client_message(json.dumps({"type": "command", "seq": 3, "x": 0.5, "y": -1}))
    assert isinstance(msg, CommandMsg) and msg.x == 0.5 and msg.y == -1


@pytest.mark.parametrize(
    ("raw", "field"),
    [
        ('{"type": "command", "seq": 1, "x": 2.0, "y": 0}', "x"),
        ('{"type": "command", "seq": 1, "x": NaN, "y": 0}', "x"),
        ('{"type": "command", "seq": 1, "x": Infinity, "y": 0}', "x"),
        ('{"type": "command", "seq": -1, "x": 0, "y": 0}', "seq"),
        ('{"type": "command", "seq": 1, "x": 0}', "y"),
        ('{"type": "warp", "seq": 1}', "type"),
        ('{"type": "ack"}', "seq"),
        ('{"type": "start", "extra": 1}', "extra"),
    ],
)
def test_bad_messages_name_the_field(raw, field):
    with pytest.raises(MessageError) as err:
        parse_client_message(raw)
    assert err.value.field == field
    assert err.value.as_json()["type"] == "error"


def test_malformed_and_oversized():
    with pytest.raises(MessageError, match="JSON"):
        parse_client_message("{not json")
    big = json.dumps({"type": "ping", "t": 1.0, "pad": "x" * MAX_MESSAGE_BYTES})
    with pytest.raises(MessageError, match="larger"):
        parse_client_message(big)
    assert not math.isnan(parse_client_message('{"type": "ping", "t": 2}').t)


def test_docs_carry_the_current_client_schema():
    from pathlib import Path

    from server.live.protocol import client_json_schema

    docs = (Path(__file__).parents[1] / "docs" / "protocol.md").read_text()
    assert json.dumps(client_json_schema(), indent=2) in docs
