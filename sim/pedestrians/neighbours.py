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


VERLET_SKIN_M = 0.5
"""Tree pairs are found within cutoff + skin and reused until some agent moved skin / 2."""


class NeighbourFinder:
    """Candidate agent pairs each step: all pairs for small crowds, a k-d tree beyond
    DENSE_MAX_AGENTS agents. Either way each pair appears once (a < b), and the caller drops
    pairs beyond the cutoff.

    The tree's pairs form a Verlet list: found within cutoff + VERLET_SKIN_M and reused until
    an agent has moved more than half the skin since, so no pair within the cutoff is missed.
    """

    def __init__(self, n_agents: int, cutoff_m: float) -> None:
        self.n_agents = n_agents
        self.cutoff_m = cutoff_m
        self.dense = n_agents <= DENSE_MAX_AGENTS
        a, b = np.triu_indices(n_agents, k=1)
        self._all = (a.astype(np.intp), b.astype(np.intp))
        self._ref: np.ndarray | None = None
        self._pairs = self._all

    def pairs(self, pos_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pairs (a, b) with a < b that include every pair closer than the cutoff."""
        if self.dense:
            return self._all
        if self._ref is not None:
            moved = pos_m - self._ref
            if float(np.max(moved[:, 0] ** 2 + moved[:, 1] ** 2)) <= (VERLET_SKIN_M / 2) ** 2:
                return self._pairs
        self._pairs = pairs_within(pos_m, self.cutoff_m + VERLET_SKIN_M)
        self._ref = pos_m.copy()
        return self._pairs
