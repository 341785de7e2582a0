"""Colours (BGR uint8) shared by the camera and the map view, so a person looks the same in both.

Pedestrian i's shirt gets a hue from the golden-angle sequence of its id, whether or not it
walks in a group: people who walk together dress as they like, so clothes are no group cue in
the camera (the participant reads groups from who walks together, in every condition). Only
the experimenter's map outlines the ground-truth groups, in hues from a different offset of
the same sequence.
"""

from __future__ import annotations

import colorsys
from functools import cache, lru_cache

import numpy as np

_GOLDEN = 0.61803398875

SKIN_BGR = ((150, 180, 225), (110, 150, 200), (80, 115, 165), (60, 85, 125), (125, 165, 215))
HAIR_BGR = ((30, 30, 35), (40, 60, 90), (25, 35, 60), (120, 160, 190), (70, 70, 75))
TROUSERS_BGR = ((70, 50, 40), (45, 45, 45), (110, 90, 70), (60, 70, 90), (100, 100, 105))


def _hsv_bgr(h: float, s: float, v: float) -> tuple[int, int, int]:
    r, g, b = colorsys.hsv_to_rgb(h % 1.0, s, v)
    return int(b * 255), int(g * 255), int(r * 255)


@cache
def shirt_bgr(ped_id: int) -> tuple[int, int, int]:
    """The shirt colour of a pedestrian (BGR)."""
    return _hsv_bgr(ped_id * _GOLDEN, 0.55 + 0.3 * ((ped_id * 7) % 3) / 2, 0.85)


@cache
def group_bgr(group_id: int) -> tuple[int, int, int]:
    """The colour of a group's floor ring and map outline (BGR)."""
    return _hsv_bgr(0.13 + group_id * _GOLDEN * 1.5, 0.75, 0.7)


def pedestrian_colours(ids: np.ndarray) -> list[dict[str, tuple[int, int, int]]]:
    """Per pedestrian: {"shirt", "trousers", "skin", "hair"} BGR tuples."""
    return [
        {
            "shirt": shirt_bgr(pid),
            "trousers": TROUSERS_BGR[(pid * 3) % len(TROUSERS_BGR)],
            "skin": SKIN_BGR[(pid * 5 + 1) % len(SKIN_BGR)],
            "hair": HAIR_BGR[(pid * 2 + 3) % len(HAIR_BGR)],
        }
        for pid in ids.tolist()
    ]


@lru_cache(maxsize=64)
def pedestrian_colours_cached(ids: tuple[int, ...]) -> list[dict[str, tuple[int, int, int]]]:
    """`pedestrian_colours` memoised on the ids tuple (it rarely changes)."""
    return pedestrian_colours(np.asarray(ids))
