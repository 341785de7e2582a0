"""Group forces (Moussaid et al. 2010 as in lightsfm): gaze, coherence and repulsion."""

from __future__ import annotations

import numpy as np

from sim.pedestrians.params import SocialForceParams


class GroupIndex:
    """Precomputed membership: compact group index per pedestrian and member counts."""

    def __init__(self, group_ids: np.ndarray) -> None:
        g = np.asarray(group_ids, dtype=np.int64)
        self.in_group = g >= 0
        uniq, compact = np.unique(np.where(self.in_group, g, -1), return_inverse=True)
        self.n_slots = len(uniq)
        self.slot = compact.astype(np.intp)
        counts = np.bincount(self.slot, minlength=self.n_slots)
        self.count = counts[self.slot].astype(np.float64)
        self.in_group &= self.count > 1
        self.any = bool(self.in_group.any())
        self.group_ids = g


def group_force(
    pos_m: np.ndarray,
    direction: np.ndarray,
    radius_m: np.ndarray,
    groups: GroupIndex,
    pair_i: np.ndarray,
    pair_j: np.ndarray,
    pair_dist_m: np.ndarray,
    p: SocialForceParams,
) -> np.ndarray:
    """The sum of the three group terms for every pedestrian (zero for those walking alone).

    - gaze: when the other members' centroid lies more than 90 degrees off the walking
      direction, a force along the walking direction of (e . c) / |e|^2, c the relative
      centroid (it slows the one walking ahead), times the gaze factor;
    - coherence: towards the group centroid, c * factor * (tanh(|c| - (n - 1) / 2) + 1) / 2;
    - repulsion: away from members closer than the sum of radii, times the repulsion factor.
    """
    n = pos_m.shape[0]
    force = np.zeros((n, 2))
    if not groups.any:
        return force
    m = groups.in_group
    sx = np.bincount(groups.slot, weights=pos_m[:, 0], minlength=groups.n_slots)[groups.slot]
    sy = np.bincount(groups.slot, weights=pos_m[:, 1], minlength=groups.n_slots)[groups.slot]
    cnt = groups.count
    others = np.maximum(cnt - 1.0, 1.0)
    # gaze
    ox = (sx - pos_m[:, 0]) / others - pos_m[:, 0]
    oy = (sy - pos_m[:, 1]) / others - pos_m[:, 1]
    dot = direction[:, 0] * ox + direction[:, 1] * oy
    e2 = np.maximum(direction[:, 0] ** 2 + direction[:, 1] ** 2, 1e-12)
    behind = m & (dot < 0.0)  # angle to the centroid > 90 degrees
    k = np.where(behind, p.force_factor_group_gaze * dot / e2, 0.0)
    force[:, 0] += k * direction[:, 0]
    force[:, 1] += k * direction[:, 1]
    # coherence
    cx = sx / cnt - pos_m[:, 0]
    cy = sy / cnt - pos_m[:, 1]
    dist = np.sqrt(cx * cx + cy * cy)
    soft = p.force_factor_group_coherence * (np.tanh(dist - (cnt - 1.0) / 2.0) + 1.0) / 2.0
    soft = np.where(m, soft, 0.0)
    force[:, 0] += soft * cx
    force[:, 1] += soft * cy
    # repulsion between touching members
    if pair_i.shape[0]:
        gi = groups.group_ids
        pj_is_ped = pair_j < n
        jj = np.where(pj_is_ped, pair_j, 0)
        same = pj_is_ped & m[pair_i] & (gi[pair_i] == gi[jj])
        close = same & (pair_dist_m < radius_m[pair_i] + radius_m[jj])
        if close.any():
            ii = pair_i[close]
            d = pos_m[ii] - pos_m[jj[close]]
            w = p.force_factor_group_repulsion
            force[:, 0] += w * np.bincount(ii, weights=d[:, 0], minlength=n)
            force[:, 1] += w * np.bincount(ii, weights=d[:, 1], minlength=n)
    return force
