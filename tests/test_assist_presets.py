"""Assistant presets: the paper's SA-RVO beside the project's default, chosen per condition."""

from __future__ import annotations

import numpy as np
import pytest

from assist.params import PRESETS, AssistParams, preset_overrides, preset_params
from assist.sarvo import Assistant
from server.study.config import StudyConfig, load_demo_config
from sim.layout import load_layout
from sim.state import Command
from tests.assist_helpers import make_state


def test_the_paper_preset_is_the_papers_assistant_where_the_paper_defines_it():
    assert PRESETS == ("default", "paper")
    p = preset_params("paper")
    assert p.alpha == 1.0 and p.personal_apex == "rvo"  # one RVO cone per person
    assert p.objective_space == "velocity" and p.w2_form == "paper"  # eq. 2 literally
    assert p.stuck_after_s is None and p.group_max_radius_m is None  # nothing beyond it
    assert p.intimate_margin_m + p.intimate_buffer_m == p.personal_margin_m  # no second tier
    assert preset_params("default") == AssistParams()
    assert preset_params("paper", {"kp_n": 2.0}).kp_n == 2.0
    with pytest.raises(ValueError, match="unknown assistant preset 'ours'; known: default, paper"):
        preset_overrides("ours")


def test_paper_decisions_use_the_rvo_apex_with_alpha_one_and_no_intimate_tier():
    """Head-on at 1 m/s: the paper's cone apex is the person's velocity (alpha = 1). Where no
    candidate keeps personal space the paper has only the fallback: over random crowds the
    default uses its intimate tier, the paper preset never does."""
    state = make_state((3.0, 6.0, 0.0), (0.8, 0.0), [[7.0, 6.0]], [[-1.0, 0.0]])
    d = Assistant(load_layout("open"), preset_params("paper")).decide(state, Command(0.8, 0.0))
    assert np.allclose(d.velocity_space.apex_mps[0], [-1.0, 0.0], atol=1e-6)
    rng = np.random.default_rng(0)
    tiers: dict[str, set[str]] = {"default": set(), "paper": set()}
    for _ in range(150):
        pos = np.array([3.0, 6.0]) + rng.uniform(-2.5, 2.5, (8, 2))
        pos = pos[np.hypot(*(pos - [3.0, 6.0]).T) > 0.7]
        vel = rng.normal(0.0, 0.8, pos.shape)
        crowd = make_state((3.0, 6.0, 0.0), (0.5, 0.0), pos.tolist(), vel.tolist())
        for name in tiers:
            a = Assistant(load_layout("open"), preset_params(name))
            tiers[name].add(a.decide(crowd, Command(0.8, 0.0)).tier)
    assert tiers["default"] == {"personal", "intimate", "fallback"}
    assert tiers["paper"] == {"personal", "fallback"}


def _config(**assistants: str) -> dict:
    cfg = load_demo_config().model_dump(mode="json")
    for c in cfg["conditions"]:
        c["assistant"] = assistants.get(c["name"].replace("-", "_"), "default")
    return cfg


def test_a_study_chooses_the_assistant_per_condition():
    cfg = StudyConfig.model_validate(_config(HV_T="paper"))
    assert cfg.assist_params_for("HV-T").objective_space == "velocity"
    assert (
        cfg.assist_params_for("V-T") == cfg.assist_params == preset_params("default", {"kp_n": 3.0})
    )
    assert cfg.assist_params_for("HV-T").kp_n == cfg.haptic_gain_kp_n  # the study's gain on top


def test_a_preset_the_studys_overrides_do_not_fit_is_refused_naming_both():
    bad = _config(H="paper") | {"assistance": {"intimate_buffer_m": 0.3}}
    with pytest.raises(ValueError, match="assistance: does not fit the 'paper' assistant of H"):
        StudyConfig.model_validate(bad)
    with pytest.raises(ValueError, match=r"conditions\.1\.assistant"):
        StudyConfig.model_validate(_config(H="ours"))


def test_the_closed_loop_bench_names_an_unknown_preset():
    from typer.testing import CliRunner

    from server.cli import app

    r = CliRunner().invoke(app, ["bench", "assist", "--closed-loop", "--assistant", "ours"])
    assert r.exit_code == 2 and "unknown assistant preset 'ours'" in r.output
