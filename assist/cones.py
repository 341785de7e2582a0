"""Reciprocal velocity obstacles, vectorised over candidates x obstacles.

Velocity space is the floor's (x east, y north, m/s). The robot is represented by its control
point and a command by the velocity of `assist.velocity_map`. For an obstacle B (a pedestrian
or a group disc) at relative position p = p_B - p_A with combined radius R, the reciprocal
velocity obstacle is

    RVO_{A|B} = { v : the ray t (v - apex), t in [0, T], enters the disc |x - p| < R },
    apex = (1 - alpha) v_A + alpha v_B,

i.e. the truncated collision cone of van den Berg et al. 2008 with its apex moved to the apex.
A candidate is unsafe only if it enters within the horizon T. When the robot is already
inside the disc (|p| < R), a candidate is unsafe if it approaches (u . p > 0): moving away or
tangentially is allowed, so the robot can leave a personal space it is already in.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

_EPS = 1e-12


@dataclass(frozen=True, slots=True)
class ConeSet:
    """The obstacles of one tick as seen from the robot's control point.

    - `rel_pos_m` (M, 2): p_B - p_A; `apex_mps` (M, 2): (1 - alpha) v_A + alpha v_B, the apex
      of the intimate cones; `apex_personal_mps` (M, 2): the apex of the personal cones
      (the same, or with "own_motion" v_B without its component towards the robot).
    - `radius_personal_m`, `radius_intimate_m` (M,): combined radii R for the two tiers;
      `radius_contact_m` (M,): robot + obstacle radius (touching) + a small buffer, for the
      fallback's time to collision.
    - `is_group` (M,) bool: a group disc rather than a single pedestrian.
    - `horizon_s`: the truncation T of the intimate cones; `personal_horizon_s` that of the
      personal cones (<= T). A candidate keeps personal space if it enters no personal disc
      within `personal_horizon_s` and no intimate disc within T.
    """

    rel_pos_m: np.ndarray
    apex_mps: np.ndarray
    apex_personal_mps: np.ndarray
    radius_personal_m: np.ndarray
    radius_intimate_m: np.ndarray
    radius_contact_m: np.ndarray
    is_group: np.ndarray
    horizon_s: float
    personal_horizon_s: float

    @property
    def n(self) -> int:
        return int(self.rel_pos_m.shape[0])

    def as_float32(self) -> ConeSet:
        """The same cones in single precision (for the vectorised membership test)."""
        f = np.float32
        same = self.apex_personal_mps is self.apex_mps
        apex = self.apex_mps.astype(f)
        return ConeSet(
            self.rel_pos_m.astype(f),
            apex,
            apex if same else self.apex_personal_mps.astype(f),
            self.radius_personal_m.astype(f),
            self.radius_intimate_m.astype(f),
            self.radius_contact_m.astype(f),
            self.is_group,
            self.horizon_s,
            self.personal_horizon_s,
        )

    def subset(self, keep: np.ndarray) -> ConeSet:
        """Only the obstacles where `keep` is true."""
        return ConeSet(
            self.rel_pos_m[keep],
            self.apex_mps[keep],
            self.apex_personal_mps[keep],
            self.radius_personal_m[keep],
            self.radius_intimate_m[keep],
            self.radius_contact_m[keep],
            self.is_group[keep],
            self.horizon_s,
            self.personal_horizon_s,
        )


def build_cones(
    robot_pos_m: np.ndarray,
    robot_vel_mps: np.ndarray,
    obs_pos_m: np.ndarray,
    obs_vel_mps: np.ndarray,
    obs_radius_m: np.ndarray,
    is_group: np.ndarray,
    robot_radius_m: float,
    personal_margin_m: float,
    intimate_margin_m: float,
    alpha: float,
    horizon_s: float,
    contact_buffer_m: float = 0.0,
    personal_horizon_s: float | None = None,
    personal_apex: str = "rvo",
) -> ConeSet:
    """One cone per obstacle disc; radii = robot + obstacle + the band's clearance."""
    rel = obs_pos_m - robot_pos_m[None, :]
    apex = (1.0 - alpha) * robot_vel_mps[None, :] + alpha * obs_vel_mps
    if personal_apex == "own_motion":
        # personal space: only the robot's own approach counts; someone walking towards the
        # robot is treated as standing (it is theirs to keep the distance), one walking away
        # keeps that velocity
        dist = np.maximum(np.sqrt(np.einsum("ij,ij->i", rel, rel)), 1e-9)
        unit = rel / dist[:, None]
        towards = np.minimum(np.einsum("ij,ij->i", obs_vel_mps, unit), 0.0)
        apex_p = obs_vel_mps - towards[:, None] * unit
    elif personal_apex == "rvo":
        apex_p = apex
    else:
        raise ValueError(f"personal_apex must be 'rvo' or 'own_motion', not {personal_apex!r}")
    base = obs_radius_m + robot_radius_m
    return ConeSet(
        rel,
        apex,
        apex_p,
        base + personal_margin_m,
        base + intimate_margin_m,
        base + contact_buffer_m,
        is_group,
        horizon_s,
        horizon_s if personal_horizon_s is None else min(personal_horizon_s, horizon_s),
    )


