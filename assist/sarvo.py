"""SA-RVO (paper III-A): the socially-aware assistant's facade.

    assistant = Assistant(load_layout("hall-a"))            # per layout, params validated
    decision = assistant.decide(world_state, u_op)           # -> assist.decision.Decision

Every tick: (1) candidates = a (v, omega) grid over the command range plus the operator's
command, the previous v_opt and a stop; (2) the static pre-filter drops those that hit a wall
or table within 2 s; (3) pedestrians and detected groups become reciprocal velocity obstacles
with personal-space and intimate-space radii; (4) the tier is the strictest constraint set that
some candidate satisfies (personal, then intimate, then fallback with the RVO time-to-collision
penalty); (5) v_opt minimises paper eq. 2 over that tier's candidates; (6) the guidance cues
(force, paths, bars, visibility) are derived from v_opt. The assistant keeps the previous
decision (for w2 and the display hysteresis) and the group tracker; `reset` starts a new trial.
"""

from __future__ import annotations

import math
from dataclasses import replace
from functools import partial

import numpy as np

from assist import cones as cn
from assist.decision import Decision, Tier, VelocitySpace
from assist.goal import GoalGuide
from assist.groups import GroupDiscs, GroupTracker
from assist.guidance import disagreement, guidance_path, guidance_visible, operator_path
from assist.guidance import steering_bars as bars_for
from assist.haptic import haptic_force
from assist.params import AssistParams
from assist.static_filter import StaticFilter
from assist.velocity_map import VelocityMap, to_world
from sim.geometry import distance_field
from sim.layout import Layout
from sim.robot import clamp_command
from sim.state import Command, WorldState

N_EXTRA = 3
"""Candidates added to the grid each tick: u_op, the previous v_opt, stop."""

STANDING_PENALTY = 10.0
"""Added to the cost of standing still during the deadlock escape (above any other cost in
normalised axes, so the robot stands only when nothing else is allowed)."""


