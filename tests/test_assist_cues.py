"""Guidance cues: force law, steering bars, display hysteresis, predicted paths; the CLI."""

from __future__ import annotations

import json
import math

import numpy as np
from typer.testing import CliRunner

from assist.guidance import disagreement, guidance_visible, rollout_path, steering_bars
from assist.haptic import haptic_force
from sim.state import Command


def test_force_law_scales_and_clamps():
    f = haptic_force(Command(0.5, 0.75), Command(1.0, 0.0), 2.0, 10.0, 1.0, 1.5)
    assert np.allclose(f, [-1.0, 1.0])  # Kp * ((0.5 - 1) / 1, 0.75 / 1.5)
    f = haptic_force(Command(0.0, 1.5), Command(1.0, -1.5), 10.0, 3.0, 1.0, 1.5)
    assert math.isclose(math.hypot(*f), 3.0)
    assert f[0] < 0 < f[1] and math.isclose(f[1] / f[0], -2.0)  # direction kept
    assert haptic_force(Command(0.3, 0.2), Command(0.3, 0.2), 5.0, 3.0, 1.0, 1.5) == (0.0, 0.0)


def test_steering_bars_and_disagreement():
    assert steering_bars(Command(1, 0), Command(1, 0.75), 1.5) == (0.5, 0.0)
    assert steering_bars(Command(1, 0.5), Command(1, -1.5), 1.5) == (0.0, 1.0)  # clipped
    assert steering_bars(Command(1, 0.5), Command(0.2, 0.5), 1.5) == (0.0, 0.0)
    assert math.isclose(
        disagreement(Command(1, 0), Command(0.5, 0.75), 1.0, 1.5), math.hypot(0.5, 0.5)
    )


def test_guidance_visibility_hysteresis_does_not_flicker():
    seq = [0.1, 0.16, 0.14, 0.11, 0.16, 0.09, 0.12, 0.16]
    shown, out = False, []
    for d in seq:
        shown = guidance_visible(shown, d, 0.15, 0.05)
        out.append(shown)
    assert out == [False, True, True, True, True, False, False, True]


def test_rollout_path_follows_the_arc():
    path = rollout_path((1.0, 2.0, math.pi / 2), Command(1.0, 1.0), 3.0, 0.1)
    assert path.shape == (31, 2) and not path.flags.writeable
    # a circle of radius 1 centred at (0, 2): every point is 1 m from it
    assert np.allclose(np.hypot(path[:, 0] - 0.0, path[:, 1] - 2.0), 1.0)
    straight = rollout_path((0.0, 0.0, 0.0), Command(0.5, 0.0), 2.0, 0.5)
    assert np.allclose(straight[-1], [1.0, 0.0])


def test_assist_decide_cli(tmp_path):
    from server.cli.app import app

    scene = {
        "layout": "hall-a",
        "robot": {"x_m": 3.0, "y_m": 4.2, "theta_rad": 0.0, "v_mps": 0.8},
        "u_op": {"v_mps": 1.0, "omega_radps": 0.0},
        "pedestrians": [{"x_m": 6.0, "y_m": 4.3, "vx_mps": -1.0, "vy_mps": 0.0}],
    }
    f = tmp_path / "scene.json"
    f.write_text(json.dumps(scene))
    res = CliRunner().invoke(app, ["assist", "decide", "--scene", str(f), "--json"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    for key in (
        "v_opt",
        "tier",
        "disagreement",
        "force",
        "guidance_visible",
        "steering_bars",
        "operator_path",
        "guidance_path",
        "candidates",
        "safe_candidates",
    ):
        assert key in out
    assert out["tier"] in ("personal", "intimate", "fallback")
    assert out["candidates"] >= 600 and out["v_opt"] != [1.0, 0.0]
    scene["params"] = {"w1": -2}
    f.write_text(json.dumps(scene))
    res = CliRunner().invoke(app, ["assist", "decide", "--scene", str(f), "--json"])
    assert res.exit_code == 2 and "w1" in res.output
