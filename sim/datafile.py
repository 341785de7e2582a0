"""Validated JSON data files (layouts, scenarios, scenes): one way to parse and to load them.

Errors are `ValueError`s that name the source and every offending field, so that a bad file
is reported as "hall-x.json: invalid layout (walls.0.points): ..." rather than as a traceback.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TypeVar

from pydantic import BaseModel, ValidationError

M = TypeVar("M", bound=BaseModel)


def parse_json_model(model: type[M], text: str, source: str, kind: str) -> M:
    """Validate JSON `text` as `model`; `kind` names the thing in errors ("layout")."""
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(f"{source}: not JSON: {exc}") from exc
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        locs = (".".join(str(p) for p in e["loc"]) or "(top level)" for e in exc.errors())
        fields = ", ".join(locs)
        raise ValueError(f"{source}: invalid {kind} ({fields}): {exc}") from exc


def packaged_names(folder: Path) -> list[str]:
    """Names (file stems) of the JSON files in a package folder, sorted."""
    return sorted(p.stem for p in folder.glob("*.json"))


def load_packaged(model: type[M], folder: Path, name: str, kind: str) -> M:
    """Load and validate `folder/name.json`; an unknown name lists the known ones."""
    path = folder / f"{name}.json"
    if not path.is_file():
        known = ", ".join(packaged_names(folder))
        raise ValueError(f"unknown {kind} {name!r}; known: {known}")
    return parse_json_model(model, path.read_text(), str(path), kind)
