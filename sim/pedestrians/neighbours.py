"""Spatial neighbour queries: which (receiver, source) agent pairs interact this step."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

DENSE_MAX_AGENTS = 96
"""Up to this many agents all ordered pairs are used (cheaper than building a tree)."""


def all_pairs(n_receivers: int, n_agents: int) -> tuple[np.ndarray, np.ndarray]:
    """Every ordered pair (i, j), i < n_receivers, j < n_agents, i != j (row-major order)."""
    i, j = np.meshgrid(np.arange(n_receivers), np.arange(n_agents), indexing="ij")
    keep = i != j
    return i[keep].astype(np.intp), j[keep].astype(np.intp)


def pairs_within(
    pos_m: np.ndarray, n_receivers: int, cutoff_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """Ordered pairs (i, j) with |p_i - p_j| < cutoff_m, i a receiver (the first n_receivers rows).

    Pairs come sorted by (i, j) so that force sums are independent of the tree's internals.
    """
    tree = cKDTree(pos_m)
    pairs = tree.query_pairs(cutoff_m, output_type="ndarray")
    if pairs.shape[0] == 0:
        empty = np.zeros(0, dtype=np.intp)
        return empty, empty
    i = np.concatenate([pairs[:, 0], pairs[:, 1]])
    j = np.concatenate([pairs[:, 1], pairs[:, 0]])
    keep = i < n_receivers
    i, j = i[keep], j[keep]
    order = np.lexsort((j, i))
    return i[order].astype(np.intp), j[order].astype(np.intp)


class NeighbourFinder:
    """Chooses dense all-pairs for small crowds and a k-d tree beyond DENSE_MAX_AGENTS."""

    def __init__(self, n_receivers: int, n_agents: int, cutoff_m: float) -> None:
        self.n_receivers = n_receivers
        self.n_agents = n_agents
        self.cutoff_m = cutoff_m
        self.dense = n_agents <= DENSE_MAX_AGENTS
        self._all = all_pairs(n_receivers, n_agents) if self.dense else None

    def pairs(self, pos_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Candidate pairs; with the dense strategy the caller masks by distance itself."""
        if self._all is not None:
            return self._all
        return pairs_within(pos_m, self.n_receivers, self.cutoff_m)
