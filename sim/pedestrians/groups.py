"""Group forces (Moussaid et al. 2010 as in lightsfm): gaze, coherence and repulsion."""

from __future__ import annotations

import numpy as np

from sim.pedestrians.params import SocialForceParams


class GroupIndex:
    """Precomputed membership (groups never change during a trial).

    `members` are the indices of pedestrians in a group of two or more, `slot` their compact
    group index, `count` their group's size, and `pair_i`, `pair_j` every ordered pair of
    members of the same group.
    """

    def __init__(self, group_ids: np.ndarray) -> None:
        g = np.asarray(group_ids, dtype=np.int64)
        self.group_ids = g
        ids, counts = np.unique(g[g >= 0], return_counts=True)
        real = ids[counts > 1]
        in_group = np.isin(g, real)
        self.in_group = in_group
        self.members = np.nonzero(in_group)[0].astype(np.intp)
        self.any = bool(self.members.shape[0])
        _, slot = np.unique(g[self.members], return_inverse=True)
        self.slot = slot.astype(np.intp).reshape(-1)
        self.n_slots = int(self.slot.max()) + 1 if self.any else 0
        self.count = np.bincount(self.slot, minlength=self.n_slots)[self.slot].astype(np.float64)
        same = self.slot[:, None] == self.slot[None, :]
        np.fill_diagonal(same, False)
        a, b = np.nonzero(same)
        self.pair_i = self.members[a]
        self.pair_j = self.members[b]


def group_force(
    pos_m: np.ndarray,
    direction: np.ndarray,
    radius_m: np.ndarray,
    groups: GroupIndex,
    p: SocialForceParams,
) -> np.ndarray:
    """The sum of the three group terms for every pedestrian (zero for those walking alone).

    - gaze: when the other members' centroid lies more than 90 degrees off the walking
      direction e, a force (e . c) / |e|^2 * e (c the relative centroid; it slows the one
      walking ahead) times the gaze factor;
    - coherence: towards the group centroid c, c * factor * (tanh(|c| - (n - 1) / 2) + 1) / 2;
    - repulsion: away from members closer than the sum of radii, times the repulsion factor.
    """
    n = pos_m.shape[0]
    force = np.zeros((n, 2))
    if not groups.any:
        return force
    m = groups.members
    pm = pos_m[m]
    e = direction[m]
    ns = groups.n_slots
    sx = np.bincount(groups.slot, weights=pm[:, 0], minlength=ns)[groups.slot]
    sy = np.bincount(groups.slot, weights=pm[:, 1], minlength=ns)[groups.slot]
    cnt = groups.count
    # gaze
    ox = (sx - pm[:, 0]) / (cnt - 1.0) - pm[:, 0]
    oy = (sy - pm[:, 1]) / (cnt - 1.0) - pm[:, 1]
    dot = e[:, 0] * ox + e[:, 1] * oy
    e2 = np.maximum(e[:, 0] ** 2 + e[:, 1] ** 2, 1e-12)
    k = np.where(dot < 0.0, p.force_factor_group_gaze * dot / e2, 0.0)
    fx = k * e[:, 0]
    fy = k * e[:, 1]
    # coherence
    cx = sx / cnt - pm[:, 0]
    cy = sy / cnt - pm[:, 1]
    dist = np.sqrt(cx * cx + cy * cy)
    soft = p.force_factor_group_coherence * (np.tanh(dist - (cnt - 1.0) / 2.0) + 1.0) / 2.0
    fx += soft * cx
    fy += soft * cy
    force[m, 0] = fx
    force[m, 1] = fy
    # repulsion between touching members
    d = pos_m[groups.pair_i] - pos_m[groups.pair_j]
    touching = np.sum(d * d, axis=1) < (radius_m[groups.pair_i] + radius_m[groups.pair_j]) ** 2
    if touching.any():
        ii = groups.pair_i[touching]
        w = p.force_factor_group_repulsion
        force[:, 0] += w * np.bincount(ii, weights=d[touching, 0], minlength=n)
        force[:, 1] += w * np.bincount(ii, weights=d[touching, 1], minlength=n)
    return force
