"""The data behind the dashboard's plots: box plots of each objective measure per condition,
the recorded paths of every analysed trial per condition, and each measure's power curve from
the study's participants so far (`server.analysis.power`); the dashboard draws them as SVG.

Box statistics are computed here, once, so the dashboard only draws: quartiles by linear
interpolation (R's `quantile` type 7, numpy's default, as matplotlib's `boxplot`), whiskers at
the most extreme values within 1.5 IQR of the box (Tukey), the values beyond them outliers. A
box is of the per-participant means the analysis tests (the participant's trials of that
condition averaged), so it shows exactly what the Friedman test of Table I compares.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session

from server.analysis.dataset import StudyData
from server.analysis.from_db import (
    OBJECTIVE_SPECS,
    analysed_participants,
    realtime_floor,
    slow_trial,
    study_versions,
    testing_trials,
)
from server.analysis.measures import MeasureMatrix, measure_matrices, ordered_unique
from server.analysis.power import power_by_measure
from server.analysis.summary import split_participant_level
from server.db.models import Sample
from sim.metrics import MEASURES

WHISKER_IQR = 1.5
"""Whiskers reach the most extreme value within this many IQRs of the box (Tukey)."""


def box_stats(values: Sequence[float]) -> dict[str, Any]:
    """Quartiles, Tukey whiskers and outliers of the finite `values` (None when empty)."""
    v = np.asarray([x for x in values if x is not None and np.isfinite(x)], dtype=float)
    if v.size == 0:
        return {"n": 0, "q1": None, "median": None, "q3": None, "whisker_low": None,
                "whisker_high": None, "outliers": [], "mean": None}  # fmt: skip
    q1, median, q3 = (float(x) for x in np.percentile(v, [25, 50, 75]))
    iqr = q3 - q1
    inside = v[(v >= q1 - WHISKER_IQR * iqr) & (v <= q3 + WHISKER_IQR * iqr)]
    return {
        "n": int(v.size),
        "q1": q1,
        "median": median,
        "q3": q3,
        "whisker_low": float(inside.min()),
        "whisker_high": float(inside.max()),
        "outliers": sorted(float(x) for x in v if x < inside.min() or x > inside.max()),
        "mean": float(v.mean()),
    }


def _objective_matrices(data: StudyData) -> dict[str, MeasureMatrix]:
    """The participants x conditions matrix of each objective measure (what Table I tests)."""
    observations, _ = split_participant_level(data.observations)
    objective = [o for o in observations if o.measure in MEASURES]
    if not objective:
        return {}
    order = data.config.conditions if data.config else None
    conditions = ordered_unique([o.condition for o in objective], order)
    return {m.measure: m for m in measure_matrices(objective, data.config, conditions)}


def objective_boxplots(data: StudyData) -> list[dict[str, Any]]:
    """Per objective measure (Table I order): label, unit, whether lower is better, and per
    condition the per-participant values and their box statistics."""
    matrices = _objective_matrices(data)
    out = []
    for key in (k for k in OBJECTIVE_SPECS if k in matrices):
        m = matrices[key]
        spec = OBJECTIVE_SPECS[key]
        boxes = []
        for j, condition in enumerate(m.conditions):
            column = [float(x) for x in m.values[:, j] if np.isfinite(x)]
            boxes.append({"condition": condition, "values": column, **box_stats(column)})
        out.append(
            {
                "measure": key,
                "label": spec.label,
                "unit": spec.unit,
                "lower_is_better": spec.negative,
                "boxes": boxes,
            }
        )
    return out


def power_curves(data: StudyData, sizes: Sequence[int], seed: int = 0) -> list[dict[str, Any]]:
    """Per objective measure with 2 or more complete participants (Table I order): label,
    unit, whether lower is better, the complete participants drawn from, and the Friedman
    test's power at each study size in `sizes` (`server.analysis.power`)."""
    matrices = _objective_matrices(data)
    curves = power_by_measure(list(matrices.values()), sizes, seed=seed)
    return [
        {
            "measure": key,
            "label": OBJECTIVE_SPECS[key].label,
            "unit": OBJECTIVE_SPECS[key].unit,
            "lower_is_better": OBJECTIVE_SPECS[key].negative,
            "participants": len(matrices[key].complete()[0]),
            "conditions": matrices[key].conditions,
            "power": [curves[key][int(n)] for n in sizes],
        }
        for key in OBJECTIVE_SPECS
        if key in curves
    ]


def condition_paths(
    db: Session, name: str, stride: int = 30, include_slow: bool = False
) -> dict[str, Any]:
    """The robot's recorded path of every analysed testing trial (the trials Table I uses:
    slow-motion ones only with `include_slow`), every `stride`-th tick, grouped by hall
    layout and condition:
    {layouts: {layout: {condition: [{uid, participant, x_m, y_m}]}}, conditions, trials}."""
    studies = study_versions(db, name)
    trials = []
    for p in analysed_participants(db, studies):
        floor = realtime_floor(p.study)
        trials += [
            (p.code, t)
            for t in testing_trials(db, p)
            if include_slow or not slow_trial(t.metrics, floor)
        ]
    by_id = {t.id: (code, t) for code, t in trials}
    paths: dict[int, tuple[list[float], list[float]]] = {t.id: ([], []) for _, t in trials}
    if by_id:
        rows = db.execute(
            select(Sample.trial_id, Sample.x_m, Sample.y_m)
            .where(Sample.trial_id.in_(list(by_id)), Sample.tick % stride == 0)
            .order_by(Sample.trial_id, Sample.tick)
        )
        for trial_id, x, y in rows:
            xs, ys = paths[trial_id]
            xs.append(round(float(x), 2))
            ys.append(round(float(y), 2))
    layouts: dict[str, dict[str, list[dict[str, Any]]]] = {}
    for trial_id, (code, t) in by_id.items():
        xs, ys = paths[trial_id]
        if not xs:
            continue
        entry = {"uid": t.uid, "participant": code, "x_m": xs, "y_m": ys}
        layouts.setdefault(t.layout, {}).setdefault(t.condition, []).append(entry)
    conditions = ordered_unique(
        [c for per in layouts.values() for c in per],
        [c["name"] for c in studies[-1].config.get("conditions", [])],
    )
    return {
        "stride": stride,
        "conditions": conditions,
        "trials": sum(len(v) for per in layouts.values() for v in per.values()),
        "layouts": {k: layouts[k] for k in sorted(layouts)},
    }
