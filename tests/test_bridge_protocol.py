"""The device channel's models: round trips, limits naming the field, docs in sync."""

import json
import math
import re
from pathlib import Path

import pytest

from bridge.protocol import (
    DEFAULT_CONFIG,
    DeviceHello,
    DeviceState,
    ProtocolError,
    ServerTick,
    encode,
    json_schemas,
    parse_device_message,
    parse_server_message,
)


def _state(**kw: object) -> dict:
    base = {"type": "state", "seq": 1, "sent_s": 1.0, "v_mps": 0.2, "omega_radps": -0.1}
    base.update(kw)
    return base


def test_round_trip_both_directions() -> None:
    s = DeviceState(seq=4, sent_s=5.0, v_mps=0.5, omega_radps=-0.3, axes=(0.5, -0.2), buttons=1)
    assert parse_device_message(encode(s)) == s
    h = DeviceHello(device="sim", force_capable=True, loop_hz=1000.0)
    assert parse_device_message(encode(h)) == h
    t = ServerTick(
        seq=9,
        sent_s=2.0,
        vopt_v_mps=0.1,
        vopt_omega_radps=0.0,
        fx_n=1.0,
        fy_n=-1.0,
        haptic_enabled=True,
        trial="running",
    )
    assert parse_server_message(encode(t)) == t
    assert parse_server_message(encode(DEFAULT_CONFIG)) == DEFAULT_CONFIG
    assert len(encode(s)) < 200 and len(encode(t)) < 200


@pytest.mark.parametrize(
    ("raw", "field"),
    [
        (_state(v_mps=math.nan), "v_mps"),
        (_state(v_mps=3.0), "v_mps"),
        (_state(omega_radps=math.inf), "omega_radps"),
        (_state(axes=[0.0, 1.5]), "axes.1"),
        (_state(axes=[0.0, 0.0, 0.0, 0.0]), "axes"),
        (_state(buttons=-1), "buttons"),
        (_state(extra=1), "extra"),
        ({"type": "nope"}, "type"),
        ({"seq": 1}, "type"),
    ],
)
def test_bad_input_names_the_field(raw: dict, field: str) -> None:
    with pytest.raises(ProtocolError) as err:
        parse_device_message(raw)
    assert err.value.field == field
    assert err.value.to_message().field == field


def test_nan_in_json_text_is_rejected() -> None:
    text = json.dumps(_state()).replace("0.2", "NaN")
    with pytest.raises(ProtocolError) as err:
        parse_device_message(text)
    assert err.value.field == "v_mps"
    with pytest.raises(ProtocolError):
        parse_device_message("not json")


def test_docs_schemas_match_models() -> None:
    doc = (Path(__file__).parents[1] / "docs" / "protocol.md").read_text()
    section = doc.split("## Device channel", 1)[1]
    blocks = re.findall(r"```json\n(.*?)\n```", section, flags=re.S)
    schemas = [json.loads(b) for b in blocks if b.lstrip().startswith("{\n")]
    want = json_schemas()
    assert want["bridge_to_server"] in schemas
    assert want["server_to_bridge"] in schemas
