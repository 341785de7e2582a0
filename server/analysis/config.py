"""Analysis configuration (optional data, JSON or TOML): condition order, which conditions each
measure applies to, labels, negative scales, and the overall-preference criterion.

Example (JSON)::

    {"conditions": ["MC", "H", "V-T", "V-B", "HV-T", "HV-B"],
     "measures": {"force_anticipation": {"conditions": ["H", "HV-T", "HV-B"]},
                  "personal_intrusions": {"label": "Personal intrusions", "negative": true}},
     "preference_criterion": "overall_preference"}
"""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from sim.metrics import MEASURES


class ConfigError(ValueError):
    """A configuration file that cannot be read or does not validate; the message names the
    field."""


def _unique(names: list[str], what: str) -> list[str]:
    seen: set[str] = set()
    for name in names:
        if not name.strip():
            raise ValueError(f"{what} names must not be empty")
        if name in seen:
            raise ValueError(f"{what} {name!r} listed twice")
        seen.add(name)
    return names


class MeasureSpec(BaseModel):
    """How one measure is analysed and shown."""

    model_config = ConfigDict(extra="forbid")

    conditions: list[str] | None = Field(
        default=None,
        description="conditions the measure applies to (default: those present in the data)",
    )
    label: str | None = Field(default=None, description="name shown in tables")
    unit: str | None = Field(default=None, description="unit shown in tables, e.g. 'm', 's'")
    negative: bool = Field(default=False, description="lower is better (the paper's ^-)")

    @field_validator("conditions")
    @classmethod
    def _conditions_unique(cls, value: list[str] | None) -> list[str] | None:
        return None if value is None else _unique(value, "condition")


PAPER_MEASURES = (
    "intimate_intrusions",
    "personal_intrusions",
    "path_length_m",
    "trial_time_s",
    "mean_disagreement",
)
"""The objective measures of the paper's Table I, in its order."""
OBJECTIVE_SPECS: dict[str, MeasureSpec] = {
    key: MeasureSpec(
        label=MEASURES[key].label,
        unit=None if MEASURES[key].unit in ("count", "1") else MEASURES[key].unit,
        negative=bool(MEASURES[key].lower_is_better),
    )
    for key in (*PAPER_MEASURES, *(k for k in MEASURES if k not in PAPER_MEASURES))
}
"""Labels, units and scale direction of sim.metrics' per-trial measures (`MEASURES`), in
Table I order (the paper's first); other numeric metrics keep their key as label and follow
in stored order."""


class AnalysisConfig(BaseModel):
    """Everything about an analysis that is not in the measures/rankings data."""

    model_config = ConfigDict(extra="forbid")

    conditions: list[str] | None = Field(
        default=None, description="column order of conditions (default: first appearance)"
    )
    measures: dict[str, MeasureSpec] = Field(default_factory=dict)
    criteria_labels: dict[str, str] = Field(
        default_factory=dict, description="ranking criterion -> name shown in Table II"
    )
    preference_criterion: str | None = Field(
        default=None, description="ranking criterion drawn as the preference figure"
    )

    @field_validator("conditions")
    @classmethod
    def _conditions_unique(cls, value: list[str] | None) -> list[str] | None:
        return None if value is None else _unique(value, "condition")


def parse_config(data: object, source: str = "config") -> AnalysisConfig:
    """Validate already-parsed JSON/TOML data; errors name the offending field."""
    try:
        return AnalysisConfig.model_validate(data)
    except ValidationError as exc:
        problems = "; ".join(
            f"{'.'.join(str(p) for p in err['loc']) or '(top level)'}: {err['msg']}"
            for err in exc.errors()
        )
        raise ConfigError(f"{source}: {problems}") from None


def load_config(path: Path) -> AnalysisConfig:
    """Read an analysis configuration from a .json or .toml file."""
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read ({exc.strerror})") from None
    try:
        data = tomllib.loads(text) if path.suffix.lower() == ".toml" else json.loads(text)
    except (json.JSONDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError(f"{path}: not valid {path.suffix.lstrip('.') or 'JSON'}: {exc}") from None
    return parse_config(data, str(path))
