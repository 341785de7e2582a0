"""SessionCore: one live trial stepped without a server."""

from server.live.core import Limits, SessionCore
from server.live.seam import TrialSpec
from sim.state import DT_S


def spec(**kw) -> TrialSpec:
    base = dict(
        uid="t-1",
        phase="testing",
        index=1,
        total=3,
        block=1,
        condition="HV-T",
        haptic=True,
        overlays=frozenset({"footprint", "speed", "operator_path", "guidance_path"}),
        layout="open",
        scenario="none",
        seed=3,
    )
    base.update(kw)
    return TrialSpec(**base)


def test_axes_map_to_the_freight_limits():
    lim = Limits()
    assert lim.command(1, 0).v_mps == 1.0
    assert lim.command(-1, 0).v_mps == -0.5
    assert lim.command(0, 1).omega_radps == 1.5
    assert lim.command(0, -0.5).omega_radps == -0.75


def test_robot_waits_for_start_then_drives_and_records():
    core = SessionCore(spec())
    core.command(1, 1.0, 0.0)
    for _ in range(30):
        out = core.tick()
        assert out.sample is None  # not started: nothing recorded, robot held
    assert core.state.robot.v_mps == 0.0
    assert core.start() is not None
    x0 = core.state.robot.x_m
    for i in range(60):
        core.command(2 + i, 1.0, 0.0)
        out = core.tick()
        assert out.sample is not None and out.sample.tick == i + 1
    assert core.state.robot.x_m - x0 > 0.3  # accelerating at 1 m/s^2 for 1 s: ~0.5 m
    assert abs(core.trial_clock_s - 60 * DT_S) < 1e-9


def test_robot_stops_within_the_command_timeout_when_input_stops():
    """Input stops -> after at most 0.25 s the executed command is zero and the robot brakes
    at its deceleration limit (1 m/s^2), so it is at rest within 0.25 s + v/a."""
    core = SessionCore(spec())
    core.start()
    for i in range(120):  # 2 s at full forward: v = 1 m/s
        core.command(i + 1, 1.0, 0.0)
        core.tick()
    v0 = core.state.robot.v_mps
    assert v0 > 0.95
    t = 0.0
    zero_at = None
    stopped_at = None
    while t < 2.0:
        core.tick()
        t += DT_S
        if zero_at is None and core.state.command.v_mps == 0.0:
            zero_at = t
        if core.state.robot.v_mps == 0.0:
            stopped_at = t
            break
    # "older than 0.25 s": the first tick after the command turns 0.25 s old runs at zero.
    assert zero_at is not None and zero_at <= 0.25 + DT_S + 1e-9
    assert stopped_at is not None and stopped_at <= 0.25 + v0 / 1.0 + 2 * DT_S


def test_pause_freezes_the_world_and_zeroes_the_command():
    core = SessionCore(spec())
    core.start()
    core.command(1, 1.0, 0.0)
    core.tick()
    assert core.pause("browser disconnected").kind == "pause"
    tick = core.state.tick
    assert core.tick() is None and core.state.tick == tick
    assert core.resume().kind == "resume"
    out = core.tick()
    assert out is not None and out.state.command.v_mps == 0.0


def test_running_intrusion_counts_follow_the_metric_definition():
    """The monitor's live counts equal sim.metrics over the same recorded trajectory."""
    from sim.metrics import Trajectory, intrusions

    core = SessionCore(spec(layout="hall-a", scenario="approach", seed=5))
    core.start()
    for i in range(60 * 12):
        core.command(i + 1, 0.8, 0.0)
        core.tick()
    states = [s for s, _, _ in core.trajectory]
    traj = Trajectory.from_states(states)
    t = core.telemetry()
    assert t["intimate_intrusions"] == intrusions(traj, 0.45)
    assert t["personal_intrusions"] == intrusions(traj, 1.2)
    assert t["personal_intrusions"] >= 1  # driving straight into the approaching crowd
