"""Spatial neighbour queries: which (receiver, source) agent pairs interact this step."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

DENSE_MAX_AGENTS = 96
"""Up to this many agents all ordered pairs are used (cheaper than building a tree)."""


def pairs_within(pos_m: np.ndarray, cutoff_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Unordered pairs (a, b), a < b, with |p_a - p_b| <= cutoff_m, from a k-d tree.

    The order is the tree's (deterministic for the same positions); sums over pairs do not
    depend on it beyond floating-point rounding.
    """
    pairs = cKDTree(pos_m).query_pairs(cutoff_m, output_type="ndarray")
    return pairs[:, 0].astype(np.intp), pairs[:, 1].astype(np.intp)


class NeighbourFinder:
    """Candidate agent pairs each step: all pairs for small crowds, a k-d tree beyond
    DENSE_MAX_AGENTS agents. Either way each pair appears once (a < b)."""

    def __init__(self, n_agents: int, cutoff_m: float) -> None:
        self.n_agents = n_agents
        self.cutoff_m = cutoff_m
        self.dense = n_agents <= DENSE_MAX_AGENTS
        a, b = np.triu_indices(n_agents, k=1)
        self._all = (a.astype(np.intp), b.astype(np.intp))

    def pairs(self, pos_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pairs (a, b) with a < b; the dense strategy leaves the cutoff to the caller."""
        if self.dense:
            return self._all
        return pairs_within(pos_m, self.cutoff_m)