def reachable(cones: ConeSet, max_speed_mps: float) -> np.ndarray:
    """Obstacles that some candidate of speed <= max_speed could enter within the horizon."""
    dist = np.sqrt(np.einsum("ij,ij->i", cones.rel_pos_m, cones.rel_pos_m))
    apex_speed = np.maximum(
        np.sqrt(np.einsum("ij,ij->i", cones.apex_mps, cones.apex_mps)),
        np.sqrt(np.einsum("ij,ij->i", cones.apex_personal_mps, cones.apex_personal_mps)),
    )
    return dist - cones.radius_personal_m < cones.horizon_s * (max_speed_mps + apex_speed)


def _pair_terms(
    vx: np.ndarray, vy: np.ndarray, cones: ConeSet, apex: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(a, b, pp): |u|^2 and u . p as (M, C) arrays, |p|^2 as (M, 1), with u = v - apex.

    Obstacles are rows and candidates columns, so numpy's inner loops run over the long axis;
    expanded as |v|^2 - 2 v.apex + |apex|^2 and v.p - apex.p."""
    rel = cones.rel_pos_m
    if apex is None:
        apex = cones.apex_mps
    b = np.multiply.outer(rel[:, 0], vx)
    b += np.multiply.outer(rel[:, 1], vy)
    b -= (apex[:, 0] * rel[:, 0] + apex[:, 1] * rel[:, 1])[:, None]
    a = np.multiply.outer(-2.0 * apex[:, 0], vx)
    a += np.multiply.outer(-2.0 * apex[:, 1], vy)
    a += (vx * vx + vy * vy)[None, :]
    a += (apex[:, 0] * apex[:, 0] + apex[:, 1] * apex[:, 1])[:, None]
    return a, b, (rel[:, 0] * rel[:, 0] + rel[:, 1] * rel[:, 1])[:, None]


def _closest_d2(
    s_free: np.ndarray, a: np.ndarray, b: np.ndarray, pp: np.ndarray, horizon_s: float
) -> np.ndarray:
    """d^2 = |p|^2 - s (2 u.p - s |u|^2) with s = clip(u.p / |u|^2, 0, horizon)."""
    s = np.clip(s_free, 0.0, horizon_s)
    d2 = s * a
    d2 -= b
    d2 -= b
    d2 *= s
    d2 += pp
    return d2


def _violates(d2: np.ndarray, r2: np.ndarray, pp: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(C,) any obstacle with d2 < R^2, where for discs already entered: approaching."""
    viol = d2 < r2[:, None]
    inside = np.flatnonzero(pp[:, 0] < r2)
    if inside.shape[0]:
        viol[inside] = b[inside] > 0.0
    return viol.any(axis=0)


def unsafe_masks(vx: np.ndarray, vy: np.ndarray, cones: ConeSet) -> tuple[np.ndarray, np.ndarray]:
    """(unsafe_personal, unsafe_intimate): (C,) bool, inside some cone of that tier."""
    up, ui, _ = evaluate(vx, vy, cones, want_ttc=False)
    return up, ui


def evaluate(
    vx: np.ndarray, vy: np.ndarray, cones: ConeSet, want_ttc: bool | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Cone membership of C candidate velocities against M cones, in one pass.

    Returns (unsafe_personal, unsafe_intimate, ttc_contact): (C,) bools and, when `want_ttc`
    (or None: only when every candidate is unsafe in the intimate tier), the smallest time (s)
    to touch a pedestrian (robot + pedestrian radius + the contact buffer; 0 if touching and
    approaching, inf if never; not truncated; group discs do not count): the original RVO's
    time to collision for the fallback penalty.

    Membership: with s = clip(u.p / |u|^2, 0, T), the closest approach of p to the segment
    [0, u T] is d^2 = |p|^2 - s (2 u.p - s |u|^2), compared with R^2. Outside a disc, u.p <= 0
    gives s = 0 and d^2 = |p|^2 >= R^2; inside it, a candidate violates iff it approaches
    (u.p > 0), so the robot may always leave.
    """
    n_c = vx.shape[0]
    if cones.n == 0:
        z = np.zeros(n_c, dtype=bool)
        return z, z.copy(), (np.full(n_c, np.inf) if want_ttc else None)
    # single precision for the (M, C) arrays: about 3x faster, and its error on d^2 (relative
    # 1e-7 of |p|^2 <= a few hundred m^2) is far below a millimetre of clearance
    exact = (vx, vy, cones)
    cones = cones.as_float32()
    vx, vy = np.asarray(vx, dtype=np.float32), np.asarray(vy, dtype=np.float32)
    a, b, pp = _pair_terms(vx, vy, cones)
    r_p2 = cones.radius_personal_m * cones.radius_personal_m
    r_i2 = cones.radius_intimate_m * cones.radius_intimate_m
    s_free = np.maximum(a, _EPS)
    np.divide(b, s_free, out=s_free)
    d2 = _closest_d2(s_free, a, b, pp, cones.horizon_s)
    unsafe_i = _violates(d2, r_i2, pp, b)
    if cones.apex_personal_mps is not cones.apex_mps:
        # from (a, b) by the apex shift dq = apex - apex_p (4 array ops instead of 7):
        # b_p = b + dq.p, a_p = a + 2 v.dq + |apex_p|^2 - |apex|^2
        ap_, ai_, rel = cones.apex_personal_mps, cones.apex_mps, cones.rel_pos_m
        dq = ai_ - ap_
        bp = b + (dq[:, 0] * rel[:, 0] + dq[:, 1] * rel[:, 1])[:, None]
        ap = np.multiply.outer(2.0 * dq[:, 0], vx)
        ap += np.multiply.outer(2.0 * dq[:, 1], vy)
        ap += a
        ap += (np.einsum("ij,ij->i", ap_, ap_) - np.einsum("ij,ij->i", ai_, ai_))[:, None]
        sp = np.maximum(ap, _EPS)
        np.divide(bp, sp, out=sp)
        d2 = _closest_d2(sp, ap, bp, pp, cones.personal_horizon_s)
        unsafe_p = _violates(d2, r_p2, pp, bp) | unsafe_i
    else:
        if cones.personal_horizon_s < cones.horizon_s:
            d2 = _closest_d2(s_free, a, b, pp, cones.personal_horizon_s)
        unsafe_p = _violates(d2, r_p2, pp, b) | unsafe_i
    if want_ttc is None:
        want_ttc = bool(unsafe_i.all())
    ttc = None
    if want_ttc:
        # double precision: times are reported, and this runs only in the fallback
        vx, vy, cones = exact
        a, b, pp = _pair_terms(vx, vy, cones)
        c = pp - (cones.radius_contact_m * cones.radius_contact_m)[:, None]
        disc = b * b - a * c
        hit = (b > 0.0) & (disc >= 0.0)
        t = (b - np.sqrt(np.where(hit, disc, 0.0))) / np.maximum(a, _EPS)
        t = np.where(hit, np.maximum(t, 0.0), np.inf)
        t[cones.is_group] = np.inf  # one touches people, not a group's region
        ttc = t.min(axis=0)
    return unsafe_p, unsafe_i, ttc


def time_to_collision_s(vx: np.ndarray, vy: np.ndarray, cones: ConeSet) -> np.ndarray:
    """Smallest time (s) at which candidate velocities touch an obstacle disc (C,)."""
    ttc = evaluate(vx, vy, cones, want_ttc=True)[2]
    assert ttc is not None
    return ttc


def cone_edges(cones: ConeSet, tier: str = "personal") -> tuple[np.ndarray, np.ndarray]:
    """Unit directions (M, 2) of the left and right cone edges from the apex (for drawing).

    When the robot is inside a disc the cone is a half plane: both edges are perpendicular to p.
    """
    radius = cones.radius_personal_m if tier == "personal" else cones.radius_intimate_m
    p = cones.rel_pos_m
    dist = np.maximum(np.sqrt(p[:, 0] * p[:, 0] + p[:, 1] * p[:, 1]), _EPS)
    # rotate the unit direction to p by +-half, sin(half) = R / |p| (clipped: a half plane)
    sin_h = np.minimum(radius / dist, 1.0)
    cos_h = np.sqrt(1.0 - sin_h * sin_h)
    ux, uy = p[:, 0] / dist, p[:, 1] / dist
    left = np.column_stack([ux * cos_h - uy * sin_h, ux * sin_h + uy * cos_h])
    right = np.column_stack([ux * cos_h + uy * sin_h, -ux * sin_h + uy * cos_h])
    return left, right


def outside_all_cones(vx: float, vy: float, cones: ConeSet, tier: str = "personal") -> bool:
    """Exact check of one velocity against every cone of a tier (for tests and callers)."""
    up, ui = unsafe_masks(np.array([vx]), np.array([vy]), cones)
    return not bool((up if tier == "personal" else ui)[0])
