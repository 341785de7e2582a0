"""The protocol plan: deterministic from the seed, balanced, only applicable items asked."""

from collections import Counter

import pytest
from pydantic import ValidationError

from server.study.config import StudyConfig, load_demo_config
from server.study.protocol import (
    QuestionnaireStep,
    RankingStep,
    TrialSlot,
    derive_seed,
    plan,
)


@pytest.fixture(scope="module")
def cfg():
    return load_demo_config()


def test_plan_is_deterministic_and_seed_dependent(cfg):
    assert plan(cfg, 42, 3) == plan(cfg, 42, 3)
    a = [s for s in plan(cfg, 42, 3) if isinstance(s, TrialSlot) and s.phase == "learning"]
    b = [s for s in plan(cfg, 43, 3) if isinstance(s, TrialSlot) and s.phase == "learning"]
    assert [s.condition for s in a] != [s.condition for s in b]
    assert derive_seed(42, "learning", 0) == derive_seed(42, "learning", 0)
    assert derive_seed(42, "learning", 0) != derive_seed(42, "learning", 1)


def test_phases_in_the_papers_order(cfg):
    steps = plan(cfg, 7, 0)
    kinds = [type(s).__name__ for s in steps]
    assert kinds[0] == "ConsentStep" and kinds[-1] == "DoneStep"
    assert steps[1].phase == "familiarization"
    trials = [s for s in steps if isinstance(s, TrialSlot)]
    assert [t.phase for t in trials] == ["familiarization"] + ["learning"] * 12 + ["testing"] * 18
    assert [s.id for s in steps[-6:-1]] == [
        "skill_confidence",
        "ranking:most_helpful",
        "ranking:intent_understanding",
        "ranking:cooperation",
        "ranking:overall_preference",
    ]


@pytest.mark.parametrize("seed", range(20))
def test_learning_each_condition_twice_and_blocks_complete(cfg, seed):
    steps = plan(cfg, seed, seed % 6)
    learning = [s for s in steps if isinstance(s, TrialSlot) and s.phase == "learning"]
    assert Counter(s.condition for s in learning) == {c: 2 for c in cfg.condition_names}
    for b in range(6):
        block = [s for s in steps if isinstance(s, TrialSlot) and s.block == b]
        assert len({s.condition for s in block}) == 1
        assert sorted(s.scenario for s in block) == ["approach", "crossing", "random"]
    assert len({s.seed for s in steps if isinstance(s, TrialSlot)}) == 31


def test_layouts_vary_across_trials(cfg):
    layouts = Counter(
        s.layout
        for seed in range(10)
        for s in plan(cfg, seed, 0)
        if isinstance(s, TrialSlot) and s.phase != "familiarization"
    )
    assert set(layouts) == {"hall-a", "hall-b"}
    assert min(layouts.values()) > 100


def test_questionnaire_items_apply_per_condition(cfg):
    steps = plan(cfg, 1, 0)
    asked = {
        s.condition: {i.id for i in s.items} for s in steps if isinstance(s, QuestionnaireStep)
    }
    base = {"helpfulness", "ease_of_use", "sense_of_control"}
    assisted = base | {"intent_understanding", "cooperation"}
    assert asked["MC"] == base
    assert asked["V-T"] == asked["V-B"] == assisted
    assert asked["H"] == asked["HV-T"] == asked["HV-B"] == assisted | {"force_anticipation"}


def test_rankings_cover_the_right_conditions_in_a_random_initial_order(cfg):
    orders = []
    for seed in range(10):
        r = {s.criterion.id: s for s in plan(cfg, seed, 0) if isinstance(s, RankingStep)}
        assert set(r["most_helpful"].conditions) == set(cfg.condition_names)
        assert set(r["intent_understanding"].conditions) == {"H", "V-T", "V-B", "HV-T", "HV-B"}
        assert set(r["cooperation"].conditions) == {"H", "V-T", "V-B", "HV-T", "HV-B"}
        assert sorted(r["overall_preference"].initial_order) == sorted(cfg.condition_names)
        orders.append(r["overall_preference"].initial_order)
    assert len(set(orders)) > 5


def test_config_errors_name_the_field(cfg):
    raw = cfg.model_dump(mode="json")
    cases = {
        "blocks": dict(raw, blocks=5),
        "trials_per_block": dict(raw, trials_per_block=4),
        "familiarization.condition": dict(
            raw, familiarization={**raw["familiarization"], "condition": "ZZ"}
        ),
        "unknown_key": dict(raw, unknown_key=1),
        "rankings.cooperation.applies_to": dict(
            raw, rankings=[*raw["rankings"][:2], {**raw["rankings"][2], "applies_to": ["nope"]}]
        ),
        "layouts": dict(raw, layouts=["hall-a", "hall-a"]),
        "unknown layout 'hall-z'": dict(raw, layouts=["hall-a", "hall-z"]),
        "unknown scenario 'stampede'": dict(raw, scenarios=["approach", "stampede"]),
        "familiarization.layout": dict(
            raw, familiarization={**raw["familiarization"], "layout": "moon"}
        ),
    }
    for name, bad in cases.items():
        with pytest.raises(ValidationError) as e:
            StudyConfig.model_validate(bad)
        assert name.split(".")[0] in str(e.value), (name, str(e.value))
    bad_cond = dict(
        raw,
        conditions=[*raw["conditions"], {"name": "X", "haptic": True, "overlays": ["sparkles"]}],
    )
    with pytest.raises(ValidationError, match="overlays"):
        StudyConfig.model_validate(bad_cond)


def test_demo_config_roundtrips_as_json(cfg):
    again = StudyConfig.model_validate_json(cfg.model_dump_json())
    assert again == cfg
    assert cfg.assist_params.kp_n == cfg.haptic_gain_kp_n


def test_tutorial_cards_name_the_colours_of_the_studys_palette(cfg):
    paper = cfg.tutorial("V-T").text
    assert "red path" in paper and "green path" in paper
    safe = cfg.model_copy(update={"cue_palette": "okabe-ito"})
    text = safe.tutorial("V-T").text + safe.tutorial("V-B").text
    assert "orange path" in text and "sky-blue path" in text and "orange bars" in text
    assert "red" not in text and "green" not in text
