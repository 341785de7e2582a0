"""ORCA (RVO2, the `pyrvo` wheel, bench-only) as a peer controller of the robot.

It chooses the robot's velocity each tick among the pedestrians as reciprocal agents, with the
same radii as SA-RVO's personal tier (robot radius + personal margin against each pedestrian's
radius). It gets SA-RVO's help: its preferred velocity is `Assistant.preferred_velocity`, the
operator's command blended with v_goal along the goal path as SA-RVO's objective blends them
(w1, w3), or the deadlock escape's target after `stuck_after_s` of standing. The result is
turned back into (v, omega) by SA-RVO's velocity map and, since ORCA here sees only people,
passed through the same static pre-filter, where the escape penalises standing as in SA-RVO.
"""

from __future__ import annotations

import numpy as np

from assist.sarvo import Assistant
from sim.state import DT_S, Command, WorldState

TIME_HORIZON_S = 2.0
"""ORCA's horizon against people (tuned on closed-loop seeds 0-9 among 1.5, 2 and 3 s, SA-RVO's
cone horizon: docs/assist.md)."""


class OrcaController:
    """ORCA (pyrvo) choosing the robot's velocity each tick; the crowd as reciprocal agents."""

    def __init__(
        self, assistant: Assistant, n_pedestrians: int, time_horizon_s: float = TIME_HORIZON_S
    ) -> None:
        """`assistant`: an instance of its own (its goal path and escape timer follow this
        robot); `time_horizon_s`: ORCA's horizon against people."""
        import pyrvo

        p = assistant.params
        self._assistant = assistant
        self._vm = assistant.velocity_map
        self._sim = pyrvo.RVOSimulator(DT_S, 10.0, 16, time_horizon_s, 1.0, 0.35, p.v_max_mps)
        self._sim.add_agent((0.0, 0.0))
        self._sim.set_agent_radius(0, p.robot_radius_m + p.personal_margin_m)
        self._sim.set_agent_max_speed(0, p.v_max_mps)
        for _ in range(n_pedestrians):
            self._sim.add_agent((0.0, 0.0))

    def command(self, state: WorldState, u_op: Command) -> Command:
        """The robot's command for `state`; one call per tick (the escape's timer)."""
        r = state.robot
        th = r.theta_rad
        d = self._assistant.params.control_point_offset_m
        sim = self._sim
        sim.set_agent_position(0, (r.x_m + d * np.cos(th), r.y_m + d * np.sin(th)))
        vx, vy = self._vm.world(r.v_mps, r.omega_radps, th)
        sim.set_agent_velocity(0, (float(vx), float(vy)))
        pref, escaping = self._assistant.preferred_velocity(state, u_op)
        sim.set_agent_pref_velocity(0, (float(pref[0]), float(pref[1])))
        for i in range(state.n_pedestrians):
            pos = state.ped_pos_m[i]
            vel = state.ped_vel_mps[i]
            sim.set_agent_position(i + 1, (float(pos[0]), float(pos[1])))
            sim.set_agent_velocity(i + 1, (float(vel[0]), float(vel[1])))
            sim.set_agent_pref_velocity(i + 1, (float(vel[0]), float(vel[1])))
            sim.set_agent_radius(i + 1, float(state.ped_radius_m[i]))
            sim.set_agent_max_speed(i + 1, 2.0)
        sim.do_step()
        v = sim.get_agent_velocity(0)
        cmd = Command(*self._vm.command_for(v.x, v.y, th))
        return self._assistant.static_safe_nearest(state, cmd, escaping)