def _readonly(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a


def _velocity_space(
    all_cones: cn.ConeSet,
    tier: Tier,
    origin: np.ndarray,
    vx: np.ndarray,
    vy: np.ndarray,
    allowed: np.ndarray,
    k: int,
    v_pref: tuple[float, float],
    goal_v: np.ndarray,
    horizon_s: float,
) -> tuple:
    """The values of one decision's `VelocitySpace` (the cones of the tier used, with that
    tier's apex and horizon; the safe set, the chosen, operator's and goal velocities)."""
    personal = tier == "personal"
    radius = all_cones.radius_personal_m if personal else all_cones.radius_intimate_m
    apex = all_cones.apex_personal_mps if personal else all_cones.apex_mps
    left, right = cn.cone_edges(all_cones, "personal" if personal else "intimate")
    return (
        (float(origin[0]), float(origin[1])),
        _readonly(apex),
        _readonly(left),
        _readonly(right),
        _readonly(all_cones.rel_pos_m),
        _readonly(radius),
        _readonly(all_cones.is_group),
        horizon_s,
        _readonly(np.column_stack([vx[allowed], vy[allowed]])),
        _readonly(np.array([vx[k], vy[k]])),
        _readonly(np.array(v_pref)),
        _readonly(np.asarray(goal_v, dtype=np.float64)),
    )


class Assistant:
    """SA-RVO for one layout. Not thread-safe; one instance per live session."""

    def __init__(
        self,
        layout: Layout,
        params: AssistParams | None = None,
        goal_xy: tuple[float, float] | None = None,
    ) -> None:
        p = params if params is not None else AssistParams()
        self.params = p
        self.layout = layout
        self._sdf = distance_field(layout)
        self._static = StaticFilter(
            self._sdf.distance_m,
            p.robot_radius_m,
            p.static_horizon_s,
            p.static_step_s,
            p.accel_mps2,
            p.alpha_accel_radps2,
            distance_xy_fn=self._sdf.distance_xy,
            distance_at_fn=self._sdf.distance_at,
        )
        self.velocity_map = VelocityMap(
            p.control_point_offset_m,
            p.velocity_lookahead_s,
            p.v_min_mps,
            p.v_max_mps,
            p.omega_max_radps,
        )
        gv, gw = np.meshgrid(
            np.linspace(p.v_min_mps, p.v_max_mps, p.n_speeds),
            np.linspace(-p.omega_max_radps, p.omega_max_radps, p.n_omegas),
            indexing="ij",
        )
        n = gv.size + N_EXTRA
        self._cand_v = np.empty(n)
        self._cand_w = np.empty(n)
        self._cand_v[:-N_EXTRA] = gv.ravel()
        self._cand_w[:-N_EXTRA] = gw.ravel()
        self._cand_v[-1] = self._cand_w[-1] = 0.0
        self._loc_x = np.empty(n)
        self._loc_y = np.empty(n)
        self._loc_x[:-N_EXTRA], self._loc_y[:-N_EXTRA] = self.velocity_map.local(
            self._cand_v[:-N_EXTRA], self._cand_w[:-N_EXTRA]
        )
        ns, nw = p.n_speeds, p.n_omegas
        self._speeds = np.concatenate([gv[:, 0], np.zeros(N_EXTRA)])
        self._omegas = np.concatenate([gw[0, :], np.zeros(N_EXTRA)])
        grid = np.arange(ns * nw)
        self._v_idx = np.concatenate([grid // nw, ns + np.arange(N_EXTRA)])
        self._w_idx = np.concatenate([grid % nw, nw + np.arange(N_EXTRA)])
        self._max_speed = float(
            np.sqrt(self._loc_x[:-N_EXTRA] ** 2 + self._loc_y[:-N_EXTRA] ** 2).max()
        )
        self._groups = GroupTracker(
            p.group_distance_m,
            p.group_speed_diff_mps,
            p.group_heading_diff_rad,
            p.group_heading_min_speed_mps,
            p.group_smoothing_s,
        )
        goal = goal_xy if goal_xy is not None else (layout.goal.x_m, layout.goal.y_m)
        self._goal = self._make_goal(goal)
        self.previous: Decision | None = None
        self.last_groups: GroupDiscs | None = None
        self._group_t_s: float | None = None
        self._stuck_since_s: float | None = None
        self._escape_since_s = 0.0
        self._escape_until_s: float | None = None
        self._goal_cmd_key: tuple[float, float, float] | None = None
        self._goal_cmd = (0.0, 0.0)

    def _make_goal(self, goal_xy: tuple[float, float]) -> GoalGuide:
        p = self.params
        return GoalGuide(
            self.layout, goal_xy, p.v_max_mps, p.goal_lookahead_m, p.goal_path_clearance_m
        )

    @property
    def candidate_commands(self) -> tuple[np.ndarray, np.ndarray]:
        """(v_mps, omega_radps) of every candidate of the last decision (the grid, then
        u_op, the previous v_opt and stop), read-only views."""
        v, w = self._cand_v.view(), self._cand_w.view()
        v.flags.writeable = w.flags.writeable = False
        return v, w

    @property
    def n_candidates(self) -> int:
        return int(self._cand_v.shape[0])

    def reset(self, goal_xy: tuple[float, float] | None = None) -> None:
        """Start a new trial: forget the previous decision and the group relations."""
        self.previous = None
        self.last_groups = None
        self._group_t_s = None
        self._stuck_since_s = None
        self._escape_until_s = None
        self._groups.reset()
        if goal_xy is not None:
            self._goal = self._make_goal(goal_xy)
        else:
            self._goal = self._make_goal(tuple(self._goal.goal_xy.tolist()))

    def clamp(self, u: Command) -> Command:
        """The command within the velocity limits (non-finite -> stop)."""
        return clamp_command(u, self.params.limits)

    def _update_groups(self, state: WorldState) -> GroupDiscs:
        """Relations every `group_update_period_s` (a tracker's rate); discs every tick."""
        p = self.params
        due = (
            self._group_t_s is None
            or state.t_s - self._group_t_s >= p.group_update_period_s - 1e-9
            or state.t_s < self._group_t_s
        )
        groups = None
        if not due:
            groups = self._groups.refresh(
                state.ped_ids, state.ped_pos_m, state.ped_vel_mps, state.ped_radius_m
            )
        if groups is None:
            groups = self._groups.update(
                state.ped_ids, state.ped_pos_m, state.ped_vel_mps, state.ped_radius_m, state.t_s
            )
            self._group_t_s = state.t_s
        return groups

    def _goal_command(self, goal_v: np.ndarray, th: float) -> tuple[float, float]:
        """v_goal as a command (nearest on the map's lattice), cached while v_goal and the
        heading barely change."""
        key = (float(goal_v[0]), float(goal_v[1]), th)
        last = self._goal_cmd_key
        if (
            last is None
            or abs(key[0] - last[0]) + abs(key[1] - last[1]) > 0.01
            or abs(key[2] - last[2]) > 0.005
        ):
            self._goal_cmd = self.velocity_map.command_for(*key)
            self._goal_cmd_key = key
        return self._goal_cmd

    def stalled(self, state: WorldState, u: Command) -> bool:
        """The deadlock escape: after `stuck_after_s` of standing while the operator asks to
        drive, the robot steers back onto the goal path for `escape_s`; then the operator's
        intent rules again."""
        p = self.params
        t = state.t_s
        if self._escape_until_s is not None:
            if self._escape_since_s <= t < self._escape_until_s:
                return True
            self._escape_until_s = None
        moving = abs(state.robot.v_mps) > 0.1
        wants = u.v_mps > 0.2
        if moving or not wants or (self._stuck_since_s is not None and t < self._stuck_since_s):
            self._stuck_since_s = None if (moving or not wants) else t
            return False
        if self._stuck_since_s is None:
            self._stuck_since_s = t
        elif p.stuck_after_s is not None and t - self._stuck_since_s >= p.stuck_after_s:
            self._escape_since_s, self._escape_until_s = t, t + p.escape_s
            self._stuck_since_s = None
            return True
        return False

    def escape_target(self, state: WorldState) -> Command:
        """The deadlock escape's target: the command towards the goal path's point
        `escape_lookahead_m` beyond the closest one."""
        r = state.robot
        to_path = self._goal.velocity_to_path(
            np.array([r.x_m, r.y_m]), self.params.escape_lookahead_m
        )
        return Command(
            *self.velocity_map.command_for(float(to_path[0]), float(to_path[1]), r.theta_rad)
        )

    def preferred_velocity(self, state: WorldState, u_op: Command) -> tuple[np.ndarray, bool]:
        """The 2D velocity (m/s) SA-RVO steers for before any constraint, and whether the
        deadlock escape runs: the escape's target while it does, else the minimiser of eq. 2's
        w1 G1 + w3 G3 (u_op blended with v_goal, in the objective's space). Advances the
        escape's timer: one call per tick, for a peer controller instead of `decide`."""
        p = self.params
        r = state.robot
        th = r.theta_rad
        u = self.clamp(u_op)
        goal_v = self._goal.velocity(np.array([r.x_m, r.y_m]))
        if self.stalled(state, u):
            t = self.escape_target(state)
            return np.asarray(self.velocity_map.world(t.v_mps, t.omega_radps, th)), True
        total = p.w1 + p.w3
        if total <= 0:
            return np.asarray(self.velocity_map.world(u.v_mps, u.omega_radps, th)), False
        a, b = p.w1 / total, p.w3 / total
        if p.objective_space == "command":
            g = self._goal_command(goal_v, th)
            v, w = a * u.v_mps + b * g[0], a * u.omega_radps + b * g[1]
            return np.asarray(self.velocity_map.world(v, w, th)), False
        ux, uy = self.velocity_map.world(u.v_mps, u.omega_radps, th)
        return np.array([a * float(ux) + b * goal_v[0], a * float(uy) + b * goal_v[1]]), False

    def _standing(self, v_mps: np.ndarray, omega_radps: np.ndarray) -> np.ndarray:
        """Candidates that count as standing for the deadlock escape."""
        p = self.params
        return (np.abs(v_mps) < 0.1 * p.v_max_mps) & (np.abs(omega_radps) < 0.2 * p.omega_max_radps)

    def static_safe_nearest(
        self, state: WorldState, command: Command, escaping: bool = False
    ) -> Command:
        """The statically safe candidate nearest to `command` (normalised axes); the command
        itself when it is safe. While `escaping` (the deadlock escape), standing costs
        STANDING_PENALTY as in `decide`. Lets a peer controller (ORCA in the bench) share the
        filter and the escape."""
        p = self.params
        r = state.robot
        u = self.clamp(command)
        cv, cw = self._cand_v, self._cand_w
        cv[-3:], cw[-3:] = (u.v_mps, u.v_mps, 0.0), (u.omega_radps, u.omega_radps, 0.0)
        self._speeds[-N_EXTRA:] = cv[-N_EXTRA:]
        self._omegas[-N_EXTRA:] = cw[-N_EXTRA:]
        clearance = self._static.clearance_m(
            (r.x_m, r.y_m, r.theta_rad),
            (r.v_mps, r.omega_radps),
            self._speeds,
            self._omegas,
            self._v_idx,
            self._w_idx,
        )
        ok = self._static.safe_mask(clearance, p.static_margin_m)
        if ok[-3]:
            return u
        d = ((cv - u.v_mps) / p.v_max_mps) ** 2 + ((cw - u.omega_radps) / p.omega_max_radps) ** 2
        if escaping:
            d[self._standing(cv, cw)] += STANDING_PENALTY
        k = int(np.argmin(np.where(ok, d, np.inf)))
        return Command(float(cv[k]), float(cw[k]))

    def _objective(
        self,
        idx: np.ndarray,
        vx: np.ndarray,
        vy: np.ndarray,
        u: Command,
        th: float,
        goal_v: np.ndarray,
        w1: float,
        w3: float,
        smooth: bool = True,
    ) -> np.ndarray:
        """w1 G1 + w2 G2 + w3 G3 for the candidates `idx` (their 2D velocities vx, vy);
        without G2 unless `smooth`."""
        p = self.params
        prev = self.previous if smooth else None
        if p.objective_space == "command":
            # normalised joystick axes: the metric of the operator's intent and of the force
            sv, sw = 1.0 / p.v_max_mps, math.sqrt(p.omega_weight) / p.omega_max_radps
            cv = self._cand_v[idx] * sv
            cw = self._cand_w[idx] * sw
            g = self._goal_command(goal_v, th)
            targets = [(w1, u.v_mps * sv, u.omega_radps * sw)]
            if prev is not None and p.w2 > 0:
                o = prev.v_opt
                if p.w2_form == "correction":
                    o = Command(
                        u.v_mps + o.v_mps - prev.u_op.v_mps,
                        u.omega_radps + o.omega_radps - prev.u_op.omega_radps,
                    )
                targets.append((p.w2, o.v_mps * sv, o.omega_radps * sw))
            if w3 > 0:
                targets.append((w3, g[0] * sv, g[1] * sw))
            a, b = cv, cw
        else:

            def world(c: Command) -> tuple[float, float]:
                x, y = self.velocity_map.world(c.v_mps, c.omega_radps, th)
                return float(x), float(y)

            targets = [(w1, *world(u))]
            if prev is not None and p.w2 > 0:
                ox, oy = world(prev.v_opt)
                if p.w2_form == "correction":
                    px, py = world(prev.u_op)
                    ux, uy = world(u)
                    ox, oy = ux + ox - px, uy + oy - py
                targets.append((p.w2, ox, oy))
            if w3 > 0:
                targets.append((w3, float(goal_v[0]), float(goal_v[1])))
            a, b = vx, vy
        # every target at once, as rows: w ((a - ta)^2 + (b - tb)^2), summed in order
        wt, ta, tb = np.array(targets).T[:, :, None]
        da = a - ta
        da *= da
        db = b - tb
        db *= db
        da += db
        da *= wt
        cost = da[0]
        for row in da[1:]:
            cost += row
        return cost

    def hold(self, decision: Decision, state: WorldState) -> Decision:
        """`decision` held for one more tick (`AssistParams.decide_every_ticks`): the same
        v_opt, tier, force and bars, with the paths drawn again from the robot's pose now, as
        the cues of a decision are always drawn from where the robot is."""
        p = self.params
        r = state.robot
        pose = (r.x_m, r.y_m, r.theta_rad)
        op_path = operator_path(pose, decision.u_op, p.path_horizon_s, p.path_step_s)
        same = decision.v_opt == decision.u_op
        return replace(
            decision,
            operator_path=op_path,
            guidance_path=(
                op_path
                if same
                else guidance_path(pose, decision.v_opt, p.path_horizon_s, p.path_step_s)
            ),
        )

    def decide(
        self, state: WorldState, u_op: Command, goal_xy: tuple[float, float] | None = None
    ) -> Decision:
        """One SA-RVO decision for the operator's command `u_op` in `state`."""
        p = self.params
        if goal_xy is not None and (
            abs(goal_xy[0] - self._goal.goal_xy[0]) > 1e-9
            or abs(goal_xy[1] - self._goal.goal_xy[1]) > 1e-9
        ):
            self._goal = self._make_goal(goal_xy)
        r = state.robot
        pose = (r.x_m, r.y_m, r.theta_rad)
        th = r.theta_rad
        u = self.clamp(u_op)
        prev = self.previous.v_opt if self.previous is not None else u

        cv, cw = self._cand_v, self._cand_w
        cv[-3], cw[-3] = u.v_mps, u.omega_radps
        cv[-2], cw[-2] = prev.v_mps, prev.omega_radps
        lx, ly = self._loc_x, self._loc_y
        for j in (-3, -2):
            lx[j], ly[j] = self.velocity_map.local_scalar(float(cv[j]), float(cw[j]))
        lx[-1] = ly[-1] = 0.0

        # (2) static pre-filter
        self._speeds[-N_EXTRA:] = cv[-N_EXTRA:]
        self._omegas[-N_EXTRA:] = cw[-N_EXTRA:]
        clearance = self._static.clearance_m(
            pose, (r.v_mps, r.omega_radps), self._speeds, self._omegas, self._v_idx, self._w_idx
        )
        static_ok = self._static.safe_mask(clearance, p.static_margin_m)
        idx = np.flatnonzero(static_ok)
        vx, vy = to_world(lx[idx], ly[idx], th)

        # (3) cones of pedestrians and groups, seen from the control point
        d = p.control_point_offset_m
        origin = np.array([r.x_m + d * np.cos(th), r.y_m + d * np.sin(th)])
        c_th, s_th = math.cos(th), math.sin(th)
        alx, aly = self.velocity_map.local_scalar(r.v_mps, r.omega_radps)
        robot_vel = np.array([alx * c_th - aly * s_th, alx * s_th + aly * c_th])
        groups = self._update_groups(state)
        self.last_groups = groups
        cap = math.inf if p.group_max_radius_m is None else p.group_max_radius_m
        regions = np.flatnonzero(groups.radius_m <= cap)
        if regions.shape[0]:
            obs_pos = np.concatenate([state.ped_pos_m, groups.centre_m[regions]])
            obs_vel = np.concatenate([state.ped_vel_mps, groups.velocity_mps[regions]])
            obs_rad = np.concatenate([state.ped_radius_m, groups.radius_m[regions]])
            is_group = np.concatenate(
                [np.zeros(state.n_pedestrians, bool), np.ones(regions.shape[0], bool)]
            )
        else:
            obs_pos, obs_vel = state.ped_pos_m, state.ped_vel_mps
            obs_rad, is_group = state.ped_radius_m, np.zeros(state.n_pedestrians, bool)
        all_cones = cn.build_cones(
            origin,
            robot_vel,
            obs_pos,
            obs_vel,
            obs_rad,
            is_group,
            p.robot_radius_m,
            p.personal_margin_m,
            p.intimate_margin_m + p.intimate_buffer_m,
            p.alpha,
            p.cone_horizon_s,
            p.fallback_buffer_m,
            p.personal_horizon_s,
            p.personal_apex,
        )
        unsafe_p, unsafe_i, ttc = cn.evaluate(
            vx, vy, all_cones, keep=cn.reachable(all_cones, self._max_speed)
        )

        # (5) objective, paper eq. 2
        vpx = lx[-3] * c_th - ly[-3] * s_th
        vpy = lx[-3] * s_th + ly[-3] * c_th
        goal_v = self._goal.velocity(np.array([r.x_m, r.y_m]))
        if self.stalled(state, u):
            # deadlock escape: head back onto the goal path (v_goal towards the path point
            # escape_lookahead_m ahead), standing only if nothing else is allowed. At a table
            # corner with forward statically unsafe, stop is the command nearest to any
            # forward target (the operator's, v_goal's), so the robot would wait for ever;
            # it turns towards the path instead, or backs off, and then drives on
            target = self.escape_target(state)
            cost = self._objective(idx, vx, vy, target, th, goal_v, 1.0, 0.0, smooth=False)
            cost[self._standing(cv[idx], cw[idx])] += STANDING_PENALTY
        else:
            cost = self._objective(idx, vx, vy, u, th, goal_v, p.w1, p.w3)

        # (4) tiers
        tier: Tier
        masked = np.where(unsafe_p, np.inf, cost)
        k = int(np.argmin(masked))
        best_p = float(masked[k])
        # strict tiers by default; with a finite slack, personal space is kept unless that
        # costs more than `personal_tier_slack` over the best intimate-safe candidate
        slack = p.personal_tier_slack
        if math.isfinite(best_p) and (
            slack == math.inf or best_p <= float(np.min(np.where(unsafe_i, np.inf, cost))) + slack
        ):
            tier, allowed = "personal", ~unsafe_p
        else:
            masked = np.where(unsafe_i, np.inf, cost)
            k = int(np.argmin(masked))
            if math.isfinite(float(masked[k])):
                tier, allowed = "intimate", ~unsafe_i
            else:
                tier, allowed = "fallback", np.ones(idx.shape[0], bool)
                assert ttc is not None
                # RVO's score, safety / ttc + |v - v_pref|, with the objective's square root
                # for |v - v_pref| (the same with w1 = 1, w2 = w3 = 0; docs/assist.md step 5)
                penalty = p.fallback_safety / np.maximum(ttc, 1e-3)
                k = int(np.argmin(np.sqrt(cost) + penalty))
        chosen = int(idx[k])
        v_opt = Command(float(cv[chosen]), float(cw[chosen]))

        # (6) cues
        dis = disagreement(u, v_opt, p.v_max_mps, p.omega_max_radps)
        visible = guidance_visible(
            self.previous.guidance_visible if self.previous is not None else False,
            dis,
            p.guidance_threshold,
            p.guidance_hysteresis,
        )
        # the map view's picture, computed only if something reads it
        space = VelocitySpace.deferred(
            partial(
                _velocity_space,
                all_cones,
                tier,
                origin,
                vx,
                vy,
                allowed,
                k,
                (float(vpx), float(vpy)),
                goal_v,
                p.personal_horizon_s if tier == "personal" else p.cone_horizon_s,
            )
        )
        op_path = operator_path(pose, u, p.path_horizon_s, p.path_step_s)
        decision = Decision(
            v_opt=v_opt,
            u_op=u,
            tier=tier,
            disagreement=dis,
            force=haptic_force(v_opt, u, p.kp_n, p.force_max_n, p.v_max_mps, p.omega_max_radps),
            operator_path=op_path,
            guidance_path=(
                op_path
                if v_opt == u  # the same arc (paths are read-only)
                else guidance_path(pose, v_opt, p.path_horizon_s, p.path_step_s)
            ),
            steering_bars=bars_for(u, v_opt, p.omega_max_radps),
            guidance_visible=visible,
            candidates=self.n_candidates,
            safe_candidates=int(np.count_nonzero(allowed)),
            velocity_space=space,
        )
        self.previous = decision
        return decision
